"""The clearance kernel: signed distances between the arm's capsules, the ground and the zones.

``Envelope(arm, scene)`` compiles an arm's collision geometry (the ``[collision]`` tables of its
model file) and a scene into flat arrays once; every query after that is a fixed sequence of
vectorised numpy calls over all bodies and over a batch of configurations:

* ``clearance(q)``: the least signed distance and its two bodies (``link_6_wrist_yaw``,
  ``zone 'truck'``, ``ground``) at one configuration; ``distances(qs)`` per pair, batched;
* ``assess(q, qdot)`` / ``speed_scale``: the speed law of ``hydroarm.envelope.speed`` (the
  per-tick check);
* ``check_path(qs)``, ``is_allowed_motion``: the first sample of a path that breaks a margin,
  with the rule for a scene the arm already violates (only motions that increase the
  clearance of the violated pairs).

Bodies and pairs. Each link has capsules in its DH frame; each hydraulic cylinder a barrel
capsule hanging on its base pin and a rod capsule on its rod pin, both on the pin-to-pin axis
(so they follow the stroke); the payload is a capsule in the tool frame; the base's fixed
parts are boxes in the base frame, handled like zones (named like the base). Pairs are
capsule-ground (bodies not exempt), capsule-capsule (bodies not an allowed pair) and
capsule-zone. Environment pairs (ground, scene zones) keep ``margin``, pairs of the arm's own
bodies ``self_margin``. The per-tick check keeps only the capsule pairs the model file lists as
``near_pairs`` (those that ever come within 0.15 m); paths and ``clearance`` check all.

Exactness: capsule-ground, capsule-capsule, capsule-box and capsule-sphere are exact;
capsule-vertical-cylinder is a lower bound at most 7.6 % of the axis distance short, only
near the cylinder's rims (see ``geometry``). Broad phase (batches, paths, ``clearance``): each
capsule-zone pair is bounded from below by the zone's bounding-box SDF at the capsule axis'
midpoint less half its length (SDFs are 1-Lipschitz), capsule pairs by bounding spheres, and
only pairs whose bound is below a threshold are computed exactly: the least upper bound (so
the least pair is exact) or a margin. The other pairs report their lower bound, which is above
the threshold. The per-tick check (``assess``) instead bounds each pair's speed scale from
below (``_zone_bounds_tick``) and computes pairs exactly by branch and bound.

Layout: points and vectors are components first, ``(3, n, batch)``; at one control tick the
cost is the number of numpy calls more than the number of bodies, so the code keeps calls few.

Compiled: by default (``compiled=True``) the queries run on the numba ports of this code in
``hydroarm.envelope.compiled`` (same formulas, same pairs; the per-tick check there computes
every zone pair that may bind exactly instead of giving up after ``MAX_ROUNDS``). The numpy
code stays the reference: ``with_compiled(False)``, ``assess_numpy``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..kinematics import dh as dhmod
from ..model import CollisionSpec, link_body_name
from ..robot import Robot
from . import geometry as geo
from .scene import Scene
from .speed import DEFAULT_MARGIN, DEFAULT_SELF_MARGIN, closing_scale

GROUND = "ground"
#: Distance reported for pairs that do not count (allowed pairs, exempt bodies), m.
BIG = 1e9
#: Joint step (rad, largest joint) of the finite difference that gives d(distance)/dt.
FD_STEP = 1e-4
#: Safety factor on the capsule speeds (finite differences of the endpoints, accurate to
#: ~FD_STEP relative; points between the endpoints move no faster: the velocity is affine).
SPEED_SAFETY = 1.01
#: Zone pairs computed exactly per round of the per-tick branch and bound.
BATCH = 16
#: Rounds of exact zone pairs per tick; past them the least remaining bound is used as is.
MAX_ROUNDS = 2


@dataclass(frozen=True)
class Clearance:
    """The least signed distance (m) at a configuration and the two bodies it is between."""

    distance: float
    body_a: str
    body_b: str
    pair: int  # index into Envelope.pair_names; -1 if no pair counts

    def describe(self) -> str:
        return f"{self.body_a} to {self.body_b}: {self.distance:.3f} m"


@dataclass(frozen=True)
class Assessment:
    """One tick's verdict for a configuration q moving with joint velocity qdot.

    ``scale`` in [0, 1] multiplies the speed (1: no pair constrains it). The pair fields name
    the pair that sets the scale (or, at scale 1, the nearest pair computed exactly).
    ``violated``: some pair is already inside its margin (only motions that increase its
    clearance get a scale above 0).
    """

    scale: float
    distance: float
    body_a: str
    body_b: str
    closing_speed: float  # m/s toward each other at the unscaled qdot (< 0: moving apart)
    margin: float
    violated: bool


@dataclass(frozen=True)
class Collision:
    """The first sample of a path that breaks a margin, and the pair that breaks it."""

    index: int
    body_a: str
    body_b: str
    distance: float
    margin: float
    already_violated: bool = False  # the pair was inside its margin at the start, and deepens

    @property
    def reason(self) -> str:
        """``collision: link_6_wrist_yaw with zone 'truck' (...)``, for a 409 answer."""
        if self.already_violated:
            detail = (f"already within the {self.margin:.3f} m margin and getting closer: only "
                      "motions that increase the clearance are allowed")
        elif self.distance < 0:
            detail = f"penetration {-self.distance:.3f} m"
        else:
            detail = f"clearance {self.distance:.3f} m < margin {self.margin:.3f} m"
        return f"collision: {self.body_a} with {self.body_b} ({detail}, at sample {self.index})"


class _Chain:
    """Batched forward kinematics to DH frames 0..dof. Each link transform is linear in the
    cosine and sine of its joint angle, ``T = c P + s Q + R``, with P, Q, R precomputed."""

    def __init__(self, arm: Robot):
        dh = arm.dh
        self.dof = arm.dof
        self.offset = dh[:, 3].copy()
        a, alpha, d = dh[:, 0], dh[:, 1], dh[:, 2]
        ca, sa = np.cos(alpha), np.sin(alpha)
        n = self.dof
        P, Q, R = np.zeros((n, 4, 4)), np.zeros((n, 4, 4)), np.zeros((n, 4, 4))
        if arm.convention == dhmod.STANDARD:  # Rz(th) Tz(d) Tx(a) Rx(alpha)
            M = np.zeros((n, 4, 4))
            M[:, 0, 0], M[:, 0, 3] = 1.0, a
            M[:, 1, 1], M[:, 1, 2] = ca, -sa
            M[:, 2, 1], M[:, 2, 2], M[:, 2, 3] = sa, ca, d
            M[:, 3, 3] = 1.0
            P[:, 0], P[:, 1] = M[:, 0], M[:, 1]
            Q[:, 0], Q[:, 1] = -M[:, 1], M[:, 0]
            R[:, 2], R[:, 3] = M[:, 2], M[:, 3]
        elif arm.convention == dhmod.MODIFIED:  # Rx(alpha) Tx(a) Rz(th) Tz(d)
            N = np.zeros((n, 4, 4))
            N[:, 0, 0], N[:, 0, 3] = 1.0, a
            N[:, 1, 1], N[:, 1, 2] = ca, -sa
            N[:, 2, 1], N[:, 2, 2] = sa, ca
            N[:, 3, 3] = 1.0
            P[:, :, 0], P[:, :, 1] = N[:, :, 0], N[:, :, 1]
            Q[:, :, 0], Q[:, :, 1] = N[:, :, 1], -N[:, :, 0]
            R[:, :, 2], R[:, :, 3] = N[:, :, 2], d[:, None] * N[:, :, 2] + N[:, :, 3]
        else:
            raise ValueError(f"unknown DH convention {arm.convention!r}")
        self.P, self.Q, self.R = P, Q, R

    def frames(self, q: np.ndarray) -> np.ndarray:
        """(B, dof + 1, 4, 4): frames 0..dof for q (B, dof)."""
        th = (q + self.offset)[..., None, None]  # (B, dof, 1, 1)
        T = np.cos(th) * self.P
        T += np.sin(th) * self.Q
        T += self.R
        # Prefix products T_0 ... T_i by a Hillis-Steele scan: log2(dof) batched products.
        d = 1
        while d < self.dof:
            T[:, d:] = T[:, :-d] @ T[:, d:]
            d *= 2
        F = np.empty((q.shape[0], self.dof + 1, 4, 4))
        F[:, 0] = _EYE
        F[:, 1:] = T
        return F


_EYE = np.eye(4)
_BOX_NUM = np.ascontiguousarray(geo._BOX_NUM)
_BOX_DEN = np.ascontiguousarray(geo._BOX_DEN)


class Envelope:
    """An arm's collision geometry against a scene; pure, vectorised queries."""

    def __init__(self, arm: Robot, scene: Scene | None = None,
                 spec: CollisionSpec | None = None, compiled: bool = True):
        self.arm = arm
        #: Queries run on the numba kernels of ``compiled`` (else on the numpy code here, the
        #: reference they are tested and benchmarked against).
        self.compiled = bool(compiled)
        if spec is None:
            spec = arm.model.collision
        if spec is None:
            from .fit import fit_collision  # a model file without [collision]: fit it now

            spec = fit_collision(arm)
        self.spec = spec
        self._chain = _Chain(arm)
        #: Braking time scale of the arm (s): the largest v/a + a/j over its joints. The default
        #: time constant of the speed law.
        self.time_constant = float(np.max(arm.max_velocity / arm.max_acceleration
                                          + arm.max_acceleration / arm.max_jerk))
        self._compile_bodies(spec)
        self._set_scene(scene or Scene())

    # -- compiling ----------------------------------------------------------------------------
    def _compile_bodies(self, spec: CollisionSpec) -> None:
        arm = self.arm
        dof = arm.dof
        names: list[str] = [link_body_name(k, arm.joint_names) for k in range(dof + 1)]
        starts, ends, frames, body, radius, half = [], [], [], [], [], []
        for cap in spec.links:
            starts.append(cap.start)
            ends.append(cap.end)
            frames.append(cap.link)
            body.append(cap.link)
            radius.append(cap.radius)
            half.append(0.5 * float(np.linalg.norm(np.subtract(cap.end, cap.start))))
        # The payload: tool-frame points moved into the last DH frame.
        pay = spec.payload
        tool = arm.tool
        names.append("payload")
        starts.append(tool[:3, :3] @ pay.start + tool[:3, 3])
        ends.append(tool[:3, :3] @ pay.end + tool[:3, 3])
        frames.append(dof)
        body.append(len(names) - 1)
        radius.append(pay.radius)
        half.append(0.5 * float(np.linalg.norm(np.subtract(pay.end, pay.start))))
        n_rigid = len(starts)
        # Cylinders: pins in their bodies' frames, where the meshes hang them.
        from ..meshes import cylinder_poses

        poses = {p["name"]: p for p in cylinder_poses(arm, arm.home)}
        F_home = arm.frames(arm.home)
        pins: dict[str, list] = {"base": [], "rod": []}
        pin_frames: dict[str, list] = {"base": [], "rod": []}
        s0, s1 = [], []
        cyl_parts = []
        for cyl in spec.cylinders:
            pose = poses[cyl.actuator]
            for key in ("base", "rod"):
                k = pose[f"{key}_body"]
                inv = np.linalg.inv(F_home[k])
                pins[key].append(inv[:3, :3] @ pose[f"{key}_pin"] + inv[:3, 3])
                pin_frames[key].append(k)
            cyl_parts.append(cyl)
        for part in ("barrel", "rod"):
            for cyl in cyl_parts:
                lo, hi, r = getattr(cyl, part)
                names.append(f"{cyl.actuator}_{part}")
                body.append(len(names) - 1)
                radius.append(r)
                half.append(0.5 * (hi - lo))
                s0.append(lo)
                s1.append(hi)
        n_cyl = len(cyl_parts)
        # Point table: capsule starts, capsule ends (rigid ones), base pins, rod pins.
        local = [*starts, *ends, *pins["base"], *pins["rod"]]
        frame_of = [*frames, *frames, *pin_frames["base"], *pin_frames["rod"]]
        pts = np.asarray(local, float).reshape(-1, 3)
        self._points_h = np.concatenate([pts, np.ones((len(pts), 1))], axis=1).T  # (4, n)
        self._frame_of = np.asarray(frame_of, dtype=int)
        # Row 3k + i of (every frame's rows) @ points holds coordinate i in frame k.
        rows = 3 * self._frame_of[None, :] + np.arange(3)[:, None]  # (3, n)
        self._point_flat = rows * len(pts) + np.arange(len(pts))[None, :]
        self._n_rigid, self._n_cyl = n_rigid, n_cyl
        self._s0 = np.asarray(s0, dtype=float)  # (2 n_cyl,): barrels then rods
        self._s1 = np.asarray(s1, dtype=float)
        self.body_names = tuple(names)
        self.capsule_body = np.asarray(body, dtype=int)  # (C,) index into body_names
        self.radius = np.asarray(radius, dtype=float)
        self.half_length = np.asarray(half, dtype=float)
        C = self.n_capsules = len(radius)

        allowed = {frozenset(p) for p in spec.allowed_pairs}

        def counts(i: int, j: int) -> bool:
            return i != j and frozenset((names[i], names[j])) not in allowed

        self._counts = counts
        pairs = []
        for i in range(C):
            for j in range(i + 1, C):
                if counts(body[i], body[j]):
                    # segment_segment wants the longer segment second.
                    pairs.append((i, j) if half[i] <= half[j] else (j, i))
        si = np.array([p[0] for p in pairs], dtype=int)
        sj = np.array([p[1] for p in pairs], dtype=int)
        self._self_i, self._self_j = si, sj
        self._self_gather = np.concatenate([si, C + si, sj, C + sj])
        self._self_r = self.radius[si] + self.radius[sj]
        self._self_reach = self._self_r + self.half_length[si] + self.half_length[sj]
        # The per-tick subset: body pairs that can come near (all of them if the model file
        # does not say); path checks and clearance always use every pair.
        near = None if spec.near_pairs is None else {frozenset(p) for p in spec.near_pairs}
        self._near = near
        tick = np.array([near is None or frozenset((names[body[i]], names[body[j]])) in near
                         for i, j in pairs], dtype=bool)
        ti, tj = si[tick], sj[tick]
        self._tick_self = np.flatnonzero(tick)
        self._tick_gather = np.concatenate([ti, C + ti, tj, C + tj])
        self._tick_r = self.radius[ti] + self.radius[tj]
        self._tick_pairs = np.concatenate([np.arange(C), C + self._tick_self])
        exempt = set(spec.ground_exempt) | {names[0]}
        self._ground_exempt = np.array([names[b] in exempt for b in body])
        # The compiled kernels' tables: points rows-first, pairs as index arrays.
        ch = self._chain
        self._k_bodies = (
            np.ascontiguousarray(ch.P[:, :3]), np.ascontiguousarray(ch.Q[:, :3]),
            np.ascontiguousarray(ch.R[:, :3]), np.ascontiguousarray(ch.offset),
            np.ascontiguousarray(self._points_h.T), self._frame_of.astype(np.int64),
            int(n_rigid), self._s0, self._s1, self.radius, self.half_length)
        self._k_self = (si.astype(np.int64), sj.astype(np.int64), self._self_r,
                        self._self_reach)
        self._k_tick = (ti.astype(np.int64), tj.astype(np.int64), self._tick_r,
                        (C + self._tick_self).astype(np.int64))

    def _set_scene(self, scene: Scene) -> None:
        self.scene = scene
        C = self.n_capsules
        base = self.body_names[0]
        body = self.capsule_body
        boxes, cyls = [], []  # (label, center, half, rounding, is_base_part)
        for part in self.spec.base:
            if part.shape == "box":
                boxes.append((base, part.center, 0.5 * np.asarray(part.size), 0.0, True))
            else:
                cyls.append((base, part.center, (part.radius, part.radius, 0.5 * part.height),
                             0.0, True))
        for z in scene.zones:
            if z.shape == "box":
                boxes.append((z.label, z.center, 0.5 * np.asarray(z.size), 0.0, False))
            elif z.shape == "sphere":
                boxes.append((z.label, z.center, (0.0, 0.0, 0.0), z.radius, False))
            else:
                cyls.append((z.label, z.center, (z.radius, z.radius, 0.5 * z.height), 0.0,
                             False))
        rows = boxes + cyls
        Z = len(rows)
        is_part = np.array([r[4] for r in rows], dtype=bool)
        self._n_box = len(boxes)
        self.zone_names = tuple(r[0] for r in rows)
        # Packed parameters (7, Z): centre, half sizes (cylinders: R, R, H/2), rounding.
        zp = np.zeros((7, Z))
        for k, r in enumerate(rows):
            zp[0:3, k], zp[3:6, k], zp[6, k] = r[1], r[2], r[3]
        self._zones = zp
        self._zone_c4 = zp[0:3, None, :, None].copy()
        self._zone_h4 = zp[3:6, None, :, None].copy()
        counts_zone = np.ones((C, Z), dtype=bool)
        for k, r in enumerate(rows):
            if r[4]:  # a base part: the base's allowed pairs apply
                counts_zone[:, k] = [self._counts(b, 0) for b in body]
        self._zone_counts = counts_zone
        near = self._near
        base_name = self.body_names[0]
        tick = counts_zone.copy()
        for k, r in enumerate(rows):
            if r[4] and near is not None:
                tick[:, k] &= [frozenset((self.body_names[b], base_name)) in near for b in body]
        self._zone_tick_big = BIG * ~tick  # added to the per-tick bound of pairs left out
        # Broad-phase offsets per pair: rounding + capsule radius + L/2 (the axis midpoint
        # alone) or + L/4 (ends and midpoint); BIG if the pair does not count.
        base = zp[6][None, :] + self.radius[:, None] - BIG * ~counts_zone
        self._zone_offset_mid = base + self.half_length[:, None]
        # Bounding spheres (per-tick stage 0): zone radius + rounding + capsule reach; BIG also
        # for pairs the per-tick check leaves out.
        bounding = np.where(np.arange(Z) < len(boxes), np.linalg.norm(zp[3:6], axis=0),
                            np.hypot(zp[3], zp[5]))
        self._zone_sphere_offset = (base + bounding[None, :] + self.half_length[:, None]
                                    - self._zone_tick_big)
        self._zone_sphere_offset_env = self._zone_sphere_offset - BIG * is_part[None, :]
        self.ground_z = float(scene.ground_z)
        self._ground_offset = self.ground_z + self.radius - BIG * self._ground_exempt
        # The pair table: ground (one per capsule), self pairs, zones (C x Z, capsule-major).
        names = self.body_names
        a = ([names[b] for b in body] + [names[body[i]] for i in self._self_i]
             + [names[body[c]] for c in range(C) for _ in range(Z)])
        b = ([GROUND] * C + [names[body[j]] for j in self._self_j]
             + [z for _ in range(C) for z in self.zone_names])
        self.pair_names = tuple(zip(a, b, strict=True))
        is_base_part = np.array([r[4] for r in rows], dtype=bool)
        self._pair_is_env = np.concatenate([np.ones(C, bool), np.zeros(len(self._self_i), bool),
                                            np.tile(~is_base_part, C)])
        self._margins_cache: dict = {}
        self._k_zones = (np.ascontiguousarray(zp), len(boxes))
        self._k_zone_counts = np.ascontiguousarray(counts_zone)
        self._k_zone_tick = np.ascontiguousarray(self._zone_tick_big == 0)
        self._k_zone_is_part = np.ascontiguousarray(is_part)

    def with_scene(self, scene: Scene) -> Envelope:
        """The same arm against another scene (bodies shared, zones recompiled): cheap."""
        other = object.__new__(Envelope)
        other.__dict__.update(self.__dict__)
        other._set_scene(scene)
        return other

    def warm_up(self) -> float:
        """Run every compiled query once (numba compiles on first use, or loads its cache:
        seconds the first time on a machine, ~0.1 s after); returns the seconds it took. The
        stream calls it before its first tick."""
        import time

        t0 = time.perf_counter()
        if self.compiled:
            q = self.arm.home
            self.assess(q, np.full(self.arm.dof, 0.1))
            self.clearance(q)
            self.check_path(np.stack([q, q]))
        return time.perf_counter() - t0

    def with_compiled(self, compiled: bool) -> Envelope:
        """The same envelope on the compiled kernels (True) or on numpy (False)."""
        other = object.__new__(Envelope)
        other.__dict__.update(self.__dict__)
        other.compiled = bool(compiled)
        return other

    def with_payload(self, radius: float, start=(0.0, 0.0, 0.0), end=(0.0, 0.0, 0.0)
                     ) -> Envelope:
        """The same arm carrying another payload: a capsule ``start``-``end`` in the tool frame
        (a sphere when they coincide) of ``radius`` m. The allowed pairs stay the model's."""
        radius = float(radius)
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"payload radius must be a positive number, got {radius}")
        pts = np.array([start, end], dtype=float)
        if pts.shape != (2, 3) or not np.all(np.isfinite(pts)):
            raise ValueError("payload start and end must be finite [x, y, z]")
        pay = replace(self.spec.payload, start=tuple(pts[0]), end=tuple(pts[1]), radius=radius)
        return Envelope(self.arm, self.scene, replace(self.spec, payload=pay), self.compiled)

    # -- geometry per configuration ---------------------------------------------------------------
    def capsules(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World endpoints of every capsule, two arrays (..., C, 3) for q (..., dof).
        Radii: ``radius``; owners: ``body_names[capsule_body]``."""
        q = np.asarray(q, dtype=float)
        AE = self._capsules(q.reshape(-1, self.arm.dof))  # (3, 2C, B)
        C = self.n_capsules
        A = AE[:, :C].transpose(2, 1, 0)
        E = AE[:, C:].transpose(2, 1, 0)
        return A.reshape(*q.shape[:-1], C, 3), E.reshape(*q.shape[:-1], C, 3)

    def _capsules(self, Q: np.ndarray) -> np.ndarray:
        """Capsule endpoints for configurations Q (B, dof): (3, 2C, B), starts then ends."""
        F = self._chain.frames(Q)  # (B, dof + 1, 4, 4)
        B = Q.shape[0]
        # Every point through every frame in one product, then each point's own frame.
        M = (F[:, :, :3].reshape(B, -1, 4) @ self._points_h).reshape(B, -1)
        W = np.take(M, self._point_flat, axis=1).transpose(1, 2, 0)  # (3, n, B)
        C, n, m = self.n_capsules, self._n_rigid, self._n_cyl
        AE = np.empty((3, 2 * C, Q.shape[0]))
        AE[:, :n] = W[:, :n]
        AE[:, C:C + n] = W[:, n:2 * n]
        if m:
            pins = W[:, 2 * n:]  # base pins then rod pins: the barrels' and the rods' origins
            axis = pins[:, m:] - pins[:, :m]
            axis /= np.sqrt(geo._dot(axis, axis))
            axis2 = np.concatenate([axis, axis], axis=1)
            np.multiply(axis2, self._s0[:, None], out=AE[:, n:C])
            AE[:, n:C] += pins
            np.multiply(axis2, self._s1[:, None], out=AE[:, C + n:])
            AE[:, C + n:] += pins
        return AE

    # -- distances ---------------------------------------------------------------------------
    def _base_terms(self, AE: np.ndarray, tick: bool = False, threshold: float | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Ground (C, B) and capsule-capsule (S, B) distances (BIG where not counted); with
        ``tick`` only the self pairs the per-tick check keeps. All exact, except with a
        ``threshold`` (batches): then capsule pairs whose bounding spheres are further apart
        than it hold that lower bound."""
        C = self.n_capsules
        ground = np.minimum(AE[2, :C], AE[2, C:])
        ground -= self._ground_offset[:, None]
        gather, r = (self._tick_gather, self._tick_r) if tick else (self._self_gather,
                                                                  self._self_r)
        S = len(r)
        if threshold is not None and S:
            mid = AE[:, :C] + AE[:, C:]
            mid *= 0.5
            gap = np.take(mid, self._self_i, axis=1) - np.take(mid, self._self_j, axis=1)
            own = np.sqrt(geo._dot(gap, gap))
            own -= self._self_reach[:, None]
            flat = np.flatnonzero(own <= threshold)
            if len(flat):
                k, b = np.divmod(flat, AE.shape[2])
                cols = AE.reshape(3, -1)  # column capsule * B + configuration
                B = AE.shape[2]
                ends = [np.take(cols, idx * B + b, axis=1) for idx in
                        (self._self_i[k], C + self._self_i[k], self._self_j[k],
                         C + self._self_j[k])]
                own.reshape(-1)[flat] = geo.segment_segment(*ends) - r[k]
            return ground, own
        g = np.take(AE, gather, axis=1)
        own = geo.segment_segment(g[:, :S], g[:, S:2 * S], g[:, 2 * S:3 * S], g[:, 3 * S:])
        own -= r[:, None]
        return ground, own

    def _zone_lower(self, AE: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lower bounds (C, Z, B) of every capsule-zone distance, and the capsule midpoints.

        The zone's bounding-box SDF at the capsule axis' midpoint, less half the axis length
        (SDFs are 1-Lipschitz), the capsule radius and the zone's rounding; BIG if the pair
        does not count. One point per capsule keeps batches (paths) cheap; the per-tick
        check uses five and a directional bound (``_zone_bounds_tick``).
        """
        C = self.n_capsules
        mid = AE[:, :C] + AE[:, C:]
        mid *= 0.5
        rel = np.abs(mid[:, :, None] - self._zone_c4)  # (3, C, Z, B)
        rel -= self._zone_h4
        np.maximum(rel, 0.0, out=rel)
        lb = np.sqrt(geo._dot(rel, rel))
        lb -= self._zone_offset_mid[:, :, None]
        return lb, mid

    def _zone_bounds_tick(self, AE: np.ndarray, rate_scale: float, c: np.ndarray,
                          z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-tick bounds for capsule-zone pairs (c, z) at q (configuration 0 of AE;
        configuration 1 is one finite-difference step on): lower bounds of their distances
        and upper bounds of their closing speeds (m/s), each (K,).

        Distances: the zone's exact SDF (outside) at the axis' ends and midpoint less L/4
        (every axis point is within L/4 of one; SDFs are 1-Lipschitz), the radius and the
        rounding. Closing speeds: from the SDF gradient at the three points dotted with their
        velocities: outside a convex set the gradient is 1/d-Lipschitz, the witness is within
        L/4 of a sample and velocities are affine along the axis, so closing <= max_k(-rate_k)
        + (L/4) v / d + |v_E - v_A|/4 (d: a lower bound of the axis' distance to the zone, v
        the capsule's speed), and never more than v.
        """
        C = self.n_capsules
        X = np.take(AE, np.concatenate([c, C + c]), axis=1)  # (3, 2K, 2)
        K = len(c)
        A, E = X[:, :K, 0], X[:, K:, 0]
        vA, vE = X[:, :K, 1] - A, X[:, K:, 1] - E  # endpoint displacements per step
        pts = np.empty((3, 3, K))
        pts[:, 0], pts[:, 1] = A, E
        np.add(A, E, out=pts[:, 2])
        pts[:, 2] *= 0.5
        vel = np.empty((3, 3, K))
        vel[:, 0], vel[:, 1] = vA, vE
        np.add(vA, vE, out=vel[:, 2])
        vel[:, 2] *= 0.5
        dvec = vE - vA
        dv = np.sqrt(geo._dot(dvec, dvec))
        speed = np.sqrt(np.maximum(geo._dot(vA, vA), geo._dot(vE, vE)))
        zp = np.take(self._zones, z, axis=1)  # (7, K)
        sd = np.empty((3, K))
        rate = np.empty((3, K))
        box = z < self._n_box
        for sel, is_box in ((np.flatnonzero(box), True), (np.flatnonzero(~box), False)):
            if not len(sel):
                continue
            rel = pts[:, :, sel] - zp[0:3, None, sel]  # (3, 3, k)
            V = vel[:, :, sel]
            if is_box:  # the (rounded) box SDF and its gradient sign(rel) pos / sd
                sign = np.sign(rel)
                pos = np.abs(rel, out=rel)
                pos -= zp[3:6, None, sel]
                np.maximum(pos, 0.0, out=pos)
                d = np.sqrt(geo._dot(pos, pos))
                pos *= sign
                r = geo._dot(pos, V) / (d + 1e-300)
            else:  # vertical cylinder: radial and axial excess
                rho = np.hypot(rel[0], rel[1])
                a1 = np.maximum(rho - zp[3, sel], 0.0)
                a2 = np.maximum(np.abs(rel[2]) - zp[5, sel], 0.0)
                d = np.hypot(a1, a2)
                radial = (rel[0] * V[0] + rel[1] * V[1]) / (rho + 1e-300)
                r = (a1 * radial + a2 * np.sign(rel[2]) * V[2]) / (d + 1e-300)
            sd[:, sel] = d
            rate[:, sel] = r
        half = self.half_length.take(c)
        lb = sd.min(axis=0) - zp[6] - self.radius.take(c) - 0.5 * half
        lb += self._zone_tick_big.reshape(-1).take(c * self._zones.shape[1] + z)
        core = lb + self.radius.take(c) + zp[6]  # the axis' distance to the zone's core
        closing = (-rate).max(axis=0)
        closing += 0.5 * half * speed / np.maximum(core, 1e-9)
        closing += 0.25 * dv
        closing[core <= 1e-9] = np.inf
        closing = np.minimum(closing, speed)
        closing *= rate_scale
        return lb, closing

    @staticmethod
    def _narrow_box(p, q, params) -> np.ndarray:
        return geo.segment_rounded_box(p, q, params[0:3], params[3:6], params[6])

    @staticmethod
    def _narrow_cyl(p, q, params) -> np.ndarray:
        return geo.segment_vertical_cylinder(p, q, params[0:3], params[3], params[5])

    def _zone_exact(self, AE: np.ndarray, c: np.ndarray, z: np.ndarray,
                    b: np.ndarray | None = None) -> np.ndarray:
        """Exact (cylinders: the bound) distances of capsule-zone pairs (c, z): in
        configurations b (same length: (K,)), or in every configuration ((K, B))."""
        C = self.n_capsules
        B = AE.shape[2]
        out = np.empty(len(c) if b is not None else (len(c), B))
        box = z < self._n_box
        for sel, narrow in ((box, self._narrow_box), (~box, self._narrow_cyl)):
            if not sel.any():
                continue
            cs, zs = c[sel], z[sel]
            if b is None:  # the same pairs in every configuration
                vals = narrow(np.take(AE, cs, axis=1).reshape(3, -1),
                              np.take(AE, cs + C, axis=1).reshape(3, -1),
                              np.take(self._zones, np.repeat(zs, B), axis=1))
                out[sel] = vals.reshape(-1, B) - self.radius.take(cs)[:, None]
            else:
                flat = AE.reshape(3, -1)  # column c * B + b
                at = cs * B + b[sel]
                out[sel] = (narrow(np.take(flat, at, axis=1), np.take(flat, at + C * B, axis=1),
                                   np.take(self._zones, zs, axis=1)) - self.radius.take(cs))
        return out

    def _zone_upper_bounds(self, mid: np.ndarray) -> np.ndarray:
        """(C, Z, B): exact zone SDFs at the capsule midpoints (3, C, B) less the radius;
        BIG for pairs that do not count. Upper bounds of the pair distances."""
        zp = self._zones
        nb = self._n_box
        C, B = mid.shape[1], mid.shape[2]
        ub = np.empty((C, zp.shape[1], B))
        pts = mid[:, :, None]  # (3, C, 1, B)
        if nb:
            ub[:, :nb] = geo.point_rounded_box(pts, zp[0:3, None, :nb, None],
                                               zp[3:6, None, :nb, None], zp[6, :nb, None])
        if zp.shape[1] > nb:
            ub[:, nb:] = geo.point_vertical_cylinder(pts, zp[0:3, None, nb:, None],
                                                     zp[3, nb:, None], zp[5, nb:, None])
        ub -= self.radius[:, None, None]
        ub += (BIG * ~self._zone_counts)[:, :, None]
        return ub

    def _distances(self, AE: np.ndarray, threshold) -> np.ndarray:
        """(P, B) pair distances from capsule endpoints (3, 2C, B).

        Zone pairs are exact where their lower bound is <= ``threshold`` (m, scalar) or, with
        ``threshold`` None, <= the least upper bound of their configuration (so the least
        pair is exact); elsewhere they hold that lower bound.
        """
        B = AE.shape[2]
        ground, own = self._base_terms(AE, threshold=None if threshold is None or B == 1
                                       else float(threshold))
        if not self._zones.shape[1]:
            return np.concatenate([ground, own])
        lb, mid = self._zone_lower(AE)
        if threshold is None:  # the least pair must be exact: up to the least upper bound
            thr = np.minimum(ground.min(axis=0), own.min(axis=0) if own.size else np.inf)
            thr = np.minimum(thr, self._zone_upper_bounds(mid).min(axis=(0, 1)))
            # The bound uses the SDF outside the zone only: valid for pairs that do not
            # penetrate, and <= 0 for every pair that does; so never below 0.
            thr = np.maximum(thr, 0.0)
        else:
            thr = np.float64(threshold)
        flat = np.flatnonzero(lb <= np.minimum(thr, 0.5 * BIG))  # pairs not counted are ~BIG
        if len(flat):
            cz, b = np.divmod(flat, B)
            c, z = np.divmod(cz, lb.shape[1])
            lb.reshape(-1)[flat] = self._zone_exact(AE, c, z, b)
        return np.concatenate([ground, own, lb.reshape(-1, B)])

    def distances(self, qs: np.ndarray, influence: float | None = None) -> np.ndarray:
        """Signed distance of every pair (``pair_names``) for configurations qs (N, dof): (N, P).

        Exact (the cylinder bound for cylinder zones) for the least pair of each configuration
        or, with ``influence`` (m), for every pair whose distance may be below it; the other
        pairs hold a lower bound above that. ``influence=np.inf`` computes every pair.
        """
        Q = np.atleast_2d(np.asarray(qs, dtype=float))
        if self.compiled:
            return self._compiled_distances(Q, influence)[0].T
        return self._distances(self._capsules(Q), influence).T

    def _compiled_distances(self, Q: np.ndarray, threshold) -> tuple[np.ndarray, np.ndarray]:
        """``_distances`` on the compiled kernel: (P, N) distances, endpoints (N, 2C, 3)."""
        from . import compiled as ck

        Q = np.ascontiguousarray(Q, dtype=float)
        N, C = len(Q), self.n_capsules
        out = np.empty((len(self.pair_names), N))
        AEs = np.empty((N, 2 * C, 3))
        mode = 0 if threshold is None else 1
        ck.pair_distances(Q, *self._k_bodies, self._ground_offset, *self._k_self,
                          *self._k_zones, self._k_zone_counts, _BOX_NUM, _BOX_DEN,
                          0.0 if threshold is None else float(threshold), mode, out, AEs)
        return out, AEs

    def clearance(self, q: np.ndarray) -> Clearance:
        """The least signed distance over all pairs at configuration q (dof,), and its bodies."""
        Q = np.asarray(q, dtype=float).reshape(1, -1)
        d = (self._compiled_distances(Q, None)[0] if self.compiled
             else self._distances(self._capsules(Q), None))
        d = d[:, 0]
        if d.size == 0 or d.min() >= 0.5 * BIG:
            return Clearance(math.inf, "-", "-", -1)
        k = int(np.argmin(d))
        return Clearance(float(d[k]), *self.pair_names[k], k)

    def clearances(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The least signed distance and its pair index for configurations (N, dof)."""
        Q = np.atleast_2d(np.asarray(qs, dtype=float))
        d = (self._compiled_distances(Q, None)[0] if self.compiled
             else self._distances(self._capsules(Q), None))
        k = d.argmin(axis=0)
        return d[k, np.arange(len(k))], k

    @property
    def pair_is_environment(self) -> np.ndarray:
        """(P,) True for pairs with the ground or a scene zone (margin ``margin``), False for
        the arm's own pairs (capsule pairs, the base's fixed parts: ``self_margin``)."""
        return self._pair_is_env

    # -- margins, the speed law, paths ------------------------------------------------------
    def pair_margins(self, margin: float = DEFAULT_MARGIN,
                     self_margin: float = DEFAULT_SELF_MARGIN) -> np.ndarray:
        """(P,) margin of every pair: ``margin`` for ground and scene zones, ``self_margin``
        for the arm's own bodies (capsule pairs and the base's fixed parts)."""
        key = (float(margin), float(self_margin))
        m = self._margins_cache.get(key)
        if m is None:
            m = np.where(self._pair_is_env, key[0], key[1])
            self._margins_cache[key] = m
        return m

    def assess(self, q: np.ndarray, qdot: np.ndarray, margin: float = DEFAULT_MARGIN,
               self_margin: float = DEFAULT_SELF_MARGIN,
               time_constant: float | None = None, self_pairs: bool = True) -> Assessment:
        """The per-tick check: how fast may the arm move at q along the velocity qdot?

        The law is in ``hydroarm.envelope.speed``; d(distance)/dt is a finite difference along
        qdot (the generator's unscaled velocity: the scale multiplies it). Ground and the
        arm's own pairs (those ``near_pairs`` keeps) are computed exactly; zone pairs by
        branch and bound on provable bounds, every pair that may bind exactly (compiled: see
        ``hydroarm.envelope.compiled``; numpy: ``assess_numpy``). ``self_pairs=False`` leaves
        out the arm's own pairs (capsule pairs and the base's parts).
        """
        if not self.compiled:
            return self.assess_numpy(q, qdot, margin, self_margin, time_constant, self_pairs)
        from . import compiled as ck

        tau = self.time_constant if time_constant is None else float(time_constant)
        q = np.ascontiguousarray(q, dtype=float)
        qdot = np.ascontiguousarray(qdot, dtype=float)
        m = self.pair_margins(margin, self_margin)
        out = np.empty(9)
        ck.assess(q, qdot, FD_STEP, tau, *self._k_bodies, self._ground_offset, *self._k_tick,
                  *self._k_zones, self._k_zone_tick, self._k_zone_is_part, m,
                  bool(self_pairs), _BOX_NUM, _BOX_DEN, out)
        if out[0] >= 1.0:  # nothing binds: report the pair nearest its margin
            scale, pair, dist, rate = 1.0, int(out[4]), out[5], out[6]
        else:
            scale, pair, dist, rate = out[0], int(out[1]), out[2], out[3]
        return Assessment(float(scale), float(dist), *self.pair_names[pair], -float(rate),
                          float(m[pair]), bool(out[7]))

    def assess_numpy(self, q: np.ndarray, qdot: np.ndarray, margin: float = DEFAULT_MARGIN,
                     self_margin: float = DEFAULT_SELF_MARGIN,
                     time_constant: float | None = None, self_pairs: bool = True
                     ) -> Assessment:
        """``assess`` in numpy (the reference of the compiled kernel; benchmarks compare).

        ``qdot`` (rad/s) is the velocity the arm would move with if nothing were near (the
        generator's unscaled velocity: the scale multiplies it). The law is in
        ``hydroarm.envelope.speed``; d(distance)/dt is a finite difference along qdot.

        Ground and capsule pairs are computed exactly. Zone pairs by branch and bound: a
        pair's scale is at least (lower bound - margin) / (tau * its closing-speed bound), so
        pairs are computed exactly in that order, ``BATCH`` at a time, until none left can go
        below the least scale found (pairs that may be inside their margin always are).
        ``self_pairs=False`` leaves out the arm's own pairs (capsule pairs and the base's
        parts): the environment alone, for a caller that checks those at a lower rate.
        """
        tau = self.time_constant if time_constant is None else float(time_constant)
        q = np.asarray(q, dtype=float)
        qdot = np.asarray(qdot, dtype=float)
        vmax = float(np.max(np.abs(qdot))) if qdot.size else 0.0
        m = self.pair_margins(margin, self_margin)
        moving = vmax > 0.0 and math.isfinite(vmax)
        h = FD_STEP / vmax if moving else 0.0
        Q = np.empty((2, q.size))
        Q[0] = q
        np.multiply(qdot, h, out=Q[1])
        Q[1] += q
        AE = self._capsules(Q)
        C, S = self.n_capsules, len(self._self_i)
        rate_scale = 1.0 / h if moving else 0.0
        if self_pairs:
            d = np.concatenate(self._base_terms(AE, tick=True))  # (C + S_tick, 2)
            index = self._tick_pairs
        else:
            d = np.minimum(AE[2, :C], AE[2, C:])
            d -= self._ground_offset[:, None]
            index = self._tick_pairs[:C]
        d0 = d[:, 0]
        rate = (d[:, 1] - d0) * rate_scale
        mb = m.take(index)
        s = closing_scale(d0, rate, mb, tau)
        k = int(np.argmin(s))
        best = (float(s[k]), int(index[k]), float(d0[k]), float(rate[k]))
        gap = d0 - mb
        kn = int(np.argmin(gap))
        near = (float(gap[kn]), int(index[kn]), float(d0[kn]), float(rate[kn]))
        violated = bool(gap[kn] < 0.0)
        Z = self._zones.shape[1]
        if Z:
            mz = m[C + S:].reshape(C, Z)
            # Stage 0, every pair: bounding spheres, and the capsule's speed.
            step = AE[:, :, 1] - AE[:, :, 0]
            disp = geo._dot(step, step)
            reach = np.sqrt(np.maximum(disp[:C], disp[C:])) * (SPEED_SAFETY * tau * rate_scale)
            mid = AE[:, :C, 0] + AE[:, C:, 0]
            mid *= 0.5
            gap = mid[:, :, None] - self._zones[0:3, None, :]
            room = np.sqrt(geo._dot(gap, gap))
            room -= self._zone_sphere_offset if self_pairs else self._zone_sphere_offset_env
            room -= mz
            need = np.flatnonzero((room < best[0] * reach[:, None]).reshape(-1))
            todo = need[:0]
            if len(need):  # stage 1, the pairs left: the directional bounds
                c, z = np.divmod(need, Z)
                lbk, closing = self._zone_bounds_tick(AE, rate_scale, c, z)
                roomk = lbk - mz.reshape(-1).take(need)
                closing *= SPEED_SAFETY * tau
                boundk = roomk / np.maximum(closing, 1e-12)  # a lower bound of the pair's scale
                boundk[closing <= 0.0] = np.inf  # moving apart: never binds
                boundk[roomk <= 0.0] = -1.0  # may be inside its margin: always computed
                keep = boundk < best[0]
                todo, bound_todo, lb_todo = need[keep], boundk[keep], lbk[keep]
                order = np.argsort(bound_todo)
                todo, bound_todo, lb_todo = todo[order], bound_todo[order], lb_todo[order]
            flat = np.full(C * Z, np.inf)
            lbf = np.full(C * Z, np.inf)
            if len(todo):
                flat[todo] = bound_todo
                lbf[todo] = lb_todo
            rounds = 0
            while len(todo):
                if rounds == MAX_ROUNDS:  # give up exactness, stay conservative
                    j = int(todo[np.argmin(flat[todo])])
                    if flat[j] < best[0]:
                        best = (max(float(flat[j]), 0.0), C + S + j, float(lbf[j]), 0.0)
                    break
                rounds += 1
                chunk, todo = todo[:BATCH], todo[BATCH:]
                c, z = np.divmod(chunk, Z)
                dz = self._zone_exact(AE, c, z)  # (K, 2)
                rz = (dz[:, 1] - dz[:, 0]) * rate_scale
                mk = mz.reshape(-1).take(chunk)
                sz = closing_scale(dz[:, 0], rz, mk, tau)
                j = int(np.argmin(sz))
                if sz[j] < best[0]:
                    best = (float(sz[j]), C + S + int(chunk[j]), float(dz[j, 0]), float(rz[j]))
                gz = dz[:, 0] - mk
                jn = int(np.argmin(gz))
                if gz[jn] < near[0]:
                    near = (float(gz[jn]), C + S + int(chunk[jn]), float(dz[jn, 0]),
                            float(rz[jn]))
                violated = violated or bool(gz[jn] < 0.0)
                if len(todo):
                    todo = todo[flat[todo] < best[0]]
        scale, pair, dist, rate_k = best
        if scale >= 1.0:  # nothing binds: report the pair nearest its margin
            _, pair, dist, rate_k = near
        return Assessment(scale, dist, *self.pair_names[pair], -rate_k, float(m[pair]),
                          violated)

    def speed_scale(self, q: np.ndarray, qdot: np.ndarray, margin: float = DEFAULT_MARGIN,
                    self_margin: float = DEFAULT_SELF_MARGIN,
                    time_constant: float | None = None) -> float:
        """The factor in [0, 1] for the speed at q along qdot (see ``assess``)."""
        return self.assess(q, qdot, margin, self_margin, time_constant).scale

    def violates(self, q: np.ndarray, margin: float = DEFAULT_MARGIN,
                 self_margin: float = DEFAULT_SELF_MARGIN) -> bool:
        """True if some pair at q is inside its margin."""
        m = self.pair_margins(margin, self_margin)
        Q = np.asarray(q, float).reshape(1, -1)
        thr = max(margin, self_margin)
        d = (self._compiled_distances(Q, thr)[0] if self.compiled
             else self._distances(self._capsules(Q), thr))[:, 0]
        return bool(np.any(d < m))

    def check_path(self, qs: np.ndarray, margin: float = DEFAULT_MARGIN,
                   self_margin: float = DEFAULT_SELF_MARGIN, swept: bool = True,
                   tolerance: float = 1e-6) -> Collision | None:
        """The first sample of a sampled path (N, dof) that breaks the rule, or None.

        The rule, per pair: a pair clear of its margin at ``qs[0]`` must stay clear of it; a
        pair already inside (a scene the arm violates) must not get closer than it starts,
        so backing out is allowed. With ``swept``, between two samples a clear environment
        pair (ground, zone) must also keep (d_i + d_i+1 - travel) / 2 >= its margin, travel
        being the largest displacement of the capsule's endpoints between the samples (x 1.1
        for the arc): the path is checked between its samples too. (Pairs of the arm's own
        bodies move together, so their absolute travel says little; they are checked at the
        samples.)
        """
        Q = np.atleast_2d(np.asarray(qs, dtype=float))
        if len(Q) == 0:
            return None
        m = self.pair_margins(margin, self_margin)
        if self.compiled:
            from . import compiled as ck

            d, AEs = self._compiled_distances(Q, max(margin, self_margin) + tolerance)
            res = np.zeros(5)
            ck.check_path(d, AEs, m, self._pair_is_env, self._k_self[0], self._k_self[1],
                          self._zones.shape[1], float(tolerance), bool(swept), res)
            if not res[0]:
                return None
            k = int(res[2])
            return Collision(int(res[1]), *self.pair_names[k], float(res[3]), float(m[k]),
                             bool(res[4]))
        AE = self._capsules(Q)
        d = self._distances(AE, max(margin, self_margin) + tolerance)  # (P, N)
        start = d[:, 0]
        violated = start < m
        floor = (np.where(violated, start, m) - tolerance)[:, None]
        bad = d < floor
        rows = np.flatnonzero(bad.any(axis=0))
        hit = int(rows[0]) if len(rows) else None
        if swept and len(Q) > 1:
            step = AE[:, :, 1:] - AE[:, :, :-1]  # (3, 2C, N-1)
            disp2 = geo._dot(step, step)
            C = self.n_capsules
            travel = self._pair_travel(1.1 * np.sqrt(np.maximum(disp2[:C], disp2[C:])))
            between = 0.5 * (d[:, :-1] + d[:, 1:] - travel)
            bad_between = (between < floor) & (~violated & self._pair_is_env)[:, None]
            cols = np.flatnonzero(bad_between.any(axis=0))
            if len(cols) and (hit is None or cols[0] + 1 < hit):
                i = int(cols[0])
                k = int(np.argmin(np.where(bad_between[:, i], between[:, i] - floor[:, 0],
                                           np.inf)))
                return Collision(i + 1, *self.pair_names[k], float(min(d[k, i + 1],
                                                                       between[k, i])),
                                 float(m[k]))
        if hit is None:
            return None
        k = int(np.argmin(np.where(bad[:, hit], d[:, hit] - floor[:, 0], np.inf)))
        return Collision(hit, *self.pair_names[k], float(d[k, hit]), float(m[k]),
                         bool(violated[k]))

    def _pair_travel(self, cap_travel: np.ndarray) -> np.ndarray:
        """(P, N-1): how far each pair's capsules can move toward each other per interval,
        from each capsule's travel (C, N-1)."""
        Z = self._zones.shape[1]
        own = cap_travel[self._self_i] + cap_travel[self._self_j]
        return np.concatenate([cap_travel, own, np.repeat(cap_travel, Z, axis=0)])

    def is_allowed_motion(self, q_from: np.ndarray, q_to: np.ndarray,
                          margin: float = DEFAULT_MARGIN,
                          self_margin: float = DEFAULT_SELF_MARGIN,
                          max_step: float = 0.02) -> bool:
        """True if the straight actuator-space move q_from -> q_to keeps the path rule."""
        from .speed import sample_segment

        path = sample_segment(self.arm, q_from, q_to, max_step)
        return self.check_path(path, margin, self_margin) is None

    # -- witness points, for drawing --------------------------------------------------------
    def witness(self, q: np.ndarray, pair: int) -> tuple[np.ndarray, np.ndarray]:
        """Nearest points (3,) of pair ``pair`` at q on the two bodies' surfaces (to draw the
        nearest pair in the console); inside a zone, the deepest capsule point and its
        nearest zone point."""
        A, E = self.capsules(np.asarray(q, dtype=float))
        C = self.n_capsules
        S = len(self._self_i)
        if pair < C:  # ground
            low = A[pair] if A[pair, 2] <= E[pair, 2] else E[pair]
            return (low - np.array([0.0, 0.0, self.radius[pair]]),
                    np.array([low[0], low[1], self.ground_z]))
        if pair < C + S:
            i, j = self._self_i[pair - C], self._self_j[pair - C]
            _, ca, cb = geo.segment_segment(A[i][:, None], E[i][:, None], A[j][:, None],
                                            E[j][:, None], with_points=True)
            ca, cb = ca[:, 0], cb[:, 0]
            n = cb - ca
            n = n / (np.linalg.norm(n) or 1.0)
            return ca + self.radius[i] * n, cb - self.radius[j] * n
        c, z = divmod(pair - C - S, self._zones.shape[1])
        zp = self._zones[:, z:z + 1]
        if z < self._n_box:
            _, t = geo.segment_rounded_box(A[c][:, None], E[c][:, None], zp[0:3], zp[3:6],
                                           zp[6], with_t=True)
        else:
            _, t = geo.segment_vertical_cylinder(A[c][:, None], E[c][:, None], zp[0:3],
                                                 zp[3], zp[5], with_t=True)
        p = A[c] + float(t[0]) * (E[c] - A[c])
        zone = self._zone_closest(p, z)
        n = zone - p
        dist = np.linalg.norm(n)
        return (p + self.radius[c] * n / dist if dist > 0 else p), zone

    def _zone_closest(self, p: np.ndarray, z: int) -> np.ndarray:
        """The point of zone z nearest to p (p itself if inside)."""
        c, h, rounding = self._zones[0:3, z], self._zones[3:6, z], self._zones[6, z]
        if z < self._n_box:
            x = c + np.clip(p - c, -h, h)
            if rounding > 0:
                v = p - x
                n = np.linalg.norm(v)
                x = x + (v / n * min(rounding, n) if n > 0 else 0.0)
            return x
        d = p - c
        rho = math.hypot(d[0], d[1])
        scale = min(1.0, h[0] / rho) if rho > 0 else 0.0
        return np.array([c[0] + d[0] * scale, c[1] + d[1] * scale,
                         c[2] + float(np.clip(d[2], -h[2], h[2]))])
