"""Safety envelope: the per-tick check and the path check, numpy against coal and python-fcl.

For both arms, two scenes of ten keep-out zones (4 boxes, 3 vertical cylinders, 3 spheres):
``site`` (zones around the arm, as a work site has them: the arm passes near some) and
``clutter`` (zones placed where the arm's links go: the stress case). The arm moves on real
``MotionGenerator`` trajectories at 1 kHz toward random targets whose paths are clear. Per
tick it measures, in one run on the same configurations:

* ``assess``: the per-tick check the stream runs (the speed law: ground, near self pairs,
  zones by branch and bound, finite-difference closing speeds), numpy; and the same with
  ``self_pairs=False`` (ground and zones only);
* ``clearance``: the least signed distance over *every* counted pair and its bodies, with
  numpy, coal and python-fcl (the same capsules and zones; the libraries' own AABB-tree
  managers for environment pairs, pair by pair for self pairs);
* ``check_path``: a 200-sample planned path (samples and between them), numpy.

Prints medians and percentiles in microseconds, whether the per-tick target (< 100 us, 10 %
of a 1 kHz tick) is met, and how far numpy and coal disagree on the clearance.

    .venv/bin/python benchmarks/envelope.py [--ticks 2000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from _common import fmt, loadavg, machine, print_machine, stats
from hydroarm import load_robot
from hydroarm.envelope import Envelope, Scene, full_speed, sample_segment
from hydroarm.envelope.fit import random_configurations
from hydroarm.motion import MotionGenerator

TARGET_US = 100.0
KINDS = ("box",) * 4 + ("cylinder",) * 3 + ("sphere",) * 3


def _zone(kind: str, name: str, center, rng) -> dict:
    c = [float(x) for x in center]
    if kind == "box":
        return {"name": name, "box": {"center": c, "size": rng.uniform(0.2, 0.9, 3).tolist()}}
    if kind == "cylinder":
        return {"name": name, "cylinder": {"center": c, "radius": float(rng.uniform(0.08, 0.35)),
                                           "height": float(rng.uniform(0.4, 1.8))}}
    return {"name": name, "sphere": {"center": c, "radius": float(rng.uniform(0.08, 0.25))}}


def make_scene(env: Envelope, kind: str, seed: int) -> Scene:
    """Ten zones that keep the home configuration clear of the margin."""
    arm = env.arm
    rng = np.random.default_rng(seed)
    qs = random_configurations(arm, 400, seed)
    A, E = env.capsules(qs)
    link_points = np.concatenate([A, E], axis=1).reshape(-1, 3)
    reach = float(np.max(np.linalg.norm(arm.fk(qs)[:, :3, 3], axis=1)))
    zones: list[dict] = []
    while len(zones) < len(KINDS):
        if kind == "clutter":
            center = link_points[rng.integers(len(link_points))]
        else:  # around the arm: a ring between 0.6 and 1.1 reach, up to 1.3 reach high
            az, r = rng.uniform(0, 2 * np.pi), rng.uniform(0.6, 1.1) * reach
            center = [r * np.cos(az), r * np.sin(az), rng.uniform(0.0, 1.3 * reach)]
        trial = [*zones, _zone(KINDS[len(zones)], f"z{len(zones)}", center, rng)]
        if not env.with_scene(Scene.from_dict({"zones": trial})).violates(arm.home):
            zones = trial
    return Scene.from_dict({"zones": zones})


def trajectory(env: Envelope, ticks: int, seed: int, clear_paths: bool = True
               ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Setpoints (q, qdot) of a 1 kHz generator moving between targets with clear paths (or,
    in clutter, where few straight paths are clear, between clear targets)."""
    arm = env.arm
    gen = MotionGenerator(arm, 1000.0, arm.home)
    candidates = random_configurations(arm, 400, seed)
    out: list = []
    q = arm.home
    for goal in candidates:
        if len(out) >= ticks:
            break
        if clear_paths and env.check_path(sample_segment(arm, q, goal, 0.02)) is not None:
            continue
        if env.violates(goal):
            continue
        gen.set_target(goal)
        for _ in range(3000):
            sp = gen.step()
            out.append((sp.joints.copy(), sp.joint_velocity.copy()))
            if sp.at_target or len(out) >= ticks:
                break
        q = gen.joints
    return out


def timed(fn, items) -> tuple[np.ndarray, list]:
    t, results = [], []
    for item in items:
        t0 = time.perf_counter_ns()
        results.append(fn(*item))
        t.append(time.perf_counter_ns() - t0)
    return np.array(t) / 1000.0, results


def libraries(env: Envelope) -> dict:
    out = {}
    try:
        from hydroarm.envelope.reference import LibraryClearance
    except ImportError:  # pragma: no cover - the module itself needs no library
        return out
    for lib in ("coal", "fcl"):
        try:
            out[lib] = LibraryClearance(env, lib)
        except ImportError:
            print(f"  ({lib} is not installed: pip install -e '.[test]')")
    return out


def run(robot: str, scene_kind: str, ticks: int, seed: int) -> dict:
    arm = load_robot(robot)
    env0 = Envelope(arm)
    env = env0.with_scene(make_scene(env0, scene_kind, seed))
    traj = trajectory(env, ticks, seed, clear_paths=scene_kind == "site")
    per_tick = [(q, full_speed(qd, arm.max_velocity) if np.any(qd) else qd) for q, qd in traj]
    t_assess, verdicts = timed(env.assess, per_tick)
    t_env, _ = timed(lambda q, v: env.assess(q, v, self_pairs=False), per_tick)
    configs = [(q,) for q, _ in traj]
    t_clear, clear = timed(lambda q: env.clearance(q).distance, configs)
    row = {"robot": robot, "scene": scene_kind, "ticks": len(traj),
           "assess": stats(t_assess), "env": stats(t_env), "numpy": stats(t_clear),
           "slowed": float(np.mean([v.scale < 1.0 for v in verdicts]))}
    for name, lib in libraries(env).items():
        t_lib, lib_clear = timed(lib.clearance, configs)
        row[name] = stats(t_lib)
        row[f"{name}_diff"] = float(np.max(np.abs(np.array(lib_clear) - np.array(clear))))
    rng = np.random.default_rng(seed + 1)
    qs = random_configurations(arm, 120, seed + 2)
    paths = []
    for _ in range(40):
        a, b = qs[rng.integers(len(qs))], qs[rng.integers(len(qs))]
        s = sample_segment(arm, a, b, 0.02)
        idx = np.linspace(0, len(s) - 1, 200).round().astype(int)
        paths.append((s[idx],))
    t_path, _ = timed(env.check_path, paths)
    row["path"] = stats(t_path)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    info = machine(("hydroarm", "eclipse-zenoh", "fastapi", "uvicorn", "httpx", "coal",
                    "python-fcl"))
    print_machine("safety envelope: per-tick check and path check", info)
    print(f"coal {info.get('coal')}, python-fcl {info.get('python-fcl')}")
    rows = [run(robot, scene, args.ticks, args.seed) for robot in ("hrm7", "hydm6")
            for scene in ("site", "clutter")]
    print()
    print("per tick, us (p50 / p90 / p99)        assess (all pairs)    assess (ground, zones)"
          "  clearance: numpy       coal                   python-fcl")
    for r in rows:
        cells = [f"{fmt(r[k]['p50'], '.0f')} / {fmt(r[k]['p90'], '.0f')} / "
                 f"{fmt(r[k]['p99'], '.0f')}" if k in r else "-"
                 for k in ("assess", "env", "numpy", "coal", "fcl")]
        print(f"{r['robot']:6s} {r['scene']:8s} ({r['ticks']} ticks, slowed "
              f"{100 * r['slowed']:3.0f} %)  " + "   ".join(f"{c:20s}" for c in cells))
    print()
    for r in rows:
        print(f"{r['robot']:6s} {r['scene']:8s} check_path(200 samples): p50 "
              f"{fmt(r['path']['p50'], '.0f')} us, p99 {fmt(r['path']['p99'], '.0f')} us;  "
              f"|numpy - coal| clearance max {fmt(r.get('coal_diff'), '.4f')} m, "
              f"|numpy - fcl| max {fmt(r.get('fcl_diff'), '.4f')} m")
    print()
    for r in rows:
        for key, what in (("assess", "all pairs"), ("env", "ground and zones")):
            p50, p99 = r[key]["p50"], r[key]["p99"]
            verdict = ("MET" if p99 < TARGET_US else
                       "median only" if p50 < TARGET_US else "NOT met")
            print(f"target < {TARGET_US:.0f} us per tick, {r['robot']} {r['scene']}, {what}: "
                  f"{verdict} (p50 {p50:.0f} us, p99 {p99:.0f} us)")
    ratios = [r["coal"]["p50"] / r["numpy"]["p50"] for r in rows if "coal" in r]
    if ratios:
        print(f"clearance query, coal / numpy median time: {min(ratios):.2f}x .. "
              f"{max(ratios):.2f}x")
    print(f"load average at end (1/5/15 min): {loadavg()}")


if __name__ == "__main__":
    main()
