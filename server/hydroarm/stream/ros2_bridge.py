"""hydroarm as a ROS 2 node over rmw_zenoh, inside the stream process (``serve --ros2``).

The setpoints go out as ROS 2 topics from where they are made, every tick, beside the JSON
keys (which stay as they are). ``StreamNode`` creates one ``Ros2Bridge`` on its own Zenoh
session and calls it at a few marked points:

* ``prepare(sp)`` just before the deadline, after the JSON is encoded: the tick's positions
  and velocities are written into CDR templates of the JointStates (and of the forward
  command) that rosbags serialised once at start (the same bytes, checked then);
* ``publish(stamp_ns)`` right after the JSON puts at the deadline: the tick's stamp is written
  into the ready CDR (8 bytes at a fixed offset) and the samples are put. The ROS side thus
  adds only its puts after the deadline, never a serialisation, and the JSON setpoints go
  first, as without ROS (the stamp is only known at the deadline, and must equal the JSON's);
* ``publish_estop(active)`` where the node publishes the JSON e-stop (on a change, and once a
  second while latched);
* ``on_native_token`` / ``native_state_allowed`` from the node's hydroarm controller
  callbacks: the bridge decides which controller the ``Commander``'s link follows (below).

Topics (node ``/hydroarm/<robot>/dashboard``): ``/hydroarm/<robot>/joint_setpoints`` and
``actuator_setpoints`` (``sensor_msgs/msg/JointState``, header stamp = the JSON ``stamp_ns``,
attachment source timestamp the same), ``--ros2-forward-topic`` (``std_msgs/msg/
Float64MultiArray``, the commanded joints in URDF order = the model's order, attachment stamp
= the tick's), ``/robot_description`` (``std_msgs/msg/String``, transient local depth 1: the
URDF with ``file://`` mesh URIs into ``robot_description_dir``), ``/hydroarm/<robot>/estop``
(``std_msgs/msg/Bool``, both ways) and ``/joint_states`` (in). The tick topics are reliable
keep-last 10 with what rmw_zenoh does for them: congestion control DROP (a slow ROS
subscriber can never hold up the tick; the JSON setpoints keep BLOCK) and no express flag.

**Which controller.** The link is online from a hydroarm ``state`` controller (its
``alive/controller`` token) or from a ROS one (the liveliness token of a publisher of
``/joint_states``, i.e. the ``MP`` token rmw_zenoh declares for it, and its samples). One rule
when both are there: **the hydroarm controller wins**. ``/joint_states`` counts only while no
``alive/controller`` token is alive; a hand-over either way is the old controller's token
going (offline, hold, feedback dropped) and the new one's appearing (online at its first
state, bumpless re-sync from it), exactly as a controller restart. Samples of the controller
not in charge are ignored (counted).

**E-stop from ROS.** ``true`` on ``/hydroarm/<robot>/estop`` from any other ROS publisher
latches it through the ``Commander`` (source ``ros2 <node>``, the node found from the
sample's publisher GID among the topic's publisher tokens); ``false`` never releases it:
releasing needs the lease (REST or the console).
"""

from __future__ import annotations

import hashlib
import logging
import os
import struct
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from .. import bus
from ..bus import ros2

if TYPE_CHECKING:
    from ..motion import Setpoint
    from ..robot import Robot
    from .node import StreamNode

log = logging.getLogger("hydroarm.stream.ros2")

JOINT_STATES_TOPIC = "/joint_states"
NODE_NAME = "dashboard"
#: Where the header stamp (int32 sec, uint32 nanosec) of a JointState sits in its CDR: right
#: after the 4-byte encapsulation header (the header is the message's first field).
STAMP_OFFSET = 4
_STAMP = struct.Struct("<iI")
#: How many ticks of timings make one summary in ``node.stats["ros2"]`` (about 1 s of ticks).
SUMMARY_MIN_TICKS = 100
HYDROARM, ROS = "hydroarm", "ros2"


def session_config(cfg: zenoh.Config) -> zenoh.Config:
    """The stream's Zenoh config plus what rmw_zenoh sets for transient local (timestamps)."""
    return ros2.ros2_session_config(cfg)


# -- the robot description -------------------------------------------------------------------
def cache_root() -> Path:
    """``$XDG_CACHE_HOME/hydroarm`` (default ``~/.cache/hydroarm``)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "hydroarm"


def robot_description_dir(arm: Robot, cache_dir: str | Path | None = None) -> Path:
    """``<cache>/urdf/<robot>-<12 hex of the URDF's sha256>``: one folder per geometry, so
    two dashboards of one model share it and two models of one id do not."""
    from ..urdf import urdf_xml

    digest = hashlib.sha256(urdf_xml(arm).encode()).hexdigest()[:12]
    root = Path(cache_dir) if cache_dir else cache_root()
    return (root / "urdf" / f"{arm.id}-{digest}").resolve()


def robot_description(arm: Robot, cache_dir: str | Path | None = None) -> tuple[str, Path]:
    """The URDF for ``/robot_description`` and its folder: ``write_urdf`` into
    ``robot_description_dir`` (rewritten at every start: the same bytes for the same model),
    meshes named by ``file://`` URIs so RViz on this machine finds them."""
    from ..urdf import write_urdf

    out = robot_description_dir(arm, cache_dir)
    path = write_urdf(arm, out, mesh_uri_prefix=(out / "meshes").as_uri() + "/")
    return path.read_text(), out


# -- pure helpers ------------------------------------------------------------------------------
def state_from_joint_state(arm: Robot, msg: Any, source: str, seq: int) -> dict:
    """A ``sensor_msgs/msg/JointState`` as the dict of a hydroarm ``state`` message: joints by
    name in model order, actuators from ``arm.actuators(q)`` (speeds through the actuator
    Jacobian). No velocities in the message: zeros. ValueError/KeyError if it does not fit."""
    q, qd = ros2.joint_state_values(msg, arm.joint_names)
    if qd is None:
        qd = np.zeros(arm.dof)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd))):
        raise ValueError("non-finite joints")
    x = arm.actuators(q)
    xd = arm.actuator_jacobian(q) @ qd
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(xd))):
        raise ValueError("joints outside the actuators' reach")
    stamp = msg.header.stamp
    return {"schema": bus.SCHEMA_VERSION, "robot": arm.id, "seq": int(seq),
            "stamp_ns": int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec),
            "mode": "following", "source": source, "setpoint_seq": None,
            "joints": {"names": list(arm.joint_names), "position": q.tolist(),
                       "velocity": qd.tolist()},
            "actuators": {"names": list(arm.actuator_names), "position": x.tolist(),
                          "velocity": xd.tolist()}}


def publisher_token_expr(domain_id: int, topic: str, msg_type: str) -> str:
    """A liveliness key expression matching every rmw_zenoh publisher (MP) token of
    ``topic`` with ``msg_type`` (any session, node, enclave, namespace and QoS)."""
    return "/".join([ros2.ADMIN_SPACE, str(int(domain_id)), "*", "*", "*", ros2.PUBLISHER,
                     "*", "*", "*", ros2.mangle(topic), ros2.mangle(ros2.dds_type_name(msg_type)),
                     ros2.mangle(ros2.type_hash(msg_type)), "*"])


def node_of_token(key: str) -> str:
    """The fully qualified node name in an entity's liveliness key (``/ns/node``)."""
    parts = key.split("/")
    namespace, node = parts[7].replace("%", "/"), parts[8]
    return f"{namespace.rstrip('/')}/{node}"


def _offset_of(payload: bytes, values: np.ndarray) -> int:
    """Where the float64 block ``values`` sits in ``payload`` (it must be there once)."""
    raw = values.astype("<f8").tobytes()
    at = payload.find(raw)
    if at < 0 or payload.find(raw, at + 1) >= 0:
        raise RuntimeError("cannot locate a float64 block in the CDR")
    return at


class JointStateCdr:
    """A JointState's CDR as a template: rosbags serialises it once; per tick the positions,
    velocities (``encode``) and the header stamp (``stamped``) are written into it in place.
    Same bytes as rosbags' (checked at construction), a few microseconds instead of ~15."""

    def __init__(self, names):
        self.names = list(names)
        n = len(self.names)
        probe_p = 1.0 / 3.0 + np.arange(n)  # distinct values, found by their bytes
        probe_v = -1.0 / 7.0 - np.arange(n)
        probe = ros2.encode_cdr(ros2.joint_state(self.names, probe_p, probe_v, stamp_ns=0),
                                ros2.JOINT_STATE)
        self._buf = bytearray(ros2.encode_cdr(
            ros2.joint_state(self.names, np.zeros(n), np.zeros(n), stamp_ns=0),
            ros2.JOINT_STATE))
        self._pos = np.frombuffer(self._buf, "<f8", n, _offset_of(probe, probe_p))
        self._vel = np.frombuffer(self._buf, "<f8", n, _offset_of(probe, probe_v))
        rng = np.random.default_rng(0)
        p, v, stamp = rng.normal(size=n), rng.normal(size=n), 1_700_000_000_123_456_789
        self.encode(p, v)
        if self.stamped(stamp) != ros2.encode_cdr(ros2.joint_state(self.names, p, v, stamp),
                                                  ros2.JOINT_STATE):
            raise RuntimeError("the JointState template does not match rosbags' CDR")

    def encode(self, position: np.ndarray, velocity: np.ndarray) -> None:
        self._pos[:] = position
        self._vel[:] = velocity

    def stamped(self, stamp_ns: int) -> bytes:
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        _STAMP.pack_into(self._buf, STAMP_OFFSET, sec, nanosec)
        return bytes(self._buf)


class Float64ArrayCdr:
    """A one-dimensional ``Float64MultiArray`` of fixed size as a template (as above)."""

    def __init__(self, size: int):
        probe_v = 1.0 / 3.0 + np.arange(size)
        probe = ros2.encode_cdr(ros2.float64_multi_array(probe_v), ros2.FLOAT64_MULTI_ARRAY)
        self._buf = bytearray(ros2.encode_cdr(ros2.float64_multi_array(np.zeros(size)),
                                              ros2.FLOAT64_MULTI_ARRAY))
        self._data = np.frombuffer(self._buf, "<f8", size, _offset_of(probe, probe_v))
        v = np.random.default_rng(1).normal(size=size)
        if self.encode(v) != ros2.encode_cdr(ros2.float64_multi_array(v),
                                             ros2.FLOAT64_MULTI_ARRAY):
            raise RuntimeError("the Float64MultiArray template does not match rosbags' CDR")

    def encode(self, values: np.ndarray) -> bytes:
        self._data[:] = values
        return bytes(self._buf)


# -- the bridge --------------------------------------------------------------------------------
class Ros2Bridge:
    """The stream's ROS 2 node: setpoint topics every tick, the robot description, the e-stop
    both ways and ``/joint_states`` as a controller."""

    def __init__(self, node: StreamNode):
        s = node.settings
        self._node = node
        self.arm = arm = node.arm
        self._lock = node.lock
        self._commander = node.commander
        self.domain_id = int(s.ros2_domain_id)
        base = f"/hydroarm/{arm.id}"
        self.description, self.description_dir = robot_description(arm, s.ros2_cache_dir
                                                                   or None)
        self.ros = rn = ros2.Ros2Node(node.session, self.domain_id, NODE_NAME, base)
        # rmw_zenoh's choices for these QoS: DROP, not express (batched by Zenoh's tx thread;
        # express puts had a 10x worse p99 in the stream at 1 kHz, benchmarks/ros2_stream.py)
        tick = dict(congestion_control=zenoh.CongestionControl.DROP, express=False)
        self._pub_joints = rn.publisher(f"{base}/joint_setpoints", ros2.JOINT_STATE, **tick)
        self._pub_actuators = rn.publisher(f"{base}/actuator_setpoints", ros2.JOINT_STATE,
                                           **tick)
        self._pub_forward = None
        if s.ros2_forward_topic:
            self._pub_forward = rn.publisher(ros2.resolve_topic(s.ros2_forward_topic),
                                             ros2.FLOAT64_MULTI_ARRAY, **tick)
        self._pub_description = rn.publisher("/robot_description", ros2.STRING, ros2.LATCHED)
        self.estop_topic = f"{base}/estop"
        self._pub_estop = rn.publisher(self.estop_topic, ros2.BOOL, ros2.LATCHED)
        self._joints = JointStateCdr(arm.joint_names)
        self._actuators = JointStateCdr(arm.actuator_names)
        self._forward = Float64ArrayCdr(arm.dof)
        self._forward_cdr = b""
        self._prepared: Setpoint | None = None
        # controller arbitration (all under node.lock)
        self._native = False
        self._ros_publishers: dict[str, tuple[bytes, str]] = {}  # token -> (gid, node)
        self._estop_publishers: dict[bytes, str] = {}  # gid -> node
        self.counts = {"joint_states": 0, "joint_states_ignored": 0, "joint_states_bad": 0,
                       "estop_true": 0, "estop_false": 0}
        self._warned_bad = 0.0
        self._prepare_s: list[float] = []
        self._publish_s: list[float] = []
        self._summary_every = max(SUMMARY_MIN_TICKS, int(node.rate_hz))
        self._closed = False
        lv = node.session.liveliness()
        self._lv_subs = [
            lv.declare_subscriber(publisher_token_expr(self.domain_id, JOINT_STATES_TOPIC,
                                                       ros2.JOINT_STATE),
                                  self._on_joint_states_token, history=True),
            lv.declare_subscriber(publisher_token_expr(self.domain_id, self.estop_topic,
                                                       ros2.BOOL),
                                  self._on_estop_token, history=True),
        ]
        rn.subscriber(self.estop_topic, ros2.BOOL, self._on_estop, ignore_local=True)
        rn.subscriber(JOINT_STATES_TOPIC, ros2.JOINT_STATE, self._on_joint_states,
                      ros2.SENSOR_DATA)
        self._pub_description.put(ros2.string_msg(self.description))
        self._pub_estop.put(ros2.bool_msg(False))  # late joiners learn the state at once
        log.info("ROS 2 node %s/%s on domain %d; /robot_description meshes in %s", base,
                 NODE_NAME, self.domain_id, self.description_dir)

    # -- the tick (the stream's tick thread) ----------------------------------------------------
    def prepare(self, sp: Setpoint) -> None:
        """Before the deadline: the CDR of this tick's setpoints (at rest: kept as it is)."""
        t0 = time.perf_counter()
        if sp is not self._prepared:
            self._joints.encode(sp.joints, sp.joint_velocity)
            self._actuators.encode(sp.actuators, sp.actuator_velocity)
            if self._pub_forward is not None:
                self._forward_cdr = self._forward.encode(sp.joints)
            self._prepared = sp
        self._prepare_s.append(time.perf_counter() - t0)

    def publish(self, stamp_ns: int) -> None:
        """At the deadline, after the JSON puts: the stamp written in, the samples put."""
        t0 = time.perf_counter()
        try:
            self._pub_joints.put_cdr(self._joints.stamped(stamp_ns), stamp_ns)
            self._pub_actuators.put_cdr(self._actuators.stamped(stamp_ns), stamp_ns)
            if self._pub_forward is not None:
                self._pub_forward.put_cdr(self._forward_cdr, stamp_ns)
        except zenoh.ZError as exc:  # the session is closing
            log.debug("ROS 2 setpoints not published: %s", exc)
        self._publish_s.append(time.perf_counter() - t0)
        if len(self._publish_s) >= self._summary_every:
            self._summarise()

    def publish_estop(self, active: bool) -> None:
        """The latched state, where the node publishes its JSON e-stop."""
        try:
            self._pub_estop.put(ros2.bool_msg(active))
        except zenoh.ZError as exc:
            log.error("could not publish the ROS 2 e-stop: %s", exc)

    def _summarise(self) -> None:
        """Timings of the last ~second into ``node.stats["ros2"]`` (status, GET /api/state)."""
        prep = np.asarray(self._prepare_s) * 1e6
        pub = np.asarray(self._publish_s) * 1e6
        self._prepare_s, self._publish_s = [], []
        p = np.percentile
        self._node.stats["ros2"] = {
            "ticks": int(pub.size), "controller": self._source(),
            "prepare_us": {"p50": float(p(prep, 50)), "p99": float(p(prep, 99)),
                           "max": float(prep.max())},
            "publish_us": {"p50": float(p(pub, 50)), "p99": float(p(pub, 99)),
                           "max": float(pub.max())},
            **self.counts}

    # -- which controller (node.lock held) --------------------------------------------------
    def _source(self) -> str | None:
        if self._native:
            return HYDROARM
        return ROS if self._ros_publishers else None

    def _switch(self, before: str | None, now: float) -> None:
        after = self._source()
        if after == before:
            return
        c = self._commander
        if before is not None:  # the old controller's presence goes: offline, feedback dropped
            c.on_controller_token(False, now)
        if after is not None:  # the new one's comes: online with its first state
            c.on_controller_token(True, now)
        log.info("controller source: %s -> %s", before, after)

    def on_native_token(self, alive: bool, now: float) -> None:
        """The hydroarm ``alive/controller`` token came or went (called with node.lock)."""
        before = self._source()
        self._native = alive
        self._switch(before, now)

    def native_state_allowed(self) -> bool:
        """Whether a hydroarm ``state`` sample may reach the Commander (node.lock held): not
        while a ROS controller is the one in charge."""
        return self._source() != ROS

    # -- Zenoh callbacks (Zenoh's threads) ----------------------------------------------------
    def _on_joint_states_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        now = time.monotonic()
        with self._lock:
            before = self._source()
            if sample.kind == zenoh.SampleKind.PUT:
                self._ros_publishers[key] = (ros2.entity_gid(key), node_of_token(key))
            else:
                self._ros_publishers.pop(key, None)
            self._switch(before, now)

    def _on_estop_token(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        gid = ros2.entity_gid(key)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._estop_publishers[gid] = node_of_token(key)
            else:
                self._estop_publishers.pop(gid, None)

    def _on_estop(self, msg: Any, info: ros2.SampleInfo) -> None:
        gid = info.attachment.publisher_gid
        with self._lock:
            if not msg.data:  # false never releases: that needs the lease
                self.counts["estop_false"] += 1
                return
            self.counts["estop_true"] += 1
            who = self._estop_publishers.get(gid) or f"publisher {gid.hex()}"
            self._commander.estop(f"ROS 2 e-stop on {self.estop_topic}", f"ros2 {who}",
                                  bus.now_ns(), record_repeat=False)

    def _on_joint_states(self, msg: Any, info: ros2.SampleInfo) -> None:
        if self._source() != ROS:  # cheap early look; decided again under the lock
            self.counts["joint_states_ignored"] += 1
            return
        try:
            state = state_from_joint_state(self.arm, msg, "ros2",
                                           info.attachment.sequence_number)
        except (KeyError, ValueError) as exc:
            self.counts["joint_states_bad"] += 1
            if time.monotonic() - self._warned_bad > 5.0:
                self._warned_bad = time.monotonic()
                log.warning("ignored a /joint_states sample: %s", exc)
            return
        with self._lock:
            if self._source() != ROS:
                self.counts["joint_states_ignored"] += 1
                return
            self.counts["joint_states"] += 1
            gid = info.attachment.publisher_gid
            state["source"] = "ros2 " + next(
                (n for g, n in self._ros_publishers.values() if g == gid),
                f"publisher {gid.hex()}")
            self._commander.on_controller_state(state, time.monotonic())

    def close(self) -> None:
        """Undeclare the node's entities and tokens (the session is the stream's)."""
        if self._closed:
            return
        self._closed = True
        for sub in self._lv_subs:
            sub.undeclare()
        self.ros.close()
