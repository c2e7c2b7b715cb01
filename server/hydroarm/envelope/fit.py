"""Fit the collision geometry of an arm to its own meshes, and write it as model-file tables.

``python -m hydroarm.envelope fit --robot hrm7`` prints the ``[collision]`` tables that are at
the end of ``models/hrm7.toml``; rerun it after changing an arm's geometry. What it does:

* **Links**: every link mesh of ``hydroarm.meshes`` is split into its convex pieces (beams,
  tubes, housings, lugs); each piece gets the least-volume capsule over a few candidate axes
  (principal axes, oriented bounding box), whose radius is the minimal enclosing circle of the
  piece across that axis; pieces are then merged greedily while a merged capsule costs little
  more volume than the two it replaces, or while the link has more than ``max_capsules``.
  Every capsule holds *all* vertices of the pieces it covers, and the pieces are convex, so
  the capsules contain the whole mesh: the fit is conservative. Coordinates are rounded to
  0.1 mm and the radius recomputed after rounding, so the printed numbers stay conservative.
* **Cylinders**: the barrel and rod meshes (in the cylinder frame, z from the base pin to the
  rod pin) get one capsule each on the z axis, so they need no orientation about it.
* **The base**: it does not move, so its pieces are kept as fixed axis-aligned boxes around
  them: a flat base plate is no capsule.
* **Allowed pairs** (never checked), as MoveIt's setup assistant does: bodies next to each other
  in the chain; each cylinder part with the bodies its pins are on and with its other part;
  pairs within ``self_margin`` at the home configuration; pairs within it in most random
  configurations inside the limits (the wrist linkage). Bodies whose height above the ground
  never changes (the base, a turret turning about a vertical axis) are exempt from the ground.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from ..actuation import RpyWristCylinders
from ..model import (
    CollisionSpec,
    CylinderCapsules,
    LinkCapsule,
    StaticPart,
    link_body_name,
)
from ..robot import Robot
from .speed import DEFAULT_MARGIN, DEFAULT_SELF_MARGIN

#: Printed precision (m); fits are rounded to it and kept conservative.
RESOLUTION = 1e-4
DEFAULT_PAYLOAD_RADIUS = 0.05
#: Self pairs that come within this (m) in some sampled configuration are "near": the
#: per-tick check keeps them; the others are checked on paths only.
NEAR_DISTANCE = 0.15


# -- capsule fitting -------------------------------------------------------------------------
def _circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Minimal enclosing circle of 2D points (Welzl, iterative, expected linear time)."""
    P = np.unique(np.round(points, 12), axis=0)
    rng = np.random.default_rng(0)
    P = P[rng.permutation(len(P))]
    c, r = P[0].copy(), 0.0
    eps = 1e-12

    def circum(a, b, d):
        ax, ay = a
        bx, by = b
        cx, cy = d
        den = 2.0 * (ax * (by - cy) + bx * (cy - ay) + cx * (ay - by))
        if abs(den) < 1e-18:  # collinear: the farthest pair
            cand = [(a, b), (a, d), (b, d)]
            p, q = max(cand, key=lambda pq: np.linalg.norm(pq[0] - pq[1]))
            m = 0.5 * (p + q)
            return m, float(np.linalg.norm(p - m))
        ux = ((ax * ax + ay * ay) * (by - cy) + (bx * bx + by * by) * (cy - ay)
              + (cx * cx + cy * cy) * (ay - by)) / den
        uy = ((ax * ax + ay * ay) * (cx - bx) + (bx * bx + by * by) * (ax - cx)
              + (cx * cx + cy * cy) * (bx - ax)) / den
        m = np.array([ux, uy])
        return m, float(np.linalg.norm(a - m))

    for i in range(1, len(P)):
        if np.linalg.norm(P[i] - c) > r + eps:
            c, r = P[i].copy(), 0.0
            for j in range(i):
                if np.linalg.norm(P[j] - c) > r + eps:
                    c = 0.5 * (P[i] + P[j])
                    r = float(np.linalg.norm(P[i] - c))
                    for k in range(j):
                        if np.linalg.norm(P[k] - c) > r + eps:
                            c, r = circum(P[i], P[j], P[k])
    return c, r


def _segment_distance(points: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    d = end - start
    L2 = float(d @ d)
    t = np.zeros(len(points)) if L2 == 0 else np.clip((points - start) @ d / L2, 0.0, 1.0)
    return np.linalg.norm(points - (start + t[:, None] * d), axis=1)


@dataclass(frozen=True)
class Capsule:
    """A fitted capsule: segment start-end and radius, in the frame of the points."""

    start: np.ndarray
    end: np.ndarray
    radius: float

    @property
    def volume(self) -> float:
        L = float(np.linalg.norm(self.end - self.start))
        return math.pi * self.radius ** 2 * L + 4.0 / 3.0 * math.pi * self.radius ** 3

    @property
    def axis(self) -> np.ndarray | None:
        d = self.end - self.start
        n = np.linalg.norm(d)
        return None if n < 1e-9 else d / n

    def contains(self, points: np.ndarray, tol: float = 1e-12) -> np.ndarray:
        return _segment_distance(points, self.start, self.end) <= self.radius + tol


def _rounded(start: np.ndarray, end: np.ndarray, points: np.ndarray) -> Capsule:
    """Round the endpoints to RESOLUTION and take the radius that still holds every point."""
    s = np.round(start / RESOLUTION) * RESOLUTION
    e = np.round(end / RESOLUTION) * RESOLUTION
    r = float(_segment_distance(points, s, e).max())
    r = math.ceil(r / RESOLUTION + 1e-6) * RESOLUTION
    return Capsule(s + 0.0, e + 0.0, round(r, 6))


def _fit_on_axis(points: np.ndarray, u: np.ndarray, through: np.ndarray | None = None
                 ) -> Capsule:
    """The least-volume capsule with axis direction u holding every point.

    The axis passes through the centre of the minimal enclosing circle of the points projected
    across u (or through ``through``); the radius is traded against length over a few values.
    """
    u = u / np.linalg.norm(u)
    e1 = np.cross(u, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(u, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    xy = np.stack([points @ e1, points @ e2], axis=1)
    if through is None:
        c2, _ = _circle(xy)
    else:
        c2 = np.array([through @ e1, through @ e2])
    rho = np.linalg.norm(xy - c2, axis=1)
    a = points @ u
    center = c2[0] * e1 + c2[1] * e2
    r0 = float(rho.max())
    best: Capsule | None = None
    for f in (1.0, 1.02, 1.05, 1.1, 1.2, 1.35, 1.5):
        r = max(r0 * f, 1e-4)
        slack = np.sqrt(np.maximum(r * r - rho * rho, 0.0))
        s0, s1 = float(np.min(a + slack)), float(np.max(a - slack))
        if s0 > s1:  # fits in a sphere on the axis
            s0 = s1 = 0.5 * (s0 + s1)
        cap = _rounded(center + s0 * u, center + s1 * u, points)
        if best is None or cap.volume < best.volume:
            best = cap
    assert best is not None
    return best


def fit_capsule(points: np.ndarray, extra_axes: tuple = ()) -> Capsule:
    """The least-volume capsule (over principal, bounding-box and given axes) holding points."""
    points = np.asarray(points, dtype=float)
    axes = [np.asarray(a, dtype=float) for a in extra_axes if a is not None]
    centred = points - points.mean(axis=0)
    if len(points) >= 3:
        axes += list(np.linalg.svd(centred, full_matrices=False)[2])
        try:
            to_origin, _ = trimesh.bounds.oriented_bounds(points)
            axes += list(to_origin[:3, :3])
        except Exception:  # degenerate point sets: principal axes are enough
            pass
    axes += [np.eye(3)[k] for k in range(3)]
    return min((_fit_on_axis(points, u) for u in axes), key=lambda c: c.volume)


def fit_pieces(pieces: list[np.ndarray], max_capsules: int = 3, merge_ratio: float = 1.15
               ) -> list[Capsule]:
    """Capsules for convex pieces (their vertex arrays), merged greedily.

    Two capsules merge while the merged one has at most ``merge_ratio`` times their summed
    volume, or while there are more than ``max_capsules``.
    """
    groups = [np.asarray(p, dtype=float) for p in pieces if len(p)]
    caps = [fit_capsule(g) for g in groups]
    while len(caps) > 1:
        best = None
        for i in range(len(caps)):
            for j in range(i + 1, len(caps)):
                pts = np.vstack([groups[i], groups[j]])
                far = [caps[i].start, caps[i].end, caps[j].start, caps[j].end]
                span = max(((p, q) for p in far for q in far),
                           key=lambda pq: np.linalg.norm(pq[0] - pq[1]))
                merged = fit_capsule(pts, (caps[i].axis, caps[j].axis, span[1] - span[0]
                                           if np.linalg.norm(span[1] - span[0]) > 1e-9
                                           else None))
                ratio = merged.volume / (caps[i].volume + caps[j].volume)
                if best is None or ratio < best[0]:
                    best = (ratio, i, j, merged, pts)
        assert best is not None
        ratio, i, j, merged, pts = best
        if ratio > merge_ratio and len(caps) <= max_capsules:
            break
        caps = [c for k, c in enumerate(caps) if k not in (i, j)] + [merged]
        groups = [g for k, g in enumerate(groups) if k not in (i, j)] + [pts]
    return caps


def _pieces(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    return [np.asarray(p.vertices) for p in mesh.split(only_watertight=False)]


def fit_axial(mesh: trimesh.Trimesh) -> tuple[float, float, float]:
    """(start, end, radius) of the least-volume capsule on the z axis holding the mesh."""
    cap = _fit_on_axis(np.asarray(mesh.vertices), np.array([0.0, 0.0, 1.0]), np.zeros(3))
    # _fit_on_axis rounds x, y too; on the z axis they are 0.
    return float(cap.start[2]), float(cap.end[2]), cap.radius


def fit_static(mesh: trimesh.Trimesh) -> list[StaticPart]:
    """The base's pieces as axis-aligned boxes, rounded out. (A flat round plate fits a
    vertical cylinder more tightly, but the box contains it, is exact and cheaper in the
    kernel, and lets the per-tick check bound closing speeds by direction.)"""
    parts = []
    for pts in _pieces(mesh):
        lo = np.floor(pts.min(axis=0) / RESOLUTION) * RESOLUTION
        hi = np.ceil(pts.max(axis=0) / RESOLUTION) * RESOLUTION
        parts.append(StaticPart("box", tuple(np.round(0.5 * (lo + hi), 6).tolist()),
                                size=tuple(np.round(hi - lo, 6).tolist())))
    return parts


# -- the whole arm ------------------------------------------------------------------------------
@dataclass(frozen=True)
class FitReport:
    """What ``fit_collision`` decided and why (the comments of the printed tables)."""

    spec: CollisionSpec
    reasons: dict  # frozenset pair -> reason
    samples: int
    near_samples: int


def random_configurations(arm: Robot, n: int, seed: int = 0) -> np.ndarray:
    """n configurations uniformly inside the joint box and the actuator strokes."""
    rng = np.random.default_rng(seed)
    lo, hi = arm.joint_limits[:, 0], arm.joint_limits[:, 1]
    out = np.empty((0, arm.dof))
    while len(out) < n:
        q = rng.uniform(lo, hi, size=(2 * n, arm.dof))
        out = np.vstack([out, q[arm.within_limits(q)]])
    return out[:n]


def fit_collision(arm: Robot, payload_radius: float = DEFAULT_PAYLOAD_RADIUS,
                  max_capsules: int = 3, self_margin: float = DEFAULT_SELF_MARGIN,
                  samples: int = 2000, always_fraction: float = 0.5, seed: int = 0,
                  near_samples: int = 20000, near_distance: float = NEAR_DISTANCE,
                  report: bool = False):
    """Fit capsules to the arm's meshes and decide the allowed pairs (see the module doc).

    Returns the ``CollisionSpec`` (or a ``FitReport`` with the reasons when ``report``).
    """
    from ..meshes import cylinder_meshes, cylinder_poses, link_meshes
    from .kernel import Envelope

    meshes = link_meshes(arm)
    links = []
    for k in range(1, arm.dof + 1):
        for cap in fit_pieces(_pieces(meshes[k]), max_capsules):
            links.append(LinkCapsule(k, tuple(cap.start.tolist()), tuple(cap.end.tolist()),
                                     cap.radius))
    cylinders = [CylinderCapsules(c["name"], fit_axial(c["barrel"]), fit_axial(c["rod"]))
                 for c in cylinder_meshes(arm)]
    base = fit_static(meshes[0])
    payload = LinkCapsule(arm.dof + 1, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), float(payload_radius))
    names = [link_body_name(k, arm.joint_names) for k in range(arm.dof + 1)]
    reasons: dict = {}

    def allow(a: str, b: str, why: str) -> None:
        reasons.setdefault(frozenset((a, b)), why)

    for k in range(arm.dof):
        allow(names[k], names[k + 1], "adjacent")
    allow(names[arm.dof], "payload", "adjacent (the payload is held by the last link)")
    for pose in cylinder_poses(arm, arm.home):
        barrel, rod = f"{pose['name']}_barrel", f"{pose['name']}_rod"
        allow(barrel, rod, "one cylinder")
        for part in (barrel, rod):
            for body in (pose["base_body"], pose["rod_body"]):
                allow(part, names[body], "cylinder pin")
    for act in arm.model.actuators:  # the RPY wrist: its bodies and cylinders move together
        if isinstance(act, RpyWristCylinders):
            group = [names[k] for k in range(act.pitch_joint, act.yaw_joint + 2)]
            group += [f"{n}_{part}" for n in act.names for part in ("barrel", "rod")]
            for i, a in enumerate(group):
                for b in group[i + 1:]:
                    allow(a, b, "wrist linkage")
    spec = CollisionSpec(tuple(links), tuple(cylinders), tuple(base), payload, (),
                         tuple(tuple(sorted(p)) for p in reasons))
    env = Envelope(arm, spec=spec)
    qs = random_configurations(arm, samples, seed)
    d_home = env.distances(arm.home[None], influence=np.inf)[0]
    d_rand = env.distances(qs, influence=np.inf)
    C = env.n_capsules
    for k, (a, b) in enumerate(env.pair_names):
        if k < C or b.startswith("zone "):  # ground pairs; (the scene is empty here)
            continue
        if d_home[k] < self_margin:
            allow(a, b, f"within {self_margin:g} m at home")
        elif np.mean(d_rand[:, k] < self_margin) >= always_fraction:
            allow(a, b, f"within {self_margin:g} m in most configurations")
    # Ground: bodies whose lowest point never moves and is within the default margin of the
    # floor (the base, a turret on it): the check could only ever fail for them.
    exempt = []
    body_of = env.capsule_body
    for body in np.unique(body_of):
        caps = np.flatnonzero(body_of == body)
        low = np.concatenate([d_rand[:, caps], d_home[None, caps]]).min(axis=1)
        if body and np.ptp(low) < 1e-9 and low[0] < DEFAULT_MARGIN:
            exempt.append(env.body_names[body])
    order = {n: i for i, n in enumerate(env.body_names)}

    def ordered(pair) -> tuple[str, str]:
        return tuple(sorted(pair, key=lambda n: order.get(n, len(order))))

    allowed = tuple(ordered(p) for p in reasons)
    spec = CollisionSpec(tuple(links), tuple(cylinders), tuple(base), payload, tuple(exempt),
                         allowed)
    near = _near_pairs(Envelope(arm, spec=spec), arm, near_samples, near_distance, seed)
    spec = CollisionSpec(tuple(links), tuple(cylinders), tuple(base), payload, tuple(exempt),
                         allowed, tuple(sorted((ordered(p) for p in near),
                                               key=lambda p: (order[p[0]], order[p[1]]))))
    if report:
        return FitReport(spec, reasons, samples, near_samples)
    return spec


def _near_pairs(env, arm: Robot, samples: int, distance: float, seed: int) -> set:
    """Body pairs of the arm (capsule pairs, capsule-base pairs) that come within ``distance``
    in ``samples`` random configurations inside the limits, the joint-limit corners inside
    the strokes, or home."""
    import itertools

    qs = random_configurations(arm, samples, seed + 1)
    lo, hi = arm.joint_limits[:, 0], arm.joint_limits[:, 1]
    if arm.dof <= 8:
        corners = np.array(list(itertools.product(*zip(lo, hi, strict=True))))
        qs = np.vstack([qs, corners[arm.within_limits(corners)], arm.home[None]])
    names, body = env.body_names, env.capsule_body
    C, S = env.n_capsules, len(env._self_i)
    base = np.array([n == names[0] for n in env.zone_names], dtype=bool)
    low = np.full(S + C * int(base.sum()), np.inf)
    for chunk in np.array_split(qs, max(1, len(qs) // 500)):
        AE = env._capsules(chunk)
        _, own = env._base_terms(AE)
        parts = [own.min(axis=1)]
        if base.any():
            c, z = np.divmod(np.arange(C * int(base.sum())), int(base.sum()))
            zz = np.flatnonzero(base)[z]
            parts.append(env._zone_exact(AE, c, zz).min(axis=1))
        low = np.minimum(low, np.concatenate(parts))
    near = set()
    for k in np.flatnonzero(low[:S] < distance):
        near.add(frozenset((names[body[env._self_i[k]]], names[body[env._self_j[k]]])))
    for k in np.flatnonzero(low[S:] < distance):
        c = k // int(base.sum())
        if env._zone_counts[c, np.flatnonzero(base)[k % int(base.sum())]]:
            near.add(frozenset((names[body[c]], names[0])))
    return near


# -- TOML ---------------------------------------------------------------------------------------
def _num(x: float) -> str:
    s = f"{x:.4f}".rstrip("0").rstrip(".")
    return "0.0" if s in ("-0", "0") else (s if "." in s else s + ".0")


def _vec(v) -> str:
    return "[" + ", ".join(_num(x) for x in v) + "]"


def collision_toml(arm: Robot, fit: FitReport) -> str:
    """The ``[collision]`` tables for a model file, with a comment per allowed pair."""
    spec = fit.spec
    out = [
        "# Collision geometry of the safety envelope (hydroarm.envelope): generated by",
        f"#   python -m hydroarm.envelope fit --robot {arm.id}",
        "# from the meshes of hydroarm.meshes; regenerate rather than edit. Every mesh vertex",
        "# is inside its body's capsules. Links: capsules in DH frame k (link 0 = base).",
        "# Cylinders: barrel and rod capsules along the pin-to-pin axis, the barrel measured",
        "# from the base pin, the rod from the rod pin. Base: fixed boxes in the base frame.",
        "# Payload: a capsule in the tool frame (start = end: a sphere).",
        "[collision]",
        f"payload = {{ start = {_vec(spec.payload.start)}, end = {_vec(spec.payload.end)}, "
        f"radius = {_num(spec.payload.radius)} }}",
        "# bodies whose height above the ground is constant (never checked against it)",
        "ground_exempt = [" + ", ".join(f'"{n}"' for n in spec.ground_exempt) + "]",
        f"# pairs never checked against each other ({fit.samples} random configurations)",
        "allowed_pairs = [",
    ]
    for a, b in spec.allowed_pairs:
        out.append(f'  ["{a}", "{b}"],  # {fit.reasons[frozenset((a, b))]}')
    out.append("]")
    out += [f"# body pairs that come within {NEAR_DISTANCE:g} m in {fit.near_samples} random "
            "configurations and the", "# joint-limit corners: the per-tick speed law checks "
            "these; path checks check every pair", "near_pairs = ["]
    for a, b in spec.near_pairs or ():
        out.append(f'  ["{a}", "{b}"],')
    out.append("]")
    for part in spec.base:
        out += ["", "[[collision.base]]"]
        if part.shape == "box":
            out.append(f"box = {{ center = {_vec(part.center)}, size = {_vec(part.size)} }}")
        else:
            out.append(f"cylinder = {{ center = {_vec(part.center)}, radius = "
                       f"{_num(part.radius)}, height = {_num(part.height)} }}")
    for cap in spec.links:
        out += ["", "[[collision.link]]", f"link = {cap.link}",
                f"start = {_vec(cap.start)}", f"end = {_vec(cap.end)}",
                f"radius = {_num(cap.radius)}"]
    for cyl in spec.cylinders:
        out += ["", "[[collision.cylinder]]", f'actuator = "{cyl.actuator}"']
        for part in ("barrel", "rod"):
            s0, s1, r = getattr(cyl, part)
            out.append(f"{part} = {{ start = {_num(s0)}, end = {_num(s1)}, radius = {_num(r)} }}")
    return "\n".join(out) + "\n"
