"""What an integrator broke in an afternoon (issue "Field faults"), each made a test through the
real parts: the stream process, the simulator process, Zenoh, HTTP."""

from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh

from conftest import Stack
from hydroarm import bus

DT = 0.01  # 100 Hz stacks


def _steps_ok(arm, joints: list[dict], factor: float = 1.0001) -> np.ndarray:
    """Per-tick joint steps as multiples of what the speed limit allows (<= 1 is fine)."""
    Q = np.array([m["position"] for m in joints])
    seq = np.array([m["seq"] for m in joints])
    steps = np.abs(np.diff(Q, axis=0)) / (np.diff(seq)[:, None] * DT)
    return np.max(steps / (arm.max_velocity * factor), axis=1)


# -- 1: a controller restarted within a second is synced to the new one's state ---------------
def test_a_controller_restarted_fast_is_resynced_from_its_own_first_state():
    stack = Stack("hrm7", rate_hz=100.0)
    try:
        arm = stack.arm
        q = arm.home.copy()
        q[0] = 0.73
        assert stack.post("/api/target", json={"joints": q.tolist()}).status_code == 200
        stack.wait(lambda: stack.feedback()["joints"]["position"][0] > 0.3, 10, "moving")
        old = stack.feedback()["source"]
        stack.kill_sim()  # kill -9 mid-move
        time.sleep(0.3)
        stack.rec.clear()
        stack.start_sim()  # a new controller, at home
        stack.wait(lambda: stack.dashboard.controller_online, 10, "the new controller online")
        new = stack.feedback()
        assert new["source"] != old
        time.sleep(1.0)
        joints, _ = stack.rec.snapshot()
        states = [m for m in stack.rec.states if m["source"] == new["source"]]
        # the command starts again from where the NEW controller is (home), never from where
        # the dead one was (~0.5 rad): one re-sync jump at most, onto the new state
        after = [m for m in joints if m["position"][0] < 0.1]
        assert after, "no setpoint near the new controller's position"
        first = after[0]
        state_then = min(states, key=lambda m: abs(m["stamp_ns"] - first["stamp_ns"]))
        assert np.abs(np.subtract(first["position"], state_then["joints"]["position"])).max() \
            < 0.01
        i = joints.index(first)
        assert np.all(_steps_ok(arm, joints[i:]) <= 1.0)  # then smooth
        assert all(abs(m["position"][0] - arm.home[0]) < 0.02 for m in joints[i:])
        # and the new controller never ran: it was not commanded away from where it stood
        v = np.array([m["joints"]["velocity"] for m in states])
        assert np.abs(v).max(axis=0)[0] < 0.1 * arm.max_velocity[0]
    finally:
        stack.close()


# -- 2: one batch can't take the machine down ---------------------------------------------------
def test_a_huge_batch_is_refused_or_solved_without_stalling_the_stream():
    stack = Stack("hrm7", rate_hz=100.0, take_lease=False)
    try:
        arm = stack.arm
        before = stack.state()["stream"]
        rng = np.random.default_rng(7)
        lo, hi = arm.joint_limits.T
        Q = rng.uniform(lo, hi, (60000, arm.dof))
        Q = Q[arm.within_limits(Q)][:20000]
        body = {"matrices": arm.fk(Q).round(12).tolist()}
        r = stack.http.post("/api/ik/batch", json=body, timeout=120)
        assert r.status_code in (200, 413), r.text
        if r.status_code == 200:
            assert r.json()["count"] == len(Q) and sum(r.json()["reachable"]) > 0.9 * len(Q)
        else:
            assert "send at most" in r.json()["detail"]
        after = stack.state()["stream"]
        # the issue saw 432 skipped ticks and the controller's watchdog trip; a few late ticks
        # are the shared CI machine's (benchmarks/batch.py measures it)
        ticks = after["ticks"] - before["ticks"]
        assert after["skipped_ticks"] == before["skipped_ticks"]
        assert after["late_ticks"] - before["late_ticks"] <= max(2, 0.02 * ticks), (after, ticks)
        assert stack.dashboard.controller_online
        # too big a body is refused before it is read
        big = b'{"matrices": [' + b"[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]," * 1_700_000
        r = stack.http.post("/api/ik/batch", content=big + b"[[1,0,0,0]]]}",
                            headers={"content-type": "application/json"}, timeout=60)
        assert r.status_code == 413
    finally:
        stack.close()


@pytest.mark.parametrize("robot", ["hrm7", "hydm6"])
def test_batch_answers_that_do_not_confuse(robot):
    stack = Stack(robot, rate_hz=50.0, sim=False, take_lease=False)
    try:
        r = stack.http.post("/api/ik/batch", json={"matrices": []})
        assert r.status_code == 422 and "no poses" in r.text and "zero-size" not in r.text
        good, bad = [1, 0, 0, 0], [2, 0, 0, 0]
        r = stack.http.post("/api/ik/batch", json={"positions": [[1, 0, 1]] * 3,
                                                   "quaternions": [good, bad, good]})
        assert r.status_code == 422 and "at index 1" in r.text and "norm 2" in r.text
        eye = np.eye(4).tolist()
        tilted = np.eye(4)
        tilted[3, 0] = 1
        r = stack.http.post("/api/ik/batch", json={"matrices": [eye, eye, tilted.tolist()]})
        assert r.status_code == 422 and "at index 2" in r.text
        if robot == "hydm6":  # an arm without an elbow refuses one instead of ignoring it
            pose = {"position": [1, 0, 1], "quaternion": good}
            for path, body in (("/api/ik", {"pose": pose, "elbow": 0.8}),
                               ("/api/ik/batch", {"matrices": [eye], "elbows": [0.8]}),
                               ("/api/target", {"pose": pose, "elbow": 0.8}),
                               ("/api/elbow", {"elbow": 0.8})):
                r = stack.http.post(path, json=body)
                assert r.status_code == 422 and "no elbow" in r.text, (path, r.text)
    finally:
        stack.close()


# -- 4: two dashboards for one robot don't fight --------------------------------------------------
def test_a_second_dashboard_stands_by_until_the_first_is_gone():
    from hydroarm.sim import SimProcess
    from hydroarm.stream.protocol import stream_zenoh_config

    first = Stack("hrm7", rate_hz=100.0, sim=False)
    sim = SimProcess("hrm7", stream_zenoh_config(str(first.config)), log_level="WARNING").start()
    second = None
    try:
        first.wait(lambda: first.dashboard.controller_online, 10, "the controller")
        first.take_lease()
        second = Stack("hrm7", rate_hz=100.0, sim=False, connect=[first.endpoint],
                       take_lease=False)
        second.wait(lambda: second.state()["standby"], 5, "the second to stand by")
        assert second.state()["active_dashboard"] == first.dashboard.name
        q = first.arm.home.copy()
        q[0] += 0.3
        second.take_lease()
        r = second.post("/api/target", json={"joints": q.tolist()})
        assert r.status_code == 409 and r.json()["code"] == "standby"
        first.rec.clear()
        time.sleep(1.0)
        sources = {m.get("source") for m in first.rec.joints}
        assert sources == {first.dashboard.name}, sources  # one stream on the network
        assert first.rec.states[-1]["following"] == first.dashboard.name
        # the latch is one shared state: the first's reset releases both, nothing flaps back
        first.http.post("/api/estop", json={"reason": "both"})
        second.wait(lambda: second.dashboard.estop_active, 3, "the second to mirror the latch")
        assert first.post("/api/estop/reset").status_code == 200
        second.wait(lambda: not second.dashboard.estop_active, 3, "the second to release")
        first.rec.clear()
        time.sleep(2.5)
        assert not any(e["active"] for e in first.rec.estops)
        assert all(m["mode"] != "estop" for m in first.rec.states[-20:])
        # the first goes away: the second takes over, and the controller follows it
        first.close()
        first = None
        second.wait(lambda: not second.state()["standby"], 5, "the second to take over")
        second.wait(lambda: second.rec.states and second.rec.states[-1]["following"]
                    == second.dashboard.name, 5, "the controller to follow the second")
        second.wait(lambda: second.dashboard.controller_online, 5, "online for the second")
        r = second.post("/api/target", json={"joints": q.tolist()})
        assert r.status_code == 200, r.text
    finally:
        if second is not None:
            second.close()
        if first is not None:
            first.close()
        sim.stop()


def test_the_controller_ignores_setpoints_from_another_source():
    stack = Stack("hrm7", rate_hz=100.0)
    s = zenoh.open(bus.session_config(listen=[], connect=[stack.endpoint]))
    try:
        arm = stack.arm
        pub = s.declare_publisher(bus.key("hrm7", "setpoint/actuators"))
        far = arm.actuators(arm.home + np.array([0.4, 0, 0, 0, 0, 0, 0]))
        time.sleep(0.3)
        for seq in range(100):  # a rogue stream, 1 s at 100 Hz
            pub.put(bus.encode_setpoint(
                robot="hrm7", seq=seq, stamp_ns=time.time_ns(), kind="actuators", mode="track",
                names=arm.actuator_names, position=far, velocity=np.zeros(len(far)),
                units=["m"] * len(far), source="rogue"))
            time.sleep(0.01)
        st = stack.rec.states[-1]
        assert st["following"] == stack.dashboard.name
        assert abs(st["joints"]["position"][0] - arm.home[0]) < 0.01
    finally:
        s.close()
        stack.close()


# -- 9: a controller for another robot is named when ours is missing -----------------------------
def test_a_controller_for_another_robot_is_named():
    stack = Stack("hrm7", rate_hz=50.0, sim=False, take_lease=False)
    other = None
    try:
        from hydroarm.sim import SimProcess
        from hydroarm.stream.protocol import stream_zenoh_config

        other = SimProcess("hydm6", stream_zenoh_config(str(stack.config)),
                           log_level="WARNING").start()
        stack.wait(lambda: stack.state().get("other_controllers") == ["hydm6"], 10,
                   "the other robot's controller to be seen")
        assert stack.state()["controller_online"] is False
    finally:
        if other is not None:
            other.stop()
        stack.close()


# -- 5: continuous joints are declared, published unbounded, shown within a turn ---------------
def test_a_continuous_joint_is_declared_and_published_unbounded():
    stack = Stack("hydm6", rate_hz=100.0, console=True)
    try:
        arm = stack.arm
        j = int(np.flatnonzero(arm.continuous)[0])  # the wrist roll (worm motor, 40:1)
        robot = stack.http.get("/api/robot").json()
        assert robot["continuous"][j] is True and robot["joint_limits"][j] is None
        assert "unbounded" in robot["continuous_convention"]
        act = next(a for a in robot["actuators"] if a["joint"] == j)
        assert act["continuous"] is True and act["limits"] is None
        # spin it: targets 2 rad ahead, again and again, for more than a turn
        for _ in range(5):
            q = np.array(stack.state()["target"]["joints"])
            q[j] += 2.0
            assert stack.post("/api/target", json={"joints": q.tolist()}).status_code == 200
            stack.wait(stack.at_rest, 20, "the roll to arrive")
        sp = stack.rec.joints[-1]
        assert sp["continuous"][j] is True and not any(sp["continuous"][:j])
        assert sp["position"][j] > 2 * np.pi + 1.0  # unbounded: it counts turns
        stack.wait(lambda: abs(stack.rec.states[-1]["joints"]["position"][j]
                               - sp["position"][j]) < 0.02, 5, "the sim to follow, multi-turn")
        # the console's slider shows the angle within a turn
        wrapped = np.degrees(np.pi - (np.pi - sp["position"][j]) % (2 * np.pi))
        slider = stack.console.controls.jogs[j]
        stack.wait(lambda: abs(slider.value - wrapped) < 0.06, 5, "the slider to show it")
        assert -180 <= slider.value <= 180
    finally:
        stack.close()


# -- 3: an elbow target inside the reported interval is flown to the end ------------------------
def test_elbow_targets_next_to_the_ends_are_flown_and_outside_refused():
    stack = Stack("hrm7", rate_hz=100.0)
    try:
        arm = stack.arm
        snap = stack.state()
        lo, hi = snap["target"]["elbow_reachable"]  # reported, the generator's margins in
        q_held = np.array(snap["target"]["joints"])
        T = arm.fk(q_held)
        for z, tol in ((hi - 1e-3, "1 mm"), (lo + 1e-4, "0.1 mm")):
            stack.rec.clear()
            r = stack.post("/api/elbow", json={"elbow": z})
            assert r.status_code == 200, (tol, r.text)
            stack.wait(stack.at_rest, 30, f"the elbow {tol} inside an end")
            joints, _ = stack.rec.snapshot()
            Q = np.array([m["position"] for m in joints])
            assert abs(arm.elbow(Q[-1]) - z) < 1e-6, tol  # flown to the end, not stopped short
            assert np.abs(arm.fk(Q) - T).max() < 1e-8  # the tool held all the way
            V = np.array([m["velocity"] for m in joints])
            acc = np.abs(np.diff(V, axis=0)) / DT
            assert np.all(acc <= 1.05 * arm.max_acceleration), tol  # no velocity step
            assert np.all(np.abs(V) <= arm.max_velocity * (1 + 1e-5))
            assert stack.state()["stream"]["elbow_aborts"] == 0
        r = stack.post("/api/elbow", json={"elbow": hi + 1e-3})
        assert r.status_code == 409 and r.json()["code"] == "elbow_unreachable"
        assert f"{hi:.4f}" in r.json()["reason"]
    finally:
        stack.close()
