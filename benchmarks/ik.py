"""Inverse-kinematics benchmark: hydroarm (both arms) against peers, same run, same poses.

Measures, per pose:

1. hydroarm ``arm.ik(T, elbow)`` single calls (median and p90 of per-call times);
2. hydroarm ``arm.ik_batch`` on ``--poses`` poses (median of 7 repeats);
3. EAIK (analytic, every solution, joint limits ignored) on hydm6, single and batched;
4. roboticstoolbox-python ``ik_LM`` (numeric, one solution) on both arms.

Poses come from random joint configurations inside the limits, through ``arm.fk``; for the
redundant hrm7 the elbow height of the sampled configuration is passed to the solver. Every
peer is checked against ``arm.fk`` (forward kinematics) and its IK solutions against the
target pose before it is timed. Missing peers are skipped.

Run from the repository root::

    python benchmarks/ik.py            # full run, under ~2 minutes
    python benchmarks/ik.py --quick    # a few seconds
    python benchmarks/ik.py --json     # also print one JSON object as the last line
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import numpy as np

from _common import machine
from hydroarm import Robot, load_robot

ARMS = ("hydm6", "hrm7")
#: Targets: the hrm7 paper's 28.5 ms per thousand solves, and 1 µs per pose batched.
TARGET_SINGLE_US = 28.5
TARGET_BATCH_US = 1.0
#: Forward-kinematics agreement required of a peer model (m, and rotation-matrix entries).
FK_TOL = 1e-9
#: An analytic IK solution must reproduce its pose to this (max-abs over the 4x4).
ANALYTIC_TOL = 1e-8
#: roboticstoolbox ik_LM stops at E = 0.5 |e|^2 < 1e-6, i.e. |e| below about 1.4e-3.
NUMERIC_TOL = 2e-3
#: Two joint vectors closer than this (rad, max-abs) are the same solution.
SAME_Q = 1e-6


@dataclass(frozen=True)
class Counts:
    """How many poses each measurement uses."""

    single: int
    batch: int
    repeats: int
    eaik: int
    rtb: int
    verify: int


@dataclass
class Poses:
    """Sampled configurations, their tool poses and (hrm7) elbow heights."""

    Q: np.ndarray
    T: np.ndarray
    elbow: np.ndarray | None

    def elbows(self, n: int) -> list[float | None]:
        """Elbow argument for the first n poses, as ``arm.ik`` takes it."""
        if self.elbow is None:
            return [None] * n
        return [float(z) for z in self.elbow[:n]]


@dataclass
class Row:
    """One line of the results table."""

    arm: str
    solver: str
    poses: int
    median_us: float
    p90_us: float | None = None
    solutions: float | None = None
    note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


# -- sampling and timing -----------------------------------------------------------------------
def sample_poses(arm: Robot, n: int, rng: np.random.Generator) -> Poses:
    """n configurations uniform in the joint box, kept where ``within_limits``; FK'd."""
    lo, hi = arm.joint_limits.T
    kept: list[np.ndarray] = []
    total = 0
    while total < n:
        Q = rng.uniform(lo, hi, size=(max(2 * (n - total), 64), arm.dof))
        Q = Q[arm.within_limits(Q)][: n - total]
        kept.append(Q)
        total += len(Q)
    Q = np.concatenate(kept)
    return Poses(Q, arm.fk(Q), arm.elbow(Q) if arm.redundant else None)


def per_call_ns(fn: Callable[..., object], args: Iterable[tuple]) -> np.ndarray:
    """Wall time of each ``fn(*a)`` (ns), garbage collector off; a few warm-up calls first."""
    args = list(args)
    for a in args[:20]:
        fn(*a)
    out = np.empty(len(args), dtype=np.int64)
    clock = time.perf_counter_ns
    gc_was_on = gc.isenabled()
    gc.disable()
    try:
        for i, a in enumerate(args):
            t0 = clock()
            fn(*a)
            out[i] = clock() - t0
    finally:
        if gc_was_on:
            gc.enable()
    return out


def repeat_s(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time (s) of ``fn()`` over ``repeats`` runs, after one warm-up run."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def pose_error(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Max-abs difference of the top three rows of 4x4 transforms: (...,)."""
    return np.max(np.abs(A[..., :3, :] - B[..., :3, :]), axis=(-2, -1))


def wrap(q: np.ndarray) -> np.ndarray:
    """Angles into [-pi, pi)."""
    return (q + np.pi) % (2 * np.pi) - np.pi


# -- hydroarm -----------------------------------------------------------------------------------
def bench_hydroarm(arm: Robot, poses: Poses, counts: Counts) -> tuple[list[Row], list[str]]:
    """Single-call and batch timings, and a check that every sampled q is found again."""
    problems: list[str] = []
    n = counts.single
    elbows = poses.elbows(n)
    ns = per_call_ns(arm.ik, zip(poses.T[:n], elbows, strict=True))
    sols = [arm.ik(T, e) for T, e in zip(poses.T[:n], elbows, strict=True)]
    missed = sum(len(s) == 0 or float(arm.distance(s, q).min()) > SAME_Q
                 for s, q in zip(sols, poses.Q[:n], strict=True))
    errs = [float(pose_error(arm.fk(s), T).max()) for s, T in zip(sols, poses.T[:n], strict=True)
            if len(s)]
    err = max(errs, default=0.0)
    if missed:
        problems.append(f"{arm.id}: ik missed the sampled configuration on {missed}/{n} poses")
    if err > ANALYTIC_TOL:
        problems.append(f"{arm.id}: ik solutions miss their pose by up to {err:.1e}")
    single = Row(arm.id, "hydroarm ik (single)", n, float(np.median(ns)) / 1e3,
                 float(np.percentile(ns, 90)) / 1e3, float(np.mean([len(s) for s in sols])),
                 f"max pose err {err:.0e}, sampled q found {n - missed}/{n}",
                 {"max_pose_error": err, "missed": missed})

    N = counts.batch
    z4 = None if poses.elbow is None else poses.elbow[:N]
    Ts = poses.T[:N]
    t = repeat_s(lambda: arm.ik_batch(Ts, z4), counts.repeats)
    S, idx = arm.ik_batch(Ts, z4)
    berr = float(pose_error(arm.fk(S), Ts[idx]).max()) if len(S) else 0.0
    if berr > ANALYTIC_TOL:
        problems.append(f"{arm.id}: ik_batch solutions miss their pose by up to {berr:.1e}")
    covered = len(np.unique(idx))
    if covered != N:
        problems.append(f"{arm.id}: ik_batch found no solution for {N - covered}/{N} poses")
    batch = Row(arm.id, "hydroarm ik_batch", N, t / N * 1e6, None, len(S) / N,
                f"median of {counts.repeats}, max pose err {berr:.0e}",
                {"max_pose_error": berr, "repeats": counts.repeats})
    return [single, batch], problems


# -- EAIK ---------------------------------------------------------------------------------------
def joint_frames(arm: Robot) -> np.ndarray:
    """Base-to-joint frames at q = 0 (joint i turns about their z), then the tool: (dof+1,4,4)."""
    F = arm.frames(np.zeros(arm.dof))  # base, frames 1..dof, tool
    joints = F[1:arm.dof + 1] if arm.convention == "modified" else F[:arm.dof]
    return np.concatenate([joints, F[-1:]])


def bench_eaik(arm: Robot, poses: Poses, counts: Counts, rng: np.random.Generator,
               nproc: int) -> tuple[list[Row], list[str]]:
    """EAIK from the zero-configuration joint frames, checked, then timed.

    ``HomogeneousRobot`` turns the frames into joint axes H and offsets P and keeps the tool's
    fixed rotation at q = 0 as the end-effector rotation, so its FK is the arm's tool pose.
    """
    try:
        from eaik.IK_Homogeneous import HomogeneousRobot
    except ImportError:
        print("eaik: peer not installed: skipped")
        return [], []
    if arm.dof != 6:
        print(f"eaik on {arm.id}: skipped (EAIK solves 6R arms; {arm.id} is "
              f"{arm.dof}R redundant with an elbow-height parameter)")
        return [], []
    robot = HomogeneousRobot(joint_frames(arm))
    Qv = np.concatenate([poses.Q[:counts.verify],
                         rng.uniform(-np.pi, np.pi, (counts.verify, arm.dof))])
    fk_err = float(pose_error(np.array([robot.fwdKin(q) for q in Qv]), arm.fk(Qv)).max())
    info = f"eaik {metadata.version('eaik')} {robot.getKinematicFamily()}"
    print(f"{info}: FK vs arm.fk on {len(Qv)} configurations, max err {fk_err:.1e}")
    if fk_err > FK_TOL:
        msg = f"eaik: FK differs from arm.fk by {fk_err:.1e} on {arm.id}: not timed"
        print(msg)
        return [], [msg]

    n = counts.eaik
    Ts = poses.T[:n]
    found = exact = inside = hydro = 0
    err = 0.0
    disagree = 0
    for T, q in zip(Ts, poses.Q[:n], strict=True):
        sol = robot.IK(T)
        Q = np.asarray(sol.Q).reshape(-1, arm.dof)[~np.asarray(sol.is_LS, dtype=bool)]
        exact += len(Q)
        if len(Q):
            err = max(err, float(pose_error(arm.fk(Q), T).max()))
            found += float(np.abs(wrap(Q - q)).max(axis=1).min()) < SAME_Q
        Qin = wrap(Q)[arm.within_limits(wrap(Q))] if len(Q) else Q
        inside += len(Qin)
        h = arm.ik(T)
        hydro += len(h)
        disagree += len(h) != len(Qin)
    problems = []
    if err > ANALYTIC_TOL or found != n:
        problems.append(f"eaik: IK solutions off by {err:.1e}, sampled q found {found}/{n}")
    if disagree:
        problems.append(f"eaik vs hydroarm on {arm.id}: in-limit solution counts differ on "
                        f"{disagree}/{n} poses")
    print(f"eaik IK on {n} poses: max pose err {err:.1e}, sampled q found {found}/{n}; "
          f"{exact / n:.2f} exact solutions/pose (joint limits ignored), {inside / n:.2f} "
          f"inside hydroarm's limits vs hydroarm {hydro / n:.2f} (count differs on "
          f"{disagree} poses)")

    ns = per_call_ns(robot.IK, ((T,) for T in Ts))
    rows = [Row(arm.id, "eaik IK (single)", n, float(np.median(ns)) / 1e3,
                float(np.percentile(ns, 90)) / 1e3, exact / n,
                "all branches, no limits", {"in_limits_per_pose": inside / n,
                                           "max_pose_error": err})]
    Tb = poses.T[:counts.batch]
    for threads in sorted({1, nproc, 4}):
        t = repeat_s(lambda th=threads: robot.IK_batched(Tb, th), counts.repeats)
        rows.append(Row(arm.id, f"eaik IK_batched ({threads} thr)", len(Tb),
                        t / len(Tb) * 1e6, None, None, f"median of {counts.repeats}",
                        {"threads": threads}))
    return rows, problems


# -- roboticstoolbox-python ---------------------------------------------------------------------
def build_rtb(arm: Robot) -> Any:
    """An ``rtb.DHRobot`` with the arm's DH rows (modified or standard), limits and tool."""
    import roboticstoolbox as rtb
    from spatialmath import SE3

    link = rtb.RevoluteMDH if arm.convention == "modified" else rtb.RevoluteDH
    links = [link(a=a, alpha=alpha, d=d, offset=off, qlim=lim)
             for (a, alpha, d, off), lim in zip(arm.dh, arm.joint_limits, strict=True)]
    return rtb.DHRobot(links, tool=SE3(arm.tool, check=False), name=arm.id)


def rtb_ik_kwargs(robot: Any, poses: Poses) -> tuple[dict[str, Any] | None, str]:
    """Keyword arguments for ``ik_LM`` under which its answers reach the tool pose.

    roboticstoolbox 1.5.0 divides the target by ``robot.tool`` and then solves with
    ``robot.ets()``, which for a DHRobot already ends in the tool: the tool counts twice.
    Passing ``tool=I`` avoids it; detected here rather than assumed.
    """
    def reaches(kwargs: dict[str, Any]) -> bool:
        for T in poses.T[:5]:
            sol = robot.ik_LM(T, joint_limits=False, **kwargs)
            if not sol.success or pose_error(robot.fkine(sol.q).A, T) > NUMERIC_TOL:
                return False
        return True

    if reaches({}):
        return {}, ""
    try:
        if reaches({"tool": np.eye(4)}):
            return {"tool": np.eye(4)}, "tool=I: rtb ik_LM applies DHRobot.tool twice"
    except TypeError:
        pass
    return None, "rtb ik_LM does not reach the tool pose"


def bench_rtb(arm: Robot, poses: Poses, counts: Counts) -> tuple[list[Row], list[str]]:
    """rtb ``ik_LM`` per pose, after checking rtb's FK against ``arm.fk``."""
    try:
        robot = build_rtb(arm)
    except ImportError:
        print("roboticstoolbox: peer not installed: skipped")
        return [], []
    Qv = poses.Q[:counts.verify]
    fk_err = float(pose_error(np.array([robot.fkine(q).A for q in Qv]), poses.T[:len(Qv)]).max())
    print(f"rtb {metadata.version('roboticstoolbox-python')} on {arm.id}: FK vs arm.fk on "
          f"{len(Qv)} configurations, max err {fk_err:.1e}")
    if fk_err > FK_TOL:
        msg = f"rtb: FK differs from arm.fk by {fk_err:.1e} on {arm.id}: not timed"
        print(msg)
        return [], [msg]
    kwargs, note = rtb_ik_kwargs(robot, poses)
    if kwargs is None:
        print(f"rtb on {arm.id}: {note}: not timed")
        return [], [f"rtb on {arm.id}: {note}"]
    if note:
        print(f"rtb on {arm.id}: {note} (worked around)")

    n = counts.rtb
    Ts = poses.T[:n]
    sols: list[Any] = []

    def solve(T: np.ndarray) -> None:
        sols.append(robot.ik_LM(T, **kwargs))

    ns = per_call_ns(solve, ((T,) for T in Ts))
    sols = sols[-n:]
    Qs = np.array([s.q for s in sols])
    errs = pose_error(arm.fk(Qs), Ts)
    success = np.array([s.success for s in sols])
    good = success & (errs < NUMERIC_TOL)
    inside = good & arm.within_limits(Qs)
    rate = float(good.mean())
    med_err = float(np.median(errs[good])) if good.any() else float("nan")
    print(f"rtb ik_LM on {arm.id}: success {success.sum()}/{n}, reaching the pose (err < "
          f"{NUMERIC_TOL:g}) {good.sum()}/{n}, inside hydroarm's limits {inside.sum()}/{n}, "
          f"median pose err {med_err:.1e}")
    row = Row(arm.id, "rtb ik_LM (single)", n, float(np.median(ns)) / 1e3,
              float(np.percentile(ns, 90)) / 1e3, 1.0,
              f"1 numeric sol, success {100 * rate:.0f}%" + (", " + note if note else ""),
              {"success_rate": rate, "within_limits_rate": float(inside.mean()),
               "median_pose_error": med_err})
    return [row], []


# -- report -------------------------------------------------------------------------------------
def fmt(x: float | None, spec: str = ".2f") -> str:
    """Number or a dash."""
    return "-" if x is None else format(x, spec)


def print_table(rows: Sequence[Row]) -> None:
    """The results as a fixed-width table."""
    head = f"{'arm':6} {'solver':26} {'poses':>6} {'median µs':>10} {'p90 µs':>9} " \
           f"{'sols/pose':>9}  note"
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r.arm:6} {r.solver:26} {r.poses:6d} {r.median_us:10.2f} {fmt(r.p90_us):>9} "
              f"{fmt(r.solutions):>9}  {r.note}")


def find(rows: Sequence[Row], arm: str, prefix: str) -> Row | None:
    """The first row of an arm whose solver name starts with prefix."""
    return next((r for r in rows if r.arm == arm and r.solver.startswith(prefix)), None)


def ratios(rows: Sequence[Row]) -> dict[str, float]:
    """Peer time / hydroarm time, per arm (> 1: hydroarm is faster)."""
    out = {}
    for arm in ARMS:
        single = find(rows, arm, "hydroarm ik (")
        batch = find(rows, arm, "hydroarm ik_batch")
        pairs = [("eaik single / hydroarm single", find(rows, arm, "eaik IK ("), single),
                 ("rtb ik_LM / hydroarm single", find(rows, arm, "rtb"), single),
                 ("eaik batch 1thr / hydroarm batch",
                  find(rows, arm, "eaik IK_batched (1 "), batch)]
        pairs += [(f"eaik batch {r.extra['threads']}thr / hydroarm batch", r, batch)
                  for r in rows if r.arm == arm and r.solver.startswith("eaik IK_batched")
                  and r.extra["threads"] != 1]
        for name, peer, ours in pairs:
            if peer is not None and ours is not None:
                out[f"{arm}: {name}"] = peer.median_us / ours.median_us
    return out


def targets(rows: Sequence[Row]) -> dict[str, dict[str, Any]]:
    """hydroarm medians against the targets."""
    out = {}
    for arm in ARMS:
        for prefix, key, limit in (("hydroarm ik (", "single", TARGET_SINGLE_US),
                                   ("hydroarm ik_batch", "batch", TARGET_BATCH_US)):
            r = find(rows, arm, prefix)
            if r is not None:
                out[f"{arm} {key}"] = {"median_us": r.median_us, "target_us": limit,
                                       "met": r.median_us < limit}
    return out


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--poses", type=int, default=None,
                   help="poses for the batch runs (default 10000, 500 with --quick)")
    p.add_argument("--quick", action="store_true", help="small counts, runs in seconds")
    p.add_argument("--json", action="store_true", help="print one JSON object last")
    p.add_argument("--seed", type=int, default=0, help="random seed for the poses")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run every measurement and print the report; 1 if hydroarm's own checks fail."""
    args = parse_args(argv)
    if args.quick:
        counts = Counts(single=100, batch=args.poses or 500, repeats=3, eaik=100, rtb=15,
                        verify=50)
    else:
        counts = Counts(single=2000, batch=args.poses or 10000, repeats=7, eaik=2000, rtb=300,
                        verify=500)
    if counts.batch < 1:
        raise SystemExit("--poses must be positive")
    info = machine(("eaik", "roboticstoolbox-python"))
    print("hydroarm IK benchmark")
    print(f"machine: {info['cpu']}, nproc {info['nproc']}, python {info['python']}, "
          f"numpy {info['numpy']}, eaik {info['eaik']}, "
          f"roboticstoolbox {info['roboticstoolbox-python']}")
    print("note: shared, noisy machine; quote medians, not means. Times are wall-clock per "
          "pose, single thread unless marked.\n")

    rows: list[Row] = []
    problems: list[str] = []
    peer_problems: list[str] = []
    for arm_id in ARMS:
        arm = load_robot(arm_id)
        rng = np.random.default_rng(args.seed)
        need = max(counts.single, counts.batch, counts.eaik, counts.rtb, counts.verify)
        poses = sample_poses(arm, need, rng)
        print(f"== {arm_id}: {arm.dof} DOF, {arm.convention} DH, {need} poses sampled")
        r, p = bench_hydroarm(arm, poses, counts)
        rows += r
        problems += p
        for r, p in (bench_eaik(arm, poses, counts, rng, info["nproc"]),
                     bench_rtb(arm, poses, counts)):
            rows += r
            peer_problems += p
        print()

    print_table(rows)
    print("\nNotes: eaik returns every analytic branch and ignores joint limits (so it reports "
          "more\nsolutions than hydroarm, which returns only those inside the joint and "
          "actuator limits);\nrtb ik_LM returns one numeric solution from random restarts, "
          f"accurate to about {NUMERIC_TOL:g}.")
    rat = ratios(rows)
    print("\nRatios (peer time / hydroarm time; > 1 means hydroarm is faster):")
    for k, v in rat.items():
        print(f"  {k:48} {v:8.2f}x")
    if not rat:
        print("  (none: no peer ran)")
    tgt = targets(rows)
    print(f"\nTargets: single call < {TARGET_SINGLE_US} µs (hrm7 paper: 28.5 ms per thousand "
          f"solves), batch < {TARGET_BATCH_US} µs per pose")
    for k, v in tgt.items():
        print(f"  {k:14} {v['median_us']:8.2f} µs  target {v['target_us']:5.1f}  "
              f"{'met' if v['met'] else 'NOT MET'}")
    for msg in problems + peer_problems:
        print(f"PROBLEM: {msg}")
    if args.json:
        print(json.dumps({
            "machine": info, "counts": counts.__dict__, "seed": args.seed,
            "results": [r.__dict__ for r in rows], "ratios": rat, "targets": tgt,
            "problems": problems + peer_problems}))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
