"""JSON message codecs for the Zenoh keys, described by the JSON Schema files shipped in
``hydroarm/schemas/``."""

from __future__ import annotations

import json
import time
from importlib import resources
from typing import Any

import numpy as np

SCHEMA_VERSION = 1


def schema(name: str) -> dict:
    """A shipped JSON Schema: ``setpoint``, ``state``, ``estop``, ``events``,
    ``command_twist`` or ``command_joint_rates``."""
    text = resources.files("hydroarm").joinpath("schemas", f"{name}.schema.json").read_text()
    return json.loads(text)


def now_ns() -> int:
    """Wall-clock nanoseconds since the epoch (comparable between processes on one machine)."""
    return time.time_ns()


def _floats(values: np.ndarray) -> list[float]:
    return [float(v) for v in values]


def _setpoint_extras(source: str | None, continuous, actuator_kinds) -> dict[str, Any]:
    extra: dict[str, Any] = {}
    if actuator_kinds is not None:
        extra["actuator_kinds"] = list(actuator_kinds)
    if continuous is not None and any(continuous):
        extra["continuous"] = [bool(c) for c in continuous]
    if source is not None:
        extra["source"] = source
    return extra


def encode_setpoint(*, robot: str, seq: int, stamp_ns: int, kind: str, mode: str,
                    names: tuple[str, ...], position: np.ndarray, velocity: np.ndarray,
                    units: list[str], actuator_kinds: tuple[str, ...] | None = None,
                    source: str | None = None, continuous=None, epoch: int = 0,
                    controller: str | None = None) -> bytes:
    """One ``setpoint/joints`` or ``setpoint/actuators`` message.

    ``source`` names the dashboard that publishes it (a controller follows one);
    ``continuous`` flags the entries that turn without end (their position is not wrapped:
    it counts turns, and the limits do not apply to it); ``epoch`` counts the stream's
    re-syncs to the controller's measured state (between two epochs the setpoint may jump: to
    where the arm is; within one it never does); ``controller`` names the controller instance
    (its ``state`` source) the stream last re-synced to: a controller follows only setpoints
    that name it.
    """
    msg: dict[str, Any] = {
        "schema": SCHEMA_VERSION, "robot": robot, "seq": seq, "stamp_ns": stamp_ns,
        "kind": kind, "mode": mode, "epoch": int(epoch), "controller": controller,
        "names": list(names),
        "position": _floats(position), "velocity": _floats(velocity), "units": units,
        **_setpoint_extras(source, continuous, actuator_kinds),
    }
    return json.dumps(msg, separators=(",", ":")).encode()


class SetpointTemplate:
    """A setpoint message with everything but ``seq`` and ``stamp_ns`` filled in.

    ``fill(mode, position, velocity)`` gives a %-format string; the stream inserts
    ``seq`` and ``stamp_ns`` at the deadline (``text % (seq, stamp_ns)``), so the publish
    itself costs one string format. The result equals ``encode_setpoint``'s.
    """

    def __init__(self, robot: str, kind: str, names, units, actuator_kinds=None,
                 source: str | None = None, continuous=None):
        def js(v) -> str:
            return json.dumps(v, separators=(",", ":")).replace("%", "%%")

        self._head = (f'{{"schema":{SCHEMA_VERSION},"robot":{js(robot)},"seq":%d,'
                      f'"stamp_ns":%d,"kind":{js(kind)},"mode":')
        tail = f',"units":{js(list(units))}'
        for k, v in _setpoint_extras(source, continuous, actuator_kinds).items():
            tail += f',{js(k)}:{js(v)}'
        self._names = f',"names":{js(list(names))},"position":'
        self._tail = tail + "}"

    def fill(self, mode: str, position: np.ndarray, velocity: np.ndarray,
             epoch: int = 0, controller: str | None = None) -> str:
        return "".join((self._head, json.dumps(mode), ',"epoch":', str(int(epoch)),
                        ',"controller":', json.dumps(controller).replace("%", "%%"), self._names,
                        json.dumps(_floats(position), separators=(",", ":")), ',"velocity":',
                        json.dumps(_floats(velocity), separators=(",", ":")), self._tail))


def setpoint_template(*, robot: str, kind: str, names, units, actuator_kinds=None,
                      source: str | None = None, continuous=None) -> SetpointTemplate:
    """The template of one robot's ``setpoint/joints`` or ``setpoint/actuators`` messages."""
    return SetpointTemplate(robot, kind, names, units, actuator_kinds, source, continuous)


def encode_state(*, robot: str, seq: int, stamp_ns: int, mode: str, source: str,
                 joint_names, joints: np.ndarray, joint_velocity: np.ndarray,
                 actuator_names, actuators: np.ndarray, actuator_velocity: np.ndarray,
                 setpoint_seq: int | None, following: str | None = None) -> bytes:
    """One ``state`` message from a controller (``source``: its instance id)."""
    return json.dumps({
        "schema": SCHEMA_VERSION, "robot": robot, "seq": seq, "stamp_ns": stamp_ns,
        "mode": mode, "source": source, "following": following, "setpoint_seq": setpoint_seq,
        "joints": {"names": list(joint_names), "position": _floats(joints),
                   "velocity": _floats(joint_velocity)},
        "actuators": {"names": list(actuator_names), "position": _floats(actuators),
                      "velocity": _floats(actuator_velocity)},
    }, separators=(",", ":")).encode()


def encode_estop(*, robot: str, active: bool, reason: str, source: str,
                 dashboard: str | None = None, press: str | None = None) -> bytes:
    """An ``estop`` message; ``dashboard`` names the dashboard that relays it for a client,
    ``press`` identifies one press (it may reach a listener by two paths)."""
    msg = {"schema": SCHEMA_VERSION, "robot": robot, "stamp_ns": now_ns(), "active": active,
           "reason": reason, "source": source}
    if dashboard is not None:
        msg["dashboard"] = dashboard
    if press is not None:
        msg["press"] = press
    return json.dumps(msg, separators=(",", ":")).encode()


def encode_twist(*, lease: str | None, linear=(0.0, 0.0, 0.0), angular=(0.0, 0.0, 0.0),
                 frame: str = "base", enable: bool = True, seq: int = 0,
                 elbow_rate: float | None = None, elbow: str | None = None,
                 source: str | None = None) -> bytes:
    """A ``command/twist`` message (``command_twist.schema.json``)."""
    msg: dict[str, Any] = {"schema": SCHEMA_VERSION, "seq": seq, "stamp_ns": now_ns(),
                           "lease": lease, "frame": frame, "linear": _floats(linear),
                           "angular": _floats(angular), "enable": enable}
    if elbow_rate is not None:
        msg["elbow_rate"] = float(elbow_rate)
    if elbow is not None:
        msg["elbow"] = elbow
    if source is not None:
        msg["source"] = source
    return json.dumps(msg).encode()


def encode_joint_rates(*, lease: str | None, velocity, enable: bool = True, seq: int = 0,
                       source: str | None = None) -> bytes:
    """A ``command/joint_rates`` message (``command_joint_rates.schema.json``)."""
    msg: dict[str, Any] = {"schema": SCHEMA_VERSION, "seq": seq, "stamp_ns": now_ns(),
                           "lease": lease, "velocity": _floats(velocity), "enable": enable}
    if source is not None:
        msg["source"] = source
    return json.dumps(msg).encode()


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


