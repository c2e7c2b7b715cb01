"""Rate control through real Zenoh and the real stream: a stick publisher (``command/twist``,
``command/joint_rates``) on its own Zenoh session, the dashboard's stream process, the
simulated controller; what is checked is what a Zenoh subscriber receives (FK of the published
setpoints). Waits are generous and nothing is timed tightly: the machine may be loaded."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
import zenoh

from conftest import Stack
from hydroarm import bus
from hydroarm.kinematics.rotations import rotation_angle

RATE_HZ = 200.0
#: The dead-man of these stacks (the default, 0.1 s, is tested in test_servo.py): a loaded
#: CI machine may delay a 50 Hz publisher by tens of ms, which must not brake a speed check.
TIMEOUT_S = 0.5


class Stick:
    """A joystick bridge: its own Zenoh session publishing one rate message at ``hz`` while
    running (a held stick is a stream of messages, not one)."""

    def __init__(self, stack: Stack, kind: str = "twist"):
        self.session = zenoh.open(bus.session_config(listen=[], connect=[stack.endpoint]))
        self.pub = self.session.declare_publisher(bus.key(stack.arm.id, f"command/{kind}"))
        self.msg: dict | bytes = {}
        self.sent = 0
        self.last_sent_ns = 0
        self._run = threading.Event()
        self._thread: threading.Thread | None = None
        time.sleep(0.3)  # the publisher's route to the stream

    def hold(self, msg: dict | bytes, hz: float = 50.0) -> Stick:
        """Publish msg every 1/hz s until ``release``."""
        self.release()
        self.msg = msg
        self._run.set()
        self._thread = threading.Thread(target=self._loop, args=(1.0 / hz,), daemon=True)
        self._thread.start()
        return self

    def _loop(self, period: float) -> None:
        t_next = time.monotonic()
        seq = 0
        while self._run.is_set():
            msg = self.msg
            if isinstance(msg, dict):
                seq += 1
                msg = json.dumps({**msg, "seq": seq, "stamp_ns": time.time_ns()}).encode()
            self.pub.put(msg)
            self.sent += 1
            self.last_sent_ns = time.time_ns()
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))

    def release(self) -> None:
        """Stop publishing (no last message: the dead-man must stop the arm)."""
        self._run.clear()
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None

    def send(self, msg: dict) -> None:
        self.pub.put(json.dumps(msg).encode())

    def close(self) -> None:
        self.release()
        self.pub.undeclare()
        self.session.close()


@pytest.fixture(scope="module", params=["hydm6", "hrm7"])
def stack(request):
    s = Stack(request.param, rate_hz=RATE_HZ, stream_options={"rate_timeout_s": TIMEOUT_S})
    yield s
    s.close()


@pytest.fixture
def stick(stack):
    stack.take_lease()
    assert put_scene(stack, []).status_code == 200
    stack.reset()
    stack.rec.clear()
    st = Stick(stack)
    yield st
    st.close()


def put_scene(stack, zones: list[dict]):
    return stack.http.put("/api/scene", json={"ground_z": 0.0, "zones": zones},
                          headers={"X-Hydroarm-Lease": stack.lease})


def setpoints(stack, since_seq: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    """(seq, joints, actuators, modes) published after since_seq, in order."""
    js, acts = stack.rec.snapshot()
    by_seq = {m["seq"]: m for m in acts}
    rows = sorted((m for m in js if m["seq"] > since_seq and m["seq"] in by_seq),
                  key=lambda m: m["seq"])
    seq = np.array([m["seq"] for m in rows])
    Q = np.array([m["position"] for m in rows]).reshape(-1, stack.arm.dof)
    X = np.array([by_seq[m["seq"]]["position"] for m in rows]).reshape(
        len(rows), len(stack.arm.actuator_names))
    return seq, Q, X, [m["mode"] for m in rows]


def still_for(stack, n: int) -> bool:
    """The last n joint setpoints say: at rest (commanded velocity zero)."""
    js, _ = stack.rec.snapshot()
    return len(js) >= n and max(abs(v) for m in js[-n:] for v in m["velocity"]) < 1e-9


def last_seq(stack) -> int:
    js, _ = stack.rec.snapshot()
    return js[-1]["seq"] if js else 0


def wait_still(stack, timeout: float = 20.0) -> None:
    def still():
        sp = stack.state()["setpoint"]
        return sp["mode"] != "rate" and max(map(abs, sp["actuators"]["velocity"])) < 1e-9
    stack.wait(still, timeout, "the arm to stop")


def inside_limits(stack, Q, X) -> None:
    arm = stack.arm
    lo, hi = arm.actuator_limits.T
    assert np.all(arm.within_limits(Q))
    assert np.all(lo - 1e-9 <= X) and np.all(hi + 1e-9 >= X)
    dt = 1.0 / stack.rate_hz
    assert np.abs(np.diff(Q, axis=0) / dt / arm.max_velocity).max() <= 1 + 1e-6
    assert np.abs(np.diff(Q, 2, axis=0) / dt**2 / arm.max_acceleration).max() <= 1 + 1e-6


def twist(stack, **kw) -> dict:
    return {"schema": 1, "lease": stack.lease, "enable": True, "frame": "base",
            "linear": [0.0, 0.0, 0.0], "angular": [0.0, 0.0, 0.0], **kw}


def test_constant_twist_moves_the_tool_along_it_then_the_dead_man_stops_it(stack, stick):
    arm = stack.arm
    v = np.array([0.03, -0.02, 0.025])
    start = last_seq(stack)
    q0 = stack.dashboard.target_joints()
    T0 = arm.fk(q0)
    stick.hold(twist(stack, linear=v.tolist()))
    time.sleep(2.0)  # (hrm7, elbow held: ~9 cm, short of the fold of its IK in this direction)
    stick.release()
    released_ns = stick.last_sent_ns
    wait_still(stack)
    seq, Q, X, modes = setpoints(stack, start)
    assert len(seq) > 0.5 * 2.0 * RATE_HZ
    inside_limits(stack, Q, X)
    F = arm.fk(Q)
    P = F[:, :3, 3]
    moving = np.flatnonzero(np.linalg.norm(P - T0[:3, 3], axis=1) > 1e-9)
    assert len(moving), "the tool never moved"
    s0 = seq[moving[0]]
    speed = np.linalg.norm(np.diff(P, axis=0), axis=1) / (np.diff(seq) / RATE_HZ)
    ratio = speed / np.linalg.norm(v)
    # accelerated (jerk-limited, the acceleration a share of the actuators' own) within 1 s
    at_speed = np.flatnonzero(np.abs(ratio - 1) < 0.01)
    assert len(at_speed) and seq[at_speed[0]] <= s0 + 1.0 * RATE_HZ, ratio.max()
    # from then until the stick lets go (2 s): straight, at the commanded speed
    window = (seq >= seq[at_speed[0]]) & (seq <= s0 + 1.9 * RATE_HZ)
    assert window.sum() > 0.5 * RATE_HZ
    Pw = P[window]
    d = Pw[-1] - Pw[0]
    angle = np.degrees(np.arccos(min(1.0, d @ v / np.linalg.norm(d) / np.linalg.norm(v))))
    assert angle < 2.0, angle
    # per tick (where the stream skipped ticks under load, or the recorder lost one, the step
    # is not one tick: those are left out)
    one = window[1:] & (np.diff(seq) == 1)
    rw = ratio[one]
    assert one.sum() > 0.5 * RATE_HZ and np.all(np.abs(rw - 1) < 0.05), (rw.min(), rw.max())
    assert rotation_angle(F[:, :3, :3], T0[:3, :3]).max() < 1e-6  # orientation held
    # the dead-man: full speed until the timeout after the last message, then a jerk-limited
    # stop (no jump: the acceleration checks above cover the brake too), at rest soon
    js, _ = stack.rec.snapshot()
    stamp = {m["seq"]: m["stamp_ns"] for m in js}
    after = [i for i, s in enumerate(seq) if stamp[s] > released_ns]
    i_rest = next(i for i in range(len(seq) - 1, 0, -1) if np.abs(Q[i] - Q[i - 1]).max() > 0)
    t_rest = (stamp[seq[i_rest]] - released_ns) * 1e-9
    assert 0.5 * TIMEOUT_S < t_rest < TIMEOUT_S + 3.0, t_rest
    early = [i for i in after if stamp[seq[i]] < released_ns + 0.8 * TIMEOUT_S * 1e9]
    pairs = [i for i in early[1:] if i - 1 in early and seq[i] - seq[i - 1] == 1]
    if pairs:  # still at speed within the timeout (unless the stream lagged)
        sp_early = np.linalg.norm(P[pairs[-1]] - P[pairs[-1] - 1]) * RATE_HZ
        assert sp_early > 0.9 * np.linalg.norm(v)
    assert "rate" in modes
    ev = stack.dashboard.events.recent(50)
    stops = [e for e in ev if e["kind"] == "rate.stop"]
    stack.wait(lambda: any(e["kind"] == "rate.stop" and "dead-man" in e["message"]
                           for e in stack.dashboard.events.recent(50)), 5,
               "the dead-man's stop in the audit trail")
    assert len([e for e in ev if e["kind"] == "rate.start"]) >= 1 and len(stops) <= 3


def test_no_lease_stale_lease_nan_and_enable_false_move_nothing(stack, stick):
    old = stack.lease
    stack.take_lease()  # the old lease is now stale
    rogue = Stick(stack)  # a peer that never had the lease
    try:
        before = stack.state()["stream"]
        start = last_seq(stack)
        cases = [
            (stick, {**twist(stack, linear=[0.05, 0, 0]), "lease": old}),
            (rogue, {**twist(stack, linear=[0.05, 0, 0]), "lease": None}),
            (rogue, {k: v for k, v in twist(stack, linear=[0.05, 0, 0]).items()
                     if k != "lease"}),
            (stick, twist(stack, linear=[0.05, 0, 0], enable=False)),
            (stick, b'{"lease": "' + stack.lease.encode() + b'", "linear": [NaN, 0, 0], '
                                                            b'"enable": true}'),
            (stick, twist(stack, linear=[0.05, 0], angular=[0, 0, 0])),
            (stick, b"not json at all"),
        ]
        for who, msg in cases:
            who.hold(msg)
            time.sleep(0.4)
            who.release()
        time.sleep(0.3)
        seq, Q, _, modes = setpoints(stack, start)
        assert len(seq) > 100
        assert np.abs(Q - Q[0]).max() == 0.0 and "rate" not in modes
        after = stack.state()["stream"]
        assert after["rate_refused"] - before["rate_refused"] >= 5 * 10
        assert after["rate_malformed"] - before["rate_malformed"] >= 3 * 10
        codes = {e["code"] for e in stack.dashboard.events.recent(200)
                 if e["kind"].startswith("rate.") and not e["accepted"]}
        assert {"stale_lease", "no_lease", "bad_input"} <= codes
        # refusals are in the trail, but not one per message
        n_rate = len([e for e in stack.dashboard.events.recent(1000)
                      if e["kind"].startswith("rate.")])
        assert n_rate < 40
    finally:
        rogue.close()


def test_enable_false_and_estop_stop_a_moving_arm(stack, stick):
    arm = stack.arm
    stick.hold(twist(stack, linear=[0.0, 0.03, 0.02]))
    stack.wait(lambda: stack.state()["mode"] == "rate", 10, "rate mode")
    time.sleep(0.5)
    start = last_seq(stack)
    stick.msg = twist(stack, linear=[0.0, 0.03, 0.02], enable=False)  # no gap: the dead-man
    wait_still(stack)                                                  # must not come first
    stick.release()
    seq, Q, X, _ = setpoints(stack, start)
    inside_limits(stack, Q, X)
    assert np.abs(Q[-1] - Q[0]).max() > 0  # it braked, it did not freeze
    assert any(e["kind"] == "rate.stop" and "enable released" in e["message"]
               for e in stack.dashboard.events.recent(50))
    # e-stop: frozen at once, rate commands refused until the reset
    stick.hold(twist(stack, linear=[0.0, -0.03, -0.02]))
    stack.wait(lambda: stack.state()["mode"] == "rate", 10, "rate mode again")
    time.sleep(0.3)
    assert stack.http.post("/api/estop", json={"reason": "test"}).status_code == 200
    stack.wait(lambda: stack.state()["estop"]["active"], 5, "the e-stop")
    time.sleep(0.2)
    start = last_seq(stack)
    time.sleep(0.5)
    seq, Q, _, modes = setpoints(stack, start)
    assert len(seq) > 50 and np.abs(Q - Q[0]).max() == 0.0 and set(modes) == {"estop"}
    stick.release()
    assert any(e["kind"] == "rate.twist" and e["code"] == "estop_latched"
               for e in stack.dashboard.events.recent(100))
    assert arm.within_limits(Q[-1])


def test_rest_rate_is_the_same_command(stack):
    """POST /api/rate/twist at 50 Hz moves the arm like the Zenoh key (same path)."""
    stack.reset()
    start = last_seq(stack)
    q0 = stack.dashboard.target_joints()
    v = [0.0, 0.0, 0.03]
    t_end = time.monotonic() + 1.0
    codes = set()
    while time.monotonic() < t_end:
        r = stack.post("/api/rate/twist", json={"linear": v, "enable": True})
        codes.add(r.status_code)
        time.sleep(0.02)
    r = stack.post("/api/rate/twist", json={"linear": v, "enable": True}, lease=None)
    assert r.status_code == 409 and r.json()["code"] == "no_lease"
    wait_still(stack)
    assert codes == {200}
    _, Q, X, _ = setpoints(stack, start)
    inside_limits(stack, Q, X)
    dp = stack.arm.fk(Q[-1])[:3, 3] - stack.arm.fk(q0)[:3, 3]
    assert dp[2] > 0.01 and np.abs(dp[:2]).max() < 1e-6 * max(1.0, dp[2] * 1e3)
    assert stack.post("/api/rate/wobble", json={}).status_code == 404


def test_driven_into_a_joint_limit_it_stops_inside(stack, stick):
    arm = stack.arm
    start = last_seq(stack)
    w = np.zeros(arm.dof)
    w[0] = 0.5  # the base joint toward its upper limit, far too fast: scaled to the limits
    jr = Stick(stack, "joint_rates")
    try:
        jr.hold({"lease": stack.lease, "enable": True, "velocity": w.tolist()})

        def stopped():
            seq, Q, _, _ = setpoints(stack, start)
            return len(seq) > 20 and np.abs(Q[-1] - Q[-20]).max() == 0.0 and \
                np.abs(Q[-1] - Q[0]).max() > 0.1
        stack.wait(stopped, 60, "the base joint to stop at its limit")
        _, Q, X, _ = setpoints(stack, start)
        inside_limits(stack, Q, X)
        assert stack.state()["mode"] == "rate"  # still commanded: stopped by the limit
        hi = arm.joint_limits[0, 1]
        if np.isfinite(hi):  # stopped at it, not short of it (the generator keeps 1 deg)
            assert hi - 0.05 < Q[-1, 0] <= hi
        assert np.abs(Q[:, 1:] - Q[0, 1:]).max() == 0.0  # the other joints stayed put
    finally:
        jr.close()
    wait_still(stack)


def test_toward_a_stroke_limit_or_singularity_it_slows_and_stops(stack, stick):
    """Straight out (the stretched arm, a stroke at its end): slows, stops, inside."""
    arm = stack.arm
    T0 = arm.fk(stack.dashboard.target_joints())
    out = T0[:3, 3] * np.array([1.0, 1.0, 0.0])
    out = out / np.linalg.norm(out)
    start = last_seq(stack)
    stick.hold(twist(stack, linear=(0.3 * out).tolist()))

    def stopped():
        seq, Q, _, _ = setpoints(stack, start)
        return len(seq) > 40 and still_for(stack, 40) and \
            np.linalg.norm(arm.fk(Q[-1])[:3, 3] - T0[:3, 3]) > 0.01
    stack.wait(stopped, 90, "the arm to stop before the stretched pose")
    time.sleep(0.5)
    _, Q, X, _ = setpoints(stack, start)
    stick.release()
    inside_limits(stack, Q, X)
    st = stack.state()
    assert st["mode"] == "rate" and st["rate"]["limited_by"]
    F = arm.fk(Q)
    assert rotation_angle(F[:, :3, :3], T0[:3, :3]).max() < 1e-6
    assert st["rate"]["scale"] == 0.0 or st["rate"]["limited_by"]
    wait_still(stack)


def test_hrm7_elbow_rate_moves_the_elbow_with_the_tool_held(stack, stick):
    arm = stack.arm
    if not arm.redundant:  # no elbow: refused, nothing moves
        start = last_seq(stack)
        stick.hold(twist(stack, elbow_rate=0.02))
        time.sleep(0.4)
        stick.release()
        assert any(e["code"] == "bad_input" and e["kind"] == "rate.twist"
                   for e in stack.dashboard.events.recent(50))
        _, Q, _, _ = setpoints(stack, start)
        assert np.abs(Q - Q[0]).max() == 0.0
        return
    start = last_seq(stack)
    q0 = stack.dashboard.target_joints()
    T0 = arm.fk(q0)
    stick.hold(twist(stack, elbow_rate=0.02))
    time.sleep(1.0)
    stick.release()
    wait_still(stack)
    _, Q, X, _ = setpoints(stack, start)
    inside_limits(stack, Q, X)
    z = arm.elbow(Q)
    assert z[-1] - z[0] > 0.01
    F = arm.fk(Q)
    assert np.abs(F[:, :3, 3] - T0[:3, 3]).max() < 1e-6
    assert rotation_angle(F[:, :3, :3], T0[:3, :3]).max() < 1e-6


def test_a_twist_toward_a_keep_out_zone_slows_and_stops_outside_it(stack, stick):
    """The safety envelope's speed guard applies to rate motion: straight up at a box above
    the tool, the arm slows and stops with the clearance positive (the zone's margin kept)."""
    arm = stack.arm
    q0 = stack.dashboard.target_joints()
    tool = arm.fk(q0)[:3, 3]
    bottom = tool[2] + 0.15
    zone = {"name": "beam", "box": {"center": [tool[0], tool[1], bottom + 0.15],
                                    "size": [0.6, 0.6, 0.3]}}
    assert put_scene(stack, [zone]).status_code == 200
    start = last_seq(stack)
    stick.hold(twist(stack, linear=[0.0, 0.0, 0.08]))

    def stopped():
        seq, Q, _, _ = setpoints(stack, start)
        return len(seq) > 40 and still_for(stack, 40) and \
            arm.fk(Q[-1])[2, 3] > tool[2] + 0.01
    stack.wait(stopped, 60, "the arm to stop below the beam")
    st = stack.state()
    stick.release()
    _, Q, X, _ = setpoints(stack, start)
    inside_limits(stack, Q, X)
    assert st["mode"] == "rate" and st["rate"]["limited_by"] == "safety envelope"
    assert st["rate"]["guard_scale"] < 1e-3
    c = st["clearance"]
    assert c["body_b"] == "zone 'beam'" and c["distance"] > 0.0, c
    assert c["distance"] >= 0.5 * c["margin"], c  # stopped about at the margin, not in it
    top = arm.fk(Q)[:, 2, 3].max()
    assert top < bottom  # the tool point never entered the box
    wait_still(stack)
    assert put_scene(stack, []).status_code == 200
