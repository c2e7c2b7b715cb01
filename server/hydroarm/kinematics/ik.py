"""Closed-form inverse kinematics for the two arm families, every branch inside the box limits.

Each family has two implementations of the same derivation, checked against each other and by
FK -> IK -> FK round trips in the tests:

* ``batch_*``: vectorised numpy over N poses. Branches are expanded stage by stage and pruned
  by each joint's box limits as soon as that joint is known, so later stages only work on
  candidates that can still be valid.
* ``single_*``: plain-float ``math`` for one pose, the path behind every interactive call
  (gizmo, REST); numpy's per-call overhead would cost more than the whole solve.

Both take base-to-flange poses (the tool removed) and box limits ``lo, hi`` (rad, slack
included) and return joint solutions with a branch id (bit field of the root choices). Actuator
strokes are checked by ``Robot``.

Both papers' formulas were checked numerically; where they fail, the derivation here is ours
and the comment says what the paper prints.
"""

from __future__ import annotations

import math

import numpy as np

# How far past +-1 an arccos argument may round before the branch counts as absent.
_ACOS_SLACK = 1e-10
# Below this, the two roots of an arccos coincide: keep one.
_DOUBLE_ROOT = 1e-12
_PI = math.pi
_TWO_PI = 2.0 * math.pi


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _wrap1(angle: float) -> float:
    return (angle + _PI) % _TWO_PI - _PI


def _clip_cos(c: np.ndarray) -> np.ndarray:
    return np.where(np.abs(c) <= 1.0 + _ACOS_SLACK, np.clip(c, -1.0, 1.0), np.nan)


def _roots(first: np.ndarray, second: np.ndarray, double: np.ndarray, lo: float, hi: float):
    """Rows and root index (0/1) of two candidate angles inside [lo, hi]; a double root once."""
    cand = np.stack([first, second], axis=1)
    ok = (cand >= lo) & (cand <= hi)
    ok[:, 1] &= ~double
    rows, k = np.nonzero(ok)
    return rows, k, cand[rows, k]


# ---------------------------------------------------------------------------------------------
# hydm6 family: modified DH, joints 2-3-4 parallel (Rong et al. 2014, Sec. 3.3)
# ---------------------------------------------------------------------------------------------
def check_parallel_234(dh: np.ndarray, convention: str) -> None:
    """The structure this solver assumes (Table 1 of Rong et al.); raise ValueError otherwise."""
    a, alpha, d, off = dh.T
    ok = (convention == "modified" and dh.shape[0] == 6
          and np.allclose(alpha, np.radians([0, 90, 0, 0, -90, -90]))
          and np.allclose(a[[0, 1, 5]], 0) and np.allclose(d[[1, 2, 3]], 0)
          and np.allclose(off, 0))
    if not ok:
        raise ValueError("ik 'parallel_234' needs the HydM structure: modified DH, alpha = "
                         "(0, 90, 0, 0, -90, -90) deg, a0 = a1 = a5 = 0, d2 = d3 = d4 = 0, "
                         "no offsets")


def batch_parallel_234(dh: np.ndarray, lo: np.ndarray, hi: np.ndarray, T: np.ndarray):
    """HydM IK for poses (N, 4, 4): (q (M, 6), pose index (M,), branch (M,)).

    From the paper, checked: Eq. (13) theta1 (plus the second root theta1 + pi it omits),
    Eqs. (15)-(21). Replaced: Eq. (14) theta5 = -arccos(...) keeps one sign only, and Eq. (26)
    theta2 = arccos(...), Eq. (34) theta4 = arcsin(...), Eq. (35) theta6 = +-arccos(...) lose
    the quadrant: we use atan2 throughout, with s5 = +-sqrt(ax1^2 + az^2) (from Eqs. 8, 10),
    theta234 = atan2(-az/s5, -ax1/s5), theta4 = theta234 - theta2 - theta3, and theta6 from the
    (2,1) element s5 c6 and the (2,2) element -s5 s6.
    """
    a2, a3, a4 = dh[2, 0], dh[3, 0], dh[4, 0]
    d1, d5, d6 = dh[0, 2], dh[4, 2], dh[5, 2]
    N = T.shape[0]
    ax, ay, az = T[:, 0, 2], T[:, 1, 2], T[:, 2, 2]
    px, py, pz = T[:, 0, 3], T[:, 1, 3], T[:, 2, 3]

    t1 = np.arctan2(py - d6 * ay, px - d6 * ax)
    pose, k1, t1 = _roots(t1, _wrap(t1 + np.pi), np.zeros(N, bool), lo[0], hi[0])
    c1, s1 = np.cos(t1), np.sin(t1)
    axp, ayp, azp = ax[pose], ay[pose], az[pose]
    ax1 = axp * c1 + ayp * s1
    c5 = -axp * s1 + ayp * c1  # Eq. (9)
    s5m = np.hypot(ax1, azp)
    t5 = np.arctan2(s5m, c5)
    rows, k5, t5 = _roots(t5, -t5, s5m <= _DOUBLE_ROOT, lo[4], hi[4])
    keep = s5m[rows] > _DOUBLE_ROOT  # s5 = 0 is the wrist singularity: no isolated solution
    rows, k5, t5 = rows[keep], k5[keep], t5[keep]
    pose, t1, c1, s1, ax1, azp = pose[rows], t1[rows], c1[rows], s1[rows], ax1[rows], azp[rows]
    branch = k1[rows] + 2 * k5
    sgn = 1.0 - 2.0 * k5
    s5 = sgn * s5m[rows]
    t234 = np.arctan2(-azp * sgn, -ax1 * sgn)
    c234, s234 = np.cos(t234), np.sin(t234)
    m = px[pose] * c1 + py[pose] * s1 - a4 * c234 + d5 * s234 + d6 * c234 * s5  # Eq. (19)
    n = pz[pose] - d1 - a4 * s234 - d5 * c234 + d6 * s234 * s5  # Eq. (20)
    c3 = _clip_cos((m * m + n * n - a2 * a2 - a3 * a3) / (2.0 * a2 * a3))  # Eq. (21)
    s3m = np.sqrt(1.0 - c3 * c3)
    t3 = np.arctan2(s3m, c3)
    rows, k3, t3 = _roots(t3, -t3, s3m <= _DOUBLE_ROOT, lo[2], hi[2])
    pose, t1, c1, s1, s5, t5 = pose[rows], t1[rows], c1[rows], s1[rows], s5[rows], t5[rows]
    m, n, t234, sgn = m[rows], n[rows], t234[rows], sgn[rows]
    branch = branch[rows] + 4 * k3
    t2 = _wrap(np.arctan2(n, m) - np.arctan2(a3 * np.sin(t3), a2 + a3 * np.cos(t3)))
    t4 = _wrap(t234 - t2 - t3)
    ny1 = (-T[pose, 0, 0] * s1 + T[pose, 1, 0] * c1) * sgn
    oy1 = (-T[pose, 0, 1] * s1 + T[pose, 1, 1] * c1) * sgn
    t6 = np.arctan2(-oy1, ny1)
    q = np.stack([t1, t2, t3, t4, t5, t6], axis=1)
    ok = np.all((q >= lo) & (q <= hi), axis=1)
    return q[ok], pose[ok], branch[ok]


def single_parallel_234(dh: np.ndarray, lo: list, hi: list, T: list) -> list:
    """``batch_parallel_234`` for one pose given as nested lists: [(q tuple, branch), ...]."""
    a2, a3, a4 = float(dh[2, 0]), float(dh[3, 0]), float(dh[4, 0])
    d1, d5, d6 = float(dh[0, 2]), float(dh[4, 2]), float(dh[5, 2])
    (nx, ox, ax, px), (ny, oy, ay, py), (_nz, _oz, az, pz) = T[0], T[1], T[2]
    out = []
    t1a = math.atan2(py - d6 * ay, px - d6 * ax)
    for k1, t1 in enumerate((t1a, _wrap1(t1a + _PI))):
        if not lo[0] <= t1 <= hi[0]:
            continue
        c1, s1 = math.cos(t1), math.sin(t1)
        ax1 = ax * c1 + ay * s1
        c5 = -ax * s1 + ay * c1
        s5m = math.hypot(ax1, az)
        if s5m <= _DOUBLE_ROOT:
            continue
        t5a = math.atan2(s5m, c5)
        px1 = px * c1 + py * s1
        ny1 = -nx * s1 + ny * c1
        oy1 = -ox * s1 + oy * c1
        for k5, t5 in enumerate((t5a, -t5a)):
            if not lo[4] <= t5 <= hi[4]:
                continue
            sgn = 1.0 - 2.0 * k5
            s5 = sgn * s5m
            t234 = math.atan2(-az * sgn, -ax1 * sgn)
            c234, s234 = math.cos(t234), math.sin(t234)
            m = px1 - a4 * c234 + d5 * s234 + d6 * c234 * s5
            n = pz - d1 - a4 * s234 - d5 * c234 + d6 * s234 * s5
            c3 = (m * m + n * n - a2 * a2 - a3 * a3) / (2.0 * a2 * a3)
            if abs(c3) > 1.0 + _ACOS_SLACK:
                continue
            c3 = min(1.0, max(-1.0, c3))
            s3m = math.sqrt(1.0 - c3 * c3)
            t3a = math.atan2(s3m, c3)
            t6 = math.atan2(-oy1 * sgn, ny1 * sgn)
            if not lo[5] <= t6 <= hi[5]:
                continue
            for k3, t3 in enumerate((t3a, -t3a)):
                if (k3 and s3m <= _DOUBLE_ROOT) or not lo[2] <= t3 <= hi[2]:
                    continue
                t2 = _wrap1(math.atan2(n, m) - math.atan2(a3 * math.sin(t3),
                                                          a2 + a3 * math.cos(t3)))
                t4 = _wrap1(t234 - t2 - t3)
                if lo[1] <= t2 <= hi[1] and lo[3] <= t4 <= hi[3]:
                    out.append(((t1, t2, t3, t4, t5, t6), k1 + 2 * k5 + 4 * k3))
    return out


# ---------------------------------------------------------------------------------------------
# hrm7 family: standard DH, elbow height z4 as redundancy (Cheng et al. 2021, Sec. 3.3)
# ---------------------------------------------------------------------------------------------
def check_elbow_height(dh: np.ndarray, convention: str) -> None:
    """The structure this solver assumes (Table 1 of Cheng et al.); raise ValueError otherwise."""
    a, alpha, d, off = dh.T
    ok = (convention == "standard" and dh.shape[0] == 7
          and np.allclose(alpha, np.radians([-90, 90, -90, 0, -90, 90, 0]))
          and np.allclose(a[[2, 4, 5, 6]], 0) and np.allclose(d[[1, 3, 4, 5, 6]], 0)
          and np.allclose(off, np.radians([-90, -90, 0, -90, 0, 90, 0])))
    if not ok:
        raise ValueError("ik 'elbow_height' needs the structure of Cheng et al. Table 1: "
                         "standard DH, alpha = (-90, 90, -90, 0, -90, 90, 0) deg, "
                         "offsets (-90, -90, 0, -90, 0, 90, 0) deg, a3 = a5 = a6 = a7 = 0, "
                         "d2 = d4 = d5 = d6 = d7 = 0")


def elbow_of_theta2(dh: np.ndarray, theta2: np.ndarray) -> np.ndarray:
    """Elbow height z4 for the DH angle theta2 = q2 - 90 deg."""
    return dh[0, 2] + dh[2, 2] * np.cos(theta2) - dh[1, 0] * np.sin(theta2)


def batch_elbow_height(dh: np.ndarray, lo: np.ndarray, hi: np.ndarray, T: np.ndarray,
                       z4: np.ndarray):
    """hrm7 IK for poses (N, 4, 4) at elbow heights z4 (N,): (q (M, 7), pose (M,), branch (M,)).

    The elbow O4 (origin of DH frame 3) moves with q1, q2 only: with theta_i = q_i + offset_i,
    ``z4 = d1 + d3 cos th2 - a2 sin th2`` and its signed distance from the base axis along x1
    is ``rho = a1 + a2 cos th2 + d3 sin th2`` (Eq. 20). Eq. (23) prints
    ``z4 = a2 cos q2 + d3 sin q2 + d1``; in the paper's q2 = th2 + 90 deg that is the same.
    The wrist centre W is on the sphere |W - O4| = a4 (Eq. 21), which fixes th1 up to two
    roots: ``cos(th1 - atan2(Wy, Wx)) = (|W_h|^2 + rho^2 + (Wz - z4)^2 - a4^2) / (2 rho |W_h|)``.
    Eq. (25) q1 = -atan(x4 / y4) loses the quadrant and Eq. (28) q3 = arcsin(...) loses a
    branch: q3 = atan2(y2 . v, x2 . v) with v = W - O4. q4 (Eq. 27) is the angle between z2 and
    v, taken as atan2(|z2 x v|, z2 . v) for precision near the stretched elbow. The wrist
    (Eqs. 29-32): R47 = Rz(q5) Ry(q6 + 90 deg) Rz(q7); Eq. (32) prints q7 = -atan2(a32, a31),
    the right one is atan2(a32, -a31).
    """
    a1, a2, a4 = dh[0, 0], dh[1, 0], dh[3, 0]
    d1, d3 = dh[0, 2], dh[2, 2]
    off1, off2 = dh[0, 3], dh[1, 3]
    r2, beta = math.hypot(a2, d3), math.atan2(a2, d3)
    N = T.shape[0]
    z4 = np.broadcast_to(np.asarray(z4, dtype=float), (N,))

    c = _clip_cos((z4 - d1) / r2)
    ang = np.arccos(c)
    pose, k2, q2 = _roots(_wrap(-beta - ang - off2), _wrap(-beta + ang - off2),
                          np.sin(ang) <= _DOUBLE_ROOT, lo[1], hi[1])
    th2 = q2 + off2
    c2, s2 = np.cos(th2), np.sin(th2)
    rho = a1 + a2 * c2 + d3 * s2
    Wx, Wy, Wz = T[pose, 0, 3], T[pose, 1, 3], T[pose, 2, 3]
    z4p = z4[pose]
    rw2 = Wx * Wx + Wy * Wy
    dz = Wz - z4p
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_rel = (rw2 + rho * rho + dz * dz - a4 * a4) / (2.0 * rho * np.sqrt(rw2))
    rel = np.arccos(_clip_cos(cos_rel))
    phi_w = np.arctan2(Wy, Wx)
    rows, k1, q1 = _roots(_wrap(phi_w - rel - off1), _wrap(phi_w + rel - off1),
                          np.sin(rel) <= _DOUBLE_ROOT, lo[0], hi[0])
    pose, q2, c2, s2, rho, dz = pose[rows], q2[rows], c2[rows], s2[rows], rho[rows], dz[rows]
    branch = k2[rows] + 2 * k1
    th1 = q1 + off1
    c1, s1 = np.cos(th1), np.sin(th1)
    # Frame-2 axes: x2 = c2 x1 - s2 ez, z2 = s2 x1 + c2 ez, y2 = z2 x x2 = ez x x1.
    vx, vy, vz = T[pose, 0, 3] - rho * c1, T[pose, 1, 3] - rho * s1, dz
    zx, zy, zz = s2 * c1, s2 * s1, c2
    dot_z = zx * vx + zy * vy + zz * vz
    dot_x = c2 * (c1 * vx + s1 * vy) - s2 * vz
    dot_y = -s1 * vx + c1 * vy
    cx, cy, cz = zy * vz - zz * vy, zz * vx - zx * vz, zx * vy - zy * vx
    sin_q4 = np.sqrt(cx * cx + cy * cy + cz * cz)
    q4 = np.arctan2(sin_q4, dot_z)
    straight = sin_q4 <= 1e-12 * a4  # elbow stretched: q3 is free, take 0 (wrist absorbs it)
    q3 = np.where(straight, 0.0, np.arctan2(dot_y, dot_x))
    ok = (q3 >= lo[2]) & (q3 <= hi[2]) & (q4 >= lo[3]) & (q4 <= hi[3])
    # Frames 3 and 4 rebuilt from q3 and q4 exactly as FK will (not from v itself): near the
    # stretched elbow q3 is ill-conditioned, and the wrist must complete *this* q3, q4.
    c3, s3, c4, s4 = np.cos(q3), np.sin(q3), np.cos(q4), np.sin(q4)
    x2x, x2y, x2z = c2 * c1, c2 * s1, -s2
    y2x, y2y = -s1, c1
    z3x, z3y, z3z = -s3 * x2x + c3 * y2x, -s3 * x2y + c3 * y2y, -s3 * x2z
    x4x = s4 * (c3 * x2x + s3 * y2x) + c4 * zx
    x4y = s4 * (c3 * x2y + s3 * y2y) + c4 * zy
    x4z = s4 * c3 * x2z + c4 * zz
    y4x, y4y, y4z = z3y * x4z - z3z * x4y, z3z * x4x - z3x * x4z, z3x * x4y - z3y * x4x
    R = T[pose, :3, :3]
    a13 = x4x * R[:, 0, 2] + x4y * R[:, 1, 2] + x4z * R[:, 2, 2]
    a23 = y4x * R[:, 0, 2] + y4y * R[:, 1, 2] + y4z * R[:, 2, 2]
    a33 = z3x * R[:, 0, 2] + z3y * R[:, 1, 2] + z3z * R[:, 2, 2]
    a31 = z3x * R[:, 0, 0] + z3y * R[:, 1, 0] + z3z * R[:, 2, 0]
    a32 = z3x * R[:, 0, 1] + z3y * R[:, 1, 1] + z3z * R[:, 2, 1]
    h = np.hypot(a13, a23)
    # Wrist root 0: cos q6 > 0 (the mechanism's side); root 1: cos q6 < 0.
    q6 = np.stack([np.arctan2(-a33, h), np.arctan2(-a33, -h)], axis=1)
    q5 = np.stack([np.arctan2(a23, a13), np.arctan2(-a23, -a13)], axis=1)
    q7 = np.stack([np.arctan2(a32, -a31), np.arctan2(-a32, a31)], axis=1)
    okw = (ok[:, None] & (q5 >= lo[4]) & (q5 <= hi[4]) & (q6 >= lo[5]) & (q6 <= hi[5])
           & (q7 >= lo[6]) & (q7 <= hi[6]))
    rows, kw = np.nonzero(okw)
    q = np.stack([q1[rows], q2[rows], q3[rows], q4[rows],
                  q5[rows, kw], q6[rows, kw], q7[rows, kw]], axis=1)
    return q, pose[rows], branch[rows] + 4 * kw


def single_elbow_height(dh: np.ndarray, lo: list, hi: list, T: list, z4: float) -> list:
    """``batch_elbow_height`` for one pose given as nested lists: [(q tuple, branch), ...]."""
    a1, a2, a4 = float(dh[0, 0]), float(dh[1, 0]), float(dh[3, 0])
    d1, d3 = float(dh[0, 2]), float(dh[2, 2])
    off1, off2 = float(dh[0, 3]), float(dh[1, 3])
    r2, beta = math.hypot(a2, d3), math.atan2(a2, d3)
    (r00, r01, r02, Wx), (r10, r11, r12, Wy), (r20, r21, r22, Wz) = T[0], T[1], T[2]
    c = (z4 - d1) / r2
    if not abs(c) <= 1.0 + _ACOS_SLACK:
        return []
    ang = math.acos(min(1.0, max(-1.0, c)))
    rw2 = Wx * Wx + Wy * Wy
    rw = math.sqrt(rw2)
    dz = Wz - z4
    phi_w = math.atan2(Wy, Wx)
    out = []
    for k2, th2 in enumerate((-beta - ang, -beta + ang)):
        q2 = _wrap1(th2 - off2)
        if (k2 and math.sin(ang) <= _DOUBLE_ROOT) or not lo[1] <= q2 <= hi[1]:
            continue
        th2 = q2 + off2
        c2, s2 = math.cos(th2), math.sin(th2)
        rho = a1 + a2 * c2 + d3 * s2
        if rho * rw == 0.0:
            continue
        cos_rel = (rw2 + rho * rho + dz * dz - a4 * a4) / (2.0 * rho * rw)
        if not abs(cos_rel) <= 1.0 + _ACOS_SLACK:
            continue
        rel = math.acos(min(1.0, max(-1.0, cos_rel)))
        for k1, q1 in enumerate((_wrap1(phi_w - rel - off1), _wrap1(phi_w + rel - off1))):
            if (k1 and math.sin(rel) <= _DOUBLE_ROOT) or not lo[0] <= q1 <= hi[0]:
                continue
            th1 = q1 + off1
            c1, s1 = math.cos(th1), math.sin(th1)
            vx, vy, vz = Wx - rho * c1, Wy - rho * s1, dz
            zx, zy, zz = s2 * c1, s2 * s1, c2
            cx, cy, cz = zy * vz - zz * vy, zz * vx - zx * vz, zx * vy - zy * vx
            sin_q4 = math.sqrt(cx * cx + cy * cy + cz * cz)
            q4 = math.atan2(sin_q4, zx * vx + zy * vy + zz * vz)
            if sin_q4 <= 1e-12 * a4:
                q3 = 0.0
            else:
                q3 = math.atan2(-s1 * vx + c1 * vy, c2 * (c1 * vx + s1 * vy) - s2 * vz)
            if not (lo[2] <= q3 <= hi[2] and lo[3] <= q4 <= hi[3]):
                continue
            c3, s3, c4, s4 = math.cos(q3), math.sin(q3), math.cos(q4), math.sin(q4)
            x2x, x2y, x2z = c2 * c1, c2 * s1, -s2
            z3x, z3y, z3z = -s3 * x2x - c3 * s1, -s3 * x2y + c3 * c1, -s3 * x2z
            x4x = s4 * (c3 * x2x - s3 * s1) + c4 * zx
            x4y = s4 * (c3 * x2y + s3 * c1) + c4 * zy
            x4z = s4 * c3 * x2z + c4 * zz
            y4x, y4y, y4z = z3y * x4z - z3z * x4y, z3z * x4x - z3x * x4z, z3x * x4y - z3y * x4x
            a13 = x4x * r02 + x4y * r12 + x4z * r22
            a23 = y4x * r02 + y4y * r12 + y4z * r22
            a33 = z3x * r02 + z3y * r12 + z3z * r22
            a31 = z3x * r00 + z3y * r10 + z3z * r20
            a32 = z3x * r01 + z3y * r11 + z3z * r21
            h = math.hypot(a13, a23)
            for kw, f in enumerate((1.0, -1.0)):
                q6 = math.atan2(-a33, f * h)
                q5 = math.atan2(f * a23, f * a13)
                q7 = math.atan2(f * a32, -f * a31)
                if lo[4] <= q5 <= hi[4] and lo[5] <= q6 <= hi[5] and lo[6] <= q7 <= hi[6]:
                    out.append(((q1, q2, q3, q4, q5, q6, q7), k2 + 2 * k1 + 4 * kw))
    return out
