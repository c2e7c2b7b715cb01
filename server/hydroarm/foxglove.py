"""Live view in Foxglove: a Foxglove WebSocket server fed by a Zenoh subscription of its own.

``FoxgloveBridge`` republishes every key under ``hydroarm/<robot>/`` as a Foxglove channel of
the same name (JSON messages with the shipped JSON Schemas, ``jsonschema`` encoding), the
liveliness tokens as ``hydroarm/<robot>/alive``, and the arm's link frames as
``foxglove.FrameTransforms`` on ``/tf`` (forward kinematics of the commanded joints, frames
``link0`` .. ``link<dof>`` and ``tool`` under ``base``) and ``/tf_measured`` (the controller's
measured joints, the same frames prefixed ``measured/``): Foxglove's 3D, Plot and State panels
then show a running session. It binds 127.0.0.1 by default (the protocol has no
authentication: reach it through an SSH tunnel, not an open port).
"""

from __future__ import annotations

import json
import logging
import threading
import time

import foxglove
import numpy as np
import zenoh
from foxglove.channels import FrameTransformsChannel
from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp, Vector3

from . import bus
from .children import Child, dialing_config
from .kinematics.rotations import matrix_to_quat
from .record import LIVELINESS_SCHEMA, schema_name_for, shipped_schemas
from .robot import Robot

log = logging.getLogger("hydroarm.foxglove")

DEFAULT_PORT = 8765
KNOWN_KEYS = ("setpoint/joints", "setpoint/actuators", "state", "estop", "events",
              "command/twist", "command/joint_rates")


def frame_chain(arm: Robot, q: np.ndarray, prefix: str = "") -> list[tuple]:
    """The arm's kinematic chain at q, each frame relative to the one before (so Foxglove
    draws the chain): ``[(parent, child, translation (3,), quaternion wxyz (4,)), ...]`` for
    base -> link0 -> ... -> link<dof> -> tool."""
    F = arm.frames(np.asarray(q, dtype=float))  # (dof + 2, 4, 4), base-to-frame
    rel = np.empty_like(F)
    rel[0] = F[0]
    rel[1:] = np.linalg.inv(F[:-1]) @ F[1:]
    names = [f"{prefix}link{i}" for i in range(arm.dof + 1)] + [f"{prefix}tool"]
    parents = [f"{prefix}base", *names[:-1]]
    quats = matrix_to_quat(rel[:, :3, :3])
    return list(zip(parents, names, rel[:, :3, 3], quats, strict=True))


def frame_transforms(arm: Robot, q: np.ndarray, stamp_ns: int,
                     prefix: str = "") -> FrameTransforms:
    """``frame_chain`` as a ``foxglove.FrameTransforms`` message stamped ``stamp_ns``."""
    ts = Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)
    return FrameTransforms(transforms=[
        FrameTransform(timestamp=ts, parent_frame_id=parent, child_frame_id=child,
                       translation=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                       rotation=Quaternion(x=float(w[1]), y=float(w[2]), z=float(w[3]),
                                           w=float(w[0])))
        for parent, child, p, w in frame_chain(arm, q, prefix)])


class FoxgloveBridge:
    """Zenoh in, Foxglove WebSocket out (see the module docstring)."""

    def __init__(self, arm: Robot | str, config: zenoh.Config, *, host: str = "127.0.0.1",
                 port: int = DEFAULT_PORT, tf_rate_hz: float = 50.0):
        from . import load_robot

        self.arm = arm if isinstance(arm, Robot) else load_robot(arm)
        self.host, self.port = host, port
        self._config = config
        self._tf_period_ns = int(1e9 / tf_rate_hz)
        self._last_tf = {"commanded": 0, "measured": 0}
        self._lock = threading.Lock()
        self._channels: dict[str, foxglove.Channel] = {}
        self._session: zenoh.Session | None = None
        self.server = None
        self.received = 0

    def start(self) -> FoxgloveBridge:
        self._context = foxglove.Context()
        self.server = foxglove.start_server(name=f"hydroarm {self.arm.id}", host=self.host,
                                            port=self.port, context=self._context)
        self.port = self.server.port
        self._schemas = shipped_schemas()
        for name in KNOWN_KEYS:  # advertised from the start, so a layout finds them
            self._channel(bus.key(self.arm.id, name))
        self._alive = foxglove.Channel(
            bus.key(self.arm.id, "alive"), message_encoding="json", context=self._context,
            schema=foxglove.Schema(name="hydroarm.liveliness", encoding="jsonschema",
                                   data=json.dumps(LIVELINESS_SCHEMA).encode()))
        self._tf = FrameTransformsChannel("/tf", context=self._context)
        self._tf_measured = FrameTransformsChannel("/tf_measured", context=self._context)
        self._session = s = bus.open_session(self._config)
        robot = self.arm.id
        self._subs = [
            s.declare_subscriber(bus.key(robot, "**"), self._on_sample),
            s.liveliness().declare_subscriber(bus.key(robot, "alive/**"), self._on_alive,
                                              history=True),
        ]
        log.info("Foxglove WebSocket server on ws://%s:%d (%s)", self.host, self.port,
                 bus.key(robot, "**"))
        return self

    def stop(self) -> None:
        if self._session is not None:
            for sub in self._subs:
                sub.undeclare()
            self._session.close()
            self._session = None
        if self.server is not None:
            self.server.stop()
            self.server = None

    def __enter__(self) -> FoxgloveBridge:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _channel(self, key: str) -> foxglove.Channel:
        with self._lock:
            ch = self._channels.get(key)
            if ch is None:
                shipped = schema_name_for(key.removeprefix(bus.key(self.arm.id, "")),
                                          set(self._schemas))
                schema = None if shipped is None else foxglove.Schema(
                    name=f"hydroarm.{shipped}", encoding="jsonschema",
                    data=self._schemas[shipped])
                ch = foxglove.Channel(key, schema=schema, message_encoding="json",
                                      context=self._context)
                self._channels[key] = ch
            return ch

    # -- Zenoh callbacks -----------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        self.received += 1
        try:
            self._channel(key).log(payload, log_time=now)
        except Exception as exc:  # a bad payload must not end the bridge
            log.debug("not forwarded (%s): %s", key, exc)
            return
        if key == bus.key(self.arm.id, "setpoint/joints"):
            self._maybe_tf("commanded", payload, now, lambda m: m["position"])
        elif key == bus.key(self.arm.id, "state"):
            self._maybe_tf("measured", payload, now, lambda m: m["joints"]["position"])

    def _maybe_tf(self, which: str, payload: bytes, now: int, joints) -> None:
        if now - self._last_tf[which] < self._tf_period_ns:
            return
        try:
            msg = json.loads(payload)
            q = np.asarray(joints(msg), dtype=float)
            stamp = int(msg.get("stamp_ns", now))
            tf = frame_transforms(self.arm, q, stamp,
                                  prefix="" if which == "commanded" else "measured/")
        except (ValueError, KeyError, TypeError) as exc:
            log.debug("no frames from a %s message: %s", which, exc)
            return
        self._last_tf[which] = now
        (self._tf if which == "commanded" else self._tf_measured).log(tf, log_time=now)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        now = time.time_ns()
        self._alive.log({"key": str(sample.key_expr),
                         "alive": sample.kind == zenoh.SampleKind.PUT, "stamp_ns": now},
                        log_time=now)


# -- in a process of its own (for `serve --foxglove`) --------------------------------------------
def _bridge(robot: str, config_json: str, host: str, port: int) -> FoxgloveBridge:
    return FoxgloveBridge(robot, zenoh.Config.from_json5(config_json), host=host,
                          port=port).start()


def start_foxglove_process(robot: str, config: zenoh.Config | str, *, host: str = "127.0.0.1",
                           port: int = DEFAULT_PORT, connect: list[str] | None = None) -> Child:
    """Run a ``FoxgloveBridge`` in its own process (``hydroarm.children.Child``).

    As ``start_recorder_process``: the config's listen endpoints are dropped and ``connect``
    replaces its connect endpoints (e.g. with the dashboard's own listen endpoint).
    """
    return Child("hydroarm-foxglove", _bridge, robot, dialing_config(config, connect), host,
                 port)
