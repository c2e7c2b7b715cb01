"""FK, Jacobian and closed-form IK of both arms, proved by FK -> IK -> FK round trips."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import random_configs
from hydroarm import PoseError
from hydroarm.kinematics.rotations import rotation_angle, zyz_to_matrix

# Round-trip tolerances: the pose to 1e-9 mm and 1e-9 rad, the original joints to 1e-9 rad.
POSITION_TOL = 1e-12  # m
ROTATION_TOL = 1e-9  # rad
JOINT_TOL = 1e-9  # rad
N_ROUND_TRIP = 10_000


def elementary(a, alpha, d, theta, convention):
    """One DH link built from elementary transforms, independently of hydroarm's closed form."""
    def rz(t):
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def rx(t):
        c, s = np.cos(t), np.sin(t)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def tr(x, z):
        T = np.eye(4)
        T[0, 3], T[2, 3] = x, z
        return T

    if convention == "standard":
        return rz(theta) @ tr(0, d) @ tr(a, 0) @ rx(alpha)
    return rx(alpha) @ tr(a, 0) @ rz(theta) @ tr(0, d)


def test_fk_matches_elementary_transforms(arm):
    for q in random_configs(arm, 50, seed=1):
        T = np.eye(4)
        for (a, alpha, d, off), qi in zip(arm.dh, q, strict=True):
            T = T @ elementary(a, alpha, d, qi + off, arm.convention)
        assert np.allclose(arm.fk(q), T @ arm.tool, atol=1e-14)


def test_fk_batch_equals_single(arm):
    Q = random_configs(arm, 20, seed=2)
    assert np.allclose(arm.fk(Q), np.array([arm.fk(q) for q in Q]), atol=1e-15)


def test_hydm6_fk_matches_paper_eq1(hydm6):
    """Eq. (1) of Rong et al. (the printed closed-form FK) is right."""
    d1, a2, a3, a4, d5, d6 = (hydm6.dh[0, 2], hydm6.dh[2, 0], hydm6.dh[3, 0], hydm6.dh[4, 0],
                              hydm6.dh[4, 2], hydm6.dh[5, 2])
    for q in random_configs(hydm6, 50, seed=3):
        t1, t2, t3, t4, t5, _ = q
        c1, s1, c5, s5 = np.cos(t1), np.sin(t1), np.cos(t5), np.sin(t5)
        c2, s2 = np.cos(t2), np.sin(t2)
        c23, s23 = np.cos(t2 + t3), np.sin(t2 + t3)
        c234, s234 = np.cos(t2 + t3 + t4), np.sin(t2 + t3 + t4)
        reach = a2 * c2 + a3 * c23 + a4 * c234 - d5 * s234
        p = [c1 * reach - d6 * (c1 * c234 * s5 + s1 * c5),
             s1 * reach - d6 * (s1 * c234 * s5 - c1 * c5),
             a2 * s2 + d1 + a3 * s23 + a4 * s234 + d5 * c234 - d6 * s234 * s5]
        a = [-c1 * c234 * s5 - s1 * c5, -s1 * c234 * s5 + c1 * c5, -s234 * s5]
        T = hydm6.fk(q)
        assert np.allclose(T[:3, 3], p, atol=1e-14)
        assert np.allclose(T[:3, 2], a, atol=1e-14)


def test_jacobian_matches_finite_differences(arm):
    h = 1e-6
    for q in random_configs(arm, 20, seed=4):
        J = arm.jacobian(q)
        T0 = arm.fk(q)
        for i in range(arm.dof):
            dq = np.zeros(arm.dof)
            dq[i] = h
            Tp, Tm = arm.fk(q + dq), arm.fk(q - dq)
            v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ T0[:3, :3].T
            w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
            assert np.allclose(J[:3, i], v, atol=1e-8)
            assert np.allclose(J[3:, i], w, atol=1e-8)


def conditioning(arm, Q: np.ndarray) -> np.ndarray:
    """Smallest singular value of d(pose, elbow)/dq: how well the IK inputs pin q down.

    Where it is tiny (the stretched elbow q4 = 0; the fold of the elbow-height
    parametrisation at q3 = 0, where z4 is extremal for the pose) no double-precision solver can
    recover q to 1e-9 rad from the pose: q is then only defined to ~1e-16 / sigma^2.
    """
    J = arm.jacobian(Q)
    if not arm.redundant:
        return np.linalg.svd(J, compute_uv=False)[:, -1]
    h = 1e-7
    step = np.zeros(arm.dof)
    step[1] = h
    dz = (arm.elbow(Q + step) - arm.elbow(Q - step)) / (2 * h)
    Ja = np.concatenate([J, np.zeros((len(Q), 1, arm.dof))], axis=1)
    Ja[:, 6, 1] = dz
    return np.linalg.svd(Ja, compute_uv=False)[:, -1]


def round_trip_configs(arm) -> np.ndarray:
    """Uniform configurations, plus ones near every limit and near the singularities."""
    rng = np.random.default_rng(11)
    Q = random_configs(arm, N_ROUND_TRIP, seed=12)
    lo, hi = arm.joint_limits.T
    n_edge = N_ROUND_TRIP // 5
    for i in range(arm.dof):  # each joint pushed to within 1e-6 rad of a limit
        sel = rng.choice(N_ROUND_TRIP, n_edge // arm.dof, replace=False)
        at_hi = rng.random(len(sel)) < 0.5
        Q[sel, i] = np.where(at_hi, hi[i] - rng.uniform(0, 1e-6, len(sel)),
                             lo[i] + rng.uniform(0, 1e-6, len(sel)))
    sel = rng.choice(N_ROUND_TRIP, n_edge, replace=False)
    if arm.redundant:  # near the stretched elbow and near the elbow-height fold (q3 = 0)
        Q[sel[: n_edge // 2], 3] = rng.uniform(1e-3, 2e-2, n_edge // 2)
        Q[sel[n_edge // 2:], 2] = rng.uniform(-1e-3, 1e-3, n_edge - n_edge // 2)
    else:  # near the stretched elbow (theta3 -> -5 deg limit) and the wrist's theta5 limits
        Q[sel[: n_edge // 2], 2] = hi[2] - rng.uniform(0, 1e-3, n_edge // 2)
        Q[sel[n_edge // 2:], 4] = rng.choice([lo[4], hi[4]], n_edge - n_edge // 2)
    return Q[arm.within_limits(Q)]


@pytest.fixture(scope="module")
def round_trip(arm):
    Q = round_trip_configs(arm)
    T = arm.fk(Q)
    elbow = arm.elbow(Q) if arm.redundant else None
    sols, idx = arm.ik_batch(T, elbow)
    return Q, T, elbow, sols, idx


def test_round_trip_every_solution_reproduces_the_pose(arm, round_trip):
    Q, T, _, sols, idx = round_trip
    assert len(Q) >= N_ROUND_TRIP * 0.95
    Ts = arm.fk(sols)
    pos_err = np.linalg.norm(Ts[:, :3, 3] - T[idx, :3, 3], axis=1)
    rot_err = rotation_angle(Ts[:, :3, :3], T[idx, :3, :3])
    assert pos_err.max() < POSITION_TOL, pos_err.max()
    assert rot_err.max() < ROTATION_TOL, rot_err.max()
    assert np.all(arm.within_limits(sols))
    assert np.all(np.isfinite(sols))


def test_round_trip_original_is_among_the_solutions(arm, round_trip):
    Q, _, _, sols, idx = round_trip
    best = np.full(len(Q), np.inf)
    np.minimum.at(best, idx, arm.distance(sols, Q[idx]))
    sigma = conditioning(arm, Q)
    # Exactly singular configurations (sigma ~ 1e-16: q4 within 1e-6 rad of the stretched
    # elbow) have a continuum of solutions, of which the solver may find none inside limits.
    isolated = sigma > 1e-9
    assert isolated.mean() > 0.97
    assert np.all(np.isfinite(best[isolated])), "a reachable pose returned no solution"
    well = sigma >= 1e-3
    assert well.mean() > 0.7  # a fifth of the samples are near-singular on purpose
    assert best[well].max() < JOINT_TOL, best[well].max()
    # Ill-conditioned ones are still found, as well as double precision allows.
    assert np.all(best[isolated] <= np.maximum(JOINT_TOL, 1e-15 / sigma[isolated] ** 2))


def test_single_and_batch_solvers_agree(arm, round_trip):
    Q, T, elbow, sols, idx = round_trip
    for i in range(0, len(Q), 10):
        single = arm.ik(T[i], None if elbow is None else elbow[i])
        batch = sols[idx == i]
        assert single.shape == batch.shape
        assert np.allclose(np.sort(single, axis=0), np.sort(batch, axis=0), atol=1e-12)


def test_batch_groups_by_pose(arm, round_trip):
    _, _, _, _, idx = round_trip
    assert np.all(np.diff(idx) >= 0)


def test_unreachable_pose_gives_no_solution(arm):
    T = np.eye(4)
    T[:3, 3] = [10.0, 0.0, 0.0]
    assert arm.ik(T).shape == (0, arm.dof)
    sols, idx = arm.ik_batch(np.stack([T, T]))
    assert sols.shape == (0, arm.dof) and idx.shape == (0,)


def test_malformed_poses_raise(arm):
    T = arm.fk(arm.home)
    for bad in (np.full((4, 4), np.nan), T[:3], T * 2.0):
        with pytest.raises(PoseError):
            arm.ik(bad)
    T_inf = T.copy()
    T_inf[0, 3] = np.inf
    with pytest.raises(PoseError):
        arm.ik_batch(np.stack([T, T_inf]))


def test_hydm6_pose_from_zyz(hydm6):
    """The paper gives targets as position + z-y-z Euler angles (Eq. 37)."""
    T = hydm6.fk(hydm6.home)
    from hydroarm.kinematics.rotations import matrix_to_zyz
    T2 = np.eye(4)
    T2[:3, :3] = zyz_to_matrix(matrix_to_zyz(T[:3, :3]))
    T2[:3, 3] = T[:3, 3]
    assert np.allclose(hydm6.ik(T2), hydm6.home, atol=1e-9)


# -- the redundant arm's elbow ------------------------------------------------------------
def test_elbow_of_configuration_is_frame3_height(hrm7):
    Q = random_configs(hrm7, 100, seed=5)
    assert np.allclose(hrm7.elbow(Q), hrm7.frames(Q)[:, 3, 2, 3], atol=1e-15)


def test_elbow_range_contains_configuration_and_is_tight(hrm7):
    for q in random_configs(hrm7, 30, seed=6):
        T = hrm7.fk(q)
        z = hrm7.elbow(q)
        intervals = hrm7.elbow_range(T, include=(z,))
        assert any(lo - 1e-9 <= z <= hi + 1e-9 for lo, hi in intervals)
        for lo, hi in intervals:
            assert len(hrm7.ik(T, lo + 1e-9)) > 0 and len(hrm7.ik(T, hi - 1e-9)) > 0
            assert len(hrm7.ik(T, 0.5 * (lo + hi))) > 0
        outer_lo, outer_hi = intervals[0][0], intervals[-1][1]
        if outer_lo > hrm7.elbow_bounds()[0] + 1e-6:
            assert len(hrm7.ik(T, outer_lo - 1e-6)) == 0
        if outer_hi < hrm7.elbow_bounds()[1] - 1e-6:
            assert len(hrm7.ik(T, outer_hi + 1e-6)) == 0


def test_elbow_range_finds_every_wide_interval(hrm7):
    """Without a hint, every interval wider than two sample spacings is found (vs a fine grid)."""
    for q in random_configs(hrm7, 10, seed=16):
        T = hrm7.fk(q)
        intervals = hrm7.elbow_range(T)
        T07 = T @ np.linalg.inv(hrm7.tool)
        z_lo, z_hi = hrm7.elbow_bounds()
        zs = np.linspace(max(z_lo, T07[2, 3] - 0.36), min(z_hi, T07[2, 3] + 0.36), 20001)
        ok = np.array([len(hrm7.ik(T, z)) > 0 for z in zs[::4]])
        spacing = 0.72 / 720
        for z, feasible in zip(zs[::4], ok, strict=True):
            inside = any(lo - 1e-9 <= z <= hi + 1e-9 for lo, hi in intervals)
            near_edge = any(min(abs(z - lo), abs(z - hi)) < 2 * spacing for lo, hi in intervals)
            assert inside == feasible or near_edge or not feasible


def test_elbow_default_is_inside_range(hrm7):
    T = hrm7.fk(hrm7.home)
    sols = hrm7.ik(T)
    assert len(sols) > 0
    assert np.allclose(hrm7.fk(sols[0]), T, atol=1e-12)


def test_elbow_slide_keeps_the_tool(hrm7):
    """Moving z4 across the feasible interval moves the elbow, not the tool."""
    T = hrm7.fk(hrm7.home)
    lo, hi = max(hrm7.elbow_range(T), key=lambda iv: iv[1] - iv[0])
    for z in np.linspace(lo, hi, 25):
        for q in hrm7.ik(T, z):
            assert np.allclose(hrm7.fk(q), T, atol=1e-12)
            assert np.isclose(hrm7.elbow(q), z, atol=1e-12)


def test_bad_elbow_raises(hrm7):
    with pytest.raises(ValueError, match="elbow"):
        hrm7.ik(hrm7.fk(hrm7.home), float("nan"))


def test_non_redundant_arm_has_no_elbow(hydm6):
    with pytest.raises(ValueError, match="not redundant"):
        hydm6.elbow(hydm6.home)


# -- choosing a solution -----------------------------------------------------------------
def test_solve_near_follows_small_moves(arm):
    """A gizmo-like random walk of 2 mm steps: every step solved, joints move a little.

    For hrm7 the elbow floats (least joint motion): holding z4 fixed is ill-conditioned near
    q3 = 0, where z4 is extremal for the pose (the fold of Eq. 24's parametrisation).
    """
    q = arm.home.copy()
    T = arm.fk(q)
    rng = np.random.default_rng(8)
    for _ in range(200):
        dT = np.eye(4)
        dT[:3, 3] = rng.normal(scale=0.002, size=3)
        choice = arm.solve_near(dT @ T, q)
        assert choice.ok, choice.reason
        assert arm.distance(choice.joints, q) < 0.05
        assert np.allclose(arm.fk(choice.joints), dT @ T, atol=1e-12)
        q, T = choice.joints, dT @ T


def test_solve_near_holds_the_elbow_when_told(hrm7):
    q = hrm7.home
    T = hrm7.fk(q)
    z = hrm7.elbow(q)
    dT = np.eye(4)
    dT[:3, 3] = [0.0, 0.01, 0.0]
    choice = hrm7.solve_near(dT @ T, q, z)
    assert choice.ok and np.isclose(hrm7.elbow(choice.joints), z, atol=1e-12)
    # An elbow height outside the pose's feasible range is refused, not approximated.
    assert not hrm7.solve_near(T, q, z + 2.0).ok


def test_solve_near_refuses_a_branch_flip(hrm7):
    """A pose whose only solutions are on the other branch, far away, is refused."""
    rng = np.random.default_rng(9)
    found = 0
    for q in random_configs(hrm7, 3000, seed=10):
        T, z = hrm7.fk(q), hrm7.elbow(q)
        sols, branches = hrm7.ik_branches(T, z)
        others = sols[branches != hrm7.branch(q)]
        if len(others) == 0 or hrm7.distance(others[0], q) < 0.5:
            continue
        # Reference on the other branch; target q's pose at a shifted elbow where only q's
        # branch survives.
        ref = others[0]
        for z2 in z + rng.uniform(-0.05, 0.05, 10):
            s2, b2 = hrm7.ik_branches(T, z2)
            if len(s2) and np.all(b2 != hrm7.branch(ref)) and hrm7.distance(s2, ref).min() > 0.1:
                choice = hrm7.solve_near(T, ref, z2)
                assert not choice.ok and "branch" in choice.reason
                found += 1
                break
        if found >= 5:
            break
    assert found >= 5


def test_solve_near_out_of_reach_says_so(arm):
    T = np.eye(4)
    T[:3, 3] = [5.0, 5.0, 5.0]
    choice = arm.solve_near(T, arm.home, 1.0 if arm.redundant else None)
    assert not choice.ok and "out of reach" in choice.reason
