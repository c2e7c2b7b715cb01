"""URDF export: the serial chain of a model file as a robot description ROS tools can load.

``urdf_xml(arm)`` gives the text, ``write_urdf(arm, out_dir)`` writes ``out_dir/<robot>.urdf``
and the STL meshes it references (``out_dir/meshes/<robot>/*.stl``, exported with trimesh from
``hydroarm.meshes.link_meshes``). ``hydroarm urdf --robot hrm7 --out DIR`` on the command line.

Frames. Link ``base_link`` is the model's base frame (DH frame 0) and ``tool0`` the model's tool
frame, so ``base_link -> tool0`` is ``arm.fk(q)``. Every moving link's frame has z on its
joint's axis and turns with it: for modified (Craig) DH that is DH frame k itself; for standard
DH it is frame k-1 turned by the joint (Rz(q + offset)), and DH frame k sits in it at the fixed
``Tz(d) Tx(a) Rx(alpha)`` of the row. The meshes are exported in the URDF link frames.

What URDF cannot say: the hydraulic cylinders and the hrm7 wrist's 1RPRRR-1SPU linkage close
kinematic loops, and URDF describes trees only. The joints are there, the actuators are not; the
stroke limits that cut into the joint box (hrm7's wrist pitch-dependent yaw range) are not
either. The file says so in a comment at its top. Pure: no I/O except ``write_urdf``.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from . import meshes as meshmod
from .actuation import LinkageCylinder, RotaryActuator, RpyWristCylinders
from .kinematics import dh as dhmod
from .robot import Robot

#: URDF requires an effort limit (N m for revolute joints); the model files have none.
EFFORT_PLACEHOLDER = 1000.0
#: Placeholder mass (kg) of every link, with the inertia of a solid box of the link's size.
MASS_PLACEHOLDER = 1.0
#: Values below this are written as 0, so cos(pi/2) does not clutter the file.
_ZERO = 1e-15

#: The console's colours by name: one visual (STL file) per colour of each link's mesh.
_COLOR_NAMES = {
    meshmod.LINK_COLOR: "link_yellow",
    meshmod.HOUSING_COLOR: "housing_grey",
    meshmod.BASE_COLOR: "base_grey",
    meshmod.LUG_COLOR: "lug_orange",
    meshmod.TOOL_COLOR: "tool_grey",
}


# -- transforms -------------------------------------------------------------------------------
def _rot_x(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw of a rotation: R = Rz(yaw) Ry(pitch) Rx(roll) (fixed axes x-y-z).

    At pitch = +-pi/2 only roll -+ yaw is defined; yaw is set to 0 there.
    """
    R = np.asarray(R, dtype=float)[:3, :3]
    pitch = float(np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0])))
    if np.hypot(R[0, 0], R[1, 0]) > 1e-9:
        roll = float(np.arctan2(R[2, 1], R[2, 2]))
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    else:  # gimbal lock: R = Ry(+-pi/2) Rx(roll) with yaw folded into roll
        yaw = 0.0
        roll = float(np.arctan2(-R[1, 2], R[1, 1]))
    return roll, pitch, yaw


def matrix_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """4x4 rotation Rz(yaw) Ry(pitch) Rx(roll), the inverse of ``rpy_from_matrix``."""
    cp, sp = np.cos(pitch), np.sin(pitch)
    Ry = np.array([[cp, 0, sp, 0], [0, 1, 0, 0], [-sp, 0, cp, 0], [0, 0, 0, 1.0]])
    return _rot_z(yaw) @ Ry @ _rot_x(roll)


def chain_frames(arm: Robot) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """The chain as URDF needs it, all at q = 0.

    Returns (joint_origins, dh_in_link, tool_origin):

    * ``joint_origins[k]`` (k = 0..dof-1): parent link frame -> child link frame of joint k;
      the child then turns about its own z by q[k];
    * ``dh_in_link[k]`` (k = 0..dof): DH frame k in URDF link k's frame (identity for the base
      and for modified DH);
    * ``tool_origin``: last link frame -> tool0.
    """
    dh_in_link = [np.eye(4)]
    joint_origins = []
    for a, alpha, d, offset in arm.dh:
        if arm.convention == dhmod.STANDARD:  # Rz(q + off) Tz(d) Tx(a) Rx(alpha)
            to_child = _rot_z(offset)
            child_dh = _trans(0, 0, d) @ _trans(a, 0, 0) @ _rot_x(alpha)
        else:  # modified: Rx(alpha) Tx(a) Rz(q + off) Tz(d); Rz and Tz commute
            to_child = _rot_x(alpha) @ _trans(a, 0, 0) @ _rot_z(offset) @ _trans(0, 0, d)
            child_dh = np.eye(4)
        joint_origins.append(dh_in_link[-1] @ to_child)
        dh_in_link.append(child_dh)
    return joint_origins, dh_in_link, dh_in_link[-1] @ arm.tool


# -- geometry ---------------------------------------------------------------------------------
@dataclass
class _Visual:
    filename: str  # relative to the mesh folder of the robot
    material: str
    mesh: trimesh.Trimesh


@dataclass
class _Collision:
    kind: str  # "box" | "cylinder"
    origin: np.ndarray
    size: tuple[float, ...]  # box: (x, y, z) extents; cylinder: (radius, length)


@dataclass
class _Link:
    name: str
    visuals: list[_Visual] = field(default_factory=list)
    collisions: list[_Collision] = field(default_factory=list)
    inertial_origin: np.ndarray = field(default_factory=lambda: np.eye(4))
    inertia: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)


def _color_name(rgba) -> str:
    rgba = tuple(int(c) for c in rgba)
    return _COLOR_NAMES.get(rgba, "color_" + "".join(f"{c:02x}" for c in rgba[:3]))


def _split_by_color(mesh: trimesh.Trimesh) -> dict[tuple, trimesh.Trimesh]:
    """Sub-meshes of one face colour each (STL has no colours; URDF materials give them back)."""
    colors = np.asarray(mesh.visual.face_colors, dtype=np.uint8)
    out = {}
    for c in np.unique(colors, axis=0):
        faces = np.flatnonzero(np.all(colors == c, axis=1))
        out[tuple(int(v) for v in c)] = mesh.submesh([faces], append=True)
    return out


def _proper(T: np.ndarray) -> np.ndarray:
    """Flip an axis of a left-handed frame so it is a rotation."""
    if np.linalg.det(T[:3, :3]) < 0:
        T = T.copy()
        T[:3, 0] *= -1
    return T


def _collision_shape(part: trimesh.Trimesh) -> _Collision:
    """A box or cylinder around one part of a link mesh (each part is a beam, tube or hub).

    The part's oriented bounding box; if the part fills clearly less than its box (a round part
    fills pi/4 of it, a box all of it) and is round about one of the box's axes (every vertex
    off that axis at one radius), a cylinder about that axis instead.
    """
    obb = part.bounding_box_oriented.primitive
    T, ext = _proper(np.array(obb.transform, dtype=float)), np.array(obb.extents, dtype=float)
    v = part.vertices - T[:3, 3]
    best = None
    round_part = abs(part.volume) < 0.9 * float(np.prod(ext))
    for i in range(3 if round_part else 0):
        axis = T[:3, i]
        r = np.linalg.norm(v - np.outer(v @ axis, axis), axis=1)
        rim = r[r > 1e-6 * max(ext.max(), 1e-9)]
        if len(rim) and rim.min() > 0.97 * rim.max():
            score = rim.min() / rim.max()
            if best is None or score > best[0]:
                best = (score, i, float(rim.max()))
    if best is None:
        return _Collision("box", T, tuple(float(e) for e in ext))
    _, i, radius = best
    # Put the cylinder's axis on z (URDF cylinders are along z of their origin).
    perm = {0: [1, 2, 0], 1: [2, 0, 1], 2: [0, 1, 2]}[i]
    Tc = T.copy()
    Tc[:3, :3] = T[:3, perm]
    return _Collision("cylinder", Tc, (radius, float(ext[i])))


def _box_inertia(mass: float, ext: np.ndarray) -> tuple[float, float, float]:
    x, y, z = np.maximum(ext, 1e-3)
    return (mass * (y * y + z * z) / 12, mass * (x * x + z * z) / 12, mass * (x * x + y * y) / 12)


def _links(arm: Robot) -> list[_Link]:
    _, dh_in_link, _ = chain_frames(arm)
    names = ("base", *arm.joint_names)
    out = []
    for k, mesh in enumerate(meshmod.link_meshes(arm)):
        mesh = mesh.copy()
        mesh.apply_transform(dh_in_link[k])  # DH frame k -> URDF link frame
        link = _Link(link_name(arm, k))
        for rgba, sub in _split_by_color(mesh).items():
            cname = _color_name(rgba)
            link.visuals.append(_Visual(f"link_{k}_{names[k]}_{cname}.stl", cname, sub))
        link.collisions = [_collision_shape(p) for p in mesh.split(only_watertight=False)]
        box = mesh.bounding_box
        link.inertial_origin = _trans(*box.centroid)
        link.inertia = _box_inertia(MASS_PLACEHOLDER, np.asarray(box.extents))
        out.append(link)
    return out


def link_name(arm: Robot, k: int) -> str:
    """URDF name of body k: ``base_link`` for 0, ``link_<k>_<joint name>`` for the others."""
    return "base_link" if k == 0 else f"link_{k}_{arm.joint_names[k - 1]}"


# -- XML --------------------------------------------------------------------------------------
def _num(x: float) -> str:
    x = float(x)
    return "0" if abs(x) < _ZERO else repr(x)


def _origin(parent: ET.Element, T: np.ndarray) -> None:
    rpy = rpy_from_matrix(T)
    ET.SubElement(parent, "origin", xyz=" ".join(_num(v) for v in T[:3, 3]),
                  rpy=" ".join(_num(v) for v in rpy))


def _closed_chain_note(arm: Robot) -> str:
    lines = []
    for act in arm.model.actuators:
        if isinstance(act, LinkageCylinder):
            lines.append(f"  - {act.name}: linear cylinder driving joint "
                         f"{arm.joint_names[act.joint]} through a pinned linkage")
        elif isinstance(act, RpyWristCylinders):
            joints = ", ".join(arm.joint_names[j] for j in act.joints)
            lines.append(f"  - {', '.join(act.names)}: two parallel cylinders of the RPY "
                         f"wrist (1RPRRR-1SPU) driving {joints}; their strokes limit the "
                         "joints more tightly than the joint box below")
        elif isinstance(act, RotaryActuator):
            continue
    if not lines:
        return "  (this model has no closed-chain actuators)"
    return "\n".join(lines)


def _header(arm: Robot) -> str:
    continuous = [n for n, c in zip(arm.joint_names, arm.continuous, strict=True) if c]
    frames = ("modified DH: link k's frame is DH frame k." if arm.convention == dhmod.MODIFIED
              else "standard DH: DH frame k sits in link k at Tz(d) Tx(a) Rx(alpha) of row k.")
    cont = (f"\n  Continuous joints (no position limits): {', '.join(continuous)}."
            if continuous else "")
    return f"""
  {arm.name}: generated by hydroarm (hydroarm urdf) from {arm.model.path.name}
  ({arm.model.source}). Do not edit; regenerate. Units: metres, radians, kg (REP 103).

  Frames: base_link is the model's base frame, tool0 its tool frame (base_link -> tool0 equals
  hydroarm's arm.fk(q)). Each link's frame has z on its joint axis and turns with it;
  {frames}

  CLOSED CHAINS ARE NOT IN THIS FILE. URDF describes trees only, and these actuators close
  kinematic loops, so they are left out (neither joints nor visuals: their pose depends on the
  configuration through the loop, which a visual fixed to one link cannot follow):
{_closed_chain_note(arm)}
  The position limits below are the joint box of the model file. Which configurations the
  actuators can actually reach is hydroarm's business (arm.within_limits, IK).{cont}

  PLACEHOLDERS: every <inertial> is {MASS_PLACEHOLDER} kg with the inertia of a solid box of the
  link's bounding box, and every effort limit is {EFFORT_PLACEHOLDER}: hydroarm has no mass or
  force data for this arm. Do not use them for dynamics or force control.
  Collision shapes are boxes and cylinders around the parts of each link's visual mesh.
"""


def urdf_xml(arm: Robot, mesh_uri_prefix: str = "meshes/") -> str:
    """The URDF of ``arm`` as text.

    Mesh files are referenced as ``<mesh_uri_prefix><robot>/<file>.stl`` (relative to the URDF
    by default; pass e.g. ``"package://my_description/meshes/"`` or ``"file:///abs/dir/"`` for
    RViz). ``write_urdf`` writes the files themselves.
    """
    return _render(arm, _links(arm), mesh_uri_prefix)


def _render(arm: Robot, links: list[_Link], mesh_uri_prefix: str) -> str:
    joint_origins, _, tool_origin = chain_frames(arm)
    robot = ET.Element("robot", name=arm.id)
    robot.append(ET.Comment(_header(arm)))
    materials = {}
    for link in links:
        for vis in link.visuals:
            materials[vis.material] = next(
                (c for c, n in _COLOR_NAMES.items() if n == vis.material), None)
    for name, rgba in materials.items():
        mat = ET.SubElement(robot, "material", name=name)
        rgba = rgba or (*(int(name[6 + 2 * i:8 + 2 * i], 16) for i in range(3)), 255)
        ET.SubElement(mat, "color", rgba=" ".join(_num(round(c / 255, 4)) for c in rgba))

    for link in links:
        el = ET.SubElement(robot, "link", name=link.name)
        inertial = ET.SubElement(el, "inertial")
        inertial.append(ET.Comment(" placeholder: no mass data (see the note at the top) "))
        _origin(inertial, link.inertial_origin)
        ET.SubElement(inertial, "mass", value=_num(MASS_PLACEHOLDER))
        ixx, iyy, izz = link.inertia
        ET.SubElement(inertial, "inertia", ixx=_num(ixx), ixy="0", ixz="0", iyy=_num(iyy),
                      iyz="0", izz=_num(izz))
        for vis in link.visuals:
            v = ET.SubElement(el, "visual")
            _origin(v, np.eye(4))
            g = ET.SubElement(v, "geometry")
            ET.SubElement(g, "mesh", filename=f"{mesh_uri_prefix}{arm.id}/{vis.filename}")
            ET.SubElement(v, "material", name=vis.material)
        for col in link.collisions:
            c = ET.SubElement(el, "collision")
            _origin(c, col.origin)
            g = ET.SubElement(c, "geometry")
            if col.kind == "box":
                ET.SubElement(g, "box", size=" ".join(_num(s) for s in col.size))
            else:
                ET.SubElement(g, "cylinder", radius=_num(col.size[0]), length=_num(col.size[1]))
    ET.SubElement(robot, "link", name="tool0")

    for j, name in enumerate(arm.joint_names):
        kind = "continuous" if arm.continuous[j] else "revolute"
        el = ET.SubElement(robot, "joint", name=name, type=kind)
        ET.SubElement(el, "parent", link=link_name(arm, j))
        ET.SubElement(el, "child", link=link_name(arm, j + 1))
        _origin(el, joint_origins[j])
        ET.SubElement(el, "axis", xyz="0 0 1")
        limit = {"effort": _num(EFFORT_PLACEHOLDER), "velocity": _num(arm.max_velocity[j])}
        if kind == "revolute":
            limit = {"lower": _num(arm.joint_limits[j, 0]),
                     "upper": _num(arm.joint_limits[j, 1]), **limit}
        ET.SubElement(el, "limit", limit)
    el = ET.SubElement(robot, "joint", name="tool0_fixed", type="fixed")
    ET.SubElement(el, "parent", link=link_name(arm, arm.dof))
    ET.SubElement(el, "child", link="tool0")
    _origin(el, tool_origin)

    ET.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding="unicode") + "\n"


def write_urdf(arm: Robot, out_dir: str | Path, mesh_uri_prefix: str = "meshes/") -> Path:
    """Write ``out_dir/<robot>.urdf`` and its meshes ``out_dir/meshes/<robot>/*.stl``.

    The meshes always go to ``out_dir/meshes/<robot>/``; ``mesh_uri_prefix`` only changes how
    the URDF names them (see ``urdf_xml``). Returns the URDF's path.
    """
    out = Path(out_dir)
    mesh_dir = out / "meshes" / arm.id
    mesh_dir.mkdir(parents=True, exist_ok=True)
    links = _links(arm)
    for link in links:
        for vis in link.visuals:
            vis.mesh.export(mesh_dir / vis.filename, file_type="stl")
    path = out / f"{arm.id}.urdf"
    path.write_text(_render(arm, links, mesh_uri_prefix))
    return path
