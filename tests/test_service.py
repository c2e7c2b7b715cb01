"""The running service: real HTTP to the FastAPI app, a real Zenoh subscriber checking every
setpoint, the simulated controller as a separate Zenoh peer."""

from __future__ import annotations

import time

import jsonschema
import numpy as np
import pytest

from conftest import Stack
from hydroarm import bus


@pytest.fixture(scope="module", params=["hrm7", "hydm6"])
def stack(request):
    s = Stack(request.param, rate_hz=200.0)
    yield s
    s.close()


@pytest.fixture(scope="module")
def stack7():
    """One arm is enough for input validation: the code path is the same for both."""
    s = Stack("hrm7", rate_hz=100.0)
    yield s
    s.close()


def check_stream(arm, joints: list[dict], actuators: list[dict], dt: float,
                 skipped_ticks: int = 0) -> None:
    """Every setpoint: schema-valid, seq in order with no gap the service did not report as
    a skipped tick (a stalled machine), the two keys consistent, in limits, within speed
    limits, no jumps."""
    validator = jsonschema.Draft202012Validator(bus.schema("setpoint"))
    assert joints and actuators
    for m in joints[:50] + actuators[:50] + joints[-50:] + actuators[-50:]:
        validator.validate(m)
    by_seq = {m["seq"]: m for m in actuators}
    seqs = np.array([m["seq"] for m in joints])
    assert np.all(np.diff(seqs) >= 1), "reordered or repeated setpoints"
    gaps = int(np.sum(np.diff(seqs) - 1))
    assert gaps <= skipped_ticks, f"{gaps} setpoints lost, {skipped_ticks} ticks reported skipped"
    assert gaps <= 0.05 * len(seqs)
    common = [m for m in joints if m["seq"] in by_seq]
    assert len(common) >= len(joints) - 3
    Q = np.array([m["position"] for m in common])
    Qd = np.array([m["velocity"] for m in common])
    X = np.array([by_seq[m["seq"]]["position"] for m in common])
    Xd = np.array([by_seq[m["seq"]]["velocity"] for m in common])
    assert all(m["stamp_ns"] == by_seq[m["seq"]]["stamp_ns"] for m in common)
    assert all(m["mode"] == by_seq[m["seq"]]["mode"] for m in common)
    assert np.all(np.isfinite(Q)) and np.all(np.isfinite(X))
    assert np.all(arm.within_limits(Q))
    assert np.all(arm.actuator_limits[:, 0] - 1e-12 <= X)
    assert np.all(arm.actuator_limits[:, 1] + 1e-12 >= X)
    assert np.allclose(arm.actuators(Q), X, atol=1e-9)
    assert np.all(np.abs(Xd) <= arm.actuator_max_speed * (1 + 1e-5))
    assert np.all(np.abs(Qd) <= arm.max_velocity * (1 + 1e-5))
    steps = np.abs(np.diff(X, axis=0)) / np.diff([m["seq"] for m in common])[:, None]
    same_epoch = np.diff([m["epoch"] for m in common]) == 0  # a re-sync may jump, to the arm
    assert np.all(steps[same_epoch] <= arm.actuator_max_speed * dt * (1 + 1e-5) + 1e-12)


def wait_settled(stack: Stack, timeout: float = 30.0) -> dict:
    stack.wait(stack.at_rest, timeout, "the arm to arrive")
    return stack.state()


def test_health_and_robot(stack):
    h = stack.http.get("/healthz").json()
    assert h["status"] == "ok" and h["controller_online"] and h["robot"] == stack.arm.id
    r = stack.http.get("/api/robot").json()
    assert r["dof"] == stack.arm.dof
    assert len(r["actuators"]) == stack.arm.dof
    assert {a["unit"] for a in r["actuators"]} <= {"m", "rad"}
    assert stack.http.get("/openapi.json").status_code == 200


def test_fk_ik_round_trip_over_http(stack):
    arm = stack.arm
    q = arm.home + 0.05
    fk = stack.http.post("/api/fk", json={"joints": q.tolist()}).json()
    assert np.allclose(fk["pose"]["matrix"], arm.fk(q), atol=1e-12)
    assert np.allclose(fk["actuators"], arm.actuators(q), atol=1e-12)
    for form in ({"matrix": fk["pose"]["matrix"]},
                 {"position": fk["pose"]["position"], "quaternion": fk["pose"]["quaternion"]},
                 {"position": fk["pose"]["position"], "zyz": fk["pose"]["zyz"]}):
        body = {"pose": form, "seed": q.tolist()}
        if arm.redundant:
            body["elbow"] = fk["elbow"]
        ik = stack.http.post("/api/ik", json=body).json()
        assert ik["reachable"] and ik["reason"] is None
        assert np.allclose(ik["solutions"][0]["joints"], q, atol=1e-9)
        assert np.allclose(ik["solutions"][0]["actuators"], arm.actuators(q), atol=1e-9)


def test_ik_batch_over_http(stack):
    arm = stack.arm
    rng = np.random.default_rng(40)
    Q = arm.home + rng.uniform(-0.1, 0.1, (500, arm.dof))
    Q = Q[arm.within_limits(Q)]
    T = arm.fk(Q)
    body = {"matrices": T.tolist()}
    if arm.redundant:
        body["elbows"] = arm.elbow(Q).tolist()
    r = stack.http.post("/api/ik/batch", json=body).json()
    assert r["count"] == len(Q) and all(r["reachable"])
    idx = np.array(r["pose_index"])
    J = np.array(r["joints"])
    assert np.allclose(arm.fk(J), T[idx], atol=1e-12)


def test_unreachable_ik_says_why(stack):
    r = stack.http.post("/api/ik", json={"pose": {"position": [9, 9, 9], "zyz": [0, 0, 0]}})
    assert r.status_code == 200
    assert r.json()["reachable"] is False and "out of reach" in r.json()["reason"]


def test_joint_target_streams_valid_setpoints(stack):
    arm = stack.arm
    rng = np.random.default_rng(41)
    q = arm.home + rng.uniform(-0.3, 0.3, arm.dof)
    while not arm.within_limits(q):
        q = arm.home + rng.uniform(-0.3, 0.3, arm.dof)
    stack.rec.clear()
    r = stack.post("/api/target", json={"joints": q.tolist()})
    assert r.status_code == 200 and r.json()["accepted"]
    snap = wait_settled(stack)
    assert np.allclose(snap["setpoint"]["joints"]["position"], r.json()["joints"], atol=1e-9)
    time.sleep(0.1)
    joints, actuators = stack.rec.snapshot()
    check_stream(arm, joints, actuators, 1 / stack.rate_hz,
                 stack.state()["stream"]["skipped_ticks"])
    assert {m["mode"] for m in joints} <= {"track", "hold"}
    # the simulated controller follows
    fb = snap["feedback"]
    assert fb is not None and fb["mode"] == "following"
    stack.wait(lambda: np.allclose(stack.feedback()["joints"]["position"],
                                   r.json()["joints"], atol=0.02), 5, "the sim to follow")
    jsonschema.validate(stack.feedback(), bus.schema("state"))


def test_pose_target_reaches_the_pose(stack):
    arm = stack.arm
    q_now = np.array(stack.state()["target"]["joints"])
    T = arm.fk(q_now)
    T[:3, 3] += [0.03, -0.02, 0.04]
    m = T.tolist()
    r = stack.post("/api/target", json={"pose": {"matrix": m}})
    assert r.status_code == 200, r.text
    snap = wait_settled(stack)
    q_final = np.array(snap["setpoint"]["joints"]["position"])
    assert np.allclose(arm.fk(q_final), T, atol=1e-9)


def test_refused_target_changes_nothing(stack):
    before = stack.state()["target"]["joints"]
    r = stack.post("/api/target", json={"pose": {"position": [5, 5, 5],
                                                 "quaternion": [1, 0, 0, 0]}})
    assert r.status_code == 409
    assert r.json()["accepted"] is False and r.json()["code"] == "out_of_reach"
    assert "out of reach" in r.json()["reason"]
    assert stack.state()["target"]["joints"] == before
    q = np.array(before)
    q[0] = stack.arm.joint_limits[0, 1] + 0.2
    r = stack.post("/api/target", json={"joints": q.tolist()})
    assert r.status_code == 409 and r.json()["code"] == "outside_limits"
    assert stack.state()["target"]["joints"] == before


def test_estop_latches_and_resets(stack):
    arm = stack.arm
    q = np.array(stack.state()["target"]["joints"])
    far = arm.home.copy()
    stack.post("/api/target", json={"joints": (0.5 * (q + far) + 0.1 * (far - q)).tolist()})
    time.sleep(0.1)
    stack.rec.clear()
    r = stack.http.post("/api/estop", json={"reason": "test"})
    assert r.status_code == 200 and r.json()["estop"]["active"]
    time.sleep(0.3)
    joints, _ = stack.rec.snapshot()
    frozen = [m for m in joints if m["mode"] == "estop"]
    assert len(frozen) >= 0.2 * stack.rate_hz
    assert all(m["position"] == frozen[0]["position"] for m in frozen)
    assert all(not any(m["velocity"]) for m in frozen)
    assert any(e["active"] for e in stack.rec.estops)
    # latched: targets refused, still latched after more time
    r = stack.post("/api/target", json={"joints": arm.home.tolist()})
    assert r.status_code == 409 and r.json()["code"] == "estop_latched"
    assert stack.http.get("/api/state").json()["estop"]["active"]
    stack.wait(lambda: stack.feedback()["mode"] == "estop", 2, "the sim to hold")
    # reset releases, the arm holds, and takes targets again
    r = stack.post("/api/estop/reset").json()
    assert r["released"] and not r["estop"]["active"]
    assert stack.post("/api/estop/reset").json()["released"] is False
    stack.wait(lambda: stack.state()["mode"] in ("hold", "track"), 2, "hold after reset")
    assert stack.rec.estops[-1]["active"] is False
    r = stack.post("/api/target", json={"joints": arm.home.tolist()})
    assert r.status_code == 200
    wait_settled(stack)
    joints, actuators = stack.rec.snapshot()
    check_stream(arm, joints, actuators, 1 / stack.rate_hz,
                 stack.state()["stream"]["skipped_ticks"])


def test_controller_loss_and_return(stack):
    arm = stack.arm
    q = arm.home.copy()
    q[0] += 0.3
    stack.post("/api/target", json={"joints": q.tolist()})
    time.sleep(0.2)
    stack.stop_sim()
    stack.wait(lambda: not stack.http.get("/api/state").json()["controller_online"], 3,
               "the service to notice the controller went away")
    stack.wait(lambda: stack.state()["setpoint"]["mode"] == "hold" and max(
        map(abs, stack.state()["setpoint"]["actuators"]["velocity"])) < 1e-9, 5,
        "a full stop")
    r = stack.post("/api/target", json={"joints": arm.home.tolist()})
    assert r.status_code == 409 and r.json()["code"] == "controller_offline"
    stack.start_sim()
    stack.wait(lambda: stack.http.get("/api/state").json()["controller_online"], 5,
               "the controller to come back")
    # bumpless: the command restarts from where the controller is (the new sim starts at home)
    seq = stack.state()["setpoint"]["seq"]
    stack.wait(lambda: stack.state()["setpoint"]["seq"] > seq + 3, 2, "ticks")
    fb = np.array(stack.feedback()["joints"]["position"])
    sp = np.array(stack.state()["setpoint"]["joints"]["position"])
    assert np.abs(sp - fb).max() < 0.02
    assert np.abs(sp - arm.home).max() < 0.05
    assert stack.post("/api/target", json={"joints": arm.home.tolist()}).status_code == 200
    wait_settled(stack)


@pytest.mark.parametrize("body", [
    {"joints": [float("nan")] * 7},
    {"joints": [1.0, 2.0]},
    {"joints": "home"},
    {"pose": {"position": [1, 0, 1], "quaternion": [0, 0, 0, 0]}},
    {"pose": {"position": [1, 0, 1], "quaternion": [2, 0, 0, 0]}},
    {"pose": {"position": [1, 0], "quaternion": [1, 0, 0, 0]}},
    {"pose": {"position": [1, 0, 1]}},
    {"pose": {"position": [1, 0, 1], "quaternion": [1, 0, 0, 0], "zyz": [0, 0, 0]}},
    {"pose": {"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]}},
    {"pose": {"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]}},
    {"pose": {"matrix": [[1, 0, 0, "x"], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}},
    {"pose": {"position": [1, 0, 1], "zyz": [0, 0, 0]}, "elbow": "high"},
    {"pose": {"position": [1, 0, 1], "zyz": [0, 0, 0]}, "joints": [0] * 7},
    {"joints": [0] * 7, "elbow": 0.5},
    {},
    {"joints": [0] * 7, "extra": 1},
])
def test_bad_targets_are_422_with_a_message(stack7, body):
    stack = stack7
    target_before = stack.state()["target"]["joints"]
    r = stack.post("/api/target", json=body) if "nan" not in str(body) else \
        stack.post("/api/target", content=b'{"joints": [NaN, 0, 0, 0, 0, 0, 0]}',
                        headers={"content-type": "application/json"})
    assert r.status_code == 422, (body, r.status_code, r.text)
    detail = r.json()["detail"]
    assert detail and "NaN" not in r.text.replace("NaN or inf", "")
    assert stack.state()["target"]["joints"] == target_before


@pytest.mark.parametrize("path, body", [
    ("/api/fk", {"joints": [0, 0]}),
    ("/api/fk", b'{"joints": [Infinity, 0, 0, 0, 0, 0, 0]}'),
    ("/api/ik", {"pose": {"position": [1, 2, 3], "quaternion": [0.5, 0.5, 0.5]}}),
    ("/api/ik", {"pose": {"position": [1, 2, 3], "zyz": [0, 0, 0]}, "seed": [0]}),
    ("/api/ik/batch", {"positions": [[0, 0, 1]], "quaternions": []}),
    ("/api/ik/batch", {"matrices": [[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 2]]]}),
    ("/api/ik/batch", {"positions": [[0, 0, 1]], "zyz": [[0, 0, 0]], "elbows": [1, 2]}),
    ("/api/estop", {"reason": "x" * 500}),
    ("/api/fk", b"not json"),
])
def test_bad_requests_are_422(stack7, path, body):
    stack = stack7
    if isinstance(body, bytes):
        r = stack.http.post(path, content=body, headers={"content-type": "application/json"})
    else:
        r = stack.http.post(path, json=body)
    assert r.status_code == 422, (path, body, r.status_code, r.text)
    assert not stack.dashboard.estop_active


def test_ik_batch_of_thousands(stack):
    arm = stack.arm
    rng = np.random.default_rng(42)
    lo, hi = arm.joint_limits.T
    Q = rng.uniform(lo, hi, (8000, arm.dof))
    Q = Q[arm.within_limits(Q)][:5000]
    T = arm.fk(Q)
    from hydroarm.kinematics.rotations import matrix_to_quat
    body = {"positions": T[:, :3, 3].tolist(), "quaternions": matrix_to_quat(T[:, :3, :3]).tolist()}
    if arm.redundant:
        body["elbows"] = arm.elbow(Q).tolist()
    r = stack.http.post("/api/ik/batch", json=body)
    assert r.status_code == 200
    assert sum(r.json()["reachable"]) >= 0.97 * len(Q)


def test_elbow_command_holds_the_tool(stack7):
    """POST /api/elbow: the elbow moves along the self-motion manifold, the tool doesn't."""
    stack = stack7
    arm = stack.arm
    stack.post("/api/target", json={"joints": arm.home.tolist()})
    q_held = np.array(wait_settled(stack)["target"]["joints"])  # home, through the margins
    T = arm.fk(q_held)
    z0 = arm.elbow(q_held)
    lo, hi = next(iv for iv in arm.elbow_range(T, include=(z0,)) if iv[0] <= z0 <= iv[1])
    stack.rec.clear()
    r = stack.post("/api/elbow", json={"elbow": lo + 0.2 * (z0 - lo)})
    assert r.status_code == 200, r.text
    wait_settled(stack)
    joints, actuators = stack.rec.snapshot()
    check_stream(arm, joints, actuators, 1 / stack.rate_hz,
                 stack.state()["stream"]["skipped_ticks"])
    Q = np.array([m["position"] for m in joints])
    assert np.ptp(arm.elbow(Q)) > 0.5 * (z0 - lo) * 0.8
    # Every setpoint solves the held pose exactly; the arm at rest before the move sits within
    # ruckig's 1e-9 (actuator units) of its target, hence 1e-8 rather than 1e-15.
    assert np.abs(arm.fk(Q) - T).max() < 1e-8
    # an elbow height the pose can't have with the tool held is refused
    r = stack.post("/api/elbow", json={"elbow": hi + 0.3})
    assert r.status_code == 409 and r.json()["code"] == "elbow_unreachable"
    # hydm6 has no elbow: a pose target that names one is refused (422 at the door)
