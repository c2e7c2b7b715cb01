"""Robot descriptions as data: read a model file (TOML) into plain, validated values.

The files in ``hydroarm/models/`` are meant to be copied: one per arm, with its DH table
and convention, tool, joint names, limits and speed limits, and the actuator of every joint with
its geometry, stroke and speed. Angles in model files are in degrees (people read them);
everything returned here is in SI units and radians.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .actuation import LinkageCylinder, RotaryActuator, RpyWristCylinders

MODELS_DIR = Path(__file__).with_name("models")


class ModelError(ValueError):
    """A model file that is missing a field, has a wrong value, or describes an impossible arm."""


@dataclass(frozen=True)
class RobotModel:
    """Everything a model file says, in SI units and radians."""

    id: str
    name: str
    source: str
    convention: str
    ik_family: str
    dh: np.ndarray  # (dof, 4): a, alpha, d, theta_offset
    tool: np.ndarray  # (4, 4)
    joint_names: tuple[str, ...]
    joint_limits: np.ndarray  # (dof, 2) rad
    home: np.ndarray  # (dof,) rad, the configuration the arm starts in
    max_velocity: np.ndarray  # (dof,) rad/s
    max_acceleration: np.ndarray  # (dof,) rad/s^2
    max_jerk: np.ndarray  # (dof,) rad/s^3
    continuous: np.ndarray  # (dof,) bool
    actuators: tuple  # RotaryActuator | LinkageCylinder | RpyWristCylinders
    path: Path
    collision: CollisionSpec | None = None  # the [collision] tables, if the file has them


def _req(table: dict, key: str, where: str):
    if key not in table:
        raise ModelError(f"{where}: missing '{key}'")
    return table[key]


def _num(table: dict, key: str, where: str, default: float | None = None) -> float:
    if key not in table and default is not None:
        return float(default)
    value = _req(table, key, where)
    if not isinstance(value, int | float) or not math.isfinite(value):
        raise ModelError(f"{where}: '{key}' must be a finite number, got {value!r}")
    return float(value)


def _pos(table: dict, key: str, where: str, default: float | None = None) -> float:
    value = _num(table, key, where, default)
    if value <= 0:
        raise ModelError(f"{where}: '{key}' must be positive, got {value}")
    return value


def resolve_model_path(name_or_path: str | Path) -> Path:
    """A built-in model id (``"hrm7"``, ``"hydm6"``) or a path to a model file."""
    candidate = MODELS_DIR / f"{name_or_path}.toml"
    if isinstance(name_or_path, str) and "/" not in name_or_path and candidate.exists():
        return candidate
    path = Path(name_or_path)
    if path.is_file():
        return path
    builtin = sorted(p.stem for p in MODELS_DIR.glob("*.toml"))
    raise ModelError(f"no robot model {str(name_or_path)!r}: use one of {builtin} or a file path")


def read_model(name_or_path: str | Path) -> RobotModel:
    """Parse and check a model file."""
    path = resolve_model_path(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{path}: not valid TOML: {exc}") from exc

    robot = _req(data, "robot", str(path))
    convention = _req(robot, "convention", "[robot]")
    if convention not in ("standard", "modified"):
        raise ModelError(f"[robot] convention must be 'standard' or 'modified', got {convention!r}")
    joints = _req(data, "joints", str(path))
    if not joints:
        raise ModelError(f"{path}: no [[joints]]")

    dh, limits, vel, acc, jerk, names, continuous, actuators = [], [], [], [], [], [], [], []
    home = []
    wrist_joints: dict[str, int] = {}
    for i, joint in enumerate(joints):
        where = f"joint {i + 1} ({joint.get('name', '?')})"
        names.append(str(_req(joint, "name", where)))
        dh.append([
            _num(joint, "a", where, 0.0),
            math.radians(_num(joint, "alpha_deg", where, 0.0)),
            _num(joint, "d", where, 0.0),
            math.radians(_num(joint, "offset_deg", where, 0.0)),
        ])
        lo, hi = (math.radians(v) for v in _req(joint, "limits_deg", where))
        if not lo < hi:
            raise ModelError(f"{where}: limits_deg must be [lower, upper] with lower < upper")
        limits.append([lo, hi])
        home.append(math.radians(_num(joint, "home_deg", where, 0.0)))
        if not lo <= home[-1] <= hi:
            raise ModelError(f"{where}: home_deg is outside limits_deg")
        vel.append(math.radians(_pos(joint, "max_speed_deg_s", where)))
        acc.append(math.radians(_pos(joint, "max_accel_deg_s2", where, 4 * math.degrees(vel[-1]))))
        jerk.append(math.radians(_pos(joint, "max_jerk_deg_s3", where, 8 * math.degrees(acc[-1]))))
        act = _req(joint, "actuator", where)
        kind = _req(act, "kind", where + " actuator")
        continuous.append(bool(joint.get("continuous", False)))
        if kind == "rotary":
            ratio = _num(act, "ratio", where, 1.0)
            actuators.append(RotaryActuator(
                name=str(_req(act, "name", where)), joint=i, ratio=ratio,
                max_speed=math.radians(_pos(act, "max_speed_deg_s", where)),
                limits=tuple(sorted((ratio * lo, ratio * hi))), continuous=continuous[-1]))
        elif kind == "linkage_cylinder":
            cyl = LinkageCylinder(
                name=str(_req(act, "name", where)), joint=i,
                r_base=_pos(act, "r_base", where), r_link=_pos(act, "r_link", where),
                phi0=math.radians(_num(act, "phi0_deg", where)),
                retracted_length=_pos(act, "retracted_length", where),
                stroke=_pos(act, "stroke", where), max_speed=_pos(act, "max_speed", where))
            _check_linkage(cyl, lo, hi, where)
            actuators.append(cyl)
        elif kind in ("rpy_wrist_pitch", "rpy_wrist_yaw"):
            wrist_joints[kind] = i
        else:
            raise ModelError(f"{where}: unknown actuator kind {kind!r}")

    if wrist_joints:
        if set(wrist_joints) != {"rpy_wrist_pitch", "rpy_wrist_yaw"}:
            raise ModelError("an RPY wrist needs one rpy_wrist_pitch and one rpy_wrist_yaw joint")
        w = _req(data, "wrist", str(path))
        wrist = RpyWristCylinders(
            names=(str(_req(w, "pitch_name", "[wrist]")), str(_req(w, "yaw_name", "[wrist]"))),
            pitch_joint=wrist_joints["rpy_wrist_pitch"], yaw_joint=wrist_joints["rpy_wrist_yaw"],
            **{k: _num(w, k, "[wrist]") for k in ("x_A", "y_A", "z_A", "z_B", "x_C", "z_C")},
            **{k: _pos(w, k, "[wrist]") for k in ("b", "d", "l0p", "l0y", "stroke_pitch",
                                                  "stroke_yaw", "max_speed_pitch",
                                                  "max_speed_yaw")})
        actuators.insert(min(wrist.joints), wrist)

    tool = np.eye(4)
    tool_table = data.get("tool", {})
    tool[:3, 3] = np.asarray(tool_table.get("translation", [0.0, 0.0, 0.0]), dtype=float)
    if not np.all(np.isfinite(tool)):
        raise ModelError("[tool] translation must be finite")

    collision = None
    if "collision" in data:
        collision = _collision(data["collision"], tuple(names), tuple(actuators))
    return RobotModel(
        id=str(robot.get("id", path.stem)), name=str(robot.get("name", path.stem)),
        source=str(robot.get("source", "")), convention=convention,
        ik_family=str(_req(robot, "ik", "[robot]")), dh=np.array(dh), tool=tool,
        joint_names=tuple(names), joint_limits=np.array(limits), home=np.array(home),
        max_velocity=np.array(vel),
        max_acceleration=np.array(acc), max_jerk=np.array(jerk),
        continuous=np.array(continuous), actuators=tuple(actuators), path=path,
        collision=collision)


def _check_linkage(cyl: LinkageCylinder, lo: float, hi: float, where: str) -> None:
    """The joint range must keep the linkage off its dead points and inside the stroke."""
    margin = math.radians(5.0)
    if not (margin <= lo + cyl.phi0 and hi + cyl.phi0 <= math.pi - margin):
        raise ModelError(
            f"{where}: linkage angle phi = q + phi0 spans "
            f"[{math.degrees(lo + cyl.phi0):.1f}, {math.degrees(hi + cyl.phi0):.1f}] deg; it must "
            "stay 5 deg clear of the dead points 0 and 180 deg")
    ends = cyl.length(np.array([lo, hi])) - cyl.retracted_length
    if ends.min() < -1e-9 or ends.max() > cyl.stroke + 1e-9:
        raise ModelError(
            f"{where}: the joint range needs strokes [{ends.min():.4f}, {ends.max():.4f}] m, "
            f"outside the cylinder's [0, {cyl.stroke}] m")


# -- collision geometry ([collision] tables; used by hydroarm.envelope) -----------------------
@dataclass(frozen=True)
class LinkCapsule:
    """A capsule fixed to body ``link`` (0 base, k the link moved by joint k-1), in DH frame k."""

    link: int
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float


@dataclass(frozen=True)
class CylinderCapsules:
    """A hydraulic cylinder's barrel and rod as ``(start, end, radius)`` along its pin-to-pin
    axis: the barrel measured from the base pin, the rod from the rod pin (negative = toward
    the base pin), so both follow the stroke."""

    actuator: str
    barrel: tuple[float, float, float]
    rod: tuple[float, float, float]


@dataclass(frozen=True)
class StaticPart:
    """A fixed part of the base in the base frame: a box (``size``) or a vertical cylinder
    (``radius``, ``height``; ``center`` at mid height)."""

    shape: str
    center: tuple[float, float, float]
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    height: float | None = None


@dataclass(frozen=True)
class CollisionSpec:
    """The [collision] tables: capsules per link and cylinder, the base's fixed parts, the
    payload capsule in the tool frame, bodies exempt from the ground check, allowed pairs."""

    links: tuple[LinkCapsule, ...]
    cylinders: tuple[CylinderCapsules, ...]
    base: tuple[StaticPart, ...]
    payload: LinkCapsule  # link = dof + 1: the tool frame
    ground_exempt: tuple[str, ...]
    allowed_pairs: tuple[tuple[str, str], ...]
    near_pairs: tuple[tuple[str, str], ...] | None = None  # body pairs the per-tick check keeps


def link_body_name(k: int, joint_names: tuple[str, ...]) -> str:
    """``link_0_base``, ``link_<k>_<joint k-1 name>``: the names collision messages use."""
    return "link_0_base" if k == 0 else f"link_{k}_{joint_names[k - 1]}"


def collision_body_names(joint_names: tuple[str, ...], actuators: tuple) -> tuple[str, ...]:
    """Every body a [collision] table may name: links, cylinder barrels and rods, payload."""
    cylinders = [n for a in actuators if a.kind in ("linkage_cylinder", "rpy_wrist")
                 for n in a.names]
    return (*(link_body_name(k, joint_names) for k in range(len(joint_names) + 1)),
            *(f"{n}_{part}" for n in cylinders for part in ("barrel", "rod")), "payload")


def _vec3(value, where: str) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ModelError(f"{where} must be [x, y, z], got {value!r}")
    for k, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ModelError(f"{where}[{k}] must be a finite number, got {v!r}")
    return tuple(float(v) for v in value)  # type: ignore[return-value]


def _capsule(table: dict, where: str, link: int) -> LinkCapsule:
    return LinkCapsule(link, _vec3(_req(table, "start", where), f"{where}.start"),
                       _vec3(_req(table, "end", where), f"{where}.end"),
                       _pos(table, "radius", where))


def _axial(table, where: str) -> tuple[float, float, float]:
    if not isinstance(table, dict):
        raise ModelError(f"{where} must be {{ start, end, radius }}")
    start, end = _num(table, "start", where), _num(table, "end", where)
    if start > end:
        raise ModelError(f"{where}: start must be <= end")
    return start, end, _pos(table, "radius", where)


def _collision(table: dict, joint_names: tuple[str, ...], actuators: tuple) -> CollisionSpec:
    dof = len(joint_names)
    links = []
    for i, t in enumerate(table.get("link", [])):
        where = f"collision.link[{i}]"
        k = _req(t, "link", where)
        if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= dof:
            raise ModelError(f"{where}.link must be a body index 0..{dof}, got {k!r}")
        links.append(_capsule(t, where, k))
    cylinder_names = {n for a in actuators if a.kind in ("linkage_cylinder", "rpy_wrist")
                      for n in a.names}
    cylinders = []
    for i, t in enumerate(table.get("cylinder", [])):
        where = f"collision.cylinder[{i}]"
        name = _req(t, "actuator", where)
        if name not in cylinder_names:
            raise ModelError(f"{where}.actuator: no hydraulic cylinder named {name!r} "
                             f"(have {sorted(cylinder_names)})")
        cylinders.append(CylinderCapsules(name, _axial(_req(t, "barrel", where),
                                                       f"{where}.barrel"),
                                          _axial(_req(t, "rod", where), f"{where}.rod")))
    base = []
    for i, t in enumerate(table.get("base", [])):
        where = f"collision.base[{i}]"
        if "box" in t:
            b = t["box"]
            size = _vec3(_req(b, "size", f"{where}.box"), f"{where}.box.size")
            if min(size) <= 0:
                raise ModelError(f"{where}.box.size must be positive")
            base.append(StaticPart("box", _vec3(_req(b, "center", where), f"{where}.box.center"),
                                   size=size))
        elif "cylinder" in t:
            c = t["cylinder"]
            base.append(StaticPart("cylinder", _vec3(_req(c, "center", where),
                                                     f"{where}.cylinder.center"),
                                   radius=_pos(c, "radius", f"{where}.cylinder"),
                                   height=_pos(c, "height", f"{where}.cylinder")))
        else:
            raise ModelError(f"{where} needs a box or a cylinder")
    payload_table = table.get("payload", {"start": [0, 0, 0], "end": [0, 0, 0], "radius": 0.05})
    payload = _capsule(payload_table, "collision.payload", dof + 1)
    known = set(collision_body_names(joint_names, actuators))

    def body(name, where: str) -> str:
        if name not in known:
            raise ModelError(f"{where}: no body named {name!r}")
        return name

    exempt = tuple(body(n, f"collision.ground_exempt[{i}]")
                   for i, n in enumerate(table.get("ground_exempt", [])))
    def pairs_of(key: str) -> list[tuple[str, str]]:
        out = []
        for i, pair in enumerate(table.get(key, [])):
            if not isinstance(pair, list) or len(pair) != 2:
                raise ModelError(f"collision.{key}[{i}] must be [body, body]")
            out.append((body(pair[0], f"collision.{key}[{i}][0]"),
                        body(pair[1], f"collision.{key}[{i}][1]")))
        return out

    near = tuple(pairs_of("near_pairs")) if "near_pairs" in table else None
    return CollisionSpec(tuple(links), tuple(cylinders), tuple(base), payload, exempt,
                         tuple(pairs_of("allowed_pairs")), near)
