"""``serve --ros2``: the running dashboard as a ROS 2 node, checked by ROS-free peers.

The peers here are written from rmw_zenoh's ``docs/design.md`` (keys, CDR, the 33-byte
attachment, liveliness tokens by hand; the CDR and attachment readers/writers come from the
test file ``test_ros2_wire.py``, not from ``hydroarm.bus.ros2``). Everything is real: the
dashboard's stream process with its own Zenoh session, REST over HTTP, Zenoh on loopback. The
ROS "controller" is a test session that declares the node and publisher tokens rmw_zenoh
would and publishes ``/joint_states`` samples with attachments.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import urllib.parse
import xml.etree.ElementTree as ET
from pathlib import Path

import httpx
import numpy as np
import pytest
import xxhash
import yourdfpy
import zenoh
import zenoh.ext as zext

from conftest import TOKEN, Recorder, Stack, free_port, random_configs
from hydroarm import bus, load_robot
from hydroarm.urdf import urdf_xml
from test_ros2_wire import (
    BOOL_DDS,
    BOOL_HASH,
    CDR_LE,
    DOC_STRING_HASH,
    F64ARRAY_DDS,
    F64ARRAY_HASH,
    JOINT_STATE_DDS,
    JOINT_STATE_HASH,
    CdrReader,
    Graph,
    RawSubscriber,
    read_attachment,
    read_joint_state,
    split_token,
    write_attachment,
    write_joint_state,
)

DOMAIN = 5
ROBOT = "hrm7"
FORWARD = "/forward_position_controller/commands"
STRING_DDS = "std_msgs::msg::dds_::String_"
TIMEOUT_S = 1.0  # the controller timeout of the stack under test


def data_key(topic: str, dds: str, type_hash: str, domain: int = DOMAIN) -> str:
    """``<domain>/<topic without leading />/<DDS type name>/<type hash>`` (design.md)."""
    return f"{domain}/{topic.strip('/')}/{dds}/{type_hash}"


def publisher_token(zid: str, node_id: int, entity_id: int, namespace: str, node: str,
                    topic: str, dds: str, type_hash: str, qos: str = "::,10:,:,:,,",
                    domain: int = DOMAIN) -> str:
    """An MP liveliness key as design.md spells it; names mangled (``/`` -> ``%``)."""
    m = namespace.replace("/", "%")
    return (f"@ros2_lv/{domain}/{zid}/{node_id}/{entity_id}/MP/%/{m}/{node}/"
            f"{topic.replace('/', '%')}/{dds}/{type_hash}/{qos}")


def gid_of(token: str) -> bytes:
    """rmw_zenoh's GID of an entity: XXH3-128 of its liveliness key, low then high 64 bits."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


def peer_session(endpoint: str, timestamps: bool = False) -> zenoh.Session:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    if timestamps:  # as rmw_zenoh's session config (transient local)
        cfg.insert_json5("timestamping/enabled", "true")
    return zenoh.open(cfg)


class RosController:
    """A ROS 2 node ``/fake/controller`` publishing ``/joint_states`` as rmw_zenoh does: its
    node (NN) and publisher (MP) tokens, CDR samples with the attachment, at ``rate_hz``.

    ``position`` is what it measures: an array, or a callable returning one (a controller
    that follows the setpoints)."""

    def __init__(self, endpoint: str, names, position, rate_hz: float = 100.0):
        self.session = peer_session(endpoint)
        zid = str(self.session.info.zid())
        self.node_key = f"@ros2_lv/{DOMAIN}/{zid}/0/0/NN/%/%fake/controller"
        self.token_key = publisher_token(zid, 0, 1, "/fake", "controller", "/joint_states",
                                         JOINT_STATE_DDS, JOINT_STATE_HASH)
        self.gid = gid_of(self.token_key)
        self.names = list(names)
        self.position = position
        self.publishing = threading.Event()
        self.sent = 0
        self._tokens: list = []
        self._pub = self.session.declare_publisher(
            data_key("/joint_states", JOINT_STATE_DDS, JOINT_STATE_HASH))
        self._stop = threading.Event()
        self._period = 1.0 / rate_hz
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def declare_tokens(self) -> None:
        lv = self.session.liveliness()
        self._tokens = [lv.declare_token(self.node_key), lv.declare_token(self.token_key)]

    def drop_tokens(self) -> None:
        for t in self._tokens:
            t.undeclare()
        self._tokens = []

    def _run(self) -> None:
        seq = 0
        while not self._stop.wait(self._period):
            if not self.publishing.is_set():
                continue
            q = self.position() if callable(self.position) else self.position
            if q is None:
                continue
            seq += 1
            stamp = time.time_ns()
            sec, nsec = divmod(stamp, 1_000_000_000)
            payload = write_joint_state(sec, nsec, self.names, list(map(float, q)),
                                        [0.0] * len(self.names))
            try:
                self._pub.put(payload, attachment=write_attachment(seq, stamp, self.gid))
                self.sent += 1
            except zenoh.ZError:
                return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.drop_tokens()
        self.session.close()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("ros2-cache")


@pytest.fixture(scope="module")
def stack(cache_dir):
    s = Stack(ROBOT, rate_hz=200.0, sim=False, controller_timeout_s=TIMEOUT_S,
              stream_options={"ros2": True, "ros2_domain_id": DOMAIN,
                              "ros2_forward_topic": FORWARD, "ros2_cache_dir": str(cache_dir)})
    yield s
    s.close()


@pytest.fixture
def peer(stack):
    sessions = []

    def open_peer(timestamps: bool = False) -> zenoh.Session:
        sessions.append(peer_session(stack.endpoint, timestamps))
        return sessions[-1]

    yield open_peer
    for s in sessions:
        s.close()


@pytest.fixture
def controller(stack):
    """A ROS controller that measures what the stream commands (the last JSON setpoint)."""
    made = []

    def make(position=None) -> RosController:
        def follow():
            joints, _ = stack.rec.snapshot()
            return joints[-1]["position"] if joints else stack.arm.home
        c = RosController(stack.endpoint, stack.arm.joint_names,
                          follow if position is None else position)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()
    stack.wait(lambda: not stack.dashboard.controller_online, 5, "the controller gone")


def api_state(stack) -> dict:
    r = stack.http.get("/api/state")
    assert r.status_code == 200
    return r.json()


def online(stack) -> bool:
    return bool(api_state(stack)["controller_online"])


def ros2_stats(stack) -> dict:
    return stack.state()["stream"].get("ros2") or {}


def bring_online(stack, controller, position=None) -> RosController:
    c = controller(position)
    c.declare_tokens()
    c.publishing.set()
    stack.wait(lambda: online(stack), 10, "the ROS controller online")
    return c


# -- the setpoints -------------------------------------------------------------------------------
def test_joint_setpoints_equal_the_json_setpoints_of_the_same_tick(stack, peer, controller):
    arm = stack.arm
    session = peer()
    graph = Graph(session, DOMAIN)
    joints = RawSubscriber(session, data_key(f"/hydroarm/{ROBOT}/joint_setpoints",
                                             JOINT_STATE_DDS, JOINT_STATE_HASH))
    actuators = RawSubscriber(session, data_key(f"/hydroarm/{ROBOT}/actuator_setpoints",
                                                JOINT_STATE_DDS, JOINT_STATE_HASH))
    forward = RawSubscriber(session, data_key(FORWARD, F64ARRAY_DDS, F64ARRAY_HASH))
    bring_online(stack, controller)
    stack.take_lease()
    stack.wait(lambda: joints.get() and actuators.get() and forward.get(), 10, "ROS setpoints")
    joints.clear()
    actuators.clear()
    forward.clear()
    stack.rec.clear()
    q = random_configs(arm, 1, seed=11)[0]
    assert stack.post("/api/target", json={"joints": q.tolist()}).status_code == 200
    time.sleep(1.0)
    json_j, json_a = stack.rec.snapshot()
    ros_j, ros_a, ros_f = joints.get(), actuators.get(), forward.get()
    assert len(json_j) > 100
    by_stamp = {m["stamp_ns"]: m for m in json_j}
    by_stamp_a = {m["stamp_ns"]: m for m in json_a}
    matched, moving, seqs = 0, 0, []
    for _, payload, att in ros_j:
        seq, ts, gid_len, _ = read_attachment(att)
        msg = read_joint_state(payload)
        stamp = msg["sec"] * 1_000_000_000 + msg["nanosec"]
        assert ts == stamp and gid_len == 16  # the attachment's source timestamp: the tick's
        assert msg["name"] == list(arm.joint_names) and msg["effort"] == []
        seqs.append(seq)
        if stamp in by_stamp:
            js = by_stamp[stamp]
            assert msg["position"] == js["position"] and msg["velocity"] == js["velocity"]
            matched += 1
            moving += any(v != 0.0 for v in js["velocity"])
    assert matched >= 0.9 * len(json_j), (matched, len(json_j))
    assert moving > 50  # the arm moved: these are not all the same resting sample
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    matched_a = 0
    for _, payload, _ in ros_a:
        msg = read_joint_state(payload)
        stamp = msg["sec"] * 1_000_000_000 + msg["nanosec"]
        assert msg["name"] == list(arm.actuator_names)
        if stamp in by_stamp_a:
            assert msg["position"] == by_stamp_a[stamp]["position"]
            assert msg["velocity"] == by_stamp_a[stamp]["velocity"]
            matched_a += 1
    assert matched_a >= 0.9 * len(json_a)
    # the forward command: Float64MultiArray of the commanded joints, in URDF joint order
    urdf_order = [j.get("name") for j in ET.fromstring(urdf_xml(arm)).iter("joint")
                  if j.get("type") != "fixed"]
    assert urdf_order == list(arm.joint_names)
    matched_f = 0
    for _, payload, att in ros_f:
        r = CdrReader(payload)
        assert r.u32() == 0 and r.u32() == 0  # layout: no dims, data_offset 0
        data = r.f64_seq()
        assert r.done()
        _, ts, _, _ = read_attachment(att)
        if ts in by_stamp:
            assert data == by_stamp[ts]["position"]
            matched_f += 1
    assert matched_f >= 0.9 * len(json_j)
    # the ROS graph sees the node and its publishers
    nodes = {(f["namespace"], f["node"]) for f in map(split_token, graph.alive())
             if f["kind"] == "NN"}
    assert ("%hydroarm%hrm7", "dashboard") in nodes
    topics = {f["topic"] for f in map(split_token, graph.alive())
              if f["kind"] == "MP" and f["node"] == "dashboard"}
    assert {"%hydroarm%hrm7%joint_setpoints", "%hydroarm%hrm7%actuator_setpoints",
            "%robot_description", "%hydroarm%hrm7%estop",
            FORWARD.replace("/", "%")} <= topics
    subs = {f["topic"] for f in map(split_token, graph.alive())
            if f["kind"] == "MS" and f["node"] == "dashboard"}
    assert {"%joint_states", "%hydroarm%hrm7%estop"} <= subs
    # the stream says what the ROS side costs it per tick (benchmarks/ros2_stream.py)
    cost = stack.state()["stream"]["ros2"]
    assert cost["ticks"] >= 100 and 0 < cost["publish_us"]["p50"] < cost["publish_us"]["max"]


# -- the robot description ------------------------------------------------------------------------
def _file_path(uri: str) -> str:
    parsed = urllib.parse.urlparse(uri)
    assert parsed.scheme == "file", uri
    return urllib.parse.unquote(parsed.path)


def test_robot_description_reaches_a_late_joiner_and_loads(stack, peer, cache_dir):
    arm = stack.arm
    late = peer(timestamps=True)
    got = []
    sub = zext.declare_advanced_subscriber(
        late, data_key("/robot_description", STRING_DDS, DOC_STRING_HASH),
        lambda s: got.append((s.payload.to_bytes(), s.attachment.to_bytes())),
        history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        subscriber_detection=True)
    stack.wait(lambda: got, 10, "the cached robot description")
    payload, att = got[0]
    r = CdrReader(payload)
    text = r.string()
    assert r.done()
    seq, _, _, _ = read_attachment(att)
    assert seq == 1  # published once, at start, and cached for late joiners
    root = ET.fromstring(text)
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert meshes and all(m.startswith("file://") for m in meshes)
    mesh_dir = Path(_file_path(meshes[0])).parent.parent  # <folder>/meshes/<robot>/x.stl
    assert cache_dir in mesh_dir.parents  # written into the cache folder it was given
    assert text == urdf_xml(arm, mesh_dir.as_uri() + "/")
    assert (mesh_dir.parent / f"{arm.id}.urdf").read_text() == text
    robot = yourdfpy.URDF.load(str(mesh_dir.parent / f"{arm.id}.urdf"), load_meshes=True,
                               filename_handler=lambda fname: _file_path(fname))
    assert robot.actuated_joint_names == list(arm.joint_names)
    assert len(robot.scene.geometry) >= len(meshes)  # every mesh file was found and read
    for q in random_configs(arm, 5, seed=2):
        robot.update_cfg(dict(zip(arm.joint_names, q, strict=True)))
        assert np.allclose(robot.get_transform("tool0", "base_link"), arm.fk(q), atol=1e-9)
    sub.undeclare()


def test_rest_serves_the_urdf(stack):
    r = stack.http.get("/api/robot/urdf")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/xml")
    assert r.text == urdf_xml(stack.arm)
    prefix = "package://hrm7_description/meshes/"
    r = stack.http.get("/api/robot/urdf", params={"mesh_uri_prefix": prefix})
    assert r.text == urdf_xml(stack.arm, prefix)
    no_token = httpx.get(f"{stack.url}/api/robot/urdf", trust_env=False)
    assert no_token.status_code == 401


# -- /joint_states as the controller ------------------------------------------------------------
def test_joint_states_drive_the_ghost_and_the_controller_link(stack, controller):
    arm = stack.arm
    q1, q2, q3 = random_configs(arm, 3, seed=5)
    assert not online(stack)
    c = controller(q1)
    c.publishing.set()  # samples but no publisher token: not a controller (yet)
    stack.wait(lambda: ros2_stats(stack).get("joint_states_ignored", 0) > 20, 5,
               "samples to arrive")
    assert not online(stack) and api_state(stack)["feedback"] is None
    c.declare_tokens()  # now it is there, as a ROS node's publisher would be
    stack.wait(lambda: online(stack), 5, "online from the token and the samples")
    st = api_state(stack)
    fb = st["feedback"]
    assert fb["joints"]["names"] == list(arm.joint_names)
    assert fb["joints"]["position"] == q1.tolist()  # the ghost: measured, exactly
    assert np.allclose(fb["actuators"]["position"], arm.actuators(q1), atol=1e-12)
    assert fb["source"] == "ros2 /fake/controller"
    # bumpless: the command starts where the arm is (from the next tick after going online)
    stack.wait(lambda: np.allclose(api_state(stack)["setpoint"]["joints"]["position"], q1,
                                   atol=1e-9), 2, "the command re-synced to q1")
    c.position = q2  # the arm moves on its own: the ghost follows, the command stays
    stack.wait(lambda: api_state(stack)["feedback"]["joints"]["position"] == q2.tolist(), 5,
               "the ghost at q2")
    assert np.allclose(api_state(stack)["setpoint"]["joints"]["position"], q1, atol=1e-9)
    c.publishing.clear()  # the controller goes quiet: offline after the timeout
    t0 = time.monotonic()
    stack.wait(lambda: not online(stack), 5, "offline when the samples stop")
    assert time.monotonic() - t0 < TIMEOUT_S + 1.0
    events = stack.http.get("/api/events", params={"kind": "controller"}).json()["events"]
    assert "no state" in events[0]["message"]
    c.position = q3
    c.publishing.set()  # back, somewhere else: online again, re-synced from q3
    stack.wait(lambda: online(stack), 5, "online again")
    stack.wait(lambda: np.allclose(api_state(stack)["setpoint"]["joints"]["position"], q3,
                                   atol=1e-9), 2, "the command re-synced to q3")
    c.drop_tokens()  # its token goes (samples keep coming): offline at once, feedback dropped
    stack.wait(lambda: not online(stack), 2, "offline when the token goes")
    time.sleep(2 * TIMEOUT_S)
    st = api_state(stack)
    assert not st["controller_online"] and st["feedback"] is None
    assert c.publishing.is_set()
    c.declare_tokens()
    stack.wait(lambda: online(stack), 5, "online with the token back")


def test_a_hydroarm_controller_wins_over_joint_states(stack, controller):
    arm = stack.arm
    q_ros = random_configs(arm, 1, seed=8)[0]
    bring_online(stack, controller, q_ros)
    assert api_state(stack)["feedback"]["source"] == "ros2 /fake/controller"
    t_ns = time.time_ns()
    stack.start_sim()  # a hydroarm `state` controller appears: it takes over
    try:
        stack.wait(lambda: str((api_state(stack)["feedback"] or {}).get("source")).startswith(
            "sim-"), 10,
                   "the sim in charge")
        assert online(stack)
        ignored = ros2_stats(stack).get("joint_states_ignored", 0)
        for _ in range(20):  # /joint_states keep coming and are ignored
            fb = api_state(stack)["feedback"]
            assert fb is not None and fb["source"].startswith("sim-")  # the sim's instance id
            time.sleep(0.05)
        stack.wait(lambda: ros2_stats(stack).get("joint_states_ignored", 0) > ignored + 50, 5,
                   "ROS samples counted as ignored")
        events = stack.http.get("/api/events", params={"kind": "controller"}).json()["events"]
        after = [e for e in reversed(events) if e["stamp_ns"] > t_ns]
        i = next(i for i, e in enumerate(after) if "liveliness token" in e["message"])
        assert after[i]["code"] == "controller_offline"  # like a controller restart:
        assert after[i + 1]["code"] == "ok"  # offline (the ROS one's presence), then online
    finally:
        stack.stop_sim()
    # the sim's token goes: the ROS controller is the one again, re-synced from it
    stack.wait(lambda: (api_state(stack)["feedback"] or {}).get("source")
               == "ros2 /fake/controller" and online(stack), 10, "ROS in charge again")
    stack.wait(lambda: np.allclose(api_state(stack)["setpoint"]["joints"]["position"], q_ros,
                                   atol=1e-9), 2, "the command re-synced to the ROS state")
    # while ROS is in charge, a hydroarm `state` without its controller token is not mixed in
    rogue = peer_session(stack.endpoint)
    try:
        pub = rogue.declare_publisher(bus.key(ROBOT, "state"))
        q_rogue = arm.home.tolist()
        for i in range(30):
            pub.put(bus.encode_state(
                robot=ROBOT, seq=i, stamp_ns=time.time_ns(), mode="following", source="rogue",
                joint_names=arm.joint_names, joints=arm.home, joint_velocity=np.zeros(arm.dof),
                actuator_names=arm.actuator_names, actuators=arm.actuators(arm.home),
                actuator_velocity=np.zeros(arm.dof), setpoint_seq=None))
            fb = api_state(stack)["feedback"]
            assert fb["source"] == "ros2 /fake/controller" and fb["joints"]["position"] != q_rogue
            time.sleep(0.02)
    finally:
        rogue.close()


# -- the e-stop ------------------------------------------------------------------------------------
def test_estop_true_from_ros_latches_and_false_does_not_release(stack, peer, controller):
    bring_online(stack, controller)
    stack.take_lease()
    if stack.state()["estop"]["active"]:
        assert stack.post("/api/estop/reset").status_code == 200
    session = peer(timestamps=True)
    key = data_key(f"/hydroarm/{ROBOT}/estop", BOOL_DDS, BOOL_HASH)
    heard = RawSubscriber(session, key)
    zid = str(session.info.zid())
    token = publisher_token(zid, 0, 1, "/safety", "estop_button", f"/hydroarm/{ROBOT}/estop",
                            BOOL_DDS, BOOL_HASH)
    lv = session.liveliness()
    tokens = [lv.declare_token(f"@ros2_lv/{DOMAIN}/{zid}/0/0/NN/%/%safety/estop_button"),
              lv.declare_token(token)]
    gid = gid_of(token)
    raw = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    seq = iter(range(1, 10_000))

    def press(value: bool) -> None:
        raw.put(CDR_LE + (b"\x01" if value else b"\x00"),
                attachment=write_attachment(next(seq), time.time_ns(), gid))

    # `false` (a ROS e-stop node at rest) reaches the stream and changes nothing
    stack.wait(lambda: press(False) or ros2_stats(stack).get("estop_false", 0) > 0, 5,
               "a false to arrive")
    assert not stack.state()["estop"]["active"]
    press(True)
    stack.wait(lambda: stack.state()["estop"]["active"], 5, "the e-stop latched from ROS")
    estop = stack.state()["estop"]
    assert estop["source"] == "ros2 /safety/estop_button"
    assert stack.state()["mode"] == "estop"
    # hydroarm publishes the latched state: true, again every second while latched
    heard.clear()
    t0 = time.monotonic()
    stack.wait(lambda: [p for _, p, _ in heard.get()].count(CDR_LE + b"\x01") >= 2, 5,
               "hydroarm's latched state twice")
    time.sleep(1.0)
    elapsed = time.monotonic() - t0
    samples = heard.get()
    assert gid not in {read_attachment(att)[3] for _, _, att in samples}  # hydroarm's, not ours
    assert all(p == CDR_LE + b"\x01" for _, p, _ in samples)
    assert len(samples) <= elapsed + 2  # about once a second (not every tick: 200 Hz)
    press(False)  # `false` from ROS does not release it
    n = ros2_stats(stack).get("estop_false", 0)
    stack.wait(lambda: ros2_stats(stack).get("estop_false", 0) > n, 5, "the false counted")
    assert stack.state()["estop"]["active"]
    r = stack.post("/api/target", json={"joints": stack.arm.home.tolist()})
    assert r.status_code == 409 and r.json()["code"] == "estop_latched"
    # a late joiner gets the latched state from hydroarm's transient-local publisher
    got = []
    late = zext.declare_advanced_subscriber(
        session, key, lambda s: got.append(s.payload.to_bytes()),
        history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        subscriber_detection=True)
    stack.wait(lambda: got, 5, "the latched state")
    assert got[0] == CDR_LE + b"\x01"
    heard.clear()
    assert stack.post("/api/estop/reset").status_code == 200  # the lease releases it
    stack.wait(lambda: CDR_LE + b"\x00" in [p for _, p, _ in heard.get()], 5,
               "hydroarm's false after the reset")
    assert not stack.state()["estop"]["active"]
    late.undeclare()
    for t in tokens:
        t.undeclare()


# -- the command line -----------------------------------------------------------------------------
EXE = str(Path(sys.executable).with_name("hydroarm"))


def test_serve_ros2_from_the_command_line(tmp_path):
    http, zport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    env = {**os.environ, "HYDROARM_TOKEN": TOKEN, "ROS_DOMAIN_ID": "3",
           "XDG_CACHE_HOME": str(tmp_path), "PYTHONUNBUFFERED": "1"}
    bad = subprocess.run([EXE, "serve", "--ros2-forward-topic", "/x"], env=env,
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode != 0 and "--ros2" in bad.stderr
    proc = subprocess.Popen([EXE, "serve", "--no-console", "--port", str(http),
                             "--zenoh-listen", endpoint, "--rate", "100", "--ros2",
                             "--ros2-forward-topic", "/arm/commands"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    session = None
    try:
        url = f"http://127.0.0.1:{http}"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{url}/healthz", timeout=0.5).json()["controller_online"]:
                    break
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.05)
        else:
            raise AssertionError("serve --ros2 did not come up")
        session = peer_session(endpoint)
        fwd = RawSubscriber(session, data_key("/arm/commands", F64ARRAY_DDS, F64ARRAY_HASH, 3))
        js = RawSubscriber(session, data_key(f"/hydroarm/{ROBOT}/joint_setpoints",
                                             JOINT_STATE_DDS, JOINT_STATE_HASH, 3))
        rec = Recorder(ROBOT, endpoint)
        Stack.wait(lambda: fwd.get() and js.get(), 10, "domain 3 topics")
        time.sleep(0.3)
        rec.close()
        by_stamp = {m["stamp_ns"]: m["position"] for m in rec.snapshot()[0]}
        matched = 0
        for _, payload, att in fwd.get():
            r = CdrReader(payload)
            r.u32(), r.u32()
            if read_attachment(att)[1] in by_stamp:
                assert r.f64_seq() == by_stamp[read_attachment(att)[1]]
                matched += 1
        assert matched > 10
        assert read_joint_state(js.get()[-1][1])["name"] == list(load_robot(ROBOT).joint_names)
        assert list((tmp_path / "hydroarm" / "urdf").glob(f"{ROBOT}-*/{ROBOT}.urdf"))
        r = httpx.get(f"{url}/api/robot/urdf", headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 200 and r.text == urdf_xml(load_robot(ROBOT))
    finally:
        if session is not None:
            session.close()
        proc.send_signal(2)
        out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0, out
    assert "ROS 2 node /hydroarm/hrm7/dashboard on domain 3" in out


def test_the_attachment_is_zenoh_exts_serialisation():
    """The stream packs the attachment with struct (it runs every tick): the bytes are what
    zenoh-ext's serializer makes of (int64, int64, bytes), which rmw_zenoh reads."""
    from hydroarm.bus import ros2

    gid = bytes(range(200, 216))
    for seq, stamp in [(1, 0), (2**62, -5), (-1, 2**63 - 1), (42, 1_765_000_000_123_456_789)]:
        expected = zext.z_serialize((zext.Int64(seq), zext.Int64(stamp), gid)).to_bytes()
        assert ros2.encode_attachment(seq, stamp, gid) == expected
        assert read_attachment(expected) == (seq, stamp, 16, gid)
