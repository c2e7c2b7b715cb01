"""Elbow-range benchmark (hrm7): the computed feasible z4 intervals against the sampled ones.

The peer is the algorithm this one replaced, kept below as the reference (``Sampled``): z4
sampled at 721 points over Eq. (24)'s range, batched IK at each, every edge bisected to 1e-10
m; the default elbow from 121 samples; the floating elbow of ``solve_near`` from 41 + 241 + 21
samples; the held-elbow ``solve_near`` through the numpy pick. Both run in the same process on
the same poses, interleaved block by block, so the ratios hold under the machine's noise.

Measures, per call (median, p90):

1. ``elbow_range(T)`` new and old, and new with ``actuator_bounds`` (the motion generator's);
2. correctness on the same random in-limit configurations: how many have their own z4
   outside every reported interval (new and old);
3. ``solve_near(T, q, elbow=z)`` (held: the 1 kHz elbow-move path) and
   ``solve_near(T, q)`` (floating: the 20 Hz gizmo path), new and old;
4. ``ik_batch`` of 10,000 poses without elbows (the default elbow), new and old: seconds per
   call and how many poses got a solution.

Run from the repository root::

    python benchmarks/elbow_range.py            # under a minute
    python benchmarks/elbow_range.py --quick    # a few seconds
    python benchmarks/elbow_range.py --json     # also print one JSON object as the last line
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from _common import fmt, loadavg, machine, print_machine, stats
from hydroarm import Robot, load_robot
from hydroarm.kinematics import ik as iksolvers
from hydroarm.motion import Margins, actuator_bounds
from hydroarm.selection import Choice

#: The task's target for one elbow_range call (median, one pose).
TARGET_ELBOW_RANGE_S = 0.5e-3
#: Elbow-range ends equal within this (m) count as the same.
SAME_END = 1e-9


# -- the replaced algorithm, kept as the reference ---------------------------------------------
class Sampled:
    """The sampled elbow search of hydroarm before the interval routine (robot.py as it was)."""

    def __init__(self, arm: Robot):
        self.arm = arm
        th = np.linspace(*arm.joint_limits[1], 721) + arm.dh[1, 3]
        z = iksolvers.elbow_of_theta2(arm.dh, th)
        self.bounds = (float(z.min()), float(z.max()))

    def elbow_range(self, T: np.ndarray, samples: int = 721,
                    include: tuple[float, ...] = ()) -> list[tuple[float, float]]:
        arm = self.arm
        T07 = np.asarray(arm._flange_pose_single(T))
        a4, z5 = arm.dh[3, 0], T07[2, 3]
        lo, hi = max(self.bounds[0], z5 - a4), min(self.bounds[1], z5 + a4)
        if lo > hi:
            return []
        z = np.unique(np.concatenate([np.linspace(lo, hi, samples),
                                      np.clip(np.asarray(include, dtype=float), lo, hi)]))

        def feasible(zs: np.ndarray) -> np.ndarray:
            Ts = np.broadcast_to(T07, (len(zs), 4, 4))
            return np.bincount(arm._solve_batch(Ts, zs)[1], minlength=len(zs)) > 0

        ok = feasible(z)
        if not np.any(ok):
            return []
        edges = np.flatnonzero(np.diff(ok.astype(int)))
        a = np.where(ok[edges], z[edges], z[edges + 1])
        b = np.where(ok[edges], z[edges + 1], z[edges])
        for _ in range(40):
            if len(a) == 0 or np.max(np.abs(a - b)) < 1e-10:
                break
            mid = 0.5 * (a + b)
            fm = feasible(mid)
            a, b = np.where(fm, mid, a), np.where(fm, b, mid)
        ends = dict(zip(edges.tolist(), a.tolist(), strict=True))
        out, start = [], (z[0] if ok[0] else None)
        for i in range(len(z) - 1):
            if ok[i] != ok[i + 1]:
                if ok[i]:
                    out.append((float(start), float(ends[i])))
                else:
                    start = ends[i]
        if ok[-1]:
            out.append((float(start), float(z[-1])))
        return out

    def default_elbows(self, T07: np.ndarray, samples: int = 121) -> np.ndarray:
        arm, N = self.arm, T07.shape[0]
        a4 = arm.dh[3, 0]
        lo = np.maximum(self.bounds[0], T07[:, 2, 3] - a4)
        hi = np.minimum(self.bounds[1], T07[:, 2, 3] + a4)
        z = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, samples)
        _, pose, _ = arm._solve_batch(np.repeat(T07, samples, axis=0), z.reshape(-1))
        hits = np.bincount(pose, minlength=N * samples).reshape(N, samples)
        ok = (hits > 0) & (hi >= lo)[:, None]
        out = np.full(N, np.nan)
        for i in np.flatnonzero(ok.any(axis=1)):
            edges = np.flatnonzero(np.diff(np.concatenate([[0], ok[i].astype(int), [0]])))
            starts, stops = edges[::2], edges[1::2] - 1
            k = int(np.argmax(stops - starts))
            out[i] = 0.5 * (z[i, starts[k]] + z[i, stops[k]])
        return out

    def ik_batch(self, Ts: np.ndarray):
        T07 = self.arm._flange_poses(Ts)
        q, pose, _ = self.arm._solve_batch(T07, self.default_elbows(T07))
        order = np.argsort(pose, kind="stable")
        return q[order], pose[order]

    def branch(self, q: np.ndarray) -> int:
        arm = self.arm
        sols, branches = arm.ik_branches(arm.fk(q), arm.elbow(q))
        return int(branches[int(np.argmin(arm.distance(sols, q)))])

    def _pick(self, sols, branches, q_ref, ref_branch, tol) -> Choice:
        arm = self.arm
        if len(sols) == 0:
            return Choice(None, None, "out of reach")
        dist = arm.distance(sols, q_ref)
        i = int(np.argmin(dist))
        if branches[i] != ref_branch and dist[i] > tol:
            same = branches == ref_branch
            if not np.any(same):
                return Choice(None, None, "needs a branch change")
            i = int(np.argmin(np.where(same, dist, np.inf)))
        q = sols[i]
        wrapped = q_ref + (q - q_ref + np.pi) % (2 * np.pi) - np.pi
        return Choice(np.where(arm.continuous, wrapped, q), int(branches[i]), None)

    def solve_near(self, T, q_ref, elbow=None, tol=0.05) -> Choice:
        arm = self.arm
        q_ref = np.asarray(q_ref, dtype=float)
        if elbow is None:
            return self._floating(T, q_ref, tol)
        sols, branches = arm.ik_branches(T, elbow)
        return self._pick(sols, branches, q_ref, self.branch(q_ref), tol)

    def _floating(self, T, q_ref, tol) -> Choice:
        arm = self.arm
        T07 = np.asarray(arm._flange_pose_single(T))
        ref_branch = self.branch(q_ref)
        z_ref = float(arm.elbow(q_ref))
        a4 = arm.dh[3, 0]
        z_lo, z_hi = max(self.bounds[0], T07[2, 3] - a4), min(self.bounds[1], T07[2, 3] + a4)
        if z_lo > z_hi:
            return Choice(None, None, "out of reach")
        best = None
        for half_width, n in ((0.05, 41), (z_hi - z_lo, 241)):
            z = np.unique(np.clip(np.append(z_ref + np.linspace(-half_width, half_width, n),
                                            z_ref), z_lo, z_hi))
            choice, z_best = self._over_elbows(T07, z, q_ref, ref_branch, tol)
            if choice.ok:
                step = 2.0 * half_width / (n - 1)
                z = np.clip(z_best + np.linspace(-step, step, 21), z_lo, z_hi)
                best = self._over_elbows(T07, z, q_ref, ref_branch, tol)[0]
                break
        return best if best is not None else choice

    def _over_elbows(self, T07, z, q_ref, ref_branch, tol):
        q, _, branch = self.arm._solve_batch(np.broadcast_to(T07, (len(z), 4, 4)), z)
        choice = self._pick(q, branch, q_ref, ref_branch, tol)
        if not choice.ok:
            return choice, None
        return choice, float(self.arm.elbow(choice.joints))


# -- measuring ------------------------------------------------------------------------------
def configurations(arm: Robot, n: int, seed: int) -> np.ndarray:
    """n configurations uniformly inside the joint box and every stroke."""
    return arm.random_configurations(n, seed)


def per_call(fn: Callable[[int], Any], n: int, repeats: int = 1) -> np.ndarray:
    """Seconds of each call fn(i), i = 0..n-1, over ``repeats`` passes."""
    out = []
    for _ in range(repeats):
        for i in range(n):
            t0 = time.perf_counter()
            fn(i)
            out.append(time.perf_counter() - t0)
    return np.array(out)


def interleaved(cases: dict[str, Callable[[int], Any]], n: int, blocks: int) -> dict:
    """Per-call times of every case, alternating between cases block by block."""
    times: dict[str, list] = {k: [] for k in cases}
    size = max(1, n // blocks)
    for start in range(0, n, size):
        for name, fn in cases.items():
            times[name].append(per_call(lambda i, fn=fn, s=start: fn(s + i),
                                        min(size, n - start)))
    return {k: np.concatenate(v) for k, v in times.items()}


def outside(arm: Robot, Q: np.ndarray, intervals: list[list]) -> int:
    """How many configurations have their own z4 outside every interval reported for them."""
    z = arm.elbow(Q)
    return sum(not any(lo - SAME_END <= zi <= hi + SAME_END for lo, hi in iv)
               for zi, iv in zip(z, intervals, strict=True))


def us(s: dict) -> dict:
    return {k: (None if v is None or k == "n" else v * 1e6) for k, v in s.items()}


def run(args: argparse.Namespace) -> dict[str, Any]:
    arm = load_robot("hrm7")
    old = Sampled(arm)
    n = 60 if args.quick else 300
    Q = configurations(arm, n, seed=1)
    Ts = arm.fk(Q)
    bounds = actuator_bounds(arm, Margins())
    rng = np.random.default_rng(2)
    moved = np.array([_shifted(T, rng.normal(scale=0.005, size=3)) for T in Ts])
    z_held = arm.elbow(Q)
    for q, T in zip(Q[:3], Ts[:3], strict=True):  # the two must agree before they are timed
        assert old.solve_near(T, q, arm.elbow(q)).branch == arm.solve_near(T, q,
                                                                         arm.elbow(q)).branch
    res: dict[str, Any] = {"machine": machine(), "poses": n}

    t = interleaved({"new": lambda i: arm.elbow_range(Ts[i]),
                     "old": lambda i: old.elbow_range(Ts[i]),
                     "new, actuator_bounds": lambda i: arm.elbow_range(Ts[i], bounds)},
                    n, blocks=max(1, n // 30))
    res["elbow_range"] = {k: us(stats(v)) for k, v in t.items()}
    res["outside"] = {"new": outside(arm, Q, [arm.elbow_range(T) for T in Ts]),
                      "old": outside(arm, Q, [old.elbow_range(T) for T in Ts])}

    t = interleaved({"new": lambda i: arm.solve_near(moved[i], Q[i], z_held[i]),
                     "old": lambda i: old.solve_near(moved[i], Q[i], z_held[i])},
                    n, blocks=max(1, n // 30))
    res["solve_near held"] = {k: us(stats(v)) for k, v in t.items()}
    t = interleaved({"new": lambda i: arm.solve_near(moved[i], Q[i]),
                     "old": lambda i: old.solve_near(moved[i], Q[i])}, n, blocks=max(1, n // 30))
    res["solve_near floating"] = {k: us(stats(v)) for k, v in t.items()}

    nb = 1000 if args.quick else 10_000
    Tb = arm.fk(configurations(arm, nb, seed=3))
    batch: dict[str, list] = {"new": [], "old": []}
    answered = {}
    for _ in range(1 if args.quick else 3):
        for name, fn in (("new", arm.ik_batch), ("old", old.ik_batch)):
            t0 = time.perf_counter()
            _, pose = fn(Tb)
            batch[name].append(time.perf_counter() - t0)
            answered[name] = len(np.unique(pose))
    res["ik_batch"] = {"poses": nb, "s": {k: float(np.median(v)) for k, v in batch.items()},
                       "answered": answered}
    res["machine"]["loadavg_end"] = loadavg()
    return res


def _shifted(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += d
    return out


def report(res: dict[str, Any]) -> None:
    print_machine("hydroarm elbow-range benchmark (hrm7): computed intervals vs the sampled peer",
                  res["machine"])
    print(f"load average at end: {res['machine']['loadavg_end']}; cases interleaved block by "
          "block\n")
    n = res["poses"]
    print(f"{'per call, one pose':40s} {'p50 us':>9s} {'p90 us':>9s}")
    for group in ("elbow_range", "solve_near held", "solve_near floating"):
        for name, s in res[group].items():
            print(f"{group + ' (' + name + ')':40s} {fmt(s['p50'], '9.1f')} "
                  f"{fmt(s['p90'], '9.1f')}")
    b = res["ik_batch"]
    print(f"\nik_batch, {b['poses']} poses without elbows: new {b['s']['new']:.3f} s "
          f"({b['answered']['new']} answered), old {b['s']['old']:.3f} s "
          f"({b['answered']['old']} answered)")
    print(f"\ncorrectness, {n} random in-limit configurations: own z4 outside every reported "
          f"interval: new {res['outside']['new']}, old {res['outside']['old']}")
    e = res["elbow_range"]
    ratios = {
        "elbow_range old / new (p50)": e["old"]["p50"] / e["new"]["p50"],
        "solve_near held old / new (p50)": (res["solve_near held"]["old"]["p50"]
                                            / res["solve_near held"]["new"]["p50"]),
        "solve_near floating old / new (p50)": (res["solve_near floating"]["old"]["p50"]
                                                / res["solve_near floating"]["new"]["p50"]),
        "ik_batch old / new": b["s"]["old"] / b["s"]["new"],
    }
    res["ratios"] = ratios
    print()
    for k, v in ratios.items():
        print(f"{k:40s} {v:6.1f}x")
    met = e["new"]["p50"] < TARGET_ELBOW_RANGE_S * 1e6
    print(f"\ntarget: elbow_range under {TARGET_ELBOW_RANGE_S * 1e3:.1f} ms per call (median): "
          f"{'met' if met else 'NOT MET'} ({e['new']['p50'] / 1e3:.3f} ms)")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="small counts, runs in seconds")
    p.add_argument("--json", action="store_true", help="print one JSON object last")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    res = run(args)
    report(res)
    if args.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
