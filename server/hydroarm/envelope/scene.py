"""The scene around the arm: the ground plane and keep-out zones, in the base frame, metres.

A scene is plain data, validated on the way in, from a dict (the REST body of ``PUT
/api/scene``) or a TOML file of the same shape::

    ground_z = 0.0                      # the floor; below it is forbidden (default 0)

    [[zones]]
    name = "truck"
    box = { center = [1.6, 0.0, 0.6], size = [1.2, 2.4, 1.2] }   # axis-aligned, full sizes

    [[zones]]
    name = "operator"
    cylinder = { center = [0.0, -1.5, 0.9], radius = 0.4, height = 1.8 }  # vertical axis;
                                                                 # center = mid height
    [[zones]]
    name = "lamp"
    sphere = { center = [0.5, 0.8, 1.8], radius = 0.2 }

Errors raise ``SceneError`` whose message starts with the field, e.g. ``zones[2].box.size[1]:
must be > 0, got -0.5``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: Zone shapes and the fields each one takes.
SHAPES: dict[str, tuple[str, ...]] = {
    "box": ("center", "size"),
    "sphere": ("center", "radius"),
    "cylinder": ("center", "radius", "height"),
}
#: The per-tick cost grows with the number of zones; this keeps it bounded.
MAX_ZONES = 64
#: Coordinates further than this from the base (m) are surely a unit mistake.
MAX_COORDINATE = 1000.0


class SceneError(ValueError):
    """A scene that is malformed; the message names the field (``zones[2].box.size[1]``)."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field


@dataclass(frozen=True)
class Zone:
    """One keep-out zone. ``size`` for a box (full edge lengths); radius/height otherwise."""

    name: str
    shape: str  # "box" | "sphere" | "cylinder"
    center: tuple[float, float, float]
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    height: float | None = None

    @property
    def label(self) -> str:
        """How the zone is named in messages: ``zone 'truck'``."""
        return f"zone {self.name!r}"

    def to_dict(self) -> dict[str, Any]:
        geom: dict[str, Any] = {"center": list(self.center)}
        if self.shape == "box":
            geom["size"] = list(self.size or ())
        else:
            geom["radius"] = self.radius
            if self.shape == "cylinder":
                geom["height"] = self.height
        return {"name": self.name, self.shape: geom}

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Which points (..., 3) are inside the zone (boundary included)."""
        d = np.asarray(points, dtype=float) - np.asarray(self.center)
        if self.shape == "box":
            return np.all(np.abs(d) <= 0.5 * np.asarray(self.size), axis=-1)
        if self.shape == "sphere":
            return np.linalg.norm(d, axis=-1) <= self.radius
        return (np.hypot(d[..., 0], d[..., 1]) <= self.radius) & (np.abs(d[..., 2])
                                                                  <= 0.5 * self.height)


@dataclass(frozen=True)
class Scene:
    """Ground height and keep-out zones (names unique)."""

    ground_z: float = 0.0
    zones: tuple[Zone, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """The REST/TOML shape, ready for JSON."""
        return {"ground_z": self.ground_z, "zones": [z.to_dict() for z in self.zones]}

    def zone(self, name: str) -> Zone:
        for z in self.zones:
            if z.name == name:
                return z
        raise KeyError(name)

    @classmethod
    def from_dict(cls, data: Any) -> Scene:
        """Validate a dict of the REST/TOML shape; raises ``SceneError`` naming the field."""
        if not isinstance(data, dict):
            raise SceneError("", f"a scene must be an object, got {type(data).__name__}")
        unknown = sorted(set(data) - {"ground_z", "zones"})
        if unknown:
            raise SceneError(unknown[0], "unknown field (a scene has ground_z and zones)")
        ground = _number(data.get("ground_z", 0.0), "ground_z")
        zones_in = data.get("zones", [])
        if not isinstance(zones_in, list | tuple):
            raise SceneError("zones", "must be a list")
        if len(zones_in) > MAX_ZONES:
            raise SceneError("zones", f"at most {MAX_ZONES} zones, got {len(zones_in)}")
        zones, seen = [], {}
        for i, z in enumerate(zones_in):
            zone = _zone(z, f"zones[{i}]")
            if zone.name in seen:
                raise SceneError(f"zones[{i}].name",
                                 f"duplicate name {zone.name!r} (also zones[{seen[zone.name]}])")
            seen[zone.name] = i
            zones.append(zone)
        return cls(ground, tuple(zones))

    @classmethod
    def from_toml(cls, path: str | Path) -> Scene:
        """Read a scene file (TOML of the same shape as the REST body)."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise SceneError("", f"{path}: not valid TOML: {exc}") from exc
        except OSError as exc:
            raise SceneError("", f"{path}: {exc.strerror or exc}") from exc
        return cls.from_dict(data)

    def to_toml(self) -> str:
        """The scene as a TOML file that ``from_toml`` reads back."""
        lines = [f"ground_z = {self.ground_z!r}", ""]
        for z in self.zones:
            geom = z.to_dict()[z.shape]
            inner = ", ".join(f"{k} = {_toml_value(v)}" for k, v in geom.items())
            lines += ["[[zones]]", f"name = {_toml_string(z.name)}", f"{z.shape} = {{ {inner} }}",
                      ""]
        return "\n".join(lines)


# -- validation -------------------------------------------------------------------------------
def _number(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SceneError(field, f"must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise SceneError(field, f"must be finite, got {value}")
    if abs(value) > MAX_COORDINATE:
        raise SceneError(field, f"must be within +-{MAX_COORDINATE:g} m, got {value}")
    return value


def _positive(value: Any, field: str) -> float:
    value = _number(value, field)
    if value <= 0.0:
        raise SceneError(field, f"must be > 0, got {value}")
    return value


def _vector(value: Any, field: str, positive: bool = False) -> tuple[float, float, float]:
    if not isinstance(value, list | tuple) or len(value) != 3:
        raise SceneError(field, f"must be a list of 3 numbers, got {value!r}")
    check = _positive if positive else _number
    return tuple(check(v, f"{field}[{k}]") for k, v in enumerate(value))  # type: ignore[return-value]


def _zone(data: Any, where: str) -> Zone:
    if not isinstance(data, dict):
        raise SceneError(where, f"a zone must be an object, got {data!r}")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise SceneError(f"{where}.name", "must be a non-empty string")
    if len(name) > 64 or any(ord(ch) < 32 for ch in name):
        raise SceneError(f"{where}.name", "at most 64 printable characters")
    shapes = [k for k in data if k != "name"]
    unknown = [k for k in shapes if k not in SHAPES]
    if unknown:
        raise SceneError(f"{where}.{unknown[0]}",
                         f"unknown shape (use one of {', '.join(SHAPES)})")
    if len(shapes) != 1:
        raise SceneError(where, f"needs exactly one shape of {', '.join(SHAPES)}, got "
                                f"{len(shapes)}")
    shape = shapes[0]
    geom = data[shape]
    field = f"{where}.{shape}"
    if not isinstance(geom, dict):
        raise SceneError(field, "must be an object")
    extra = sorted(set(geom) - set(SHAPES[shape]))
    if extra:
        raise SceneError(f"{field}.{extra[0]}",
                         f"unknown field (a {shape} has {', '.join(SHAPES[shape])})")
    for key in SHAPES[shape]:
        if key not in geom:
            raise SceneError(f"{field}.{key}", "missing")
    center = _vector(geom["center"], f"{field}.center")
    if shape == "box":
        return Zone(name, shape, center, size=_vector(geom["size"], f"{field}.size", True))
    radius = _positive(geom["radius"], f"{field}.radius")
    if shape == "sphere":
        return Zone(name, shape, center, radius=radius)
    return Zone(name, shape, center, radius=radius,
                height=_positive(geom["height"], f"{field}.height"))


def _toml_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _toml_value(v: Any) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v))
