"""Low-poly meshes of the hydraulic arms for the 3D console: links, joint housings, cylinders.

Everything is built from a ``Robot``'s DH table and actuator geometry (numpy + trimesh, no I/O
except ``write_meshes``), so a new model file gets meshes without drawing anything by hand.

Bodies: body 0 is the base, body k (1..dof) is the link moved by joint k-1. In both DH
conventions DH frame k is fixed to body k, so ``link_meshes(arm)[k]`` is expressed in frame k
and the UI places it with ``arm.frames(q)[k]`` (the tool frame, index dof+1, has no mesh: the
tool is drawn on the last link). Each joint's housing is drawn on its proximal body; it is
round about the joint axis, so it looks the same from either side.

Hydraulic cylinders (one per ``linkage_cylinder`` actuator, two for an RPY wrist) are rigid
barrel and rod meshes (``cylinder_meshes``) placed per configuration by ``cylinder_poses``:
the barrel hangs on the base pin and points at the rod pin, the rod hangs on the rod pin and
slides out of the barrel, so the exposed rod grows with the stroke.

``python -m hydroarm.meshes [folder]`` writes GLB files into the repo's ``meshes/`` folder.
"""

from __future__ import annotations

import sys
import weakref
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .actuation import LinkageCylinder, RpyWristCylinders
from .kinematics import dh as dhmod
from .robot import Robot, load_robot

if TYPE_CHECKING:
    import trimesh

#: Facets around every round part: low poly, still round enough at console zoom.
SECTIONS = 24

#: RGBA colours: industrial yellow links, dark grey housings, black barrels, chrome rods.
LINK_COLOR = (242, 169, 0, 255)
HOUSING_COLOR = (62, 64, 68, 255)
BASE_COLOR = (48, 50, 54, 255)
LUG_COLOR = (214, 142, 0, 255)
TOOL_COLOR = (90, 92, 96, 255)
BARREL_COLOR = (38, 40, 44, 255)
GLAND_COLOR = (120, 122, 126, 255)
ROD_COLOR = (214, 217, 222, 255)

_EZ = np.array([0.0, 0.0, 1.0])
_LAYOUTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


# -- primitives ---------------------------------------------------------------------------
def _colored(mesh: trimesh.Trimesh, color) -> trimesh.Trimesh:
    mesh.visual.face_colors = np.asarray(color, dtype=np.uint8)
    return mesh


def _perp(v: np.ndarray, hint: np.ndarray | None = None) -> np.ndarray:
    """A unit vector perpendicular to unit v, as close to ``hint`` as possible."""
    for h in ([] if hint is None else [np.asarray(hint, float)]) + [_EZ, np.array([1.0, 0, 0])]:
        w = h - np.dot(h, v) * v
        n = np.linalg.norm(w)
        if n > 1e-6:
            return w / n
    return np.array([0.0, 1.0, 0.0])


def _frame(origin: np.ndarray, z: np.ndarray, x_hint: np.ndarray | None = None) -> np.ndarray:
    """4x4 transform with z along ``z`` and x as close to ``x_hint`` as possible."""
    z = z / np.linalg.norm(z)
    x = _perp(z, x_hint)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(z, x), z, origin
    return T


def _rod(p0, p1, radius: float, color) -> trimesh.Trimesh | None:
    """A round bar from p0 to p1 (None if they coincide)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    if np.linalg.norm(p1 - p0) < 1e-6:
        return None
    import trimesh  # here, not at the top: the stream needs cylinder_poses, not meshes

    return _colored(trimesh.creation.cylinder(radius=radius, segment=np.stack([p0, p1]),
                                              sections=SECTIONS), color)


def _hub(center, axis, radius: float, half_length: float, color) -> trimesh.Trimesh | None:
    """A joint housing: a short cylinder centred on a point of the joint axis."""
    c, n = np.asarray(center, float), np.asarray(axis, float)
    n = n / np.linalg.norm(n)
    return _rod(c - half_length * n, c + half_length * n, radius, color)


def _beam(p0, p1, half_w: float, half_h: float, width_dir, color) -> trimesh.Trimesh | None:
    """A box beam from p0 to p1, ``half_w`` across ``width_dir`` and ``half_h`` across both."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    L = np.linalg.norm(p1 - p0)
    if L < 1e-6:
        return None
    x = (p1 - p0) / L
    y = _perp(x, width_dir)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, np.cross(x, y), 0.5 * (p0 + p1)
    import trimesh

    box = trimesh.creation.box(extents=(L, 2 * half_w, 2 * half_h), transform=T)
    return _colored(box, color)


def _merge(parts: list) -> trimesh.Trimesh:
    import trimesh

    return trimesh.util.concatenate([p for p in parts if p is not None])


# -- the arm's layout in body frames --------------------------------------------------------
@dataclass(frozen=True)
class _Axis:
    """A joint axis in one body's frame: a point (where the housing goes) and a unit direction."""

    point: np.ndarray
    direction: np.ndarray


@dataclass(frozen=True)
class _Cylinder:
    """Where one hydraulic cylinder hangs: pins fixed in two bodies, sizes for the meshes."""

    name: str
    kind: str
    actuator_index: int
    joint: int
    base_body: int
    base_local: np.ndarray  # base (barrel) pin in the base body's frame
    rod_body: int
    rod_local: np.ndarray  # rod pin in the rod body's frame
    pin_axis_body: int  # body whose frame holds pin_axis_local
    pin_axis_local: np.ndarray  # direction of the pins (the joint axis), for the eyes
    retracted_length: float
    stroke_max: float
    barrel_radius: float
    rod_radius: float
    barrel_length: float
    rod_length: float


@dataclass(frozen=True)
class _Layout:
    """Per body: the DH path (polyline, body frame) and each joint's axis in both its bodies."""

    paths: list  # [body] -> list of (3,) points
    proximal_axes: list  # [joint] -> _Axis in body joint's frame
    distal_axes: list  # [joint] -> _Axis in body joint+1's frame
    joint_radius: np.ndarray  # (dof,) housing radius
    link_half: np.ndarray  # (dof+1,) half thickness of each body's beams and tubes
    tool_point: np.ndarray  # tool origin in the last body's frame
    cylinders: list  # [_Cylinder]


def _rel_transforms(arm: Robot) -> np.ndarray:
    """{k}T{k+1} at q = 0: (dof, 4, 4). Joint k turns body k+1 about its axis from there."""
    return dhmod.link_transforms(arm.dh, arm.convention, np.zeros(arm.dof))


def _joint_axes(arm: Robot) -> tuple[list, list]:
    """Each joint's axis in its proximal and in its distal body's frame.

    Standard DH: joint j turns about z of frame j (through its origin). Modified DH: about z of
    frame j+1, which in frame j passes through (a_j, 0, 0) along Rx(alpha_j) z.
    """
    rel = _rel_transforms(arm)
    prox, dist = [], []
    for j, (a, alpha, _d, _off) in enumerate(arm.dh):
        if arm.convention == dhmod.STANDARD:
            p, n = np.zeros(3), _EZ.copy()
        else:
            p, n = np.array([a, 0.0, 0.0]), np.array([0.0, -np.sin(alpha), np.cos(alpha)])
        inv = np.linalg.inv(rel[j])
        prox.append(_Axis(p, n))
        dist.append(_Axis(inv[:3, :3] @ p + inv[:3, 3], inv[:3, :3] @ n))
    return prox, dist


def _paths(arm: Robot) -> list:
    """The DH polyline of every body in its own frame, ending on its outgoing joint axis.

    Standard body k: frame k-1's origin, along z_{k-1} by d, along x_k by a, to frame k's origin.
    Modified body k: from the foot of the incoming common normal up z_k by d to frame k's
    origin, then along x_k by a_k to the next joint's axis.
    """
    dh = arm.dh
    paths: list = [[np.zeros(3)]]
    if arm.convention == dhmod.MODIFIED:
        paths[0].append(np.array([dh[0, 0], 0.0, 0.0]))
    for k in range(1, arm.dof + 1):
        a, alpha, d, _ = dh[k - 1]
        if arm.convention == dhmod.STANDARD:
            pts = [np.array([-a, -d * np.sin(alpha), -d * np.cos(alpha)]),
                   np.array([-a, 0.0, 0.0]), np.zeros(3)]
        else:
            pts = [np.array([0.0, 0.0, -d]), np.zeros(3)]
            if k < arm.dof:
                pts.append(np.array([dh[k, 0], 0.0, 0.0]))
        paths.append(pts)
    return paths


def _reach(arm: Robot) -> np.ndarray:
    """Chain length (m) from each joint to the tool: bigger joints carry more arm."""
    a, d = np.abs(arm.dh[:, 0]), np.abs(arm.dh[:, 2])
    tool = float(np.linalg.norm(arm.tool[:3, 3]))
    out = np.empty(arm.dof)
    for j in range(arm.dof):
        after = np.sum(a[j + 1:] + d[j + 1:]) + d[j]
        out[j] = after + (a[j] if arm.convention == dhmod.STANDARD else 0.0) + tool
    return out


def _segments(path: list) -> list:
    """Consecutive point pairs of a polyline, repeated points dropped."""
    pts: list = []
    for p in path:
        if not pts or np.linalg.norm(p - pts[-1]) > 1e-9:
            pts.append(p)
    return list(pairwise(pts))


def _linkage_pins(cyl: LinkageCylinder, prox: _Axis, dist_T: np.ndarray,
                  path: list, half: float, rb: float) -> tuple[np.ndarray, np.ndarray]:
    """Base pin in the proximal body, rod pin in the distal body, |pins| = cyl.length(q).

    Both pins lie in the plane through the joint axis point, perpendicular to the axis. The
    base pin is r_base from the axis, near the proximal link's longest segment (pointing away
    from the joint), set off sideways so the barrel clears the link and kept within the link's
    length; the rod pin is r_link from the axis at the angle phi = q + phi0 from it, turning
    with the distal body (which joint q turns about +axis), so the triangle is the law of
    cosines of ``LinkageCylinder.length``.
    """
    p, n = prox.point, prox.direction
    best, e, c_off, reach = 0.0, None, 0.0, 0.0
    for s0, s1 in _segments(path):
        far, near = (s0, s1) if np.linalg.norm(s0 - p) >= np.linalg.norm(s1 - p) else (s1, s0)
        v = far - near
        v = v - np.dot(v, n) * n
        if np.linalg.norm(v) > best:
            best = np.linalg.norm(v)
            e = v / best
            rel = far - p
            reach = float(np.dot(rel, e))
            c_off = float(np.dot(rel, np.cross(n, e)))
    if e is None:  # no proximal link in the joint plane: any direction off the axis
        e = _perp(n, np.array([0.0, 0.0, -1.0]))
        reach = cyl.r_base
    f = np.cross(n, e)
    r = cyl.r_base
    sin_side = np.clip((half + rb + 0.01 + c_off) / r, -1.0, 1.0)
    delta = np.arcsin(sin_side)
    cos_max = (reach - 0.05) / r  # keep the pin's foot on the link
    if np.cos(delta) > cos_max:
        delta = np.arccos(np.clip(cos_max, -1.0, 1.0))
    e_b = np.cos(delta) * e + np.sin(delta) * f
    base = p + r * e_b
    e_l = np.cos(cyl.phi0) * e_b + np.sin(cyl.phi0) * np.cross(n, e_b)
    rod_in_prox = p + cyl.r_link * e_l  # at q = 0; the distal body carries it from there
    inv = np.linalg.inv(dist_T)
    return base, inv[:3, :3] @ rod_in_prox + inv[:3, 3]


def wrist_frame(arm: Robot, q: np.ndarray) -> np.ndarray:
    """World pose (4x4) of the RPY wrist's frame {O-XYZ} (Cheng et al. Sec. 2.2) at q.

    It is fixed to the forearm with Z on the pitch axis and theta = q[pitch_joint]: in standard
    DH the frame of the pitch joint (frame 4 of hrm7, checked against the paper's points by
    the tests); in modified DH frame pitch_joint+1 with the joint angle turned back. Its origin
    is moved along Z to the point nearest the yaw axis (the wrist centre; no move for hrm7).
    Raises ValueError if the arm has no RPY wrist.
    """
    w = arm.wrist()
    if w is None:
        raise ValueError(f"{arm.id} has no RPY wrist")
    q = np.asarray(q, dtype=float)
    F = arm.frames(q)
    if arm.convention == dhmod.STANDARD:
        W, Y = F[w.pitch_joint].copy(), F[w.yaw_joint]
    else:
        c, s = np.cos(q[w.pitch_joint]), np.sin(q[w.pitch_joint])
        Rz = np.array([[c, s, 0, 0], [-s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])  # Rz(-q)
        W, Y = F[w.pitch_joint + 1] @ Rz, F[w.yaw_joint + 1]
    # The yaw axis is z of Y; put the origin where it passes closest to the pitch axis.
    p1, u1, p2, u2 = W[:3, 3], W[:3, 2], Y[:3, 3], Y[:3, 2]
    b = np.dot(u1, u2)
    denom = 1.0 - b * b
    if denom > 1e-12:
        r = p2 - p1
        t = (np.dot(r, u1) - b * np.dot(r, u2)) / denom
        W[:3, 3] = p1 + t * u1
    return W


def _wrist_points(w: RpyWristCylinders, theta: float, psi: float) -> tuple[np.ndarray, ...]:
    """A, B, C, D in {O-XYZ} (Sec. 2.2)."""
    A = np.array([w.x_A, w.y_A, w.z_A])
    B = np.array([w.b * np.sin(theta), -w.b * np.cos(theta), w.z_B])
    C = np.array([w.x_C, 0.0, w.z_C])
    D = w.d * np.array([np.sin(psi) * np.cos(theta), np.sin(psi) * np.sin(theta), np.cos(psi)])
    return A, B, C, D


def wrist_points(arm: Robot, q: np.ndarray) -> dict[str, np.ndarray]:
    """World positions of the wrist mechanism's points A, B, C, D at q (Cheng et al. Sec. 2.2).

    Pitch cylinder A-B, yaw cylinder C-D; A and C are fixed on the forearm. Straight from the
    paper's formulas, independent of how ``cylinder_poses`` hangs the pins on the bodies.
    """
    w = arm.wrist()
    if w is None:
        raise ValueError(f"{arm.id} has no RPY wrist")
    q = np.asarray(q, dtype=float)
    W = wrist_frame(arm, q)
    pts = _wrist_points(w, q[w.pitch_joint], q[w.yaw_joint])
    return {k: W[:3, :3] @ p + W[:3, 3] for k, p in zip("ABCD", pts, strict=True)}


def _cylinder_sizes(L0: float, stroke: float, barrel_radius: float) -> tuple[float, ...]:
    """(barrel radius, rod radius, barrel length, rod length) for a cylinder.

    The barrel is the retracted length less a rod stub of 15 %; the rod is that stub plus the
    full stroke plus 1 cm, so some of it stays inside the barrel at full stroke and none of it
    pokes out of the barrel's back when retracted.
    """
    stub = 0.15 * L0
    Lb = L0 - stub
    Lr = min(stub + stroke + 0.01, L0 + stroke - 0.6 * barrel_radius)
    return barrel_radius, 0.55 * barrel_radius, Lb, Lr


def _layout(arm: Robot) -> _Layout:
    """The arm's geometry in body frames, computed once per Robot (poses are per frame)."""
    cached = _LAYOUTS.get(arm)
    if cached is None:
        cached = _LAYOUTS[arm] = _build_layout(arm)
    return cached


def _build_layout(arm: Robot) -> _Layout:
    paths = _paths(arm)
    prox, dist = _joint_axes(arm)
    radius = np.clip(0.03 + 0.025 * _reach(arm), 0.035, 0.08)
    half = np.empty(arm.dof + 1)
    half[0] = 0.7 * radius[0]
    for k in range(1, arm.dof + 1):
        half[k] = 0.7 * (min(radius[k - 1], radius[k]) if k < arm.dof else radius[k - 1])
    rel = _rel_transforms(arm)
    cylinders = []
    index = 0
    for act in arm.model.actuators:
        if isinstance(act, LinkageCylinder):
            j = act.joint
            rb = float(np.clip(0.45 * radius[j], 0.02, 0.04))
            base, rod = _linkage_pins(act, prox[j], rel[j], paths[j], half[j], rb)
            cylinders.append(_Cylinder(
                act.name, act.kind, index, j, j, base, j + 1, rod, j, prox[j].direction,
                act.retracted_length, act.stroke, *_cylinder_sizes(act.retracted_length,
                                                                  act.stroke, rb)))
        elif isinstance(act, RpyWristCylinders):
            cylinders.extend(_wrist_cylinders(arm, act, index))
        index += len(act.names)
    return _Layout(paths, prox, dist, radius, half, arm.tool[:3, 3].copy(), cylinders)


def _wrist_cylinders(arm: Robot, w: RpyWristCylinders, index: int) -> list:
    """The pitch (A-B) and yaw (C-D) cylinders: A, C on the forearm, B on the pitch body, D on
    the yaw body; the points are taken to those bodies' frames at home (they are fixed there).
    """
    q = arm.home.copy()
    F = arm.frames(q)
    W = wrist_frame(arm, q)
    A, B, C, D = _wrist_points(w, q[w.pitch_joint], q[w.yaw_joint])
    fore = w.pitch_joint  # the body proximal to the pitch joint (the forearm) carries A and C

    def local(body: int, p: np.ndarray) -> np.ndarray:
        world = W[:3, :3] @ p + W[:3, 3]
        inv = np.linalg.inv(F[body])
        return inv[:3, :3] @ world + inv[:3, 3]

    pitch_axis = np.linalg.inv(F[fore])[:3, :3] @ W[:3, 2]
    rb = 0.016
    out = []
    for name, j, (P0, b0), (P1, b1), L0, S in (
            (w.names[0], w.pitch_joint, (A, fore), (B, w.pitch_joint + 1), w.l0p,
             w.stroke_pitch),
            (w.names[1], w.yaw_joint, (C, fore), (D, w.yaw_joint + 1), w.l0y, w.stroke_yaw)):
        out.append(_Cylinder(name, w.kind, index + len(out), j, b0, local(b0, P0), b1,
                             local(b1, P1), fore, pitch_axis, L0, S,
                             *_cylinder_sizes(L0, S, rb)))
    return out


# -- links ---------------------------------------------------------------------------------
def _nearest_on_path(path: list, p: np.ndarray) -> np.ndarray:
    best, best_d = path[-1], np.inf
    for s0, s1 in _segments(path) or [(path[-1], path[-1])]:
        v = s1 - s0
        t = 0.0 if np.dot(v, v) < 1e-18 else float(np.clip(np.dot(p - s0, v) / np.dot(v, v),
                                                           0, 1))
        c = s0 + t * v
        if np.linalg.norm(p - c) < best_d:
            best, best_d = c, np.linalg.norm(p - c)
    return best


def _gripper(p0: np.ndarray, tip: np.ndarray, half: float, side) -> list:
    """Palm and two fingers ending at the tool point."""
    L = np.linalg.norm(tip - p0)
    u = (tip - p0) / L
    v = _perp(u, side)
    finger = float(np.clip(0.3 * L, 0.05, 0.16))
    palm_t = 0.25 * half + 0.01
    base = tip - finger * u
    parts = [_beam(base - palm_t * u, base, 1.6 * half, 0.8 * half, v, TOOL_COLOR)]
    for s in (-1.0, 1.0):
        c = s * 1.25 * half * v
        parts.append(_beam(base + c, tip + c, 0.22 * half, 0.6 * half, v, TOOL_COLOR))
    return parts


def _body_parts(arm: Robot, lay: _Layout, k: int) -> list:
    """The pieces of body k in frame k: DH path as tubes (along joint axes) and beams (along
    common normals), its outgoing joint's housing, lugs for cylinder pins, base or tool."""
    half = lay.link_half[k]
    path = lay.paths[k]
    parts: list = []
    incoming = lay.distal_axes[k - 1] if k >= 1 else None
    for s0, s1 in _segments(path):
        v = (s1 - s0) / np.linalg.norm(s1 - s0)
        along_axis = incoming is not None and abs(np.dot(v, incoming.direction)) > 0.999
        if along_axis:
            parts.append(_rod(s0, s1, half, LINK_COLOR))
        else:
            parts.append(_beam(s0, s1, 0.85 * half, 1.1 * half, _EZ, LINK_COLOR))
    if k == 0:  # pedestal: base plate and slewing ring under joint 0
        ax = lay.proximal_axes[0]
        n = ax.direction / np.linalg.norm(ax.direction)
        r0 = lay.joint_radius[0]
        plate = 0.03
        # A round plate, wide enough to stand under the turret's cylinder lugs as they swing.
        size = 3.0 * r0
        turret = lay.distal_axes[0]
        for c in lay.cylinders:
            if c.base_body == 1:
                swing = np.linalg.norm(np.cross(c.base_local - turret.point, turret.direction))
                size = max(size, swing + 2.0 * c.barrel_radius)
        parts.append(_rod(ax.point, ax.point + plate * n, size, BASE_COLOR))
        parts.append(_rod(ax.point + plate * n, ax.point + (plate + 1.6 * r0) * n, 1.45 * r0,
                          HOUSING_COLOR))
    if 0 < k < arm.dof:
        ax = lay.proximal_axes[k]
        r = lay.joint_radius[k]
        parts.append(_hub(ax.point, ax.direction, r, 1.2 * r, HOUSING_COLOR))
    if k == arm.dof:
        parts.extend(_tool_parts(lay, k))
    for cyl in lay.cylinders:
        if cyl.base_body == k:
            foot = _nearest_on_path(path, cyl.base_local)
            parts.append(_beam(foot, cyl.base_local, 0.9 * cyl.barrel_radius,
                               0.9 * cyl.barrel_radius, cyl.pin_axis_local, LUG_COLOR))
        if cyl.rod_body == k:
            ax = lay.distal_axes[cyl.joint]
            n = ax.direction
            foot = ax.point + np.dot(cyl.rod_local - ax.point, n) * n
            parts.append(_beam(foot, cyl.rod_local, 0.9 * cyl.barrel_radius,
                               0.9 * cyl.barrel_radius, n, LUG_COLOR))
    return parts


def _tool_parts(lay: _Layout, k: int) -> list:
    """The end effector on the last body: a bar to the tool point and a two-finger gripper."""
    pts = [*lay.paths[k], lay.tool_point]
    segs = _segments(pts)
    half = lay.link_half[k]
    if not segs:
        return [_hub(lay.tool_point, _EZ, 1.2 * half, 0.3 * half, TOOL_COLOR)]
    p0, tip = segs[-1]
    parts = []
    L = np.linalg.norm(tip - p0)
    if np.linalg.norm(tip - lay.paths[k][-1]) > 1e-9:  # the tool is not on the DH path
        finger = float(np.clip(0.3 * L, 0.05, 0.16))
        u = (tip - p0) / L
        parts.append(_rod(p0, tip - finger * u, 0.8 * half, LINK_COLOR))
        parts.append(_hub(p0 + 0.5 * (L - finger) * u, u, 1.05 * half, 0.18 * L, TOOL_COLOR))
    parts.extend(_gripper(p0, tip, half, np.array([1.0, 0, 0])))
    return parts


def link_meshes(arm: Robot) -> list[trimesh.Trimesh]:
    """One mesh per body (base, then links 1..dof), mesh k in DH frame k.

    Place mesh k with ``arm.frames(q)[k]``. Links are yellow beams and tubes along the DH
    offsets, joint housings dark grey cylinders (radius 0.035-0.08 m, from the chain length
    each joint carries), cylinder lugs orange; face colours are set on every mesh.
    """
    lay = _layout(arm)
    return [_merge(_body_parts(arm, lay, k)) for k in range(arm.dof + 1)]


# -- cylinders -----------------------------------------------------------------------------
def cylinder_meshes(arm: Robot) -> list[dict]:
    """Barrel and rod meshes of every hydraulic cylinder, in ``cylinder_poses`` order.

    Each item: ``{"name": str, "barrel": Trimesh, "rod": Trimesh}``. Both are in the
    cylinder's local frame, z along the cylinder from the base pin to the rod pin, x along
    the pin axis: the barrel runs from its eye at the origin (base pin) to z = barrel_length;
    the rod from z = -rod_length to its eye at the origin (rod pin). Place them with
    ``barrel_transform`` and ``rod_transform``; they are rigid, nothing needs scaling.
    """
    out = []
    for c in _layout(arm).cylinders:
        rb, rr, Lb, Lr = c.barrel_radius, c.rod_radius, c.barrel_length, c.rod_length
        x = np.array([1.0, 0.0, 0.0])
        barrel = _merge([
            _rod([0, 0, 0.6 * rb], [0, 0, Lb], rb, BARREL_COLOR),
            _rod([0, 0, Lb - 0.12 * Lb], [0, 0, Lb], 1.12 * rb, GLAND_COLOR),
            _hub(np.zeros(3), x, 0.8 * rb, 0.8 * rb, BARREL_COLOR),
        ])
        rod = _merge([
            _rod([0, 0, -Lr], [0, 0, -0.7 * rr], rr, ROD_COLOR),
            _hub(np.zeros(3), x, 1.3 * rr, 0.8 * rb, GLAND_COLOR),
        ])
        out.append({"name": c.name, "barrel": barrel, "rod": rod})
    return out


def cylinder_poses(arm: Robot, q: np.ndarray) -> list[dict]:
    """Where every hydraulic cylinder is at joint configuration q (dof,), world frame.

    One dict per cylinder (linkage cylinders and wrist cylinders, in actuator order):

    * ``name``, ``kind`` (``"linkage_cylinder"`` or ``"rpy_wrist"``), ``actuator_index`` (its
      column in ``arm.actuators(q)``), ``joint`` (the joint it drives);
    * ``base_body``, ``rod_body``: the bodies (frame indices) the two pins are fixed to;
    * ``base_pin``, ``rod_pin``: (3,) world positions;
    * ``length`` (pin to pin, m), ``stroke`` (= length - retracted_length, equals
      ``arm.actuators(q)[actuator_index]``), ``stroke_max``, ``retracted_length``;
    * ``barrel_length``, ``rod_exposure`` (= length - barrel_length, rod visible outside the
      barrel; grows one for one with the stroke);
    * ``barrel_transform``, ``rod_transform``: (4, 4) world poses for the meshes of
      ``cylinder_meshes``: origin at the base / rod pin, z from the base pin to the rod pin.
    """
    q = np.asarray(q, dtype=float)
    F = arm.frames(q)
    out = []
    for c in _layout(arm).cylinders:
        base = F[c.base_body, :3, :3] @ c.base_local + F[c.base_body, :3, 3]
        rod = F[c.rod_body, :3, :3] @ c.rod_local + F[c.rod_body, :3, 3]
        length = float(np.linalg.norm(rod - base))
        pin_axis = F[c.pin_axis_body, :3, :3] @ c.pin_axis_local
        Tb = _frame(base, rod - base, pin_axis)
        Tr = Tb.copy()
        Tr[:3, 3] = rod
        out.append({
            "name": c.name, "kind": c.kind, "actuator_index": c.actuator_index,
            "joint": c.joint, "base_body": c.base_body, "rod_body": c.rod_body,
            "base_pin": base, "rod_pin": rod, "length": length,
            "stroke": length - c.retracted_length, "stroke_max": c.stroke_max,
            "retracted_length": c.retracted_length, "barrel_length": c.barrel_length,
            "rod_exposure": length - c.barrel_length,
            "barrel_transform": Tb, "rod_transform": Tr,
        })
    return out


def posed_meshes(arm: Robot, q: np.ndarray) -> list[trimesh.Trimesh]:
    """All meshes moved to configuration q, world frame: links 0..dof, then barrel and rod of
    each cylinder. For pictures, checks and static exports; the UI should move handles."""
    q = np.asarray(q, dtype=float)
    F = arm.frames(q)
    out = []
    for k, m in enumerate(link_meshes(arm)):
        out.append(m.copy().apply_transform(F[k]))
    for mesh, pose in zip(cylinder_meshes(arm), cylinder_poses(arm, q), strict=True):
        out.append(mesh["barrel"].copy().apply_transform(pose["barrel_transform"]))
        out.append(mesh["rod"].copy().apply_transform(pose["rod_transform"]))
    return out


# -- files ---------------------------------------------------------------------------------
README = """# Arm meshes (generated)

Generated by `python -m hydroarm.meshes` from the model files in `server/hydroarm/models/`
(code: `server/hydroarm/meshes.py`); do not edit by hand, regenerate.

Per robot, in `<robot>/`:

* `link_<k>_<name>.glb`: body k (0 = base, k = the link moved by joint k-1) in DH frame k;
  place it with `arm.frames(q)[k]`.
* `<cylinder>_barrel.glb`, `<cylinder>_rod.glb`: the hydraulic cylinders, in their local frame
  (z from the base pin to the rod pin); place them with `barrel_transform` / `rod_transform`
  from `hydroarm.meshes.cylinder_poses(arm, q)`.

Units are metres; colours are vertex colours.
"""


def write_meshes(folder: str | Path, robot_ids: tuple[str, ...] = ("hrm7", "hydm6")
                 ) -> list[Path]:
    """Write GLB meshes to ``folder/<robot>/`` and a README; returns the written paths."""
    folder = Path(folder)
    written = []
    for rid in robot_ids:
        arm = load_robot(rid)
        out = folder / arm.id
        out.mkdir(parents=True, exist_ok=True)
        names = ("base", *arm.joint_names)
        files = {f"link_{k}_{names[k]}.glb": m for k, m in enumerate(link_meshes(arm))}
        for c in cylinder_meshes(arm):
            files[f"{c['name']}_barrel.glb"] = c["barrel"]
            files[f"{c['name']}_rod.glb"] = c["rod"]
        for name, mesh in files.items():
            path = out / name
            mesh.export(path, file_type="glb")
            written.append(path)
    readme = folder / "README.md"
    readme.write_text(README)
    written.append(readme)
    return written


if __name__ == "__main__":
    repo_meshes = Path(__file__).resolve().parents[2] / "meshes"
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else repo_meshes
    for p in write_meshes(target):
        print(p)
