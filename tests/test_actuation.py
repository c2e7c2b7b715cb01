"""Joint <-> actuator maps: round trips, lever arms, and the wrist ranges of Cheng et al. 2021."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import random_configs
from hydroarm.actuation import LinkageCylinder

DEG = math.pi / 180


def test_actuator_round_trip(arm):
    Q = random_configs(arm, 10_000, seed=20)
    X = arm.actuators(Q)
    assert X.shape == (len(Q), len(arm.actuator_names))
    assert np.all(arm.actuator_limits[:, 0] - 1e-12 <= X)
    assert np.all(arm.actuator_limits[:, 1] + 1e-12 >= X)
    assert np.abs(arm.joints_from_actuators(X) - Q).max() < 1e-9


def test_actuator_jacobian_matches_finite_differences(arm):
    h = 1e-6
    for q in random_configs(arm, 30, seed=21):
        J = arm.actuator_jacobian(q)
        for i in range(arm.dof):
            dq = np.zeros(arm.dof)
            dq[i] = h
            fd = (arm.actuators(q + dq) - arm.actuators(q - dq)) / (2 * h)
            assert np.allclose(J[:, i], fd, atol=1e-8)


def test_every_joint_has_one_actuator(arm):
    assert sorted(arm.actuator_joints) == list(range(arm.dof))
    assert len(set(arm.actuator_names)) == arm.dof


def test_linkages_stay_clear_of_dead_points(arm):
    for a in arm.model.actuators:
        if isinstance(a, LinkageCylinder):
            lo, hi = arm.joint_limits[a.joint]
            phi = np.linspace(lo, hi, 200) + a.phi0
            assert phi.min() > 5 * DEG and phi.max() < 175 * DEG
            lever = a.jacobian(np.pad(np.linspace(lo, hi, 200)[:, None], ((0, 0), (a.joint, 0))))
            assert np.all(lever > 0.02)  # at least 2 cm of lever arm everywhere in the range


def test_hydm6_worm_motor_ratio(hydm6):
    q = hydm6.home.copy()
    q[5] = 0.5
    assert np.isclose(hydm6.actuators(q)[5], 40 * 0.5)
    assert hydm6.actuator_kinds[5] == "rotary"
    assert bool(hydm6.continuous[5])


def test_hydm6_actuator_kinds(hydm6):
    assert hydm6.actuator_kinds == ("rotary", "linkage_cylinder", "linkage_cylinder",
                                    "rotary", "rotary", "rotary")


def test_hrm7_actuator_kinds(hrm7):
    assert hrm7.actuator_kinds == ("rotary", "linkage_cylinder", "rotary", "linkage_cylinder",
                                   "rpy_wrist", "rpy_wrist", "rotary")


# -- the RPY wrist (Sec. 2.3, 4.1) ---------------------------------------------------------
@pytest.fixture(scope="module")
def wrist(hrm7):
    return hrm7.wrist()


def test_wrist_geometry_is_the_papers(wrist):
    assert (wrist.x_A, wrist.y_A, wrist.z_A, wrist.z_B) == (-0.41, -0.07, -0.052, -0.052)
    assert (wrist.x_C, wrist.z_C, wrist.b, wrist.d) == (-0.411, 0.07, 0.1, 0.1)
    assert (wrist.l0p, wrist.l0y, wrist.stroke_pitch, wrist.stroke_yaw) == (0.343, 0.35, 0.134,
                                                                            0.126)


def test_wrist_pitch_range_is_the_papers(wrist):
    lo, hi = wrist.pitch_range()
    assert round(lo / DEG, 2) == -42.09 and round(hi / DEG, 2) == 42.05


def test_wrist_yaw_ranges_are_the_papers(wrist):
    """Fig. 8: narrowest [-37.68, 40.51] deg at pitch 0; widest [-65.54, 56.02] at -42.09."""
    lo, hi = wrist.pitch_range()
    theta = np.linspace(lo, hi, 4001)
    yaw = wrist.yaw_range(theta) / DEG
    width = yaw[:, 1] - yaw[:, 0]
    narrow, wide = np.argmin(width), np.argmax(width)
    assert abs(theta[narrow]) < 0.05 * DEG
    assert np.allclose(yaw[narrow], [-37.68, 40.51], atol=0.005)
    assert wide == 0  # at the negative pitch limit, -42.087 deg
    # The paper quotes the range at its rounded pitch, -42.09 deg.
    assert np.allclose(wrist.yaw_range(-42.09 * DEG) / DEG, [-65.54, 56.02], atol=0.006)


def test_wrist_strokes_round_trip(wrist):
    rng = np.random.default_rng(22)
    lo, hi = wrist.pitch_range()
    th = rng.uniform(lo, hi, 20000)
    yr = wrist.yaw_range(th)
    ps = rng.uniform(yr[:, 0], yr[:, 1])
    q = np.zeros((len(th), 7))
    q[:, 4], q[:, 5] = th, ps
    x = wrist.positions(q)
    assert np.all((x >= -1e-12) & (x <= wrist.limits[:, 1] + 1e-12))
    back = wrist.joint_values(x)
    assert np.abs(back - np.column_stack([th, ps])).max() < 1e-10


def test_wrist_eq9_eq10_hold(wrist):
    """Eqs. (9) and (10) as printed are consistent with Eqs. (7) and (8)."""
    th, ps = 0.3, -0.4
    q = np.zeros(7)
    q[4], q[5] = th, ps
    xp, xy = wrist.positions(q)
    w = wrist
    lhs9 = w.y_A * np.cos(th) - w.x_A * np.sin(th)
    rhs9 = ((w.l0p + xp) ** 2 - (w.z_B - w.z_A) ** 2 - w.b**2 - w.x_A**2 - w.y_A**2) / (2 * w.b)
    lhs10 = w.z_C * np.cos(ps) + w.x_C * np.sin(ps) * np.cos(th)
    rhs10 = -((w.l0y + xy) ** 2 - w.x_C**2 - w.z_C**2 - w.d**2) / (2 * w.d)
    assert np.isclose(lhs9, rhs9, atol=1e-14) and np.isclose(lhs10, rhs10, atol=1e-14)


def test_wrist_jacobian_and_eq12_sign(wrist):
    """Eq. (11)-(13): Jx dx = G dq, with J_x2 = -(l0y + x_y)/d (the paper prints +, and /b)."""
    th, ps, h = 0.2, 0.3, 1e-6
    q = np.zeros(7)
    q[4], q[5] = th, ps
    J = wrist.jacobian(q)
    for k in range(2):
        dq = np.zeros(7)
        dq[4 + k] = h
        fd = (wrist.positions(q + dq) - wrist.positions(q - dq)) / (2 * h)
        assert np.allclose(J[:, k], fd, atol=1e-9)
    xp, xy = wrist.positions(q)
    G11, G21, G22 = wrist.singularity_terms(th, ps)
    Jx1 = (wrist.l0p + xp) / wrist.b
    Jx2 = -(wrist.l0y + xy) / wrist.d
    assert np.isclose(Jx1 * J[0, 0], G11)
    assert np.isclose(Jx2 * J[1, 0], G21) and np.isclose(Jx2 * J[1, 1], G22)


def test_wrist_singularities_are_outside_the_workspace(wrist):
    """Eqs. (14)-(15): G11 = 0 and G22 = 0 are never reached inside the strokes (Sec. 4.1)."""
    lo, hi = wrist.pitch_range()
    assert np.all((wrist.singular_pitch() < lo) | (wrist.singular_pitch() > hi))
    theta = np.linspace(lo, hi, 500)
    yr = wrist.yaw_range(theta)
    sy = wrist.singular_yaw(theta)
    for k in range(2):
        assert np.all((sy[:, k] < yr[:, 0]) | (sy[:, k] > yr[:, 1]))
    # and G11, G22 keep their sign over the workspace
    th = np.repeat(theta, 50)
    ps = np.concatenate([np.linspace(a, b, 50) for a, b in yr])
    g = wrist.singularity_terms(th, ps)
    assert np.all(g[:, 0] > 0) and np.all(g[:, 2] < 0)


def test_hrm7_yaw_limit_depends_on_pitch(hrm7):
    """The joint box allows yaw -60 deg at any pitch; the yaw cylinder only near the pitch ends."""
    q = hrm7.home.copy()
    q[5] = -60 * DEG
    q[4] = 0.0
    assert not hrm7.within_limits(q)
    q[4] = -42.0 * DEG
    assert hrm7.within_limits(q)


def test_impossible_strokes_give_nan(arm):
    x = arm.actuator_limits[:, 1] + 10.0
    q = arm.joints_from_actuators(x)
    cylinders = [i for i, k in enumerate(arm.actuator_kinds) if k != "rotary"]
    assert np.all(np.isnan(q[[arm.actuator_joints[i] for i in cylinders]]))
