"""The clearance kernel compiled with numba: the same geometry and rules as ``kernel``, in loops.

Why: at one control tick the numpy kernel's cost is its number of numpy calls (each ~1-5 us of
overhead, about a hundred of them), not its arithmetic; the same work in compiled loops costs
a few microseconds. ``Envelope`` calls these functions for the per-tick check (``assess``),
the distances (``clearance``, ``distances``, ``violates``) and the path check
(``check_path``); the numpy implementations stay in ``kernel`` as the reference they are
tested and benchmarked against.

What is computed is the same as in ``kernel`` and ``geometry`` (the formulas are ported one to
one: Ericson's segment-segment distance, the exact segment-box distance from sorted face
crossings outside and 49 candidates inside, the conservative segment-vertical-cylinder bound
from 22 candidates), with one difference in the per-tick check: every zone pair whose bound
says it may bind is computed exactly (branch and bound, nothing left to a round limit), so
``assess`` equals the speed law evaluated on every pair it keeps.

Bounds used for pruning, all provably below the true values:

* a capsule-zone distance is at least the zone's bounding-box SDF (outside part) at the
  capsule axis' midpoint less half the axis, the capsule radius and the zone's rounding (SDFs
  are 1-Lipschitz; a positive bound also proves the pair does not penetrate, which the outside
  SDF alone cannot tell, so only pairs with a positive bound are pruned);
* two capsules are at least as far apart as their bounding spheres;
* the finite-difference rate of any pair distance is at most the largest endpoint
  displacement of its capsules over the step divided by the step (every distance here is
  1-Lipschitz in each segment point, and with the endpoints moved linearly every axis point
  moves no more than the faster endpoint).

Everything runs without the GIL (``nogil``): a path check in one thread does not stop the
stream's tick in another. Compiled once per machine (``cache=True``, next to this file or in
``NUMBA_CACHE_DIR``); ``warm_up()`` forces it, the stream calls it before it starts ticking.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

TINY = 1e-300
BIG = 1e9
SQRT2 = math.sqrt(2.0)
K1, K2 = SQRT2 + 1.0, SQRT2 - 1.0
#: The 8 crossings s = R + c2 T2 + c3 T3 of the cylinder bound (``geometry._CROSS``).
CROSS = np.array([(1, 0), (0, 1), (K1, 0), (0, K1), (K2, 0), (0, K2), (-1, SQRT2),
                  (SQRT2, -1)], dtype=float)
#: Safety factor on the speed bound (rounding only: the bound itself is exact).
SPEED_SAFETY = 1.01

_OPTS = {"cache": True, "nogil": True, "error_model": "numpy", "boundscheck": False}


# -- forward kinematics and the capsules' endpoints ------------------------------------------
@njit(**_OPTS)
def place(P, Q, R, offset, points, frame_of, n_rigid, s0, s1, q, AE):
    """Capsule endpoints AE (2C, 3) (starts, then ends) at configuration q (dof,).

    P, Q, R (dof, 4, 4): each DH transform is c P + s Q + R; points (n, 4) homogeneous in
    their frames ``frame_of``: rigid starts, rigid ends, cylinder base pins, rod pins."""
    dof = q.shape[0]
    F = np.empty((dof + 1, 3, 4))
    for i in range(3):
        for j in range(4):
            F[0, i, j] = 1.0 if i == j else 0.0
    T = np.empty((3, 4))
    for k in range(dof):
        th = q[k] + offset[k]
        c, s = math.cos(th), math.sin(th)
        for i in range(3):
            for j in range(4):
                T[i, j] = c * P[k, i, j] + s * Q[k, i, j] + R[k, i, j]
        # F[k+1] = F[k] @ [T; 0 0 0 1]
        for i in range(3):
            for j in range(4):
                v = F[k, i, 0] * T[0, j] + F[k, i, 1] * T[1, j] + F[k, i, 2] * T[2, j]
                if j == 3:
                    v += F[k, i, 3]
                F[k + 1, i, j] = v
    n = points.shape[0]
    W = np.empty((n, 3))
    for p in range(n):
        f = frame_of[p]
        for i in range(3):
            W[p, i] = (F[f, i, 0] * points[p, 0] + F[f, i, 1] * points[p, 1]
                       + F[f, i, 2] * points[p, 2] + F[f, i, 3])
    C = AE.shape[0] // 2
    m = (n - 2 * n_rigid) // 2
    for k in range(n_rigid):
        for i in range(3):
            AE[k, i] = W[k, i]
            AE[C + k, i] = W[n_rigid + k, i]
    base = 2 * n_rigid
    for k in range(m):
        ax = W[base + m + k, 0] - W[base + k, 0]
        ay = W[base + m + k, 1] - W[base + k, 1]
        az = W[base + m + k, 2] - W[base + k, 2]
        inv = 1.0 / math.sqrt(ax * ax + ay * ay + az * az)
        ax *= inv
        ay *= inv
        az *= inv
        for part in range(2):  # barrel on the base pin, rod on the rod pin
            row = n_rigid + part * m + k
            pin = base + part * m + k
            lo, hi = s0[part * m + k], s1[part * m + k]
            AE[row, 0] = W[pin, 0] + ax * lo
            AE[row, 1] = W[pin, 1] + ay * lo
            AE[row, 2] = W[pin, 2] + az * lo
            AE[C + row, 0] = W[pin, 0] + ax * hi
            AE[C + row, 1] = W[pin, 1] + ay * hi
            AE[C + row, 2] = W[pin, 2] + az * hi


# -- distance kernels (segment p-q against a primitive; subtract the capsule radius after) ----
@njit(**_OPTS)
def _clip01(x):
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@njit(**_OPTS)
def seg_seg(AE, C, i, j):
    """Distance between the axes of capsules i and j (j at least as long as i)."""
    d1x, d1y, d1z = AE[C + i, 0] - AE[i, 0], AE[C + i, 1] - AE[i, 1], AE[C + i, 2] - AE[i, 2]
    d2x, d2y, d2z = AE[C + j, 0] - AE[j, 0], AE[C + j, 1] - AE[j, 1], AE[C + j, 2] - AE[j, 2]
    rx, ry, rz = AE[i, 0] - AE[j, 0], AE[i, 1] - AE[j, 1], AE[i, 2] - AE[j, 2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    b = d1x * d2x + d1y * d2y + d1z * d2z
    c = d1x * rx + d1y * ry + d1z * rz
    f = d2x * rx + d2y * ry + d2z * rz
    s = _clip01((b * f - c * e) / (a * e - b * b + TINY))
    t = _clip01((b * s + f) / (e + TINY))
    s = _clip01((b * t - c) / (a + TINY))
    wx = rx + s * d1x - t * d2x
    wy = ry + s * d1y - t * d2y
    wz = rz + s * d1z - t * d2z
    return math.sqrt(wx * wx + wy * wy + wz * wz)


@njit(**_OPTS)
def _box_excess2(px, py, pz, hx, hy, hz):
    """Squared distance from a point (relative to the centre) to a box of half sizes h."""
    ex = px - min(max(px, -hx), hx)
    ey = py - min(max(py, -hy), hy)
    ez = pz - min(max(pz, -hz), hz)
    return ex * ex + ey * ey + ez * ez


@njit(**_OPTS)
def seg_box_outside(a, d, h):
    """Exact unsigned distance from the segment a + t d (relative to the box centre) to a box
    of half sizes h; 0 if they touch (``geometry.segment_box_outside``)."""
    T = np.empty(8)
    for i in range(3):
        inv = 1.0 / (d[i] + TINY)
        T[i] = _clip01((h[i] - a[i]) * inv)
        T[3 + i] = _clip01((-h[i] - a[i]) * inv)
    T[6] = 0.0
    T[7] = 1.0
    for i in range(1, 8):  # insertion sort
        v = T[i]
        k = i - 1
        while k >= 0 and T[k] > v:
            T[k + 1] = T[k]
            k -= 1
        T[k + 1] = v
    G = np.empty(8)
    for k in range(8):
        g = 0.0
        for i in range(3):
            p = a[i] + T[k] * d[i]
            g += (p - min(max(p, -h[i]), h[i])) * d[i]
        G[k] = g
    best = np.inf
    for k in range(7):
        t0, t1, g0, g1 = T[k], T[k + 1], G[k], G[k + 1]
        root = t0 - g0 * (t1 - t0) / (g1 - g0 + TINY)
        root = min(max(root, t0), t1)
        e2 = _box_excess2(a[0] + root * d[0], a[1] + root * d[1], a[2] + root * d[2],
                          h[0], h[1], h[2])
        if e2 < best:
            best = e2
    return math.sqrt(best)


@njit(**_OPTS)
def seg_box_inside(a, d, h, box_num, box_den):
    """Signed distance (negative: depth) of a segment that touches a box: the least exact box
    SDF over the 49 candidate parameters of ``geometry._box_candidate_matrices``."""
    f = np.empty(19)
    for i in range(3):
        f[i] = a[i]
        f[3 + i] = h[i]
        f[6 + i] = d[i]
        f[9 + i] = d[i] * a[i]
        f[12 + i] = d[i] * h[i]
        f[15 + i] = d[i] * d[i]
    f[18] = 1.0
    best = np.inf
    for k in range(box_num.shape[0]):
        num = 0.0
        den = 0.0
        for i in range(19):
            num += box_num[k, i] * f[i]
            den += box_den[k, i] * f[i]
        t = _clip01(num / (den + TINY))
        out = 0.0
        deep = -np.inf
        for i in range(3):
            v = abs(a[i] + t * d[i]) - h[i]
            if v > deep:
                deep = v
            if v > 0.0:
                out += v * v
        sd = math.sqrt(out) + min(deep, 0.0)
        if sd < best:
            best = sd
    return best


@njit(**_OPTS)
def seg_cylinder(a, d, R, H):
    """The conservative lower bound of the signed distance from the segment a + t d (relative
    to the centre) to a vertical cylinder of radius R, half height H
    (``geometry.segment_vertical_cylinder``)."""
    ax, ay, az = a[0], a[1], a[2]
    dx, dy, dz = d[0], d[1], d[2]
    Q2 = dx * dx + dy * dy
    Q1 = 2.0 * (ax * dx + ay * dy)
    Q0 = ax * ax + ay * ay
    t = np.empty(22)
    for k in range(9):
        if k < 8:
            c2, c3 = CROSS[k, 0], CROSS[k, 1]
            alpha = R + (c2 - c3) * az - (c2 + c3) * H
            beta = (c2 - c3) * dz
            A = Q2 - beta * beta
            B = Q1 - 2.0 * alpha * beta
            Cq = Q0 - alpha * alpha
        else:  # the minima of (s +- z) / sqrt 2
            w = Q2 - dz * dz
            A = Q2 * w
            B = Q1 * w
            Cq = 0.25 * Q1 * Q1 - dz * dz * Q0
        sq = math.sqrt(max(B * B - 4.0 * A * Cq, 0.0))
        qv = -0.5 * (B + math.copysign(sq, B))
        t[k] = qv / (A + TINY)
        t[9 + k] = Cq / (qv + TINY)
    t[18] = -0.5 * Q1 / (Q2 + TINY)  # the minimum of s
    t[19] = -az / (dz + TINY)  # the centre plane
    t[20] = 0.0
    t[21] = 1.0
    best = np.inf
    for k in range(22):
        tk = _clip01(t[k])
        px, py, pz = ax + tk * dx, ay + tk * dy, az + tk * dz
        q1 = math.sqrt(px * px + py * py) - R
        q2 = abs(pz) - H
        bound = max((q1 + q2) * (1.0 / SQRT2), q1, q2)
        if bound < best:
            best = bound
    return best


@njit(**_OPTS)
def zone_exact(AE, C, c, zones, z, n_box, radius, box_num, box_den):
    """Signed distance of capsule c to zone z (cylinders: the bound)."""
    a = np.empty(3)
    d = np.empty(3)
    h = np.empty(3)
    for i in range(3):
        a[i] = AE[c, i] - zones[i, z]
        d[i] = AE[C + c, i] - AE[c, i]
        h[i] = zones[3 + i, z]
    if z < n_box:
        out = seg_box_outside(a, d, h)
        if out <= 0.0:
            out = seg_box_inside(a, d, h, box_num, box_den)
        return out - zones[6, z] - radius[c]
    return seg_cylinder(a, d, zones[3, z], zones[5, z]) - radius[c]


@njit(**_OPTS)
def zone_lower(AE, C, c, zones, z, radius, half):
    """A lower bound of capsule c's distance to zone z: the zone's bounding-box SDF (outside
    part) at the axis' midpoint, less half the axis, the radius and the rounding. Valid (and
    proof of no penetration) only where it is positive."""
    e2 = 0.0
    for i in range(3):
        m = 0.5 * (AE[c, i] + AE[C + c, i])
        v = abs(m - zones[i, z]) - zones[3 + i, z]
        if v > 0.0:
            e2 += v * v
    return math.sqrt(e2) - zones[6, z] - radius[c] - half[c]


@njit(**_OPTS)
def zone_upper(AE, C, c, zones, z, n_box, radius):
    """An upper bound of capsule c's distance to zone z: the zone's SDF at the axis midpoint
    less the radius."""
    px = 0.5 * (AE[c, 0] + AE[C + c, 0]) - zones[0, z]
    py = 0.5 * (AE[c, 1] + AE[C + c, 1]) - zones[1, z]
    pz = 0.5 * (AE[c, 2] + AE[C + c, 2]) - zones[2, z]
    if z < n_box:
        qx = abs(px) - zones[3, z]
        qy = abs(py) - zones[4, z]
        qz = abs(pz) - zones[5, z]
        out = math.sqrt(max(qx, 0.0) ** 2 + max(qy, 0.0) ** 2 + max(qz, 0.0) ** 2)
        return out + min(max(qx, qy, qz), 0.0) - zones[6, z] - radius[c]
    q1 = math.sqrt(px * px + py * py) - zones[3, z]
    q2 = abs(pz) - zones[5, z]
    return (math.sqrt(max(q1, 0.0) ** 2 + max(q2, 0.0) ** 2) + min(max(q1, q2), 0.0)
            - radius[c])


@njit(**_OPTS)
def _mid_gap(AE, C, i, j):
    gx = 0.5 * (AE[i, 0] + AE[C + i, 0] - AE[j, 0] - AE[C + j, 0])
    gy = 0.5 * (AE[i, 1] + AE[C + i, 1] - AE[j, 1] - AE[C + j, 1])
    gz = 0.5 * (AE[i, 2] + AE[C + i, 2] - AE[j, 2] - AE[C + j, 2])
    return math.sqrt(gx * gx + gy * gy + gz * gz)


# -- every pair, over configurations -----------------------------------------------------------
@njit(**_OPTS)
def pair_distances(Qs, P, Q, R, offset, points, frame_of, n_rigid, s0, s1, radius, half,
                   ground_offset, self_i, self_j, self_r, self_reach, zones, n_box,
                   zone_counts, box_num, box_den, threshold, mode, out, AEs):
    """Distances of every pair (ground, self, zones; ``Envelope.pair_names`` order) for
    configurations Qs (N, dof) into out (P, N), endpoints into AEs (N, 2C, 3).

    mode 0: zone pairs exact where their lower bound is <= the configuration's least upper
    bound (never below 0), so the least pair is exact; mode 1: exact where it is <=
    ``threshold`` (and, for more than one configuration, self pairs likewise by bounding
    spheres); elsewhere a lower bound, above the threshold. Not counted: ~BIG.
    """
    N = Qs.shape[0]
    C = radius.shape[0]
    S = self_i.shape[0]
    Z = zones.shape[1]
    for b in range(N):
        AE = AEs[b]
        place(P, Q, R, offset, points, frame_of, n_rigid, s0, s1, Qs[b], AE)
        least = np.inf
        for c in range(C):
            g = min(AE[c, 2], AE[C + c, 2]) - ground_offset[c]
            out[c, b] = g
            least = min(least, g)
        prune_self = mode == 1 and N > 1
        for k in range(S):
            i, j = self_i[k], self_j[k]
            if prune_self:
                lb = _mid_gap(AE, C, i, j) - self_reach[k]
                if lb > threshold:
                    out[C + k, b] = lb
                    continue
            v = seg_seg(AE, C, i, j) - self_r[k]
            out[C + k, b] = v
            least = min(least, v)
        if Z == 0:
            continue
        if mode == 0:
            thr = least
            for c in range(C):
                for z in range(Z):
                    if zone_counts[c, z]:
                        thr = min(thr, zone_upper(AE, C, c, zones, z, n_box, radius))
            thr = max(thr, 0.0)
        else:
            thr = threshold
        thr = min(thr, 0.5 * BIG)
        for c in range(C):
            for z in range(Z):
                row = C + S + c * Z + z
                if not zone_counts[c, z]:
                    out[row, b] = BIG
                    continue
                lb = zone_lower(AE, C, c, zones, z, radius, half)
                if lb <= thr or lb <= 0.0:
                    out[row, b] = zone_exact(AE, C, c, zones, z, n_box, radius, box_num,
                                             box_den)
                else:
                    out[row, b] = lb


@njit(**_OPTS)
def check_path(d, AEs, margins, is_env, self_i, self_j, Z, tolerance, swept, result):
    """The path rule of ``Envelope.check_path`` over distances d (P, N) and endpoints AEs.

    result (5,): found (0/1), sample index, pair, distance, already violated (0/1)."""
    P, N = d.shape
    C = AEs.shape[1] // 2
    S = self_i.shape[0]
    result[0] = 0.0
    floor = np.empty(P)
    violated = np.empty(P, dtype=np.bool_)
    for p in range(P):
        violated[p] = d[p, 0] < margins[p]
        floor[p] = (d[p, 0] if violated[p] else margins[p]) - tolerance
    hit = -1
    for i in range(N):
        for p in range(P):
            if d[p, i] < floor[p]:
                hit = i
                break
        if hit >= 0:
            break
    if swept and N > 1:
        travel = np.empty(C)
        limit = N - 1 if hit < 0 else hit - 1  # an interval must end before the hit sample
        for i in range(limit):
            for c in range(C):
                da = 0.0
                de = 0.0
                for x in range(3):
                    u = AEs[i + 1, c, x] - AEs[i, c, x]
                    v = AEs[i + 1, C + c, x] - AEs[i, C + c, x]
                    da += u * u
                    de += v * v
                travel[c] = 1.1 * math.sqrt(max(da, de))
            worst = np.inf
            k = -1
            for p in range(P):
                if violated[p] or not is_env[p]:
                    continue
                if p < C:
                    t = travel[p]
                elif p < C + S:
                    t = travel[self_i[p - C]] + travel[self_j[p - C]]
                else:
                    t = travel[(p - C - S) // Z]
                between = 0.5 * (d[p, i] + d[p, i + 1] - t)
                if between < floor[p] and between - floor[p] < worst:
                    worst = between - floor[p]
                    k = p
            if k >= 0:
                between = worst + floor[k]
                result[0] = 1.0
                result[1] = i + 1
                result[2] = k
                result[3] = min(d[k, i + 1], between)
                result[4] = 0.0
                return
    if hit < 0:
        return
    worst = np.inf
    k = -1
    for p in range(P):
        if d[p, hit] < floor[p] and d[p, hit] - floor[p] < worst:
            worst = d[p, hit] - floor[p]
            k = p
    result[0] = 1.0
    result[1] = hit
    result[2] = k
    result[3] = d[k, hit]
    result[4] = 1.0 if violated[k] else 0.0


# -- the per-tick check -------------------------------------------------------------------------
@njit(**_OPTS)
def _law(d0, rate, m, tau):
    """``speed.closing_scale`` for one pair."""
    closing = -rate * tau
    if closing > 1e-12:
        return min(max(d0 - m, 0.0) / closing, 1.0)
    return 1.0


@njit(**_OPTS)
def assess(q, qdot, fd_step, tau, P, Q, R, offset, points, frame_of, n_rigid, s0, s1, radius, half,
           ground_offset, tick_i, tick_j, tick_r, tick_rows, zones, n_box, zone_tick,
           zone_is_part, margins, self_pairs, box_num, box_den, out):
    """The speed law at q moving along qdot (a finite difference along it: the largest joint
    moves ``fd_step`` rad).

    out (9,): scale, its pair, distance, rate (d distance / dt at qdot); the pair nearest its
    margin, its distance and rate; violated (0/1); zone pairs computed exactly."""
    C = radius.shape[0]
    Z = zones.shape[1]
    S_all = (margins.shape[0] - C) - C * Z
    AE0 = np.empty((2 * C, 3))
    AE1 = np.empty((2 * C, 3))
    place(P, Q, R, offset, points, frame_of, n_rigid, s0, s1, q, AE0)
    vmax = 0.0
    for k in range(qdot.shape[0]):
        vmax = max(vmax, abs(qdot[k]))
    moving = vmax > 0.0 and vmax < np.inf
    h = fd_step / vmax if moving else 0.0
    if moving:
        q1 = q + h * qdot
        place(P, Q, R, offset, points, frame_of, n_rigid, s0, s1, q1, AE1)
        rate_scale = 1.0 / h
    else:
        AE1[:] = AE0
        rate_scale = 0.0
    best_s, best_p, best_d, best_r = np.inf, -1, 0.0, 0.0
    near_g, near_p, near_d, near_r = np.inf, -1, 0.0, 0.0
    for c in range(C):  # ground
        d0 = min(AE0[c, 2], AE0[C + c, 2]) - ground_offset[c]
        d1 = min(AE1[c, 2], AE1[C + c, 2]) - ground_offset[c]
        rate = (d1 - d0) * rate_scale
        m = margins[c]
        s = _law(d0, rate, m, tau)
        if s < best_s:
            best_s, best_p, best_d, best_r = s, c, d0, rate
        if d0 - m < near_g:
            near_g, near_p, near_d, near_r = d0 - m, c, d0, rate
    if self_pairs:
        for k in range(tick_i.shape[0]):
            i, j = tick_i[k], tick_j[k]
            d0 = seg_seg(AE0, C, i, j) - tick_r[k]
            d1 = seg_seg(AE1, C, i, j) - tick_r[k]
            rate = (d1 - d0) * rate_scale
            row = tick_rows[k]
            m = margins[row]
            s = _law(d0, rate, m, tau)
            if s < best_s:
                best_s, best_p, best_d, best_r = s, row, d0, rate
            if d0 - m < near_g:
                near_g, near_p, near_d, near_r = d0 - m, row, d0, rate
    if Z:
        # Each capsule's speed bound (m/s): its faster endpoint.
        speed = np.empty(C)
        for c in range(C):
            da = 0.0
            de = 0.0
            for x in range(3):
                u = AE1[c, x] - AE0[c, x]
                v = AE1[C + c, x] - AE0[C + c, x]
                da += u * u
                de += v * v
            speed[c] = SPEED_SAFETY * math.sqrt(max(da, de)) * rate_scale
        bound = np.empty(C * Z)
        todo = np.empty(C * Z, dtype=np.int64)
        n = 0
        for c in range(C):
            for z in range(Z):
                if not zone_tick[c, z] or (zone_is_part[z] and not self_pairs):
                    continue
                row = C + S_all + c * Z + z
                room = zone_lower(AE0, C, c, zones, z, radius, half) - margins[row]
                if room <= 0.0:
                    b = -1.0  # may be inside its margin: always computed
                elif speed[c] > 0.0:
                    b = room / (tau * speed[c])  # a lower bound of the pair's scale
                else:
                    continue  # not moving and clear of its margin: s = 1, not the nearest
                if b < best_s:
                    bound[n] = b
                    todo[n] = c * Z + z
                    n += 1
        order = np.argsort(bound[:n])
        for o in range(n):
            b = bound[order[o]]
            if b >= best_s and b >= 0.0:
                break
            cz = todo[order[o]]
            c, z = cz // Z, cz % Z
            row = C + S_all + cz
            d0 = zone_exact(AE0, C, c, zones, z, n_box, radius, box_num, box_den)
            d1 = d0
            if moving:
                d1 = zone_exact(AE1, C, c, zones, z, n_box, radius, box_num, box_den)
            rate = (d1 - d0) * rate_scale
            m = margins[row]
            s = _law(d0, rate, m, tau)
            if s < best_s:
                best_s, best_p, best_d, best_r = s, row, d0, rate
            if d0 - m < near_g:
                near_g, near_p, near_d, near_r = d0 - m, row, d0, rate
    out[0] = best_s
    out[1] = best_p
    out[2] = best_d
    out[3] = best_r
    out[4] = near_p
    out[5] = near_d
    out[6] = near_r
    out[7] = 1.0 if near_g < 0.0 else 0.0
    out[8] = near_g
