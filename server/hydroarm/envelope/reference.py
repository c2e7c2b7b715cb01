"""The same clearance query on a real collision library, as a peer for tests and benchmarks.

``LibraryClearance(env, "coal")`` (or ``"fcl"`` for python-fcl) builds the library's own
objects for exactly the capsules, zones, base parts and ground of an ``Envelope`` and answers
``clearance(q)``, the least signed distance over the same counted pairs, and
``pair_distances(q)`` for every pair of ``env.pair_names``. Capsule poses come from the
envelope's forward kinematics (the libraries do geometry, not kinematics).

Each library is used the way it is fastest from Python: one collision object per body, moved
with ``setTransform`` every query; environment pairs through two dynamic AABB-tree managers
(capsules against zones, non-exempt capsules against the ground half-space) in one call each;
capsule-capsule and capsule-base pairs, which need the allowed-pair filter the managers lack,
pair by pair (coal: precomputed ``ComputeDistance`` functors). python-fcl 0.7 crashes on
capsule-halfspace distances, so for it the ground is a 100 m box below the floor.

Neither library is a dependency of the package: install ``coal`` and ``python-fcl``
(``pip install -e '.[test]'``) to use this module.
"""

from __future__ import annotations

import numpy as np

from .kernel import BIG, Envelope


def _frames_along(axis: np.ndarray) -> np.ndarray:
    """(C, 3, 3) rotations whose z column is the unit axis (C, 3) (any axis for points)."""
    n = np.linalg.norm(axis, axis=1, keepdims=True)
    z = np.where(n > 1e-12, axis / np.where(n > 0, n, 1.0), [0.0, 0.0, 1.0])
    ref = np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


class LibraryClearance:
    """``Envelope`` queries answered by coal or python-fcl (see the module docstring)."""

    def __init__(self, env: Envelope, library: str = "coal"):
        if library not in ("coal", "fcl"):
            raise ValueError("library must be 'coal' or 'fcl'")
        self.env = env
        self.library = library
        self.lib = __import__("coal" if library == "coal" else "fcl")
        lib = self.lib
        C = env.n_capsules
        self._caps = []
        for c in range(C):
            geom = lib.Capsule(float(env.radius[c]), float(2.0 * env.half_length[c]))
            self._caps.append(self._object(geom, np.eye(3), np.zeros(3)))
        zp = env._zones
        nb = env._n_box
        self._zones = []
        for k in range(zp.shape[1]):
            c, h, rounding = zp[0:3, k], zp[3:6, k], zp[6, k]
            if k < nb and rounding > 0:
                geom = lib.Sphere(float(rounding))
            elif k < nb:
                geom = lib.Box(*(2.0 * h).tolist())
            else:
                geom = lib.Cylinder(float(h[0]), float(2.0 * h[2]))
            self._zones.append(self._object(geom, np.eye(3), c))
        if library == "coal":
            ground = lib.Halfspace(np.array([0.0, 0.0, 1.0]), float(env.ground_z))
            self._ground = self._object(ground, np.eye(3), np.zeros(3))
        else:  # python-fcl 0.7 crashes on capsule-halfspace distance: a 100 m box below
            self._ground = self._object(lib.Box(100.0, 100.0, 100.0), np.eye(3),
                                        np.array([0.0, 0.0, env.ground_z - 50.0]))
        is_base = np.array([name == env.body_names[0] for name in env.zone_names], dtype=bool)
        scene_zones = [self._zones[k] for k in np.flatnonzero(~is_base)]
        self._base_pairs = [(c, k) for k in np.flatnonzero(is_base) for c in range(C)
                            if env._zone_counts[c, k]]
        self._ground_caps = [c for c in range(C) if not env._ground_exempt[c]]
        self._self = list(zip(env._self_i.tolist(), env._self_j.tolist(), strict=True))
        # Managers: capsules against the scene's zones, and against the ground.
        self._m_caps = self._manager(self._caps)
        self._m_zones = self._manager(scene_zones) if scene_zones else None
        self._m_low = self._manager([self._caps[c] for c in self._ground_caps])
        self._m_ground = self._manager([self._ground])
        if library == "coal":
            self._req = lib.DistanceRequest()
            self._res = lib.DistanceResult()
            self._fun_self = [lib.ComputeDistance(self._caps[i].collisionGeometry(),
                                                  self._caps[j].collisionGeometry())
                              for i, j in self._self]
            self._fun_base = [lib.ComputeDistance(self._caps[c].collisionGeometry(),
                                                  self._zones[k].collisionGeometry())
                              for c, k in self._base_pairs]
            self._zone_tf = [o.getTransform() for o in self._zones]
        else:
            self._req = lib.DistanceRequest(enable_signed_distance=True)

    # -- library plumbing ---------------------------------------------------------------------
    def _transform(self, R: np.ndarray, p: np.ndarray):
        if self.library == "coal":
            return self.lib.Transform3s(R, p)
        return self.lib.Transform(R, p)

    def _object(self, geom, R, p):
        return self.lib.CollisionObject(geom, self._transform(R, np.asarray(p, dtype=float)))

    def _manager(self, objects):
        m = self.lib.DynamicAABBTreeCollisionManager()
        for o in objects:
            m.registerObject(o)
        m.setup()
        return m

    def _min_between(self, a, b) -> float:
        if self.library == "coal":
            cb = self.lib.DistanceCallBackDefault()
            a.distance(b, cb)
            return float(cb.data.result.min_distance)
        data = self.lib.DistanceData(request=self._req)
        a.distance(b, data, self.lib.defaultDistanceCallback)
        return float(data.result.min_distance)

    def _pair(self, i: int, o1, o2) -> float:
        if self.library == "coal":
            self._res.clear()
            return float(i(o1, o2, self._req, self._res))
        res = self.lib.DistanceResult()
        return float(self.lib.distance(o1, o2, self._req, res))

    def _place(self, q: np.ndarray) -> list:
        A, E = self.env.capsules(np.asarray(q, dtype=float))
        R = _frames_along(E - A)
        mid = 0.5 * (A + E)
        tfs = []
        for c, obj in enumerate(self._caps):
            tf = self._transform(R[c], mid[c])
            obj.setTransform(tf)
            tfs.append(tf)
        self._m_caps.update()
        self._m_low.update()
        return tfs

    # -- queries --------------------------------------------------------------------------------
    def clearance(self, q: np.ndarray) -> float:
        """The least signed distance over the envelope's counted pairs at q."""
        tfs = self._place(q)
        best = self._min_between(self._m_low, self._m_ground) if self._ground_caps else BIG
        if self._m_zones is not None:
            best = min(best, self._min_between(self._m_caps, self._m_zones))
        if self.library == "coal":
            for f, (i, j) in zip(self._fun_self, self._self, strict=True):
                best = min(best, self._pair(f, tfs[i], tfs[j]))
            for f, (c, k) in zip(self._fun_base, self._base_pairs, strict=True):
                best = min(best, self._pair(f, tfs[c], self._zone_tf[k]))
        else:
            for i, j in self._self:
                best = min(best, self._pair(None, self._caps[i], self._caps[j]))
            for c, k in self._base_pairs:
                best = min(best, self._pair(None, self._caps[c], self._zones[k]))
        return best

    def pair_distances(self, q: np.ndarray) -> np.ndarray:
        """Every pair of ``env.pair_names`` pair by pair (BIG for pairs that do not count)."""
        env = self.env
        tfs = self._place(q)
        C, S, Z = env.n_capsules, len(self._self), env._zones.shape[1]
        out = np.full(C + S + C * Z, BIG)
        lib = self.lib
        for c in self._ground_caps:
            out[c] = self._one(self._caps[c], self._ground)
        for k, (i, j) in enumerate(self._self):
            out[C + k] = self._one(self._caps[i], self._caps[j])
        for c in range(C):
            for k in range(Z):
                if env._zone_counts[c, k]:
                    out[C + S + c * Z + k] = self._one(self._caps[c], self._zones[k])
        del tfs, lib
        return out

    def _one(self, o1, o2) -> float:
        res = self.lib.DistanceResult()
        return float(self.lib.distance(o1, o2, self._req, res))
