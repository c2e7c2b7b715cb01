"""Rate control in the pure core (``motion.servo`` through the ``Tracker``): the tool follows a
commanded twist along its direction at its speed with the orientation held; limits, folds and
singularities slow it and stop it inside every bound; the dead-man stops it without a jump;
hand-overs between the three modes are continuous."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from conftest import random_configs
from hydroarm.kinematics.rotations import rotation_angle
from hydroarm.motion import HOLD, RATE, TRACK, RateCommand, Tracker
from hydroarm.motion.servo import SINGULARITY, elbow_gradient


def run(tr: Tracker, cmd: RateCommand | None, seconds: float, every_s: float = 0.02):
    """Step the tracker, re-sending ``cmd`` every ``every_s`` (None: send nothing)."""
    n_every = max(1, round(every_s / tr.gen.dt))
    out = []
    for k in range(round(seconds / tr.gen.dt)):
        if cmd is not None and k % n_every == 0:
            assert tr.rate(cmd)
        out.append(tr.step())
    return out


def arrays(sps):
    return (np.array([s.joints for s in sps]), np.array([s.actuators for s in sps]),
            np.array([s.joint_velocity for s in sps]))


def check_limits(arm, tr: Tracker, sps, tol: float = 1e-6, jerk: bool = True) -> None:
    """Every setpoint inside the generator's bounds; joint speed, acceleration and jerk (finite
    differences of the published positions) and actuator speeds within their limits."""
    Q, X, _ = arrays(sps)
    dt = tr.gen.dt
    assert np.all(tr.gen.lo - 1e-12 <= X)
    assert np.all(tr.gen.hi + 1e-12 >= X)
    assert np.all(arm.within_limits(Q))
    assert np.abs(np.diff(Q, axis=0) / dt / arm.max_velocity).max() <= 1 + tol
    assert np.abs(np.diff(X, axis=0) / dt / arm.actuator_max_speed).max() <= 1 + tol
    assert np.abs(np.diff(Q, 2, axis=0) / dt**2 / arm.max_acceleration).max() <= 1 + tol
    if jerk:
        worst = np.abs(np.diff(Q, 3, axis=0) / dt**3 / arm.max_jerk).max()
        assert worst <= 1 + tol, worst


@pytest.mark.parametrize("frame", ["base", "tool"])
def test_constant_twist_goes_straight_at_the_commanded_speed(arm, frame):
    tr = Tracker(arm, 200.0, arm.home)
    tr.step()
    T0 = arm.fk(arm.home)
    # m/s, well inside what the limits allow here, and (hrm7, elbow held) away from the folds
    # of the held elbow's IK (most directions from home reach one within a few cm)
    v = np.array([0.03, -0.02, 0.025] if frame == "base" else [0.03, 0.02, -0.025])
    sps = run(tr, RateCommand(linear=tuple(v), frame=frame), 2.0)
    Q, _, _ = arrays(sps)
    F = arm.fk(Q)
    P = F[:, :3, 3]
    expect = v if frame == "base" else T0[:3, :3] @ v
    d = P[-1] - P[0]
    angle = np.degrees(np.arccos(min(1.0, d @ expect / np.linalg.norm(d) / np.linalg.norm(expect))))
    assert angle < 0.01  # along the command (the brief asks 2 deg)
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / tr.gen.dt
    assert abs(speed[-1] / np.linalg.norm(v) - 1) < 1e-3  # at the commanded speed
    steps = np.diff(P, axis=0)  # straight all the way: every step along the command
    cos = steps @ expect / np.linalg.norm(steps, axis=1) / np.linalg.norm(expect)
    assert np.degrees(np.arccos(np.clip(cos[1:], -1, 1))).max() < 1e-3
    assert rotation_angle(F[:, :3, :3], T0[:3, :3]).max() < 1e-9  # orientation held
    if arm.redundant:
        assert np.ptp(arm.elbow(Q)) < 1e-9  # the elbow keeps its height
    assert tr.mode == RATE
    check_limits(arm, tr, sps)


def test_angular_only_holds_the_tool_point(arm):
    tr = Tracker(arm, 200.0, arm.home)
    tr.step()
    p0 = arm.fk(arm.home)[:3, 3]
    sps = run(tr, RateCommand(angular=(0.0, 0.0, 0.15), frame="tool"), 1.5)
    F = arm.fk(arrays(sps)[0])
    assert np.abs(F[:, :3, 3] - p0).max() < 1e-9
    turned = rotation_angle(F[-1, :3, :3], F[0, :3, :3])
    assert turned > 0.1


def test_the_dead_man_stops_the_arm_without_a_jump(arm):
    """Messages stop: after the timeout the arm brakes along its line at the acceleration the
    limits allow, and the rate session ends at rest (the tracker holds)."""
    tr = Tracker(arm, 200.0, arm.home)
    tr.step()
    v = np.array([0.04, 0.0, -0.03])
    sps = run(tr, RateCommand(linear=tuple(v)), 1.5)
    n_moving = len(sps)
    sps += run(tr, None, 3.0)
    Q, _, _ = arrays(sps)
    check_limits(arm, tr, sps)
    still = np.flatnonzero(np.abs(np.diff(Q, axis=0)).max(axis=1) < 1e-12)
    first_still = still[still > n_moving][0]
    t_stop = (first_still - n_moving) * tr.gen.dt
    timeout = tr.servo_settings.timeout_s
    assert timeout <= t_stop < timeout + 1.0  # a brake, not a coast
    assert tr.rate_move is None and tr.rate_ended.startswith("no rate command")
    assert tr.mode == HOLD and tr.at_rest
    F = arm.fk(Q[n_moving - 1:first_still + 1])  # the stop keeps the line
    d = F[-1, :3, 3] - F[0, :3, 3]
    assert np.degrees(np.arccos(d @ v / np.linalg.norm(d) / np.linalg.norm(v))) < 1e-3
    assert rotation_angle(F[:, :3, :3], F[0, :3, :3]).max() < 1e-9


def test_hold_brakes_along_the_path(hrm7):
    tr = Tracker(hrm7, 200.0, hrm7.home)
    tr.step()
    T0 = hrm7.fk(hrm7.home)
    sps = run(tr, RateCommand(linear=(0.0, 0.04, 0.02)), 1.0)
    tr.hold()
    sps += [tr.step() for _ in range(400)]
    assert tr.rate_move is None and tr.rate_ended == "hold"
    Q, _, _ = arrays(sps)
    F = hrm7.fk(Q)
    assert rotation_angle(F[:, :3, :3], T0[:3, :3]).max() < 1e-9
    assert np.ptp(hrm7.elbow(Q)) < 1e-9
    check_limits(hrm7, tr, sps)


def test_elbow_rate_moves_the_elbow_with_the_tool_held(hrm7):
    tr = Tracker(hrm7, 200.0, hrm7.home)
    tr.step()
    T0 = hrm7.fk(hrm7.home)
    sps = run(tr, RateCommand(elbow_rate=0.02), 1.0)
    Q, _, _ = arrays(sps)
    z = hrm7.elbow(Q)
    assert z[-1] - z[0] > 0.01
    assert abs((z[-1] - z[-2]) / tr.gen.dt - 0.02) < 1e-6  # at the commanded rate
    err = np.abs(hrm7.fk(Q) - T0)
    assert err[:, :3, 3].max() < 1e-9 and err[:, :3, :3].max() < 1e-9
    check_limits(hrm7, tr, sps)


def test_joint_rates_move_the_joints_along_the_command(arm):
    tr = Tracker(arm, 200.0, arm.home)
    tr.step()
    w = np.zeros(arm.dof)
    w[0], w[2] = 0.05, -0.04
    sps = run(tr, RateCommand(kind="joints", velocity=tuple(w)), 1.5)
    Q, _, _ = arrays(sps)
    dq = Q[-1] - Q[-2]
    assert np.allclose(dq / tr.gen.dt, w, atol=1e-9)
    d = Q[-1] - Q[0]
    assert np.degrees(np.arccos(d @ w / np.linalg.norm(d) / np.linalg.norm(w))) < 1e-6
    check_limits(arm, tr, sps)


@pytest.mark.parametrize("rate", [200.0, 1000.0])
def test_driven_into_limits_it_stops_inside_them(arm, rate):
    """Random starts, saturating commands in random directions for 3 s: no path failure,
    every setpoint inside the bounds, every speed, acceleration and jerk inside its limit."""
    rng = np.random.default_rng(11)
    limited = 0
    for q0 in random_configs(arm, 6 if rate > 500 else 10, seed=12):
        tr = Tracker(arm, rate, q0)
        tr.step()
        lin = rng.normal(size=3)
        lin *= 0.5 / np.linalg.norm(lin)
        ang = rng.normal(size=3) * 0.4 if rng.random() < 0.3 else np.zeros(3)
        frame = "tool" if rng.random() < 0.5 else "base"
        sps = run(tr, RateCommand(linear=tuple(lin), angular=tuple(ang), frame=frame), 3.0)
        assert tr.rate_move is not None, tr.rate_ended  # never a failure on the path
        check_limits(arm, tr, sps)
        limited += int(tr.rate_move.scale < 1.0)
    assert limited >= 3  # most of them ran into something


def test_toward_the_held_elbows_fold_it_slows_and_stops(hrm7):
    """From home the tool-frame direction below leads the held-elbow IK into its fold at q3 = 0
    within ~4 cm: the curvature limit slows the tool, the singularity threshold stops it, every
    setpoint within the limits; floating the elbow the same command goes on through."""
    cmd = RateCommand(linear=(0.05, -0.03, 0.04), frame="tool")
    tr = Tracker(hrm7, 200.0, hrm7.home)
    tr.step()
    sps = run(tr, cmd, 6.0)
    Q, _, _ = arrays(sps)
    check_limits(hrm7, tr, sps)
    assert np.abs(sps[-1].joint_velocity).max() < 1e-6
    stop = SINGULARITY[("hrm7", "J+z4")].stop
    Jz = np.concatenate([hrm7.jacobian(Q), np.array([elbow_gradient(hrm7, q) for q in Q])[:, None]],
                        axis=1)
    cond = np.linalg.cond(Jz)
    assert cond.max() < 1.1 * stop
    assert cond[-1] > SINGULARITY[("hrm7", "J+z4")].slow  # it did go to the singularity
    assert tr.rate_move.limited_by == "singularity"
    held = np.linalg.norm(hrm7.fk(Q[-1])[:3, 3] - hrm7.fk(Q[0])[:3, 3])
    floating = Tracker(hrm7, 200.0, hrm7.home)
    floating.step()
    sps = run(floating, RateCommand(linear=(0.05, -0.03, 0.04), frame="tool", elbow="float"),
              6.0)
    Q = arrays(sps)[0]
    assert np.linalg.norm(hrm7.fk(Q[-1])[:3, 3] - hrm7.fk(Q[0])[:3, 3]) > 2 * held
    check_limits(hrm7, floating, sps)


def test_toward_the_stretched_elbow_it_slows_and_stops(hydm6):
    tr = Tracker(hydm6, 200.0, hydm6.home)
    tr.step()
    sps = run(tr, RateCommand(linear=(0.1, 0.0, 0.0)), 8.0)
    Q, _, _ = arrays(sps)
    check_limits(hydm6, tr, sps)
    cond = np.linalg.cond(hydm6.jacobian(Q))
    assert cond.max() < SINGULARITY[("hydm6", "J")].stop
    assert cond[-1] > 5 * cond[0]  # it went toward the stretched elbow
    assert np.abs(sps[-1].joint_velocity).max() < 1e-5


def test_floating_elbow_holds_the_orientation_and_moves_least(hrm7):
    tr = Tracker(hrm7, 200.0, hrm7.home)
    tr.step()
    T0 = hrm7.fk(hrm7.home)
    sps = run(tr, RateCommand(linear=(0.03, 0.02, -0.02), elbow="float"), 1.5)
    Q, _, Qd = arrays(sps)
    F = hrm7.fk(Q)
    assert rotation_angle(F[:, :3, :3], T0[:3, :3]).max() < 1e-9
    assert np.ptp(hrm7.elbow(Q)) > 1e-3  # the elbow floated
    # least joint motion: the joint velocity has no self-motion component
    for q, qd in zip(Q[50::50], Qd[50::50], strict=True):
        n = np.linalg.svd(hrm7.jacobian(q))[2][-1]
        assert abs(n @ qd) < 1e-4 * np.linalg.norm(qd)


def test_hand_overs_between_the_three_modes_are_continuous(hrm7):
    """A joint move, a rate command while it moves, a joint target while the rate command runs,
    an elbow move once at rest, a rate command during the elbow move: positions inside, speeds
    within the limits and accelerations within 10 % of them on every tick, the hand-over ticks
    included (a frame switch brakes the old motion first: 1.06x for a few ms measured)."""
    logging.disable(logging.WARNING)
    try:
        tr = Tracker(hrm7, 500.0, hrm7.home)
        sps = []
        q = hrm7.home.copy()
        q[0] += 0.3
        tr.track(q)
        sps += [tr.step() for _ in range(300)]
        assert tr.mode == TRACK
        sps += run(tr, RateCommand(linear=(0.0, 0.03, 0.02)), 0.8)
        tr.track(hrm7.home)
        sps += [tr.step() for _ in range(200)]
        sps += run(tr, RateCommand(linear=(0.02, 0.0, 0.0), frame="tool"), 0.5)
        sps += run(tr, RateCommand(linear=(0.0, 0.0, 0.0), angular=(0.0, 0.1, 0.0),
                                   frame="base"), 0.5)
        sps += run(tr, None, 1.0)
        assert tr.at_rest
        T = hrm7.fk(tr.joints)
        z = float(hrm7.elbow(tr.joints)) + 0.01
        end = hrm7.solve_near(T, tr.joints, z)
        assert end.ok and tr.elbow(T, z, end.joints)
        sps += [tr.step() for _ in range(60)]
        sps += run(tr, RateCommand(linear=(0.0, 0.0, 0.02)), 0.5)
        check_limits(hrm7, tr, sps, tol=0.1, jerk=False)  # (a switch is a jerk)
    finally:
        logging.disable(logging.NOTSET)


def test_a_rate_command_is_refused_while_estopped_and_stopped_by_it(hydm6):
    tr = Tracker(hydm6, 200.0, hydm6.home)
    tr.step()
    run(tr, RateCommand(linear=(0.05, 0, 0)), 0.5)
    tr.estop()
    assert tr.rate_move is None and tr.rate_ended == "e-stop"
    frozen = tr.step().joints
    assert not tr.rate(RateCommand(linear=(0.05, 0, 0)))
    assert np.array_equal(tr.step().joints, frozen)


# -- the authority: Commander.rate (pure: time passed in) ---------------------------------------
def online_commander(arm, rate_hz: float = 200.0, rate_timeout_s: float = 0.1):
    from hydroarm.command import Commander

    tr = Tracker(arm, rate_hz, arm.home)
    c = Commander(arm, tr, lease_ttl_s=60.0, rate_timeout_s=rate_timeout_s)
    c.on_controller_token(True, 0.0)
    c.on_controller_state({"joints": {"position": arm.home.tolist()}, "source": "sim"}, 0.0)
    lease = c.take("tests", "tests", 0.0).lease
    c.take_events()
    return c, tr, lease


def drive(c, tr, msg, seconds: float, t0: float, every_s: float = 0.02, kind: str = "twist"):
    """Send msg every every_s (None: nothing) while ticking; (setpoints, outcomes, t end)."""
    dt = tr.gen.dt
    n_every = max(1, round(every_s / dt))
    sps, outs = [], []
    t = t0
    for k in range(round(seconds / dt)):
        if k % n_every == 0:  # the controller keeps reporting
            c.on_controller_state({"joints": {"position": tr.joints.tolist()}, "source": "sim"},
                                  t)
        if msg is not None and k % n_every == 0:
            outs.append(c.rate(kind, msg, "zenoh test", t))
        sps.append(c.tick(t))
        t += dt
    return sps, outs, t


def test_commander_rate_needs_the_lease_and_moves_only_when_enabled(hydm6):
    c, tr, lease = online_commander(hydm6)
    q0 = tr.step().joints.copy()
    twist = {"lease": lease, "enable": True, "linear": [0.05, 0.0, 0.0], "frame": "base"}
    bad = [({**twist, "lease": None}, "no_lease"), ({**twist, "lease": "forged"}, "stale_lease"),
           ({**twist, "linear": [float("nan"), 0, 0]}, "bad_input"),
           ({**twist, "linear": [0.05, 0]}, "bad_input"), ({**twist, "frame": "moon"}, "bad_input"),
           ({**twist, "elbow_rate": 0.01}, "bad_input"), ("not an object", "no_lease")]
    t = 0.0
    for msg, code in bad:
        sps, outs, t = drive(c, tr, msg, 0.3, t)
        assert {o.code.value for o in outs} == {code}, (msg, outs[0])
        assert all(np.array_equal(s.joints, q0) for s in sps)
    sps, outs, t = drive(c, tr, {**twist, "enable": False}, 0.3, t)
    assert all(o.accepted for o in outs) and all(np.array_equal(s.joints, q0) for s in sps)
    # refusals are recorded (each code), but not 50 a second: 105 refused messages, <= 6 events
    events = c.take_events()
    refused = [e for e in events if not e.accepted]
    assert {e.code.value for e in refused} == {"no_lease", "stale_lease", "bad_input"}
    assert len(refused) <= 6 and all(e.kind == "rate.twist" for e in refused)
    assert c.stats.refused == 105
    sps, outs, t = drive(c, tr, twist, 0.5, t)
    assert all(o.accepted for o in outs) and not np.array_equal(sps[-1].joints, q0)
    events = c.take_events()
    assert [e.kind for e in events] == ["rate.start"]  # one event for 25 messages
    # a NaN from the holder while moving: a jerk-limited stop, recorded
    sps, outs, t = drive(c, tr, {**twist, "angular": [0, float("inf"), 0]}, 1.0, t)
    assert outs[0].code.value == "bad_input"
    assert np.abs(sps[-1].actuator_velocity).max() == 0.0 and tr.mode == HOLD
    kinds = [e.kind for e in c.take_events()]
    assert "rate.stop" in kinds and "rate.twist" in kinds
    check_limits(hydm6, tr, sps)


def test_commander_dead_man_by_the_clock(hydm6):
    """Messages stop: the commander's clock stops the motion after rate_timeout_s even if the
    stream ticks slower than it should (here: one tick per 30 ms of clock at 200 Hz)."""
    c, tr, lease = online_commander(hydm6, rate_timeout_s=0.1)
    tr.step()
    twist = {"lease": lease, "enable": True, "linear": [0.0, 0.05, 0.0]}
    _, _, t = drive(c, tr, twist, 0.6, 0.0)
    c.take_events()
    stopped_at = None
    for k in range(200):
        t += 0.03  # a slow stream: the servo's tick count alone would take 3x as long
        c.on_controller_state({"joints": {"position": tr.joints.tolist()}, "source": "sim"}, t)
        c.tick(t)
        if stopped_at is None and c.rate_session is not None and c.rate_session.stopping:
            stopped_at = k
    assert stopped_at is not None and stopped_at * 0.03 <= 0.1 + 0.03
    assert "dead-man" in c.rate_session.stopping if c.rate_session else True
    events = c.take_events()
    stop = [e for e in events if e.kind == "rate.stop"]
    assert len(stop) == 1 and "dead-man" in stop[0].message
    assert tr.mode == HOLD and np.abs(tr.step().actuator_velocity).max() == 0.0


def test_commander_estop_and_takeover_end_the_rate_motion(hydm6):
    c, tr, lease = online_commander(hydm6)
    tr.step()
    twist = {"lease": lease, "enable": True, "linear": [0.05, 0.0, 0.0]}
    _, _, t = drive(c, tr, twist, 0.4, 0.0)
    c.estop("test", "tests", 0)
    c.tick(t)
    assert c.rate_session is None and tr.mode != RATE
    assert any(e.kind == "rate.stop" and "e-stop" in e.message for e in c.take_events())
    assert c.rate("twist", twist, "zenoh test", t).code.value == "estop_latched"
    assert c.reset_estop(lease, "tests", t).accepted
    _, outs, t = drive(c, tr, twist, 0.3, t)
    assert outs[-1].accepted and tr.mode == RATE
    c.take("other", "other", t, force=True)  # a take-over: the old holder's stick is stale
    _, outs, t = drive(c, tr, twist, 1.5, t)
    assert all(o.code.value == "stale_lease" for o in outs)
    assert tr.mode == HOLD and np.abs(tr.step().actuator_velocity).max() == 0.0


def test_the_shipped_schemas_describe_what_the_encoders_send_and_the_parser_takes(hrm7, hydm6):
    import json

    import jsonschema

    from hydroarm import bus
    from hydroarm.command.rate import RateError, parse

    twist = json.loads(bus.encode_twist(lease="x", linear=(0.1, 0, 0), elbow_rate=0.01,
                                        elbow="hold", source="pad"))
    rates = json.loads(bus.encode_joint_rates(lease="x", velocity=[0.1] * 7, enable=False))
    jsonschema.Draft202012Validator(bus.schema("command_twist")).validate(twist)
    jsonschema.Draft202012Validator(bus.schema("command_joint_rates")).validate(rates)
    assert parse("twist", twist, 7, True)[1].linear == (0.1, 0.0, 0.0)
    assert parse("joint_rates", rates, 7, True)[0] is False
    with pytest.raises(RateError):
        parse("twist", twist, 6, False)  # an elbow rate for an arm without an elbow
    for bad in ({**twist, "enable": 1}, {**twist, "seq": 1.5}, {**twist, "schema": 2},
                {**twist, "linear": [True, 0, 0]}, {**rates, "velocity": [0.1] * 6}):
        kind = "joint_rates" if "velocity" in bad else "twist"
        with pytest.raises(RateError):
            parse(kind, bad, 7, True)
