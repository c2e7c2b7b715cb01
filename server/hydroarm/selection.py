"""Which IK solution to take: the selection policy, apart from the arm it selects for.

* ``branch_of``: the IK branch of a configuration (bit field of the root choices).
* ``solve_near``: the solution for a pose nearest a reference configuration that needs no
  branch change; for the redundant arm with the elbow height z4 held, or floating to the z4
  whose solution moves the joints least.
* ``default_elbows``: the z4 taken when the caller gives none (the middle of the widest
  feasible interval of one branch).

``Robot`` keeps thin methods over these (``arm.solve_near``, ``arm.branch``, ``arm.ik`` with
``elbow=None``); the feasible z4 intervals come from the one interval routine in
``kinematics.ik`` (``elbow_grid`` / ``elbow_intervals`` / ``elbow_widest_middles``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .kinematics import ik as iksolvers

if TYPE_CHECKING:
    from .robot import Robot

#: Default ``merge_tolerance`` (rad): a solution on another branch this close to the reference
#: is where two branches meet, and crossing there is continuous.
MERGE_TOLERANCE = 0.05
#: The floating elbow is refined until its bracket is below this (rad of phi, ~m of z4).
FLOATING_TOLERANCE = 1e-6
_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)
_OUT_OF_REACH = "out of reach: no solution inside the joint and actuator limits"
_BRANCH_CHANGE = "needs a branch change (the arm would flip configuration): refused"


@dataclass(frozen=True)
class Choice:
    """The IK solution picked near a reference configuration, or why none was."""

    joints: np.ndarray | None
    branch: int | None
    reason: str | None

    @property
    def ok(self) -> bool:
        return self.joints is not None


def _out_of_reach(arm: Robot) -> Choice:
    where = " at this elbow height" if arm.redundant else ""
    return Choice(None, None, _OUT_OF_REACH + where)


def branch_of(arm: Robot, q: np.ndarray) -> int:
    """The IK branch id of q: that of its own pose's solution equal to it (ValueError outside
    the limits, where it has none)."""
    q = arm._joints(q)
    sols, branches = arm.ik_branches(arm.fk(q), arm.elbow(q) if arm.redundant else None)
    if len(sols) == 0:
        raise ValueError("configuration is outside the limits: it has no branch")
    return int(branches[int(np.argmin(arm.distance(sols, q)))])


def _reference_branch(arm: Robot, q_ref: np.ndarray) -> int:
    """``branch_of(q_ref)``, in closed form for the redundant arm where that is unambiguous."""
    if arm.redundant:
        q = q_ref.tolist()
        if all(lo <= v <= hi for v, lo, hi in zip(q, arm._lo_list, arm._hi_list, strict=True)) \
                and all(w.strokes_ok(q[w.pitch_joint], q[w.yaw_joint], arm._stroke_slack)
                        for w in arm._wrists):
            b = iksolvers.elbow_branch_of(arm.dh, q)
            if b is not None:
                return b
    return branch_of(arm, q_ref)


def _pick(arm: Robot, sols: list, q_ref: list, ref_branch: int,
          merge_tolerance: float) -> Choice:
    """The policy over candidate solutions [(q tuple, branch), ...] (plain floats)."""
    if not sols:
        return _out_of_reach(arm)
    cont = arm._continuous_list

    def dist(q) -> float:
        return max(abs((a - r + math.pi) % (2 * math.pi) - math.pi) if c else abs(a - r)
                   for a, r, c in zip(q, q_ref, cont, strict=True))

    d = [dist(q) for q, _ in sols]
    i = min(range(len(sols)), key=d.__getitem__)
    if sols[i][1] != ref_branch and d[i] > merge_tolerance:
        same = [k for k in range(len(sols)) if sols[k][1] == ref_branch]
        if not same:
            return Choice(None, None, _BRANCH_CHANGE)
        i = min(same, key=d.__getitem__)
    q, branch = sols[i]
    out = [r + (a - r + math.pi) % (2 * math.pi) - math.pi if c else a
           for a, r, c in zip(q, q_ref, cont, strict=True)]
    return Choice(np.array(out), int(branch), None)


def pick(arm: Robot, sols: np.ndarray, branches: np.ndarray, q_ref: np.ndarray,
         ref_branch: int, merge_tolerance: float = MERGE_TOLERANCE) -> Choice:
    """The solution among ``sols`` (k, dof) that ``solve_near`` would take.

    The nearest (max-abs joint distance) if it is on ``ref_branch`` or within
    ``merge_tolerance`` of q_ref; otherwise the nearest on ``ref_branch``; otherwise refused.
    Continuous joints come back unwrapped next to q_ref.
    """
    cands = [(tuple(q), int(b)) for q, b in zip(np.asarray(sols).tolist(),
                                                np.asarray(branches).tolist(), strict=True)]
    return _pick(arm, cands, np.asarray(q_ref, dtype=float).tolist(), ref_branch,
                 merge_tolerance)


def solve_near(arm: Robot, T: np.ndarray, q_ref: np.ndarray, elbow: float | None = None,
               merge_tolerance: float = MERGE_TOLERANCE, ref_branch: int | None = None) -> Choice:
    """The solution for T nearest to q_ref that needs no branch change (see ``pick``).

    For the redundant arm ``elbow`` holds the elbow height z4; None lets it float to the z4
    whose feasible solution on an allowed branch is nearest q_ref. ``ref_branch``: q_ref's
    branch if the caller knows it (a path following its own last ``Choice.branch``: the
    branch of q_ref costs a full IK otherwise).
    """
    q_ref = arm._joints(q_ref)
    if arm.redundant and elbow is None:
        return _solve_near_floating(arm, T, q_ref, merge_tolerance)
    T07 = arm._flange_pose_single(T)
    sols = arm._solve_single(T07, arm._elbow_value(elbow))
    if ref_branch is None:
        ref_branch = _reference_branch(arm, q_ref)
    return _pick(arm, sols, q_ref.tolist(), ref_branch, merge_tolerance)


def _solve_near_floating(arm: Robot, T: np.ndarray, q_ref: np.ndarray,
                         merge_tolerance: float) -> Choice:
    """Floating z4: the nearest feasible sample of the pose's self-motion under the policy,
    then a golden-section search for the least joint motion between its neighbours."""
    T07 = arm._flange_pose_single(T)
    ref_branch = _reference_branch(arm, q_ref)
    lim = arm._elbow_limits()
    grid = iksolvers.elbow_grid(arm.dh, T07, lim, iksolvers.ELBOW_PATTERN,
                                include=(float(arm.elbow(q_ref)),))
    if grid is None:
        return _out_of_reach(arm)
    d = np.where(grid.feasible, arm.distance(grid.q, q_ref), np.inf)  # (A, G, B)
    flat = int(np.argmin(d))
    if not np.isfinite(d.flat[flat]):
        return _out_of_reach(arm)
    a, i, b = np.unravel_index(flat, d.shape)
    if grid.branch[a, b] != ref_branch and d[a, i, b] > merge_tolerance:
        d = np.where((grid.branch == ref_branch)[:, None, :], d, np.inf)
        flat = int(np.argmin(d))
        if not np.isfinite(d.flat[flat]):
            return Choice(None, None, _BRANCH_CHANGE)
        a, i, b = np.unravel_index(flat, d.shape)
    k1, kw = grid.branch_roots(int(b), lim)
    phi = grid.phi[a]
    q_best, _ = _least_motion(arm, T07, lim, k1, kw, q_ref.tolist(),
                              float(phi[max(i - 1, 0)]), float(phi[min(i + 1, len(phi) - 1)]),
                              float(phi[i]), tuple(grid.q[a, i, b].tolist()), float(d[a, i, b]))
    return _pick(arm, [(q_best, int(grid.branch[a, b]))], q_ref.tolist(), ref_branch, np.inf)


def _least_motion(arm: Robot, T07: list, lim, k1: int, kw: int, q_ref: list, lo: float,
                  hi: float, x_best: float, q_best: tuple, f_best: float):
    """Golden-section search of [lo, hi] for the feasible phi of branch (k1, kw) nearest q_ref.

    Infeasible points count as infinitely far; the best point seen is returned (q, distance).
    """
    cont = arm._continuous_list

    def f(x):
        q = iksolvers.elbow_feasible_point(arm.dh, T07, x, k1, kw, lim)
        if q is None:
            return math.inf, None
        return max(abs((a - r + math.pi) % (2 * math.pi) - math.pi) if c else abs(a - r)
                   for a, r, c in zip(q, q_ref, cont, strict=True)), q

    x1, x2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    (f1, q1), (f2, q2) = f(x1), f(x2)
    for _ in range(100):
        for fx, qx, x in ((f1, q1, x1), (f2, q2, x2)):
            if fx < f_best:
                f_best, q_best, x_best = fx, qx, x
        if hi - lo <= FLOATING_TOLERANCE:
            break
        if math.isinf(f1) and math.isinf(f2):  # keep the part that holds the best point
            if x_best < x1:
                hi = x1
            elif x_best > x2:
                lo = x2
            else:
                lo, hi = x1, x2
            x1, x2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
            (f1, q1), (f2, q2) = f(x1), f(x2)
        elif f1 <= f2:
            hi, x2, f2, q2 = x2, x1, f1, q1
            x1 = hi - _GOLDEN * (hi - lo)
            f1, q1 = f(x1)
        else:
            lo, x1, f1, q1 = x1, x2, f2, q2
            x2 = lo + _GOLDEN * (hi - lo)
            f2, q2 = f(x2)
    return q_best, f_best


def default_elbows(arm: Robot, T07: np.ndarray) -> np.ndarray:
    """The z4 taken for flange poses (N, 4, 4) given without one: the middle of the widest
    feasible interval of one branch (NaN where none is feasible).

    Found on the coarse pattern first (vectorised); a pose where that sees nothing feasible
    gets the exact intervals' (``exact_default_elbow``). ``ik`` and ``ik_batch`` both use it,
    so a pose alone and in a batch get the same elbow.
    """
    z = iksolvers.elbow_widest_middles(arm.dh, T07, arm._elbow_limits(),
                                       iksolvers.ELBOW_PATTERN_COARSE)
    for i in np.flatnonzero(np.isnan(z)):
        z[i] = exact_default_elbow(arm, T07[i])
    return z


def exact_default_elbow(arm: Robot, T07: np.ndarray) -> float:
    """The middle of the widest exact interval of one branch for one flange pose (NaN if none);
    also the fallback where the coarse middle turns out to have no solution."""
    lim = arm._elbow_limits()
    grid = iksolvers.elbow_grid(arm.dh, np.asarray(T07).tolist(), lim, iksolvers.ELBOW_PATTERN)
    if grid is None:
        return math.nan
    intervals = iksolvers.elbow_intervals(arm.dh, grid, lim)
    if not intervals:
        return math.nan
    lo, hi, _ = max(intervals, key=lambda iv: iv[1] - iv[0])
    return 0.5 * (lo + hi)
