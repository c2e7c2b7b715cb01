"""The Zenoh side: key expressions, JSON message codecs, session configuration.

Keys, all under ``hydroarm/<robot>/``:

* ``setpoint/joints``, ``setpoint/actuators``: every motion tick, same ``seq`` and ``stamp_ns``.
* ``state``: the controller's measured joints and actuators.
* ``estop``: e-stop raised or released (latched state, published on change and once a second).
* ``alive/dashboard``, ``alive/controller``: liveliness tokens.

Payloads are JSON objects described by the JSON Schema files in ``hydroarm/schemas/``.
"""

from __future__ import annotations

import json
import time
from importlib import resources
from typing import Any

import numpy as np
import zenoh

PREFIX = "hydroarm"
SCHEMA_VERSION = 1


def key(robot: str, name: str) -> str:
    """``hydroarm/<robot>/<name>``."""
    return f"{PREFIX}/{robot}/{name}"


def schema(name: str) -> dict:
    """A shipped JSON Schema: ``setpoint``, ``state`` or ``estop``."""
    text = resources.files("hydroarm").joinpath("schemas", f"{name}.schema.json").read_text()
    return json.loads(text)


def now_ns() -> int:
    """Wall-clock nanoseconds since the epoch (comparable between processes on one machine)."""
    return time.time_ns()


def _floats(values: np.ndarray) -> list[float]:
    return [float(v) for v in values]


def encode_setpoint(*, robot: str, seq: int, stamp_ns: int, kind: str, mode: str,
                    names: tuple[str, ...], position: np.ndarray, velocity: np.ndarray,
                    units: list[str], actuator_kinds: tuple[str, ...] | None = None) -> bytes:
    """One ``setpoint/joints`` or ``setpoint/actuators`` message."""
    msg: dict[str, Any] = {
        "schema": SCHEMA_VERSION, "robot": robot, "seq": seq, "stamp_ns": stamp_ns,
        "kind": kind, "mode": mode, "names": list(names),
        "position": _floats(position), "velocity": _floats(velocity), "units": units,
    }
    if actuator_kinds is not None:
        msg["actuator_kinds"] = list(actuator_kinds)
    return json.dumps(msg, separators=(",", ":")).encode()


def encode_state(*, robot: str, seq: int, stamp_ns: int, mode: str, source: str,
                 joint_names, joints: np.ndarray, joint_velocity: np.ndarray,
                 actuator_names, actuators: np.ndarray, actuator_velocity: np.ndarray,
                 setpoint_seq: int | None) -> bytes:
    """One ``state`` message from a controller."""
    return json.dumps({
        "schema": SCHEMA_VERSION, "robot": robot, "seq": seq, "stamp_ns": stamp_ns,
        "mode": mode, "source": source, "setpoint_seq": setpoint_seq,
        "joints": {"names": list(joint_names), "position": _floats(joints),
                   "velocity": _floats(joint_velocity)},
        "actuators": {"names": list(actuator_names), "position": _floats(actuators),
                      "velocity": _floats(actuator_velocity)},
    }, separators=(",", ":")).encode()


def encode_estop(*, robot: str, active: bool, reason: str, source: str) -> bytes:
    return json.dumps({"schema": SCHEMA_VERSION, "robot": robot, "stamp_ns": now_ns(),
                       "active": active, "reason": reason, "source": source},
                      separators=(",", ":")).encode()


def decode(payload: bytes | bytearray | memoryview) -> dict:
    """A JSON object from a payload; ValueError if it is not one."""
    msg = json.loads(bytes(payload))
    if not isinstance(msg, dict):
        raise ValueError("payload is not a JSON object")
    return msg


def actuator_units(kinds: tuple[str, ...]) -> tuple[list[str], list[str]]:
    """Position and velocity units per actuator kind."""
    pos = ["rad" if k == "rotary" else "m" for k in kinds]
    return pos, [u + "/s" for u in pos]


def session_config(*, listen: list[str] | None = None, connect: list[str] | None = None,
                   mode: str = "peer", config_file: str | None = None) -> zenoh.Config:
    """A Zenoh config. Default: peer, multicast scouting off, listening on loopback only.

    A ``config_file`` (Zenoh's JSON5 format) replaces the defaults; ``listen``/``connect``
    still apply on top of it.
    """
    cfg = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if not config_file:
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("listen/endpoints", json.dumps(listen or ["tcp/127.0.0.1:0"]))
        cfg.insert_json5("connect/endpoints", json.dumps(connect or []))
    else:
        if listen is not None:
            cfg.insert_json5("listen/endpoints", json.dumps(listen))
        if connect is not None:
            cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


def open_session(cfg: zenoh.Config) -> zenoh.Session:
    """Open a session; say clearly which endpoint failed if it cannot."""
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise RuntimeError(f"cannot open the Zenoh session: {exc}") from exc


def publisher(session: zenoh.Session, key_expr: str) -> zenoh.Publisher:
    """A JSON publisher that blocks rather than drops under congestion (no lost setpoints)."""
    return session.declare_publisher(
        key_expr, encoding=zenoh.Encoding.APPLICATION_JSON,
        congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.REAL_TIME,
        express=True)
