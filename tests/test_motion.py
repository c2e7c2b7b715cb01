"""The motion generator: reaches targets, never leaves the limits, respects every speed limit."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import random_configs
from hydroarm.motion import ESTOP, HOLD, TRACK, Margins, MotionGenerator, actuator_bounds


def run(gen: MotionGenerator, ticks: int) -> list:
    return [gen.step() for _ in range(ticks)]


def check_setpoints(arm, gen, sps) -> None:
    """Every setpoint: finite, inside all limits, speeds within limits, joints == actuators."""
    X = np.array([s.actuators for s in sps])
    Q = np.array([s.joints for s in sps])
    Xd = np.array([s.actuator_velocity for s in sps])
    Qd = np.array([s.joint_velocity for s in sps])
    assert np.all(np.isfinite(X)) and np.all(np.isfinite(Q))
    assert np.all(gen.lo - 1e-12 <= X) and np.all(gen.hi + 1e-12 >= X)
    assert np.all(arm.within_limits(Q))
    assert np.allclose(arm.actuators(Q), X, atol=1e-9)
    assert np.all(np.abs(Xd) <= arm.actuator_max_speed * (1 + 1e-5) + 1e-12)
    assert np.all(np.abs(Qd) <= arm.max_velocity * (1 + 1e-5)), np.abs(Qd / arm.max_velocity).max()
    # no jumps: no position change bigger than the speed limit allows in one tick
    dx = np.abs(np.diff(X, axis=0))
    assert np.all(dx <= arm.actuator_max_speed * gen.dt * (1 + 1e-5) + 1e-12)
    assert not any(s.clamped for s in sps)


@pytest.mark.parametrize("rate", [100.0, 1000.0])
def test_reaches_random_targets_inside_limits(arm, rate):
    gen = MotionGenerator(arm, rate, arm.home)
    for q_target in random_configs(arm, 4 if rate < 500 else 2, seed=30):
        aimed = gen.set_target(q_target)
        sps = run(gen, int(25 * rate))
        check_setpoints(arm, gen, sps)
        assert sps[-1].at_target, "did not arrive within 25 s"
        assert np.allclose(sps[-1].joints, aimed, atol=1e-9)
        assert sps[-1].mode == TRACK


def test_tiny_moves_on_several_axes_arrive_exactly(hrm7):
    """A few 1e-9 off home on two axes (what an e-stop reset leaves): the synchronised ruckig
    profile alone finishes ~1e-9 short and stays there, never at target (seen in CI: the
    arm never came home); the generator lands it on the target."""
    start = hrm7.home.copy()
    start[[0, 6]] += 2.223009954680679e-09
    gen = MotionGenerator(hrm7, 100.0, start)
    gen.set_target(hrm7.home)
    sps = run(gen, 50)
    assert sps[-1].at_target and sps[-1].mode == TRACK
    assert np.array_equal(sps[-1].actuators, hrm7.actuators(hrm7.home))
    check_setpoints(hrm7, gen, sps)


def test_targets_past_the_margins_are_clamped(arm):
    gen = MotionGenerator(arm, 200.0, arm.home)
    q = arm.home.copy()
    q[0] = arm.joint_limits[0, 1]  # exactly on the limit: inside the arm, outside the margin
    aimed = gen.set_target(q)
    assert aimed[0] <= arm.joint_limits[0, 1] - Margins().rotary + 1e-9
    check_setpoints(arm, gen, run(gen, 20 * 200))


def test_wrist_moves_stay_inside_the_nonconvex_yaw_envelope(hrm7):
    """Pitch -40 -> +40 deg at yaw -60 deg: joint-space interpolation would cross pitch 0,
    where yaw -60 is beyond the yaw cylinder; actuator-space motion does not."""
    gen = MotionGenerator(hrm7, 500.0, hrm7.home)
    a, b = hrm7.home.copy(), hrm7.home.copy()
    a[4], a[5] = np.radians(-40), np.radians(-58)
    b[4], b[5] = np.radians(40), np.radians(-58)
    assert hrm7.within_limits(a) and hrm7.within_limits(b)
    gen.set_target(a)
    check_setpoints(hrm7, gen, run(gen, 10_000))
    gen.set_target(b)
    check_setpoints(hrm7, gen, run(gen, 10_000))


def test_changing_target_midway_is_smooth(arm):
    gen = MotionGenerator(arm, 1000.0, arm.home)
    targets = random_configs(arm, 6, seed=31)
    sps = []
    for t in targets:
        gen.set_target(t)
        sps += run(gen, 300)  # switch every 0.3 s, long before arrival
    check_setpoints(arm, gen, sps)
    acc = np.diff(np.array([s.actuator_velocity for s in sps]), axis=0) / gen.dt
    lever = np.abs(np.array([arm.actuator_jacobian(s.joints)[range(arm.dof),
                                                                list(arm.actuator_joints)]
                             for s in sps[1:]]))
    assert np.all(np.abs(acc) <= lever * arm.max_acceleration[list(arm.actuator_joints)] * 1.05
                  + 1e-9)


def test_hold_stops_smoothly_and_stays(arm):
    gen = MotionGenerator(arm, 1000.0, arm.home)
    gen.set_target(random_configs(arm, 1, seed=32)[0])
    run(gen, 500)
    gen.hold()
    sps = run(gen, 5000)
    check_setpoints(arm, gen, sps)
    assert sps[-1].mode == HOLD
    assert np.all(np.abs(sps[-1].actuator_velocity) < 1e-12)
    assert np.allclose(sps[-1].actuators, sps[-100].actuators, atol=1e-12)


def test_estop_freezes_at_once_and_latches(arm):
    gen = MotionGenerator(arm, 1000.0, arm.home)
    gen.set_target(random_configs(arm, 1, seed=33)[0])
    before = run(gen, 500)[-1]
    gen.estop()
    sps = run(gen, 100)
    assert all(s.mode == ESTOP for s in sps)
    assert all(np.array_equal(s.actuators, before.actuators) for s in sps)
    assert all(np.all(s.actuator_velocity == 0) for s in sps)
    with pytest.raises(RuntimeError, match="e-stop"):
        gen.set_target(arm.home)
    gen.release()
    assert gen.mode == HOLD
    gen.set_target(arm.home)
    after = run(gen, 20_000)
    check_setpoints(arm, gen, [sps[-1], *after])
    assert after[-1].at_target


def test_bounds_are_inside_the_hard_limits(arm):
    lo, hi = actuator_bounds(arm, Margins())
    finite = np.isfinite(lo)
    assert np.all(lo[finite] >= arm.actuator_limits[finite, 0])
    assert np.all(hi[finite] <= arm.actuator_limits[finite, 1])
    assert np.all(lo < hi)


def test_continuous_joint_takes_the_short_way(hydm6):
    q0 = hydm6.home.copy()
    q0[5] = np.radians(170)
    gen = MotionGenerator(hydm6, 200.0, q0)
    q1 = q0.copy()
    q1[5] = np.radians(-170)
    aimed = gen.set_target(q1)
    assert np.isclose(aimed[5], np.radians(190))
    sps = run(gen, 2000)
    assert sps[-1].at_target
    assert max(abs(s.joints[5] - q0[5]) for s in sps) < np.radians(21)


def test_bad_rate_is_refused(arm):
    with pytest.raises(ValueError, match="rate"):
        MotionGenerator(arm, 0.0, arm.home)


def test_elbow_move_keeps_the_tool_exactly(hrm7):
    """Self-motion: z4 from one end of the feasible interval to the other, tool fixed."""
    from hydroarm.motion import ElbowMove

    gen = MotionGenerator(hrm7, 200.0, hrm7.home)
    T = hrm7.fk(hrm7.home)
    z0 = hrm7.elbow(hrm7.home)
    lo, hi = next(iv for iv in hrm7.elbow_range(T, include=(z0,)) if iv[0] <= z0 <= iv[1])
    for z_target in (lo + 0.3 * (z0 - lo), hi - 0.3 * (hi - z0)):
        move = ElbowMove(gen, T, gen.joints, z_target)
        sps = []
        while not move.done:
            sps.append(gen.follow(move.step()))
            assert len(sps) < 20_000
        check_setpoints(hrm7, gen, sps)
        Q = np.array([s.joints for s in sps])
        assert np.allclose(hrm7.fk(Q), T, atol=1e-9)
        assert np.isclose(hrm7.elbow(Q[-1]), z_target, atol=1e-9)
        gen.set_target(move.q)
        assert any(gen.step().at_target for _ in range(200))
