"""hrm7's feasible elbow heights (``elbow_range``) against dense brute force, near both
singular sets of the z4 parametrisation: the stretched elbow q4 = 0 and the fold q3 = 0.

Brute force: IK (``ik_batch``) at every z4 of a 1e-5 m grid over the pose's Eq. (24) range;
a z4 is feasible where some solution comes back (and, for ``actuator_bounds``, has its
actuators inside them). The interval routine must agree everywhere but within one grid
spacing of its ends, find each end to 1e-9 m, and always contain the configuration's own z4.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from conftest import random_configs
from hydroarm import selection
from hydroarm.kinematics import ik as iksolvers
from hydroarm.motion import Margins, actuator_bounds
from hydroarm.robot import LIMIT_SLACK

H = 1e-5  # brute-force grid spacing (m)
END_TOL = 1e-9  # how far a reported end may be from the true one (m)
KINDS = ("uniform", "stretched", "fold")


def near_singular(arm, kind: str, n: int, seed: int) -> np.ndarray:
    """n in-limit configurations: uniform; with q4 in (0, 3 deg] (half of them log-uniform
    down to 1e-6 rad, where solutions stop being isolated: README); with |q3| < 2 deg."""
    rng = np.random.default_rng(seed)
    Q = random_configs(arm, 4 * n, seed=seed)
    if kind == "stretched":
        q4 = rng.uniform(0.0, np.radians(3.0), len(Q))
        q4[::2] = np.exp(rng.uniform(np.log(1e-6), np.log(np.radians(3.0)), len(Q[::2])))
        Q[:, 3] = np.maximum(q4, 1e-6)
    elif kind == "fold":
        Q[:, 2] = rng.uniform(-np.radians(2.0), np.radians(2.0), len(Q))
    Q = Q[arm.within_limits(Q)]
    assert len(Q) >= n
    return Q[:n]


def elbow_grid(arm, T: np.ndarray) -> np.ndarray:
    T07 = T @ np.linalg.inv(arm.tool)
    z_lo, z_hi = arm.elbow_bounds()
    a4 = arm.dh[3, 0]
    return np.arange(max(z_lo, T07[2, 3] - a4), min(z_hi, T07[2, 3] + a4) + H, H)


def brute_force(arm, T: np.ndarray, bounds=None):
    """(z grid, feasible (n,)) by IK at every grid z4."""
    z = elbow_grid(arm, T)
    sols, pose = arm.ik_batch(np.broadcast_to(T, (len(z), 4, 4)), z)
    if bounds is not None:
        x = arm.actuators(sols)
        keep = np.all((x >= bounds[0]) & (x <= bounds[1]), axis=1)
        sols, pose = sols[keep], pose[keep]
    ok = np.zeros(len(z), bool)
    ok[pose] = True
    return z, ok


def brute_force_branches(arm, T: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """(z grid, {branch: feasible (n,)}) from the batched IK, which reports branches."""
    z = elbow_grid(arm, T)
    T07 = np.broadcast_to(T @ np.linalg.inv(arm.tool), (len(z), 4, 4))
    lo, hi = arm.joint_limits[:, 0] - LIMIT_SLACK, arm.joint_limits[:, 1] + LIMIT_SLACK
    q, pose, branch = iksolvers.batch_elbow_height(arm.dh, lo, hi, T07, z)
    keep = arm.within_limits(q)
    out = {}
    for b in np.unique(branch[keep]):
        ok = np.zeros(len(z), bool)
        ok[pose[keep & (branch == b)]] = True
        out[int(b)] = ok
    return z, out


def assert_agrees(z: np.ndarray, ok: np.ndarray, intervals) -> None:
    """Brute force and intervals agree away from the ends; every end is a brute-force edge
    (or the interval is narrower than the grid, which brute force can't see)."""
    inside = np.zeros(len(z), bool)
    near_end = np.zeros(len(z), bool)
    for lo, hi, *_ in intervals:
        inside |= (z >= lo - END_TOL) & (z <= hi + END_TOL)
        near_end |= (np.abs(z - lo) < H) | (np.abs(z - hi) < H)
    wrong = (inside != ok) & ~near_end
    assert not wrong.any(), (f"{wrong.sum()} grid z4 disagree, e.g. {z[wrong][:3]}: "
                             f"brute {ok[wrong][:3]}, intervals {intervals}")
    edges = z[np.flatnonzero(np.diff(ok.view(np.int8)))] + 0.5 * H
    for lo, hi, *_ in intervals:
        if hi - lo < 2 * H:
            continue
        for end in (lo, hi):
            at_range_end = min(abs(end - z[0]), abs(end - z[-1])) < 1.5 * H
            assert at_range_end or np.min(np.abs(edges - end), initial=np.inf) <= H, \
                (end, intervals)


@pytest.mark.parametrize("kind", KINDS)
def test_own_elbow_is_always_inside(hrm7, kind):
    """For every in-limit configuration its own z4 is in a reported interval (300 per kind)."""
    Q = near_singular(hrm7, kind, 300, seed=41)
    for q in Q:
        z = hrm7.elbow(q)
        intervals = hrm7.elbow_range(hrm7.fk(q))
        assert any(lo - END_TOL <= z <= hi + END_TOL for lo, hi in intervals), \
            (np.degrees(q), z, intervals)
        assert len(hrm7.ik(hrm7.fk(q), z)) > 0


def test_own_elbow_inside_next_to_the_stretched_elbow(hrm7):
    """Where the near-stretched elbow turns q3 through 90 deg within ~1e-12 rad of phi next to
    the fold (q4 log-uniform in [1e-6, 1e-4] rad), 6000 configurations."""
    rng = np.random.default_rng(7)
    Q = random_configs(hrm7, 30000, seed=7)
    Q[:, 3] = np.exp(rng.uniform(np.log(1e-6), np.log(1e-4), len(Q)))
    Q = Q[hrm7.within_limits(Q)][:6000]
    assert len(Q) == 6000
    missed = [q for q in Q if not any(lo - END_TOL <= hrm7.elbow(q) <= hi + END_TOL
                                      for lo, hi in hrm7.elbow_range(hrm7.fk(q)))]
    assert not missed, [np.degrees(q) for q in missed[:3]]


def test_own_elbow_inside_when_given_even_closer_to_stretched(hrm7):
    """Below q4 = 1e-6 rad the feasible z4 next to the fold are a few ulps wide: there the
    current z4, given as ``include``, is decided by the IK itself, and is reported whenever
    the IK solves it."""
    rng = np.random.default_rng(52)
    Q = random_configs(hrm7, 1200, seed=52)
    Q[:, 3] = np.exp(rng.uniform(np.log(1e-10), np.log(1e-6), len(Q)))
    Q = Q[hrm7.within_limits(Q)][:300]
    solved = 0
    for q in Q:
        T, z = hrm7.fk(q), hrm7.elbow(q)
        if len(hrm7.ik(T, z)):
            solved += 1
            assert any(lo <= z <= hi for lo, hi in hrm7.elbow_range(T, include=(z,)))
            assert any(lo <= z <= hi for lo, hi, _ in hrm7.elbow_range(T, branches=True,
                                                                       include=(z,)))
    assert solved > 100


@pytest.mark.parametrize("kind", KINDS)
def test_intervals_match_brute_force(hrm7, kind):
    for q in near_singular(hrm7, kind, 8, seed=42):
        T = hrm7.fk(q)
        assert_agrees(*brute_force(hrm7, T), hrm7.elbow_range(T))


@pytest.mark.parametrize("kind", KINDS)
def test_actuator_bounds_match_brute_force(hrm7, kind):
    """Under the motion generator's tighter bounds: feasible iff some solution has
    lo <= actuators(q) <= hi (and the joint box)."""
    bounds = actuator_bounds(hrm7, Margins())
    tighter = 0
    for q in near_singular(hrm7, kind, 8, seed=43):
        T = hrm7.fk(q)
        intervals = hrm7.elbow_range(T, actuator_bounds=bounds)
        assert_agrees(*brute_force(hrm7, T, bounds), intervals)
        tighter += intervals != hrm7.elbow_range(T)
    assert tighter > 0  # the bounds did bind somewhere


@pytest.mark.parametrize("kind", KINDS)
def test_branch_intervals_match_brute_force_per_branch(hrm7, kind):
    for q in near_singular(hrm7, kind, 6, seed=44):
        T = hrm7.fk(q)
        intervals = hrm7.elbow_range(T, branches=True)
        z, per_branch = brute_force_branches(hrm7, T)
        for b in set(per_branch) | {iv[2] for iv in intervals}:
            assert_agrees(z, per_branch.get(b, np.zeros(len(z), bool)),
                          [iv for iv in intervals if iv[2] == b])
        assert hrm7.branch(q) in {iv[2] for iv in intervals
                                  if iv[0] - END_TOL <= hrm7.elbow(q) <= iv[1] + END_TOL}


@pytest.mark.parametrize("kind", KINDS)
def test_ends_are_accurate_to_1e9(hrm7, kind):
    """Just inside every end the IK finds a solution; just outside (unless another interval
    continues there) it finds none. At a fold (q3 = 0 or pi at the end) the IK's acos slack
    (1e-10) reaches a few 1e-9 m past the exact end, so there 'outside' is 1e-7."""
    d = 2 * END_TOL
    for q in near_singular(hrm7, kind, 20, seed=45):
        T = hrm7.fk(q)
        intervals = hrm7.elbow_range(T)
        for lo, hi in intervals:
            for end, inward in ((lo, 1.0), (hi, -1.0)):
                sols = hrm7.ik(T, min(max(end + inward * d, lo), hi))
                assert len(sols) > 0, (end, intervals)
                fold = np.min(np.abs(np.abs(sols[:, 2]) - np.array([[0.0], [np.pi]]))) < 1e-4
                outside = end - inward * (1e-7 if fold else d)
                if not any(a <= outside <= b for a, b in intervals):
                    assert len(hrm7.ik(T, outside)) == 0, (end, fold, intervals)


def test_union_merges_the_branches(hrm7):
    for q in near_singular(hrm7, "uniform", 50, seed=46):
        T = hrm7.fk(q)
        per_branch = hrm7.elbow_range(T, branches=True)
        assert hrm7.elbow_range(T) == iksolvers.merge_intervals(per_branch)
        assert all(lo <= hi for lo, hi, _ in per_branch)


def test_include_only_adds_samples(hrm7):
    """Where solutions are isolated an included z4 changes nothing but the sampling."""
    for q in near_singular(hrm7, "stretched", 50, seed=47):
        T, z = hrm7.fk(q), hrm7.elbow(q)
        plain, hinted = hrm7.elbow_range(T), hrm7.elbow_range(T, include=(z, z + 0.01))
        assert len(plain) == len(hinted)
        assert np.allclose(plain, hinted, atol=END_TOL)


def test_elbow_bounds_are_the_reach_of_q2(hrm7):
    q2 = np.linspace(*hrm7.joint_limits[1], 100_001)
    z = iksolvers.elbow_of_theta2(hrm7.dh, q2 + hrm7.dh[1, 3])
    assert np.allclose(hrm7.elbow_bounds(), (z.min(), z.max()), atol=1e-12)


def test_unreachable_pose_has_no_interval(hrm7):
    T = np.eye(4)
    T[:3, 3] = [5.0, 5.0, 5.0]
    assert hrm7.elbow_range(T) == [] and hrm7.elbow_range(T, branches=True) == []


def test_actuator_bounds_are_checked(hrm7):
    T = hrm7.fk(hrm7.home)
    with pytest.raises(ValueError, match="actuator_bounds"):
        hrm7.elbow_range(T, actuator_bounds=(np.zeros(3), np.ones(3)))


# -- the default elbow and the selection policy on top of the same routine ------------------
def test_default_elbow_solves_every_reachable_pose(hrm7):
    """ik_batch without elbows answers every pose that has a feasible z4, ik(T) alike."""
    Q = np.vstack([near_singular(hrm7, kind, 400, seed=48) for kind in KINDS])
    Ts = hrm7.fk(Q)
    sols, pose = hrm7.ik_batch(Ts)
    assert np.array_equal(np.unique(pose), np.arange(len(Q)))  # all have their own z4
    assert np.allclose(hrm7.fk(sols), Ts[pose], atol=1e-12)
    for i in range(0, len(Q), 40):
        assert np.allclose(np.sort(hrm7.ik(Ts[i]), 0), np.sort(sols[pose == i], 0), atol=1e-12)


def test_closed_form_branch_is_the_ik_branch(hrm7):
    Q = np.vstack([near_singular(hrm7, kind, 300, seed=49) for kind in KINDS])
    checked = 0
    for q in Q:
        b = iksolvers.elbow_branch_of(hrm7.dh, q.tolist())
        if b is not None:
            assert b == selection.branch_of(hrm7, q), np.degrees(q)
            checked += 1
    assert checked > 0.95 * len(Q)


def test_held_elbow_follows_the_policy(hrm7):
    """solve_near with z4 held: the policy applied to every IK solution at that z4."""
    rng = np.random.default_rng(50)
    for q in near_singular(hrm7, "uniform", 200, seed=50):
        T = hrm7.fk(q)
        dT = np.eye(4)
        dT[:3, 3] = rng.normal(scale=0.01, size=3)
        z = hrm7.elbow(q) + rng.normal(scale=0.01)
        sols, branches = hrm7.ik_branches(dT @ T, z)
        expect = selection.pick(hrm7, sols, branches, q, selection.branch_of(hrm7, q))
        got = hrm7.solve_near(dT @ T, q, z)
        assert got.reason == expect.reason and got.branch == expect.branch
        if got.ok:
            assert np.array_equal(got.joints, expect.joints)


def test_floating_elbow_moves_the_joints_least(hrm7):
    """The floating z4 is the least-motion one over a dense z4 grid, to the search tolerance."""
    rng = np.random.default_rng(51)
    for q in near_singular(hrm7, "uniform", 15, seed=51):
        T = hrm7.fk(q)
        dT = np.eye(4)
        dT[:3, 3] = rng.normal(scale=0.02, size=3)
        choice = hrm7.solve_near(dT @ T, q)
        z = np.concatenate([elbow_grid(hrm7, dT @ T)[::10], [hrm7.elbow(q)]])
        sols, _ = hrm7.ik_batch(np.broadcast_to(dT @ T, (len(z), 4, 4)), z)
        if not choice.ok:
            assert "branch" in choice.reason or len(sols) == 0
            continue
        assert np.allclose(hrm7.fk(choice.joints), dT @ T, atol=1e-12)
        assert hrm7.within_limits(choice.joints)
        ref = hrm7.branch(q)
        on_branch = np.array([hrm7.branch(s) == ref for s in sols])
        best = hrm7.distance(sols[on_branch], q).min() if on_branch.any() else np.inf
        assert hrm7.distance(choice.joints, q) <= best + 1e-4


def test_robot_does_not_import_motion():
    code = "import sys, hydroarm.robot; sys.exit('hydroarm.motion' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
