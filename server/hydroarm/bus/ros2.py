"""ROS 2 over rmw_zenoh without ROS: the wire format of ``rmw_zenoh_cpp`` and a small node.

ROS 2 Jazzy and later ship ``rmw_zenoh``, whose nodes speak Zenoh directly. A hydroarm session
on the same Zenoh network (next to ``rmw_zenohd``) can therefore publish and subscribe ROS 2
topics itself. What goes on the wire, from rmw_zenoh's ``docs/design.md`` and its sources
(``liveliness_utils.cpp``, ``attachment_helpers.cpp``, ``qos.cpp``, ``rmw_publisher_data.cpp``,
``rmw_subscription_data.cpp``; the Jazzy/Kilted/Rolling layout, zenoh 1.x):

* **Data key**: ``<domain_id>/<fully qualified topic without the leading />/<DDS type name>/
  <type hash>``, e.g. ``0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``.
* **Payload**: CDR, little endian, behind the 4-byte encapsulation header ``00 01 00 00``
  (serialised here by ``rosbags``, whose Jazzy type store also gives the RIHS01 hashes).
* **Attachment**, mandatory (rmw_zenoh drops samples without one), in zenoh-ext's
  serializer: int64 sequence number (from 1, per publisher), int64 source timestamp (ns since
  the UNIX epoch), the 16-byte publisher GID as a sequence (a 1-byte length 16, then the bytes):
  33 bytes, all little endian. Older layouts, not written here but read by
  ``decode_attachment``: rmw_zenoh <= 0.2.3 (the first zenoh 1.0 builds) labelled each field,
  ``"sequence_number", int64, "source_timestamp", int64, "source_gid", bytes`` (each string
  with its length); before zenoh 1.0 it was a zenoh 0.11 attachment map of ASCII decimals.
* **Liveliness tokens** (the ROS graph: ``ros2 node list``, ``ros2 topic list``):
  ``@ros2_lv/<domain>/<session zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node>`` for
  a node, ``.../<node id>/<entity id>/MP|MS/<enclave>/<namespace>/<node>/<topic>/<DDS type>/
  <type hash>/<qos>`` for a publisher / subscription. Names are "mangled": every ``/`` becomes
  ``%`` (an empty namespace or enclave, ``/``, is ``%``). Ids count up from 0 per session, the
  node taking the first. ``<qos>`` is ``qos_to_keyexpr``: each component empty when it is
  rmw_zenoh's default (reliable, volatile, keep-last, depth 42, infinite durations, automatic
  liveliness), else its rmw enum value, e.g. ``::,10:,:,:,,`` for the usual depth 10.
* **GID** of an entity: the XXH3-128 hash of its liveliness key (low 64 bits, then high 64
  bits, little endian), as rmw_zenoh computes it, so tools see the same GID in the graph and
  in the samples.
* **TRANSIENT_LOCAL** (``/robot_description``): rmw_zenoh's publisher is a zenoh-ext
  AdvancedPublisher with a cache of ``depth`` samples, publisher detection and (if reliable)
  sporadic heartbeats every 500 ms; its subscriber an AdvancedSubscriber that queries the
  caches of late-joining publishers. zenoh-python 1.10 has both (``zenoh.ext``), so they are
  used the same way here. rmw_zenoh's session config turns Zenoh timestamping on ("required for
  transient_local"); ``ros2_session_config`` does the same for ours.

Not supported: services and actions (queryables with their own attachment), QoS deadline /
lifespan / liveliness other than automatic (encoded in the tokens if asked, not enforced, as
in rmw_zenoh), Humble's rmw_zenoh (no type hashes), content filters, shared memory.

``Ros2Node`` is the I/O shell; everything above it in this file is pure.
"""

from __future__ import annotations

import itertools
import os
import re
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, is_dataclass, replace
from functools import cache
from typing import Any

import numpy as np
import xxhash
import zenoh
import zenoh.ext as zext
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_typestore

#: The type store whose definitions and RIHS01 hashes the ROS 2 side uses.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT = "NN", "MP", "MS", "SS", "SC"
#: CDR, little endian, no options: the encapsulation header of every payload.
CDR_LE_HEADER = b"\x00\x01\x00\x00"
GID_SIZE = 16
#: rmw_zenoh's default depth when a profile says 0 (qos.cpp).
DEFAULT_DEPTH = 42
#: RMW_DURATION_INFINITE as (sec, nsec).
INFINITE = (9223372036, 854775807)
#: Period of the sporadic heartbeat of reliable transient-local publishers (rmw_zenoh: 500 ms).
HEARTBEAT_S = 0.5

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
BOOL = "std_msgs/msg/Bool"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"


# -- names --------------------------------------------------------------------------------
def domain_id_from_env(default: int = 0) -> int:
    """``ROS_DOMAIN_ID`` as ROS reads it (unset or empty: ``default``)."""
    raw = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not raw:
        return default
    value = int(raw)
    if not 0 <= value <= 232:
        raise ValueError(f"ROS_DOMAIN_ID must be 0..232, got {value}")
    return value


_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _check_name(name: str, what: str) -> None:
    tokens = name.strip("/").split("/") if name.strip("/") else []
    if "//" in name or not all(_NAME_TOKEN.fullmatch(t) for t in tokens):
        raise ValueError(f"invalid ROS {what} {name!r} (tokens of [A-Za-z0-9_], not starting "
                         "with a digit, separated by single /)")


def normalize_namespace(namespace: str) -> str:
    """A node namespace as rcl stores it: absolute, no trailing slash (``/`` if empty)."""
    ns = "/" + namespace.strip("/")
    _check_name(ns, "namespace")
    return ns


def resolve_topic(topic: str, namespace: str = "/", node: str = "") -> str:
    """The fully qualified name of ``topic`` for a node in ``namespace``.

    Absolute names stay, relative ones get the namespace, ``~`` the node's private namespace.
    """
    ns = normalize_namespace(namespace)
    if topic.startswith("~"):
        if not node:
            raise ValueError("a private (~) topic needs the node name")
        topic = f"{ns.rstrip('/')}/{node}{topic[1:]}"
    elif not topic.startswith("/"):
        topic = f"{ns.rstrip('/')}/{topic}"
    if topic != "/" and topic.endswith("/"):
        raise ValueError(f"a topic name must not end with /: {topic!r}")
    _check_name(topic, "topic")
    return topic


def mangle(name: str) -> str:
    """rmw_zenoh's ``mangle_name``: every ``/`` becomes ``%``."""
    return name.replace("/", "%")


def dds_type_name(msg_type: str) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs::msg::dds_::JointState_``."""
    package, kind, name = _split_type(msg_type)
    return f"{package}::{kind}::dds_::{name}_"


def _split_type(msg_type: str) -> tuple[str, str, str]:
    parts = msg_type.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"a ROS 2 type is package/msg/Name, got {msg_type!r}")
    return parts[0], parts[1], parts[2]


@cache
def type_hash(msg_type: str) -> str:
    """The REP-2016 type hash (``RIHS01_<sha256 hex>``) from the Jazzy type store."""
    if msg_type not in TYPESTORE.types:
        raise KeyError(f"{msg_type} is not in rosbags' ROS 2 Jazzy type store")
    return TYPESTORE.hash_rihs01(msg_type)


def topic_key(domain_id: int, topic: str, msg_type: str) -> str:
    """The Zenoh key of a topic: ``<domain>/<topic without leading />/<DDS type>/<hash>``."""
    return f"{int(domain_id)}/{topic.strip('/')}/{dds_type_name(msg_type)}/{type_hash(msg_type)}"


# -- QoS ----------------------------------------------------------------------------------
# rmw/types.h enum values, as they appear in the liveliness tokens.
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
LIVELINESS_AUTOMATIC, LIVELINESS_MANUAL_BY_TOPIC = 1, 3


@dataclass(frozen=True)
class Qos:
    """A ROS 2 QoS profile (rmw enum values). The default is rclcpp's: reliable, volatile,
    keep last 10."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10
    deadline: tuple[int, int] = INFINITE
    lifespan: tuple[int, int] = INFINITE
    liveliness: int = LIVELINESS_AUTOMATIC
    liveliness_lease: tuple[int, int] = INFINITE

    def adapted(self) -> Qos:
        """As rmw_zenoh's ``best_available_qos`` leaves it: depth 0 becomes 42."""
        if self.depth == 0:
            return replace(self, depth=DEFAULT_DEPTH)
        return self

    def keyexpr(self) -> str:
        """rmw_zenoh's ``qos_to_keyexpr`` of the adapted profile."""
        q = self.adapted()

        def v(value, default) -> str:
            return "" if value == default else str(value)

        return (f"{v(q.reliability, RELIABLE)}:{v(q.durability, VOLATILE)}:"
                f"{v(q.history, KEEP_LAST)},{v(q.depth, DEFAULT_DEPTH)}:"
                f"{v(q.deadline[0], INFINITE[0])},{v(q.deadline[1], INFINITE[1])}:"
                f"{v(q.lifespan[0], INFINITE[0])},{v(q.lifespan[1], INFINITE[1])}:"
                f"{v(q.liveliness, LIVELINESS_AUTOMATIC)},"
                f"{v(q.liveliness_lease[0], INFINITE[0])},"
                f"{v(q.liveliness_lease[1], INFINITE[1])}")

    @property
    def transient_local(self) -> bool:
        return self.durability == TRANSIENT_LOCAL

    @property
    def reliable(self) -> bool:
        return self.reliability != BEST_EFFORT


#: ``rclcpp::QoS(1).transient_local()``, what robot_state_publisher uses for /robot_description.
LATCHED = Qos(durability=TRANSIENT_LOCAL, depth=1)
#: ``rclcpp::SensorDataQoS()``: best effort, keep last 5.
SENSOR_DATA = Qos(reliability=BEST_EFFORT, depth=5)


# -- liveliness tokens and GIDs -------------------------------------------------------------
def node_token(domain_id: int, zid: str, node_id: int, name: str, namespace: str = "/",
               enclave: str = "/") -> str:
    """The liveliness key of a node (entity id = node id, kind NN)."""
    return "/".join([ADMIN_SPACE, str(int(domain_id)), zid, str(node_id), str(node_id), NODE,
                     mangle(enclave), mangle(normalize_namespace(namespace)), mangle(name)])


def entity_token(domain_id: int, zid: str, node_id: int, entity_id: int, kind: str,
                 node_name: str, namespace: str, topic: str, msg_type: str, qos: Qos,
                 enclave: str = "/") -> str:
    """The liveliness key of a publisher (MP), subscription (MS), service (SS) or client (SC);
    ``topic`` fully qualified."""
    if kind not in (PUBLISHER, SUBSCRIPTION, SERVICE, CLIENT):
        raise ValueError(f"unknown entity kind {kind!r}")
    return "/".join([ADMIN_SPACE, str(int(domain_id)), zid, str(node_id), str(entity_id), kind,
                     mangle(enclave), mangle(normalize_namespace(namespace)), mangle(node_name),
                     mangle(topic), mangle(dds_type_name(msg_type)), mangle(type_hash(msg_type)),
                     qos.keyexpr()])


def entity_gid(token: str) -> bytes:
    """An entity's 16-byte GID: XXH3-128 of its liveliness key, low then high 64 bits, LE."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


# -- payloads -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Attachment:
    """The per-sample metadata rmw_zenoh attaches to every message."""

    sequence_number: int
    source_timestamp_ns: int
    publisher_gid: bytes


#: The zenoh-ext serialisation of (int64, int64, 16 bytes): LE, LE, a 1-byte length, the bytes.
_ATTACHMENT = struct.Struct(f"<qqB{GID_SIZE}s")


def encode_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The current (Jazzy/Kilted/Rolling) attachment: 33 bytes, as zenoh-ext serialises it
    (packed here with ``struct``, a tenth of ``z_serialize``'s cost: it runs every tick)."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(gid)}")
    return _ATTACHMENT.pack(sequence_number, source_timestamp_ns, GID_SIZE, gid)


def decode_attachment(data: bytes) -> Attachment:
    """Read the current attachment, or the labelled one of rmw_zenoh <= 0.2.3."""
    data = bytes(data)
    if len(data) == 8 + 8 + 1 + GID_SIZE:
        seq, ts, gid = zext.z_deserialize(tuple[zext.Int64, zext.Int64, bytes], zenoh.ZBytes(data))
    else:
        k1, seq, k2, ts, k3, gid = zext.z_deserialize(
            tuple[str, zext.Int64, str, zext.Int64, str, bytes], zenoh.ZBytes(data))
        if (k1, k2, k3) != ("sequence_number", "source_timestamp", "source_gid"):
            raise ValueError("not an rmw_zenoh attachment")
    if len(gid) != GID_SIZE:
        raise ValueError(f"the attachment's GID has {len(gid)} bytes, not {GID_SIZE}")
    return Attachment(int(seq), int(ts), bytes(gid))


def encode_cdr(msg: Any, msg_type: str) -> bytes:
    """CDR little endian with its encapsulation header; ``msg`` a rosbags message or dict."""
    if isinstance(msg, dict):
        msg = message(msg_type, msg)
    return bytes(TYPESTORE.serialize_cdr(msg, msg_type))


def decode_cdr(data: bytes, msg_type: str) -> Any:
    """A rosbags message from CDR (either endianness, as the header says)."""
    return TYPESTORE.deserialize_cdr(bytes(data), msg_type)


_NUMPY = {"bool": np.bool_, "byte": np.uint8, "octet": np.uint8, "char": np.uint8,
          "uint8": np.uint8, "int8": np.int8, "uint16": np.uint16, "int16": np.int16,
          "uint32": np.uint32, "int32": np.int32, "uint64": np.uint64, "int64": np.int64,
          "float32": np.float32, "float64": np.float64}


def _value(spec: tuple, value: Any) -> Any:
    kind, detail = spec
    if kind == Nodetype.BASE:
        name = detail[0]
        if name in ("string", "wstring"):
            return "" if value is None else str(value)
        py = bool if name == "bool" else float if name.startswith("float") else int
        return py(0 if value is None else value)
    if kind == Nodetype.NAME:
        return message(detail, value)
    (inner_kind, inner_detail), length = detail
    if inner_kind == Nodetype.BASE and inner_detail[0] in _NUMPY:
        dtype = _NUMPY[inner_detail[0]]
        out = np.zeros(length, dtype) if value is None and kind == Nodetype.ARRAY else (
            np.asarray([] if value is None else value, dtype=dtype))
        if kind == Nodetype.ARRAY and out.shape != (length,):
            raise ValueError(f"a fixed array of {length}, got shape {out.shape}")
        return out
    items = list(value) if value is not None else [None] * (length if kind == Nodetype.ARRAY
                                                             else 0)
    return [_value((inner_kind, inner_detail), item) for item in items]


def message(msg_type: str, value: Any = None) -> Any:
    """A rosbags message of ``msg_type`` from a dict (missing fields get ROS defaults), or
    ``value`` itself if it already is one."""
    if value is not None and not isinstance(value, dict):
        if getattr(value, "__msgtype__", None) != msg_type:
            raise TypeError(f"expected a {msg_type}, got {type(value).__name__}")
        return value
    value = value or {}
    cls = TYPESTORE.types[msg_type]
    _, field_defs = TYPESTORE.fielddefs[msg_type]
    known = {name for name, _ in field_defs}
    unknown = set(value) - known
    if unknown:
        raise KeyError(f"{msg_type} has no field(s) {sorted(unknown)}")
    return cls(**{name: _value(spec, value.get(name)) for name, spec in field_defs})


def to_dict(msg: Any) -> Any:
    """A rosbags message as plain dicts and lists (numpy arrays become lists)."""
    if is_dataclass(msg):
        return {f.name: to_dict(getattr(msg, f.name)) for f in fields(msg)
                if f.name != "__msgtype__"}
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, list | tuple):
        return [to_dict(m) for m in msg]
    return msg


# -- builders -------------------------------------------------------------------------------
_JointState = TYPESTORE.types[JOINT_STATE]
_Header = TYPESTORE.types["std_msgs/msg/Header"]
_Time = TYPESTORE.types["builtin_interfaces/msg/Time"]
_String = TYPESTORE.types[STRING]
_Bool = TYPESTORE.types[BOOL]
_F64Array = TYPESTORE.types[FLOAT64_MULTI_ARRAY]
_Layout = TYPESTORE.types["std_msgs/msg/MultiArrayLayout"]
_Dim = TYPESTORE.types["std_msgs/msg/MultiArrayDimension"]
_EMPTY = np.zeros(0)


def time_msg(stamp_ns: int) -> Any:
    """``builtin_interfaces/msg/Time`` of a time in ns since the epoch."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return _Time(sec=sec, nanosec=nanosec)


def joint_state(names: Sequence[str], positions: Sequence[float],
                velocities: Sequence[float] | None = None, stamp_ns: int | None = None,
                efforts: Sequence[float] | None = None, frame_id: str = "") -> Any:
    """``sensor_msgs/msg/JointState`` (rad, rad/s, or m, m/s for prismatic joints / strokes);
    the header stamp is ``stamp_ns`` (default now)."""
    pos = np.asarray(positions, dtype=np.float64)
    vel = _EMPTY if velocities is None else np.asarray(velocities, dtype=np.float64)
    eff = _EMPTY if efforts is None else np.asarray(efforts, dtype=np.float64)
    names = [str(n) for n in names]
    for label, arr in (("positions", pos), ("velocities", vel), ("efforts", eff)):
        if arr.ndim != 1 or (arr.size and arr.size != len(names)):
            raise ValueError(f"{label} must be empty or one per name ({len(names)})")
    stamp = time.time_ns() if stamp_ns is None else stamp_ns
    return _JointState(header=_Header(stamp=time_msg(stamp), frame_id=frame_id), name=names,
                       position=pos, velocity=vel, effort=eff)


def joint_state_values(msg: Any, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions and velocities (None if the message has none) of ``names``, in that order.

    A JointState may list its joints in any order and carry others too; raises KeyError for a
    joint it does not have.
    """
    index = {n: i for i, n in enumerate(msg.name)}
    missing = [n for n in names if n not in index]
    if missing:
        raise KeyError(f"JointState has no {missing}")
    order = [index[n] for n in names]
    pos = np.asarray(msg.position, dtype=float)[order]
    vel = np.asarray(msg.velocity, dtype=float)
    return pos, (vel[order] if vel.size == len(msg.name) else None)


def float64_multi_array(values: Sequence[float], label: str = "") -> Any:
    """``std_msgs/msg/Float64MultiArray`` of one dimension (what ros2_control's forward
    command controllers take)."""
    data = np.asarray(values, dtype=np.float64).reshape(-1)
    dims = [_Dim(label=label, size=data.size, stride=data.size)] if label else []
    return _F64Array(layout=_Layout(dim=dims, data_offset=0), data=data)


def string_msg(text: str) -> Any:
    """``std_msgs/msg/String``."""
    return _String(data=str(text))


def bool_msg(value: bool) -> Any:
    """``std_msgs/msg/Bool``."""
    return _Bool(data=bool(value))


def ros2_session_config(cfg: zenoh.Config) -> zenoh.Config:
    """Turn on Zenoh timestamping, as rmw_zenoh's session config does for transient local."""
    cfg.insert_json5("timestamping/enabled", "true")
    return cfg


# -- the node -------------------------------------------------------------------------------
@dataclass(frozen=True)
class SampleInfo:
    """What a subscriber knows about a received message besides its content."""

    key_expr: str
    attachment: Attachment
    received_ns: int


_ID_LOCK = threading.Lock()
_IDS: dict[str, itertools.count] = {}


def _next_entity_id(zid: str) -> int:
    """rmw_zenoh numbers nodes and entities with one counter per context (= session)."""
    with _ID_LOCK:
        return next(_IDS.setdefault(zid, itertools.count()))


class Ros2Publisher:
    """Publishes one topic in rmw_zenoh's format; ``put`` is thread safe."""

    def __init__(self, node: Ros2Node, topic: str, msg_type: str, qos: Qos,
                 congestion_control: zenoh.CongestionControl | None, express: bool | None):
        self.topic = resolve_topic(topic, node.namespace, node.name)
        self.msg_type = msg_type
        self.qos = qos.adapted()
        self.key_expr = topic_key(node.domain_id, self.topic, msg_type)
        self.entity_id = _next_entity_id(node.zid)
        self.token_key = entity_token(node.domain_id, node.zid, node.node_id, self.entity_id,
                                      PUBLISHER, node.name, node.namespace, self.topic,
                                      msg_type, self.qos, node.enclave)
        self.gid = entity_gid(self.token_key)
        self._lock = threading.Lock()
        self._seq = 1  # rmw_zenoh's first sequence number
        q = self.qos
        cc = congestion_control
        if cc is None:  # rmw_zenoh: DROP, BLOCK for reliable keep-all
            cc = (zenoh.CongestionControl.BLOCK if q.reliable and q.history == KEEP_ALL
                  else zenoh.CongestionControl.DROP)
        opts = {"congestion_control": cc,
                "reliability": (zenoh.Reliability.RELIABLE if q.reliable
                                else zenoh.Reliability.BEST_EFFORT)}
        if express is not None:
            opts["express"] = express
        if q.transient_local:
            miss = (zext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT_S)
                    if q.reliable else None)
            self._pub = zext.declare_advanced_publisher(
                node.session, self.key_expr, cache=zext.CacheConfig(max_samples=q.depth),
                publisher_detection=True, sample_miss_detection=miss, **opts)
        else:
            self._pub = node.session.declare_publisher(self.key_expr, **opts)
        self._token = node.session.liveliness().declare_token(self.token_key)

    @property
    def matched(self) -> bool | None:
        """Whether a subscriber is known for the key (None where Zenoh does not say)."""
        return getattr(self._pub, "matching_status", None)

    @property
    def sequence_number(self) -> int:
        """The sequence number the next ``put`` will carry."""
        return self._seq

    def put(self, msg: Any, stamp_ns: int | None = None) -> int:
        """Serialise ``msg`` (rosbags message or dict), attach, publish; returns its sequence
        number. ``stamp_ns``: the attachment's source timestamp (default now)."""
        return self.put_cdr(encode_cdr(msg, self.msg_type), stamp_ns)

    def put_cdr(self, payload: bytes | bytearray, stamp_ns: int | None = None) -> int:
        """Publish a payload already serialised (CDR with its 4-byte header), attached as
        ``put`` does; returns its sequence number. For callers that encode ahead of time."""
        with self._lock:
            seq = self._seq
            self._seq += 1
            stamp = time.time_ns() if stamp_ns is None else int(stamp_ns)
            self._pub.put(payload, attachment=encode_attachment(seq, stamp, self.gid))
        return seq

    def close(self) -> None:
        self._token.undeclare()
        self._pub.undeclare()


class Ros2Subscriber:
    """Receives one topic: CDR decoded, attachment read, ``callback(msg, info)`` called."""

    def __init__(self, node: Ros2Node, topic: str, msg_type: str,
                 callback: Callable[[Any, SampleInfo], None], qos: Qos, as_dict: bool,
                 ignore_local: bool):
        self.topic = resolve_topic(topic, node.namespace, node.name)
        self.msg_type = msg_type
        self.qos = qos.adapted()
        self.key_expr = topic_key(node.domain_id, self.topic, msg_type)
        self.entity_id = _next_entity_id(node.zid)
        self.token_key = entity_token(node.domain_id, node.zid, node.node_id, self.entity_id,
                                      SUBSCRIPTION, node.name, node.namespace, self.topic,
                                      msg_type, self.qos, node.enclave)
        self.gid = entity_gid(self.token_key)
        #: Samples dropped: without a readable attachment (as rmw_zenoh does) or undecodable.
        self.dropped = 0
        self.last_error: str | None = None
        self._callback, self._as_dict = callback, as_dict
        origin = zenoh.Locality.REMOTE if ignore_local else zenoh.Locality.ANY
        if self.qos.transient_local:
            self._sub = zext.declare_advanced_subscriber(
                node.session, self.key_expr, self._on_sample, allowed_origin=origin,
                history=zext.HistoryConfig(detect_late_publishers=True,
                                           max_samples=self.qos.depth),
                recovery=(zext.RecoveryConfig(periodic_queries=None, heartbeat=True)
                          if self.qos.reliable else None),
                subscriber_detection=True)
        else:
            self._sub = node.session.declare_subscriber(self.key_expr, self._on_sample,
                                                        allowed_origin=origin)
        self._token = node.session.liveliness().declare_token(self.token_key)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            if sample.attachment is None:
                raise ValueError("sample without attachment")
            info = SampleInfo(str(sample.key_expr), decode_attachment(
                sample.attachment.to_bytes()), time.time_ns())
            msg = decode_cdr(sample.payload.to_bytes(), self.msg_type)
        except Exception as exc:  # a bad sample must not kill Zenoh's callback thread
            self.dropped += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return
        self._callback(to_dict(msg) if self._as_dict else msg, info)

    def close(self) -> None:
        self._token.undeclare()
        self._sub.undeclare()


class Ros2Node:
    """A ROS 2 node on an open Zenoh session, seen by ``ros2 node list`` through its token.

    The session is the caller's (open it with ``ros2_session_config``, connect it to the ROS
    system's router); ``close`` undeclares this node's entities and tokens, not the session.
    """

    def __init__(self, session: zenoh.Session, domain_id: int = 0, name: str = "hydroarm",
                 namespace: str = "/", enclave: str = "/"):
        if not _NAME_TOKEN.fullmatch(name):
            raise ValueError(f"invalid ROS node name {name!r}")
        self.session = session
        self.domain_id = int(domain_id)
        self.name = name
        self.namespace = normalize_namespace(namespace)
        self.enclave = normalize_namespace(enclave)
        self.zid = str(session.info.zid())
        self.node_id = _next_entity_id(self.zid)
        self.token_key = node_token(self.domain_id, self.zid, self.node_id, name,
                                    self.namespace, self.enclave)
        self._token = session.liveliness().declare_token(self.token_key)
        self._entities: list[Ros2Publisher | Ros2Subscriber] = []
        self._closed = False

    def publisher(self, topic: str, msg_type: str, qos: Qos | None = None, *,
                  congestion_control: zenoh.CongestionControl | None = None,
                  express: bool | None = None) -> Ros2Publisher:
        """Declare a publisher (and its MP token). Transient-local QoS caches ``depth``
        samples for late joiners. ``congestion_control`` overrides rmw_zenoh's choice."""
        pub = Ros2Publisher(self, topic, msg_type, qos or Qos(), congestion_control, express)
        self._entities.append(pub)
        return pub

    def subscriber(self, topic: str, msg_type: str,
                   callback: Callable[[Any, SampleInfo], None], qos: Qos | None = None, *,
                   as_dict: bool = False, ignore_local: bool = False) -> Ros2Subscriber:
        """Declare a subscription (and its MS token): ``callback(msg, info)`` per sample, msg a
        rosbags message (a dict with ``as_dict``), in a Zenoh thread. ``ignore_local`` skips
        samples from this session (e.g. our own publications on the same topic)."""
        sub = Ros2Subscriber(self, topic, msg_type, callback, qos or Qos(), as_dict,
                             ignore_local)
        self._entities.append(sub)
        return sub

    def close(self) -> None:
        """Undeclare every entity and token of this node (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for entity in reversed(self._entities):
            entity.close()
        self._entities.clear()
        self._token.undeclare()

    def __enter__(self) -> Ros2Node:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = [
    "ADMIN_SPACE", "BEST_EFFORT", "BOOL", "CDR_LE_HEADER", "FLOAT64_MULTI_ARRAY", "JOINT_STATE",
    "KEEP_ALL", "KEEP_LAST", "LATCHED", "RELIABLE", "SENSOR_DATA", "STRING", "TRANSIENT_LOCAL",
    "TYPESTORE", "VOLATILE", "Attachment", "Qos", "Ros2Node", "Ros2Publisher", "Ros2Subscriber",
    "SampleInfo", "bool_msg", "dds_type_name", "decode_attachment", "decode_cdr",
    "domain_id_from_env", "encode_attachment", "encode_cdr", "entity_gid", "entity_token",
    "float64_multi_array", "joint_state", "joint_state_values", "mangle", "message",
    "node_token", "normalize_namespace", "resolve_topic", "ros2_session_config", "string_msg",
    "time_msg", "to_dict", "topic_key", "type_hash",
]
