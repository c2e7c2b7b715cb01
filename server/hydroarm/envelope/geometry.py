"""Signed distances between segments (capsule axes) and the primitives of a scene, vectorised.

Arrays are *components first*: a point or vector array has shape ``(3, ...)`` (x, y, z, then
one entry per pair), which keeps every step an elementwise numpy call on contiguous slabs:
at the tens to hundreds of pairs of one control tick the cost is the number of numpy calls,
not the number of pairs, so each kernel here is written to make few calls.

Every function returns the signed distance between the *segment* and the primitive: subtract
the capsule's radius afterwards. Negative means the segment enters the primitive; the value is
then minus the depth of the deepest segment point (the primitive's convex signed-distance
function minimised along the segment).

Which are exact and which are bounds:

* ``segment_segment``: exact (closed form, Ericson, *Real-Time Collision Detection* 5.1.9;
  degenerate segments, i.e. points, included). Never negative: two capsules overlap when it is
  below the sum of their radii.
* ``segment_rounded_box``: exact for an axis-aligned box with half sizes ``h`` (>= 0) grown by
  ``rounding``: a box is ``rounding = 0``, a sphere is ``h = 0``. Outside, the squared
  distance along the segment is a convex piecewise quadratic whose derivative is piecewise
  linear and nondecreasing: its root lies in one interval between sorted face crossings and
  is found there by linear interpolation (``segment_box_outside``, 8 candidates). Inside
  (penetration), the signed distance is convex piecewise linear with its minimum at an end,
  a face crossing, where a coordinate crosses the centre, where two face distances are
  equal, or at the stationary point of a piece: 49 candidates, each evaluated with the exact
  point SDF.
* ``segment_vertical_cylinder``: a *lower bound* (provably conservative). With q1 the radial
  and q2 the axial excess of a point, the exact SDF is |max(q, 0)| + min(max q, 0); the bound
  replaces the Euclidean norm near the rim by max(q1, q2, (q1 + q2)/sqrt 2): exact on the side,
  the caps and inside, at most 1 - cos(22.5 deg) = 7.6 % below the true distance where the
  nearest cylinder point is on a rim. Its minimum along the segment is found exactly: at an
  end, a term's minimum or a crossing of two terms, 22 candidates, each the root of a
  quadratic in the segment parameter.
* ``point_*``: exact point SDFs.
"""

from __future__ import annotations

import numpy as np

_TINY = 1e-300
SQRT2 = float(np.sqrt(2.0))
try:  # the ufunc behind np.clip, without its Python wrapper (1 us a call less)
    _clip = np._core.umath.clip
except AttributeError:  # numpy < 2
    _clip = np.core.umath.clip


def _dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.add.reduce(u * v, axis=0)


# -- capsule-capsule -------------------------------------------------------------------------
def segment_segment(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray,
                    with_points: bool = False):
    """Distance between segments p1-q1 and p2-q2, arrays (3, ...); closest points on request.

    Exact when the second segment is at least as long as the first (callers order pairs so;
    points, i.e. zero-length segments, are then handled too). s, t are the parameters of the
    closest points: s from the 2x2 normal equations, clamped (any s in [0, 1] is right for
    parallel segments, Ericson 5.1.9), t from s, clamped, then s from t, clamped: at the
    optimum each parameter is the clamped minimiser given the other.
    """
    V = np.empty((3, *p1.shape))
    d1 = np.subtract(q1, p1, out=V[0])
    d2 = np.subtract(q2, p2, out=V[1])
    r = np.subtract(p1, p2, out=V[2])
    Vf = V.reshape(3, 3, -1)
    G = np.einsum("ikn,jkn->ijn", Vf, Vf).reshape(3, 3, *p1.shape[1:])  # Gram of d1, d2, r
    a, e, b, c, f = G[0, 0], G[1, 1], G[0, 1], G[0, 2], G[1, 2]
    s = _clip((b * f - c * e) / (a * e - b * b + _TINY), 0.0, 1.0)
    t = _clip((b * s + f) / (e + _TINY), 0.0, 1.0)
    s = _clip((b * t - c) / (a + _TINY), 0.0, 1.0)
    w = r + s * d1 - t * d2
    dist = np.sqrt(_dot(w, w))
    if with_points:
        return dist, p1 + s * d1, p2 + t * d2
    return dist


def point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points p to segments a-b, arrays (3, ...)."""
    d = b - a
    t = _clip(_dot(p - a, d) / (_dot(d, d) + _TINY), 0.0, 1.0)
    w = a + t * d - p
    return np.sqrt(_dot(w, w))


# -- point SDFs --------------------------------------------------------------------------------
def point_rounded_box(p: np.ndarray, center: np.ndarray, half: np.ndarray,
                      rounding: np.ndarray | float = 0.0) -> np.ndarray:
    """Signed distance from points p (3, ...) to axis-aligned boxes grown by ``rounding``."""
    q = np.abs(p - center) - half
    pos = np.maximum(q, 0.0)
    return np.sqrt(_dot(pos, pos)) + np.minimum(np.maximum.reduce(q, axis=0), 0.0) - rounding


def point_vertical_cylinder(p: np.ndarray, center: np.ndarray, radius: np.ndarray,
                            half_height: np.ndarray) -> np.ndarray:
    """Signed distance from points p (3, ...) to vertical cylinders (centre at mid height)."""
    d = p - center
    q1 = np.hypot(d[0], d[1]) - radius
    q2 = np.abs(d[2]) - half_height
    return (np.hypot(np.maximum(q1, 0.0), np.maximum(q2, 0.0))
            + np.minimum(np.maximum(q1, q2), 0.0))


# -- segment vs rounded box (box or sphere): exact ---------------------------------------------
def _box_candidate_matrices() -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator weights of the 49 candidate parameters t = (W_n f)/(W_d f)
    over the features f = [a (3), h (3), d (3), d*a (3), d*h (3), d*d (3), 1] of a pair
    (a: segment start minus box centre, d: segment direction, h: half sizes)."""
    A, H, D, DA, DH, DD, ONE = 0, 3, 6, 9, 12, 15, 18
    num, den = [], []

    def row(terms: dict) -> np.ndarray:
        w = np.zeros(19)
        for k, v in terms.items():
            w[k] += v
        return w

    num += [row({}), row({ONE: 1.0})]  # t = 0, t = 1
    den += [row({ONE: 1.0}), row({ONE: 1.0})]
    for i in range(3):  # face and centre crossings: (+-h_i - a_i) / d_i, -a_i / d_i
        for sh in (1.0, -1.0, 0.0):
            num.append(row({H + i: sh, A + i: -1.0}))
            den.append(row({D + i: 1.0}))
    for sx in (-1, 0, 1):  # stationary points: -sum_S d_i (a_i - s_i h_i) / sum_S d_i^2
        for sy in (-1, 0, 1):
            for sz in (-1, 0, 1):
                signs = (sx, sy, sz)
                if signs == (0, 0, 0):
                    continue
                n, d = {}, {}
                for i, s in enumerate(signs):
                    if s:
                        n[DA + i] = -1.0
                        n[DH + i] = float(s)
                        d[DD + i] = 1.0
                num.append(row(n))
                den.append(row(d))
    for i, j in ((0, 1), (0, 2), (1, 2)):  # inside: s_i p_i - h_i = s_j p_j - h_j
        for si in (-1.0, 1.0):
            for sj in (-1.0, 1.0):
                num.append(row({H + i: 1.0, H + j: -1.0, A + i: -si, A + j: sj}))
                den.append(row({D + i: si, D + j: -sj}))
    return np.array(num), np.array(den)


_BOX_NUM, _BOX_DEN = _box_candidate_matrices()


def segment_box_outside(p: np.ndarray, q: np.ndarray, center: np.ndarray, half: np.ndarray
                        ) -> np.ndarray:
    """Exact *unsigned* distance from segments p-q (3, K) to axis-aligned boxes (0 if they
    touch or overlap). Cheaper than ``segment_rounded_box``: 8 candidates instead of 49.

    The squared distance g(t) along the segment is a convex piecewise quadratic with
    breakpoints where a coordinate crosses a face plane; g' is then piecewise linear and
    nondecreasing, so within the interval between two sorted breakpoints where it changes
    sign its root is found by linear interpolation. The root of every interval is computed
    (clipped into it) and the least g over them taken.
    """
    a = p - center
    d = q - p
    K = a.shape[1]
    T = np.empty((8, K))
    inv = 1.0 / (d + _TINY)
    np.multiply(half - a, inv, out=T[0:3])
    np.multiply(-half - a, inv, out=T[3:6])
    T[6] = 0.0
    T[7] = 1.0
    _clip(T, 0.0, 1.0, out=T)
    T.sort(axis=0)
    lo, hi = -half[:, None], half[:, None]
    P = T * d[:, None]
    P += a[:, None]  # (3, 8, K)
    psi = P - _clip(P, lo, hi)
    G = _dot(psi, d[:, None])  # g'/2 at the breakpoints, nondecreasing
    t0, t1, g0, g1 = T[:-1], T[1:], G[:-1], G[1:]
    root = t0 - g0 * (t1 - t0) / (g1 - g0 + _TINY)
    _clip(root, t0, t1, out=root)
    P = root * d[:, None]
    P += a[:, None]  # (3, 7, K)
    psi = P - _clip(P, lo, hi)
    return np.sqrt(_dot(psi, psi).min(axis=0))


def segment_rounded_box(p: np.ndarray, q: np.ndarray, center: np.ndarray, half: np.ndarray,
                        rounding: np.ndarray | float = 0.0, with_t: bool = False):
    """Exact signed distance from segments p-q (3, K) to rounded axis-aligned boxes.

    ``center``, ``half`` (3, K): the boxes' centres and half sizes (0 for a sphere);
    ``rounding`` (K,): the radius they are grown by (a sphere's radius, 0 for a box). With
    ``with_t`` also the segment parameter of a closest (or deepest) point. Without
    ``with_t``, the outside distance comes from ``segment_box_outside`` and the 49-candidate
    evaluation runs only for the segments that touch a box (penetration depth).
    """
    if not with_t:
        out = segment_box_outside(p, q, center, half)
        touch = np.flatnonzero(out <= 0.0)
        if len(touch):
            out[touch] = segment_rounded_box(p[:, touch], q[:, touch], center[:, touch],
                                             half[:, touch], with_t=True)[0]
        return out - rounding
    K = p.shape[1]
    feats = np.empty((19, K))
    a = np.subtract(p, center, out=feats[0:3])
    feats[3:6] = half
    d = np.subtract(q, p, out=feats[6:9])
    # d*a, d*h, d*d in one call: rows (a, h, d) grouped, times d.
    np.multiply(feats[0:9].reshape(3, 3, K), feats[None, 6:9], out=feats[9:18].reshape(3, 3, K))
    feats[18] = 1.0
    t = np.divide(_BOX_NUM @ feats, _BOX_DEN @ feats + _TINY)  # (49, K)
    _clip(t, 0.0, 1.0, out=t)
    pts = t * d[:, None]
    pts += a[:, None]  # (3, 49, K)
    qq = np.abs(pts, out=pts)
    qq -= half[:, None]
    deep = np.minimum(np.maximum.reduce(qq, axis=0), 0.0)
    pos = np.maximum(qq, 0.0, out=qq)
    sd = np.sqrt(_dot(pos, pos))
    sd += deep
    k = sd.argmin(axis=0)
    cols = np.arange(K)
    return sd[k, cols] - rounding, t[k, cols]


# -- segment vs vertical cylinder: conservative lower bound -----------------------------------
_K1, _K2 = SQRT2 + 1.0, SQRT2 - 1.0
#: The 8 term crossings of the form s = R + c2 T2 + c3 T3 (s: radial distance to the axis;
#: T2, T3: the height above the top and below the bottom, each alpha + beta t).
_CROSS = np.array([(1, 0), (0, 1), (_K1, 0), (0, _K1), (_K2, 0), (0, _K2), (-1, SQRT2),
                   (SQRT2, -1)], dtype=float)
#: alpha = R + (c2 - c3) a_z - (c2 + c3) H/2, beta = (c2 - c3) d_z, as weights on [R, a_z, H/2].
_ALPHA_W = np.stack([np.ones(8), _CROSS[:, 0] - _CROSS[:, 1], -(_CROSS[:, 0] + _CROSS[:, 1])],
                    axis=1)
_BETA_W = (_CROSS[:, 0] - _CROSS[:, 1])[:, None]


def segment_vertical_cylinder(p: np.ndarray, q: np.ndarray, center: np.ndarray,
                              radius: np.ndarray, half_height: np.ndarray,
                              with_t: bool = False):
    """A lower bound of the signed distance from segments p-q (3, K) to vertical cylinders
    (``center`` (3, K) at mid height, ``radius``, ``half_height`` (K,)).

    At most 7.6 % below the exact distance, and only where the nearest cylinder point is on a
    rim; exact elsewhere (see the module docstring).
    """
    K = p.shape[1]
    a = p - center
    d = q - p
    ax, ay, az = a
    dx, dy, dz = d
    # Radial distance to the axis: s(t) = sqrt(Q2 t^2 + Q1 t + Q0).
    Q2 = dx * dx + dy * dy
    Q1 = 2.0 * (ax * dx + ay * dy)
    Q0 = ax * ax + ay * ay
    # Nine quadratics A t^2 + B t + C: eight crossings s = alpha + beta t of two terms, and
    # the minima of (s +- z)/sqrt2 (Q'^2 = 4 dz^2 Q).
    alpha = np.empty((9, K))
    np.matmul(_ALPHA_W, np.concatenate([radius[None], az[None], half_height[None]]),
              out=alpha[:8])
    beta = _BETA_W * dz
    A = np.empty((9, K))
    B = np.empty((9, K))
    C = np.empty((9, K))
    np.subtract(Q2, beta * beta, out=A[:8])
    np.subtract(Q1, 2.0 * alpha[:8] * beta, out=B[:8])
    np.subtract(Q0, alpha[:8] * alpha[:8], out=C[:8])
    w = Q2 - dz * dz
    np.multiply(Q2, w, out=A[8])
    np.multiply(Q1, w, out=B[8])
    np.subtract(0.25 * Q1 * Q1, dz * dz * Q0, out=C[8])
    # Roots by the stable form q = -(B + sign(B) sqrt(disc))/2: q/A and C/q (the second is the
    # linear root when A ~ 0; without real roots, -B/2A: harmless, any t is a valid candidate).
    sq = np.sqrt(np.maximum(B * B - 4.0 * A * C, 0.0))
    qv = np.copysign(sq, B)
    qv += B
    qv *= -0.5
    t = np.empty((22, K))
    np.divide(qv, A + _TINY, out=t[0:9])
    np.divide(C, qv + _TINY, out=t[9:18])
    np.divide(-0.5 * Q1, Q2 + _TINY, out=t[18])  # minimum of s
    np.divide(-az, dz + _TINY, out=t[19])  # the centre plane
    t[20] = 0.0
    t[21] = 1.0
    _clip(t, 0.0, 1.0, out=t)
    pts = t * d[:, None]
    pts += a[:, None]
    q1 = np.hypot(pts[0], pts[1])
    q1 -= radius
    q2 = np.abs(pts[2], out=pts[2])
    q2 -= half_height
    bound = np.add(q1, q2)
    bound *= 1.0 / SQRT2
    np.maximum(bound, q1, out=bound)
    np.maximum(bound, q2, out=bound)
    if with_t:
        k = bound.argmin(axis=0)
        cols = np.arange(K)
        return bound[k, cols], t[k, cols]
    return bound.min(axis=0)
