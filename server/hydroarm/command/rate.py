"""Rate commands as they arrive (Zenoh ``command/twist`` and ``command/joint_rates``, the
console page): checked and turned into the servo's ``RateCommand``. Pure.

A twist is ``{"schema": 1, "seq", "stamp_ns", "lease", "frame": "base" | "tool",
"linear": [vx, vy, vz] m/s, "angular": [wx, wy, wz] rad/s, "elbow_rate": m/s (hrm7),
"elbow": "hold" | "float" (hrm7), "enable": bool}``; joint rates ``{"lease", "enable",
"velocity": [...] rad/s}`` (the schemas: ``hydroarm/schemas/command_twist.schema.json`` and
``command_joint_rates.schema.json``). Anything else is refused: a message that is not what it
says moves nothing.
"""

from __future__ import annotations

import math

from ..motion import RateCommand
from ..motion.servo import BASE, FLOAT_ELBOW, HOLD_ELBOW, JOINTS, TOOL, TWIST

#: The two kinds of rate command, by the key they arrive on.
KINDS = {"twist": TWIST, "joint_rates": JOINTS}


class RateError(ValueError):
    """A rate message that cannot be followed (malformed, not finite, wrong size)."""


def lease_of(msg) -> str | None:
    """The lease a message carries (None if it has none or is not an object)."""
    if isinstance(msg, dict):
        lease = msg.get("lease")
        return lease if isinstance(lease, str) else None
    return None


def _finite(value, n: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise RateError(f"{what} must be {n} numbers")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise RateError(f"{what} must be {n} numbers")
        v = float(v)
        if not math.isfinite(v):
            raise RateError(f"{what} must be finite")
        out.append(v)
    return tuple(out)


def parse(kind: str, msg, dof: int, redundant: bool) -> tuple[bool, RateCommand]:
    """(enable, the command) of a decoded rate message; RateError if it is not one.

    ``kind`` is "twist" or "joint_rates". A disabled message is still checked whole: a
    publisher sending garbage learns it at once, not when it first enables."""
    if kind not in KINDS:
        raise RateError(f"unknown rate command {kind!r}")
    if not isinstance(msg, dict):
        raise RateError("a rate command is a JSON object")
    if msg.get("schema", 1) != 1:
        raise RateError(f"schema {msg.get('schema')!r} is not 1")
    enable = msg.get("enable")
    if not isinstance(enable, bool):
        raise RateError("enable must be true or false")
    for name in ("seq", "stamp_ns"):
        v = msg.get(name)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
            raise RateError(f"{name} must be an integer")
    if kind == "joint_rates":
        return enable, RateCommand(kind=JOINTS, velocity=_finite(msg.get("velocity"), dof,
                                                                 "velocity (rad/s)"))
    frame = msg.get("frame", BASE)
    if frame not in (BASE, TOOL):
        raise RateError("frame must be 'base' or 'tool'")
    linear = _finite(msg.get("linear", (0.0, 0.0, 0.0)), 3, "linear (m/s)")
    angular = _finite(msg.get("angular", (0.0, 0.0, 0.0)), 3, "angular (rad/s)")
    elbow_rate = msg.get("elbow_rate", 0.0)
    if elbow_rate is None:
        elbow_rate = 0.0
    (elbow_rate,) = _finite([elbow_rate], 1, "elbow_rate (m/s)")
    elbow = msg.get("elbow", HOLD_ELBOW)
    if elbow not in (HOLD_ELBOW, FLOAT_ELBOW):
        raise RateError("elbow must be 'hold' or 'float'")
    if not redundant and (elbow_rate != 0.0 or elbow == FLOAT_ELBOW):
        raise RateError("this arm has no elbow parameter")
    return enable, RateCommand(kind=TWIST, linear=linear, angular=angular, frame=frame,
                               elbow_rate=elbow_rate, elbow=elbow)


def describe(cmd: RateCommand) -> dict:
    """The command as JSON-able numbers (for events and the status)."""
    if cmd.kind == JOINTS:
        return {"kind": "joint_rates", "velocity": list(cmd.velocity)}
    return {"kind": "twist", "frame": cmd.frame, "linear": list(cmd.linear),
            "angular": list(cmd.angular), "elbow_rate": cmd.elbow_rate, "elbow": cmd.elbow}
