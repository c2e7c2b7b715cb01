"""hydroarm's rmw_zenoh participant against a ROS-free peer written here from rmw_zenoh's design.

The peer side of these tests does not use ``hydroarm.bus.ros2``: keys, CDR and attachments are
built and read by hand from ``docs/design.md`` of ros2/rmw_zenoh (Jazzy and later), the
liveliness examples are the document's own strings. Real Zenoh sessions on loopback: a Python
session in router mode stands where ``rmw_zenohd`` would, everyone else connects to it.
"""

from __future__ import annotations

import json
import struct
import threading
import time

import pytest
import xxhash
import zenoh
import zenoh.ext as zext

from conftest import free_port
from hydroarm.bus import ros2

# -- from rmw_zenoh's docs/design.md ----------------------------------------------------------
DOC_STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DOC_CHATTER_KEY = f"0/chatter/std_msgs::msg::dds_::String_/{DOC_STRING_HASH}"
DOC_CHATTER_NS_KEY = f"0/robot1/chatter/std_msgs::msg::dds_::String_/{DOC_STRING_HASH}"
DOC_LISTENER_NODE = "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
DOC_LISTENER_SUB = ("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
                    f"std_msgs::msg::dds_::String_/{DOC_STRING_HASH}/::,10:,:,:,,")
DOC_TALKER_PUB = ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                  f"std_msgs::msg::dds_::String_/{DOC_STRING_HASH}/::,7:,:,:,,")
# Fields of a liveliness key, in the document's order.
LV_FIELDS = ("admin", "domain", "zid", "node_id", "entity_id", "kind", "enclave", "namespace",
             "node", "topic", "type", "hash", "qos")
# Type hashes of ROS 2 Jazzy (rosidl), as `ros2 interface` and rmw_zenoh's keys show them.
JOINT_STATE_DDS = "sensor_msgs::msg::dds_::JointState_"
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
BOOL_DDS = "std_msgs::msg::dds_::Bool_"
BOOL_HASH = "RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9"
F64ARRAY_DDS = "std_msgs::msg::dds_::Float64MultiArray_"
F64ARRAY_HASH = "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f"
CDR_LE = b"\x00\x01\x00\x00"


# -- a hand-written CDR (XCDR1, little endian; alignment counted after the 4-byte header) ------
class CdrReader:
    def __init__(self, data: bytes):
        assert data[:4] == CDR_LE, data[:4].hex()
        self.body, self.pos = data[4:], 0

    def _take(self, fmt: str, size: int):
        self.pos += -self.pos % size
        (value,) = struct.unpack_from("<" + fmt, self.body, self.pos)
        self.pos += size
        return value

    def u32(self) -> int:
        return self._take("I", 4)

    def i32(self) -> int:
        return self._take("i", 4)

    def f64(self) -> float:
        return self._take("d", 8)

    def boolean(self) -> bool:
        value = self.body[self.pos]
        self.pos += 1
        assert value in (0, 1)
        return bool(value)

    def string(self) -> str:
        n = self.u32()  # length including the terminating NUL
        raw = self.body[self.pos:self.pos + n]
        self.pos += n
        assert raw.endswith(b"\x00")
        return raw[:-1].decode()

    def f64_seq(self) -> list[float]:
        return [self.f64() for _ in range(self.u32())]

    def done(self) -> bool:
        return self.pos == len(self.body)


class CdrWriter:
    def __init__(self):
        self.body = bytearray()

    def _put(self, fmt: str, size: int, value) -> None:
        self.body += b"\x00" * (-len(self.body) % size)
        self.body += struct.pack("<" + fmt, value)

    def u32(self, v):
        self._put("I", 4, v)

    def i32(self, v):
        self._put("i", 4, v)

    def f64(self, v):
        self._put("d", 8, v)

    def string(self, s: str):
        raw = s.encode() + b"\x00"
        self.u32(len(raw))
        self.body += raw

    def f64_seq(self, values):
        self.u32(len(values))
        for v in values:
            self.f64(v)

    def bytes(self) -> bytes:
        return CDR_LE + bytes(self.body)


def read_joint_state(payload: bytes) -> dict:
    r = CdrReader(payload)
    sec, nanosec, frame = r.i32(), r.u32(), r.string()
    names = [r.string() for _ in range(r.u32())]
    out = {"sec": sec, "nanosec": nanosec, "frame_id": frame, "name": names,
           "position": r.f64_seq(), "velocity": r.f64_seq(), "effort": r.f64_seq()}
    assert r.done()
    return out


def write_joint_state(sec, nanosec, names, position, velocity) -> bytes:
    w = CdrWriter()
    w.i32(sec)
    w.u32(nanosec)
    w.string("")
    w.u32(len(names))
    for n in names:
        w.string(n)
    w.f64_seq(position)
    w.f64_seq(velocity)
    w.f64_seq([])
    return w.bytes()


def read_attachment(att: bytes) -> tuple[int, int, int, bytes]:
    """8 bytes sequence number, 8 bytes timestamp (LE int64), 1 byte GID length, the GID."""
    assert len(att) == 33, len(att)
    return struct.unpack("<qqB16s", att)


def write_attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    return struct.pack("<qqB16s", seq, stamp_ns, 16, gid)


def split_token(key: str) -> dict:
    parts = key.split("/")
    assert len(parts) in (9, 13), key
    return dict(zip(LV_FIELDS, parts, strict=False))


# -- sessions -----------------------------------------------------------------------------------
def _config(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


@pytest.fixture(scope="module")
def router():
    """A Zenoh router on a free loopback port (where rmw_zenohd would be)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(_config("router", [endpoint], []))
    yield endpoint
    session.close()


@pytest.fixture
def sessions(router):
    """Open peers connected to the router; all closed at the end of the test."""
    opened = []

    def open_peer(ros2_config: bool = False) -> zenoh.Session:
        cfg = _config("peer", ["tcp/127.0.0.1:0"], [router])
        if ros2_config:
            ros2.ros2_session_config(cfg)
        s = zenoh.open(cfg)
        opened.append(s)
        return s

    yield open_peer
    for s in opened:
        s.close()


def wait_for(cond, timeout: float = 5.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def warm_up(put, received, what: str, timeout: float = 5.0) -> int:
    """Put until the other side has something; returns how many puts it took.

    The first samples after discovery can be lost while Zenoh sets up the peer-to-peer route
    (seen here: the first sample lost, the next ones delivered), so each test first makes sure
    the route carries data before it checks anything.
    """
    deadline = time.monotonic() + timeout
    n = 0
    while time.monotonic() < deadline:
        put()
        n += 1
        t_end = time.monotonic() + 0.05
        while time.monotonic() < t_end:
            if received():
                return n
            time.sleep(0.005)
    raise AssertionError(f"nothing reached {what}")


class RawSubscriber:
    """A ROS-free subscriber: keeps (key, payload, attachment) of every sample."""

    def __init__(self, session: zenoh.Session, key: str):
        self.samples: list[tuple[str, bytes, bytes | None]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, s: zenoh.Sample) -> None:
        with self._lock:
            self.samples.append((str(s.key_expr), s.payload.to_bytes(),
                                 None if s.attachment is None else s.attachment.to_bytes()))

    def get(self) -> list:
        with self._lock:
            return list(self.samples)

    def clear(self) -> None:
        with self._lock:
            self.samples.clear()


class Graph:
    """The ROS graph as a ROS tool sees it: liveliness tokens under ``@ros2_lv/<domain>/``,
    followed with a liveliness subscriber (history on, so tokens already there count)."""

    def __init__(self, session: zenoh.Session, domain: int):
        self._alive: set[str] = set()
        self._lock = threading.Lock()
        self._sub = session.liveliness().declare_subscriber(
            f"@ros2_lv/{domain}/**", self._on, history=True)

    def _on(self, s: zenoh.Sample) -> None:
        with self._lock:
            if s.kind == zenoh.SampleKind.PUT:
                self._alive.add(str(s.key_expr))
            else:
                self._alive.discard(str(s.key_expr))

    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)


# -- tests ----------------------------------------------------------------------------------------
def test_joint_state_reaches_a_ros_free_subscriber(sessions):
    node = ros2.Ros2Node(sessions(True), 0, "hydroarm")
    peer = sessions()
    graph = Graph(peer, 0)
    raw = RawSubscriber(peer, "0/hydroarm/hrm7/joint_setpoints/**")
    pub = node.publisher("/hydroarm/hrm7/joint_setpoints", ros2.JOINT_STATE)
    names = ["shoulder_yaw", "shoulder_pitch", "upper_arm_roll"]
    warm = warm_up(lambda: pub.put(ros2.joint_state(names, [0.0] * 3)), raw.get, "the peer")
    time.sleep(0.1)
    raw.clear()
    sent = []
    t0 = 1_765_000_000_123_456_789
    for i in range(5):
        q, qd, stamp = [0.1 * i, -0.2, 0.3 + i], [0.01, 0.02 * i, -0.03], t0 + i * 1_000_000
        pub.put(ros2.joint_state(names, q, qd, stamp_ns=stamp), stamp_ns=stamp)
        sent.append((q, qd, stamp))
    wait_for(lambda: len(raw.get()) == 5, what="5 JointState samples")
    gids = set()
    for i, (key, payload, att) in enumerate(raw.get()):
        q, qd, stamp = sent[i]
        # key: <domain>/<topic without leading />/<DDS type name>/<type hash>
        parts = key.split("/")
        assert parts[0] == "0"
        assert "/".join(parts[1:-2]) == "hydroarm/hrm7/joint_setpoints"
        assert parts[-2] == JOINT_STATE_DDS
        assert parts[-1] == JOINT_STATE_HASH
        # CDR little endian behind its encapsulation header
        assert payload[:4] == b"\x00\x01\x00\x00"
        msg = read_joint_state(payload)
        assert msg["name"] == names
        assert msg["position"] == q and msg["velocity"] == qd and msg["effort"] == []
        assert msg["sec"] * 1_000_000_000 + msg["nanosec"] == stamp
        # attachment: sequence number, source timestamp, GID length 16, GID
        seq, ts, gid_len, gid = read_attachment(att)
        assert seq == warm + i + 1 and ts == stamp and gid_len == 16  # the k-th put carries k
        gids.add(gid)
    assert len(gids) == 1
    (gid,) = gids
    # The GID is rmw_zenoh's: XXH3-128 of the publisher's liveliness key (liveliness_utils.cpp).
    wait_for(lambda: any(split_token(k)["kind"] == "MP" for k in graph.alive()), what="MP")
    (mp,) = [k for k in graph.alive() if split_token(k)["kind"] == "MP"]
    assert gid == xxhash.xxh3_128_intdigest(mp.encode()).to_bytes(16, "little")
    # A second publisher has a GID of its own, and its own sequence from 1.
    other = node.publisher("/hydroarm/hrm7/actuator_setpoints", ros2.JOINT_STATE)
    raw2 = RawSubscriber(peer, "0/hydroarm/hrm7/actuator_setpoints/**")
    warm2 = warm_up(lambda: other.put({"name": ["shoulder_cylinder"], "position": [0.05],
                                       "velocity": [0.0]}), raw2.get, "the second peer")
    seq2, _, _, gid2 = read_attachment(raw2.get()[0][2])
    assert seq2 == warm2 and gid2 != gid
    assert read_joint_state(raw2.get()[0][1])["position"] == [0.05]
    node.close()


def test_liveliness_tokens_match_the_design_document(sessions):
    talker_session, listener_session, peer = sessions(), sessions(), sessions()
    graph = Graph(peer, 2)
    talker = ros2.Ros2Node(talker_session, 2, "talker")
    talker.publisher("/chatter", ros2.STRING, ros2.Qos(depth=7))
    listener = ros2.Ros2Node(listener_session, 2, "listener")
    listener.subscriber("chatter", ros2.STRING, lambda m, i: None)
    wait_for(lambda: len(graph.alive()) == 4, what="4 tokens")
    keys = graph.alive()
    by_kind = {}
    for k in keys:
        f = split_token(k)
        by_kind.setdefault((f["node"], f["kind"]), []).append(f)
    zids = {"talker": str(talker_session.info.zid()), "listener": str(listener_session.info.zid())}
    expected = {("listener", "NN"): DOC_LISTENER_NODE, ("listener", "MS"): DOC_LISTENER_SUB,
                ("talker", "MP"): DOC_TALKER_PUB}
    for (node, kind), doc in expected.items():
        (ours,) = by_kind[(node, kind)]
        theirs = split_token(doc)
        assert ours.keys() == theirs.keys()
        for name in LV_FIELDS:
            if name not in theirs:
                continue
            if name == "zid":  # the Zenoh session id, 32 lowercase hex digits
                assert ours["zid"] == zids[node]
                assert len(theirs["zid"]) == 32
            elif name == "entity_id" and kind != "NN":  # unique within the session
                assert ours["entity_id"].isdigit()
                assert ours["entity_id"] != ours["node_id"]
            else:
                assert ours[name] == theirs[name], (node, kind, name)
    (talker_nn,) = by_kind[("talker", "NN")]
    assert talker_nn["node_id"] == talker_nn["entity_id"] == "0"
    listener.close()
    wait_for(lambda: len(graph.alive()) == 2, what="the listener's tokens to go")
    assert {split_token(k)["node"] for k in graph.alive()} == {"talker"}
    talker.close()
    wait_for(lambda: not graph.alive(), what="every token to go")


def test_topic_keys_match_the_design_document():
    assert ros2.topic_key(0, "/chatter", ros2.STRING) == DOC_CHATTER_KEY
    assert ros2.topic_key(0, ros2.resolve_topic("chatter", "/robot1"), ros2.STRING) == (
        DOC_CHATTER_NS_KEY)
    assert ros2.topic_key(0, "/joint_states", ros2.JOINT_STATE) == (
        f"0/joint_states/{JOINT_STATE_DDS}/{JOINT_STATE_HASH}")


def test_namespaced_node_tokens_and_keys(sessions):
    graph = Graph(sessions(), 3)
    node = ros2.Ros2Node(sessions(), 3, "dashboard", namespace="/hydroarm")
    pub = node.publisher("hrm7/estop", ros2.BOOL, ros2.LATCHED)
    assert pub.key_expr == f"3/hydroarm/hrm7/estop/{BOOL_DDS}/{BOOL_HASH}"
    wait_for(lambda: len(graph.alive()) == 2, what="2 tokens")
    fields = {split_token(k)["kind"]: split_token(k) for k in graph.alive()}
    assert fields["NN"]["namespace"] == fields["MP"]["namespace"] == "%hydroarm"
    assert fields["MP"]["topic"] == "%hydroarm%hrm7%estop"
    assert fields["MP"]["qos"] == ":1:,1:,:,:,,"  # transient local, depth 1
    assert fields["NN"]["enclave"] == "%"
    node.close()


def test_raw_rmw_message_reaches_a_node_subscriber(sessions):
    node = ros2.Ros2Node(sessions(), 0, "hydroarm")
    got, dicts = [], []
    sub = node.subscriber("/joint_states", ros2.JOINT_STATE, lambda m, i: got.append((m, i)))
    node.subscriber("/joint_states", ros2.JOINT_STATE, lambda m, i: dicts.append(m),
                    as_dict=True)
    peer = sessions()
    key = f"0/joint_states/{JOINT_STATE_DDS}/{JOINT_STATE_HASH}"
    raw_pub = peer.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    gid = bytes(range(100, 116))
    names = ["base_yaw", "shoulder_pitch"]
    warm_up(lambda: raw_pub.put(write_joint_state(0, 0, names, [0, 0], [0, 0]),
                                attachment=write_attachment(1, 1, gid)),
            lambda: got and dicts, "the node's subscribers")
    time.sleep(0.1)
    got.clear()
    dicts.clear()
    assert sub.dropped == 0
    payload = write_joint_state(12, 345, names, [0.5, -1.25], [0.1, 0.2])
    raw_pub.put(payload, attachment=write_attachment(42, 12_000_000_345, gid))
    raw_pub.put(payload)  # no attachment: rmw_zenoh drops these, so do we
    raw_pub.put(b"\x00\x01\x00\x00\x01", attachment=write_attachment(43, 1, gid))  # truncated
    wait_for(lambda: got and dicts and sub.dropped == 2, what="one sample and two drops")
    time.sleep(0.1)
    assert len(got) == 1 and len(dicts) == 1
    msg, info = got[0]
    assert list(msg.name) == names
    assert msg.position.tolist() == [0.5, -1.25] and msg.velocity.tolist() == [0.1, 0.2]
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (12, 345)
    assert info.attachment.sequence_number == 42
    assert info.attachment.source_timestamp_ns == 12_000_000_345
    assert info.attachment.publisher_gid == gid
    assert info.key_expr == key
    assert dicts[0]["name"] == names and dicts[0]["position"] == [0.5, -1.25]
    pos, vel = ros2.joint_state_values(msg, ["shoulder_pitch", "base_yaw"])
    assert pos.tolist() == [-1.25, 0.5] and vel.tolist() == [0.2, 0.1]
    node.close()


def test_bool_both_ways(sessions):
    node = ros2.Ros2Node(sessions(), 0, "hydroarm")
    peer = sessions()
    key = f"0/hydroarm/hrm7/estop/{BOOL_DDS}/{BOOL_HASH}"
    raw = RawSubscriber(peer, key)
    heard = []
    node.subscriber("/hydroarm/hrm7/estop", ros2.BOOL, lambda m, i: heard.append(m.data),
                    ignore_local=True)
    pub = node.publisher("/hydroarm/hrm7/estop", ros2.BOOL)
    warm = warm_up(lambda: pub.put(ros2.bool_msg(False)), raw.get, "the peer")
    time.sleep(0.1)
    raw.clear()
    pub.put(ros2.bool_msg(True))
    pub.put({"data": False})
    wait_for(lambda: len(raw.get()) == 2, what="2 Bool samples")
    assert [s[1] for s in raw.get()] == [CDR_LE + b"\x01", CDR_LE + b"\x00"]
    assert [read_attachment(s[2])[0] for s in raw.get()] == [warm + 1, warm + 2]
    time.sleep(0.1)
    assert heard == []  # ignore_local: our own e-stop state does not come back to us
    raw_pub = peer.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    warm_up(lambda: raw_pub.put(CDR_LE + b"\x00", attachment=write_attachment(
        1, time.time_ns(), bytes(16))), lambda: heard, "the node's Bool subscriber")
    assert set(heard) == {False}
    raw_pub.put(CDR_LE + b"\x01", attachment=write_attachment(9, time.time_ns(), bytes(16)))
    wait_for(lambda: heard[-1] is True, what="True from the raw side")
    node.close()


def test_float64_multi_array_for_a_forward_command_controller(sessions):
    node = ros2.Ros2Node(sessions(), 0, "hydroarm")
    peer = sessions()
    raw = RawSubscriber(peer, f"0/forward_position_controller/commands/{F64ARRAY_DDS}/"
                              f"{F64ARRAY_HASH}")
    pub = node.publisher("/forward_position_controller/commands", ros2.FLOAT64_MULTI_ARRAY)
    warm_up(lambda: pub.put(ros2.float64_multi_array([0.1, -0.2, 0.3])), raw.get, "the peer")
    r = CdrReader(raw.get()[0][1])
    assert r.u32() == 0  # layout.dim: empty sequence
    assert r.u32() == 0  # layout.data_offset
    assert r.f64_seq() == [0.1, -0.2, 0.3]
    assert r.done()
    node.close()


def test_robot_description_is_there_for_late_joiners(sessions):
    """Transient local as rmw_zenoh does it: an AdvancedPublisher cache that a late
    AdvancedSubscriber (configured as rmw_zenoh configures it) queries."""
    node = ros2.Ros2Node(sessions(True), 0, "hydroarm")
    pub = node.publisher("/robot_description", ros2.STRING, ros2.LATCHED)
    urdf = '<?xml version="1.0"?>\n<robot name="hrm7"/>\n'
    pub.put(ros2.string_msg(urdf))
    time.sleep(0.2)
    late = sessions(True)
    volatile = RawSubscriber(late, DOC_CHATTER_KEY.replace("chatter", "robot_description"))
    got = []
    sub = zext.declare_advanced_subscriber(
        late, f"0/robot_description/std_msgs::msg::dds_::String_/{DOC_STRING_HASH}",
        lambda s: got.append((s.payload.to_bytes(), s.attachment.to_bytes())),
        history=zext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        recovery=zext.RecoveryConfig(periodic_queries=None, heartbeat=True),
        subscriber_detection=True)
    wait_for(lambda: got, what="the cached robot description")
    payload, att = got[0]
    r = CdrReader(payload)
    assert r.string() == urdf and r.done()
    seq, _, _, gid = read_attachment(att)
    assert seq == 1 and gid == pub.gid
    assert volatile.get() == []  # a plain subscriber only sees what comes after it
    sub.undeclare()
    node.close()


def test_transient_local_subscriber_gets_what_was_published_before(sessions):
    peer = sessions(True)
    key = f"0/robot_description/std_msgs::msg::dds_::String_/{DOC_STRING_HASH}"
    raw = zext.declare_advanced_publisher(
        peer, key, cache=zext.CacheConfig(max_samples=1), publisher_detection=True,
        sample_miss_detection=zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5))
    w = CdrWriter()
    w.string("<robot name='x'/>")
    raw.put(w.bytes(), attachment=write_attachment(1, 5, bytes(16)))
    time.sleep(0.2)
    node = ros2.Ros2Node(sessions(True), 0, "late")
    got = []
    node.subscriber("/robot_description", ros2.STRING, lambda m, i: got.append(m.data),
                    ros2.LATCHED)
    wait_for(lambda: got == ["<robot name='x'/>"], what="the cached sample")
    node.close()
    raw.undeclare()


# -- the pure parts -------------------------------------------------------------------------------
def test_qos_strings():
    assert ros2.Qos().keyexpr() == "::,10:,:,:,,"
    assert ros2.Qos(depth=7).keyexpr() == "::,7:,:,:,,"
    assert ros2.Qos(depth=0).keyexpr() == "::,:,:,:,,"  # 0 means rmw_zenoh's default 42
    assert ros2.LATCHED.keyexpr() == ":1:,1:,:,:,,"
    assert ros2.SENSOR_DATA.keyexpr() == "2::,5:,:,:,,"
    assert ros2.Qos(deadline=(1, 500)).keyexpr() == "::,10:1,500:,:,,"


def test_names():
    assert ros2.dds_type_name("sensor_msgs/msg/JointState") == JOINT_STATE_DDS
    assert ros2.resolve_topic("~/status", "/arm", "dash") == "/arm/dash/status"
    assert ros2.resolve_topic("/abs", "/arm") == "/abs"
    assert ros2.mangle("/hydroarm/hrm7/estop") == "%hydroarm%hrm7%estop"
    for bad in ("a//b", "a/*", "1abc", "a/"):
        with pytest.raises(ValueError):
            ros2.resolve_topic(bad)
    with pytest.raises(KeyError):
        ros2.type_hash("nope_msgs/msg/Nothing")


def test_messages_from_dicts_and_back():
    msg = ros2.message(ros2.JOINT_STATE, {"name": ["a"], "position": [1.0]})
    assert msg.velocity.size == 0 and msg.header.frame_id == ""
    assert ros2.to_dict(ros2.decode_cdr(ros2.encode_cdr(msg, ros2.JOINT_STATE),
                                        ros2.JOINT_STATE))["position"] == [1.0]
    with pytest.raises(KeyError):
        ros2.message(ros2.BOOL, {"value": True})
    with pytest.raises(TypeError):
        ros2.message(ros2.BOOL, ros2.string_msg("x"))
    with pytest.raises(ValueError):
        ros2.joint_state(["a", "b"], [1.0])


def test_attachment_layouts():
    gid = bytes(range(16))
    att = ros2.encode_attachment(7, 1_700_000_000_000_000_001, gid)
    assert att == write_attachment(7, 1_700_000_000_000_000_001, gid)
    assert ros2.decode_attachment(att) == ros2.Attachment(7, 1_700_000_000_000_000_001, gid)
    # rmw_zenoh <= 0.2.3: labelled fields
    legacy = zext.z_serialize(("sequence_number", zext.Int64(3), "source_timestamp",
                               zext.Int64(4), "source_gid", gid)).to_bytes()
    assert ros2.decode_attachment(legacy) == ros2.Attachment(3, 4, gid)


def test_domain_id_from_env(monkeypatch):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    assert ros2.domain_id_from_env() == 0
    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    assert ros2.domain_id_from_env() == 42
    monkeypatch.setenv("ROS_DOMAIN_ID", "300")
    with pytest.raises(ValueError):
        ros2.domain_id_from_env()
