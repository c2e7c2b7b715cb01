"""Safety envelope: the per-tick check and the path check, compiled (numba) against the numpy
kernel, coal and python-fcl.

For both arms, two scenes of ten keep-out zones (4 boxes, 3 vertical cylinders, 3 spheres):
``site`` (zones around the arm, as a work site has them: the arm passes near some) and
``clutter`` (zones placed where the arm's links go: the stress case). The arm moves on real
``MotionGenerator`` trajectories at 1 kHz toward random targets whose paths are clear. Per
tick it measures, in one run on the same configurations:

* ``assess``: the per-tick check the stream runs (the speed law: ground, near self pairs,
  zones by branch and bound, finite-difference closing speeds), on the compiled kernel (what
  the stream uses) and on the numpy one; and compiled with ``self_pairs=False`` (ground and
  zones only);
* ``clearance``: the least signed distance over *every* counted pair and its bodies, compiled,
  numpy, coal and python-fcl (the same capsules and zones; the libraries' own AABB-tree
  managers for environment pairs, pair by pair for self pairs);
* ``check_path``: a 200-sample planned path (samples and between them), compiled and numpy.

Prints medians and percentiles in microseconds, whether the per-tick target (< 100 us, 10 %
of a 1 kHz tick) is met, how far the kernels and coal disagree, and what compiling the numba
kernels costs at start-up (a fresh cache, then the cache loaded) in child processes.

    .venv/bin/python benchmarks/envelope.py [--ticks 2000]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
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
    env_np = env.with_compiled(False)
    traj = trajectory(env, ticks, seed, clear_paths=scene_kind == "site")
    per_tick = [(q, full_speed(qd, arm.max_velocity) if np.any(qd) else qd) for q, qd in traj]
    configs = [(q,) for q, _ in traj]
    row = {"robot": robot, "scene": scene_kind, "ticks": len(traj)}
    # Interleaved in one run on the same configurations: compiled, then numpy, then again.
    t_assess, verdicts = timed(env.assess, per_tick)
    t_np, verdicts_np = timed(env_np.assess, per_tick)
    t_env, _ = timed(lambda q, v: env.assess(q, v, self_pairs=False), per_tick)
    row["assess"], row["assess_np"], row["env"] = stats(t_assess), stats(t_np), stats(t_env)
    row["slowed"] = float(np.mean([v.scale < 1.0 for v in verdicts]))
    row["scale_gap"] = float(np.max([a.scale - b.scale for a, b in
                                     zip(verdicts, verdicts_np, strict=True)]))
    t_clear, clear = timed(lambda q: env.clearance(q).distance, configs)
    t_clear_np, clear_np = timed(lambda q: env_np.clearance(q).distance, configs)
    row["clear"], row["clear_np"] = stats(t_clear), stats(t_clear_np)
    row["np_diff"] = float(np.max(np.abs(np.array(clear) - np.array(clear_np))))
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
    t_path_np, _ = timed(env_np.check_path, paths)
    row["path"], row["path_np"] = stats(t_path), stats(t_path_np)
    return row


def tracker_ticks(robot: str, ticks: int, seed: int) -> dict:
    """The stream's motion tick (``Tracker.step``) with the speed guard and without it, the
    two trackers stepped alternately on the same targets in the site scene: what the guard
    adds to a tick."""
    from hydroarm.command.safety import Safety
    from hydroarm.motion import Tracker

    arm = load_robot(robot)
    env0 = Envelope(arm)
    env = env0.with_scene(make_scene(env0, "site", seed))
    goals = [g for g in random_configurations(arm, 200, seed)
             if env.check_path(sample_segment(arm, arm.home, g, 0.02)) is None][:20]
    plain, guarded = Tracker(arm, 1000.0, arm.home), Tracker(arm, 1000.0, arm.home)
    Safety(env, guarded)
    t: dict[str, list] = {"plain": [], "guarded": []}
    for goal in goals:
        plain.track(goal)
        guarded.track(goal)
        for _ in range(ticks // len(goals)):
            done = True
            for name, tr in (("plain", plain), ("guarded", guarded)):
                t0 = time.perf_counter_ns()
                sp = tr.step()
                t[name].append(time.perf_counter_ns() - t0)
                done &= sp.at_target
            if done:
                break
    return {k: stats(np.array(v) / 1000.0) for k, v in t.items()}


WARM_UP = """
import time
t0 = time.perf_counter()
from hydroarm import load_robot
from hydroarm.envelope import Envelope
env = Envelope(load_robot("hrm7"))
t1 = time.perf_counter()
print(env.warm_up(), t1 - t0)
"""


def start_up_cost() -> tuple[float, float, float]:
    """(first compile with an empty numba cache, the same with the cache filled, building the
    envelope), seconds, each in a fresh Python process."""
    with tempfile.TemporaryDirectory() as cache:
        envir = {**os.environ, "NUMBA_CACHE_DIR": cache}
        runs = []
        for _ in range(2):
            out = subprocess.run([sys.executable, "-c", WARM_UP], env=envir, check=True,
                                 capture_output=True, text=True).stdout.split()
            runs.append((float(out[0]), float(out[1])))
    return runs[0][0], runs[1][0], runs[1][1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--no-start-up", action="store_true",
                        help="skip measuring the numba compile time (two child processes)")
    args = parser.parse_args()
    info = machine(("hydroarm", "eclipse-zenoh", "fastapi", "uvicorn", "httpx", "coal",
                    "python-fcl", "numba"))
    print_machine("safety envelope: per-tick check and path check", info)
    print(f"numba {info.get('numba')}, coal {info.get('coal')}, python-fcl "
          f"{info.get('python-fcl')}")
    rows = [run(robot, scene, args.ticks, args.seed) for robot in ("hrm7", "hydm6")
            for scene in ("site", "clutter")]
    print()
    print("per tick, us (p50 / p90 / p99)")
    cols = (("assess", "assess, compiled"), ("env", "compiled, env only"),
            ("assess_np", "assess, numpy"), ("clear", "clearance, compiled"),
            ("clear_np", "clearance, numpy"), ("coal", "clearance, coal"),
            ("fcl", "clearance, python-fcl"))
    print(f"{'':38s}" + "".join(f"{title:22s}" for _, title in cols))
    for r in rows:
        cells = [f"{fmt(r[k]['p50'], '.0f')} / {fmt(r[k]['p90'], '.0f')} / "
                 f"{fmt(r[k]['p99'], '.0f')}" if k in r else "-" for k, _ in cols]
        print(f"{r['robot']:6s} {r['scene']:8s} ({r['ticks']} ticks, slowed "
              f"{100 * r['slowed']:3.0f} %)  " + "".join(f"{c:22s}" for c in cells))
    print()
    for r in rows:
        print(f"{r['robot']:6s} {r['scene']:8s} check_path(200 samples) p50 / p99: compiled "
              f"{fmt(r['path']['p50'], '.0f')} / {fmt(r['path']['p99'], '.0f')} us, numpy "
              f"{fmt(r['path_np']['p50'], '.0f')} / {fmt(r['path_np']['p99'], '.0f')} us;  "
              f"clearance |compiled - numpy| max {fmt(r['np_diff'], '.1e')} m, |- coal| "
              f"{fmt(r.get('coal_diff'), '.4f')} m, |- fcl| {fmt(r.get('fcl_diff'), '.4f')} m; "
              f"scale compiled - numpy max {r['scale_gap']:+.3f}")
    print("(numpy's per-tick branch and bound gives up exactness after two rounds with a "
          "lower bound: its scale can be lower, never higher, than the compiled one's)")
    print()
    for r in rows:
        for key, what in (("assess", "compiled, all pairs"), ("env", "compiled, ground and "
                                                                   "zones"),
                          ("assess_np", "numpy, all pairs")):
            p50, p99 = r[key]["p50"], r[key]["p99"]
            verdict = ("MET" if p99 < TARGET_US else
                       "median only" if p50 < TARGET_US else "NOT met")
            print(f"target < {TARGET_US:.0f} us per tick, {r['robot']} {r['scene']}, {what}: "
                  f"{verdict} (p50 {p50:.0f} us, p99 {p99:.0f} us)")
    speedup = [r["assess_np"]["p50"] / r["assess"]["p50"] for r in rows]
    print(f"per-tick check, numpy / compiled median time: {min(speedup):.1f}x .. "
          f"{max(speedup):.1f}x")
    ratios = [r["coal"]["p50"] / r["clear"]["p50"] for r in rows if "coal" in r]
    if ratios:
        print(f"clearance query, coal / compiled median time: {min(ratios):.1f}x .. "
              f"{max(ratios):.1f}x")
    for robot in ("hrm7", "hydm6"):
        tt = tracker_ticks(robot, args.ticks, args.seed)
        print(f"{robot}: Tracker.step() at 1 kHz, site scene, p50 / p99: without the guard "
              f"{tt['plain']['p50']:.0f} / {tt['plain']['p99']:.0f} us, with it "
              f"{tt['guarded']['p50']:.0f} / {tt['guarded']['p99']:.0f} us (the guard adds "
              f"{tt['guarded']['p50'] - tt['plain']['p50']:.0f} us at the median)")
    if not args.no_start_up:
        cold, warm, build = start_up_cost()
        print(f"start-up (fresh process, hrm7): Envelope(arm) + imports {build:.2f} s; "
              f"compiling the kernels {cold:.1f} s with an empty numba cache, "
              f"{warm:.2f} s from the cache")
    print(f"load average at end (1/5/15 min): {loadavg()}")


if __name__ == "__main__":
    main()
