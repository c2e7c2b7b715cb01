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

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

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


# ---------------------------------------------------------------------------------------------
# hrm7 family: the self-motion manifold of one pose, parametrised by phi = theta2 + beta
# ---------------------------------------------------------------------------------------------
# With beta = atan2(a2, d3) and r2 = hypot(a2, d3), the elbow O4 lies in the meridian half-plane
# of x1 at (rho, z4) = (a1 + r2 sin phi, d1 + r2 cos phi): a circle. The wrist centre W of a
# flange pose is at distance a4 from O4 (Eq. 21) for the q1 roots th1 = atan2(Wy, Wx) -+ rel,
# ``rw cos rel = (rw^2 + rho^2 + dz^2 - a4^2) / (2 rho)``, which exist where
# ``(D+ - a4^2)(D- - a4^2) <= 0`` with ``D+- = (rho -+ rw)^2 + (Wz - z4)^2``. So the self-motion
# of a pose is, over phi, a set of *arcs* whose ends are the intersections of that circle with
# the circles of radius a4 around (+-rw, Wz) (closed form), and on every arc each q1 root k1
# and wrist root kw is one continuous branch of joint solutions. At an arc end rel = 0 or pi:
# the two q1 roots merge, q3 = 0 (or pi), and z4 is extremal for the pose - the fold of Eq. (24).
# The stretched elbow q4 = 0 needs W on the z2 axis, hence rel = 0 or pi too: near-stretched
# configurations sit next to an arc end, where q3 and the wrist turn by up to pi over a phi
# distance that shrinks like sin(q4)^2. Over an arc z4 is monotone once the arcs are also split
# at phi = 0 and pi (where z4 is extremal in q2 and the two q2 roots k2 merge).


def elbow_geometry(dh: np.ndarray) -> tuple[float, ...]:
    """(a1, d1, r2, beta, a4, off1, off2) of the elbow-height family, as plain floats."""
    a1, a2, a4 = float(dh[0, 0]), float(dh[1, 0]), float(dh[3, 0])
    d1, d3 = float(dh[0, 2]), float(dh[2, 2])
    return a1, d1, math.hypot(a2, d3), math.atan2(a2, d3), a4, float(dh[0, 3]), float(dh[1, 3])


def _circle_hits(a1: float, d1: float, r2: float, cx: float, cz: float, a4: float) -> list:
    """phi of the points where the elbow circle meets the circle of radius a4 about (cx, cz)."""
    dx, dz = cx - a1, cz - d1
    D = math.hypot(dx, dz)
    if D == 0.0 or r2 + a4 < D or abs(r2 - a4) > D:
        return []
    x = (D * D + r2 * r2 - a4 * a4) / (2.0 * D)
    h = math.sqrt(max(r2 * r2 - x * x, 0.0))
    ux, uz = dx / D, dz / D
    # phi = atan2(rho - a1, z4 - d1) of both intersection points.
    return [math.atan2(x * ux - h * uz, x * uz + h * ux),
            math.atan2(x * ux + h * uz, x * uz - h * ux)]


def elbow_arcs(dh: np.ndarray, W, phi_lo: float, phi_hi: float) -> list[tuple[float, float]]:
    """The arcs [(phi_start, phi_end), ...] of [phi_lo, phi_hi] on which W's self-motion exists.

    ``phi_lo, phi_hi`` are the q2 limits in phi (q2 + offset2 + beta); arcs are also split at
    phi = 0 and pi so that z4 is monotone on each. Empty when W is on the base axis (q1 free:
    the IK has no isolated solution there).
    """
    a1, d1, r2, _, a4, _, _ = elbow_geometry(dh)
    Wx, Wy, Wz = float(W[0]), float(W[1]), float(W[2])
    rw = math.hypot(Wx, Wy)
    if rw == 0.0 or not phi_hi >= phi_lo:
        return []
    cuts = [0.0, _PI]
    for cx in (rw, -rw):
        cuts += _circle_hits(a1, d1, r2, cx, Wz, a4)
    inside = sorted({phi_lo + (c - phi_lo) % _TWO_PI for c in cuts} | {phi_lo, phi_hi})
    points = [p for p in inside if p <= phi_hi]
    a4sq = a4 * a4
    arcs = []
    for p0, p1 in itertools.pairwise(points):
        m = 0.5 * (p0 + p1)
        rho, dz = a1 + r2 * math.sin(m), Wz - d1 - r2 * math.cos(m)
        if ((rho - rw) ** 2 + dz * dz - a4sq) * ((rho + rw) ** 2 + dz * dz - a4sq) <= 0.0:
            arcs.append((p0, p1))
    if not arcs and phi_lo == phi_hi:  # a single allowed q2
        rho, dz = a1 + r2 * math.sin(phi_lo), Wz - d1 - r2 * math.cos(phi_lo)
        if ((rho - rw) ** 2 + dz * dz - a4sq) * ((rho + rw) ** 2 + dz * dz - a4sq) <= 0.0:
            arcs.append((phi_lo, phi_lo))
    return arcs


def elbow_arcs_batch(dh: np.ndarray, W: np.ndarray, phi_lo: float, phi_hi: float):
    """``elbow_arcs`` for wrist centres W (P, 3): (start (P, A), end (P, A), valid (P, A))."""
    a1, d1, r2, _, a4, _, _ = elbow_geometry(dh)
    P = W.shape[0]
    Wz = W[:, 2]
    rw = np.hypot(W[:, 0], W[:, 1])
    hits = [np.zeros(P), np.full(P, np.pi)]
    for sign in (1.0, -1.0):
        dx, dz = sign * rw - a1, Wz - d1
        D = np.hypot(dx, dz)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = (D * D + r2 * r2 - a4 * a4) / (2.0 * D)
            h = np.sqrt(r2 * r2 - x * x)
            ux, uz = dx / D, dz / D
        meet = (D > 0) & (r2 + a4 >= D) & (abs(r2 - a4) <= D)
        h = np.where(meet, np.nan_to_num(h), np.nan)
        hits += [np.arctan2(x * ux - h * uz, x * uz + h * ux),
                 np.arctan2(x * ux + h * uz, x * uz - h * ux)]
    cuts = phi_lo + (np.stack(hits, axis=1) - phi_lo) % (2.0 * np.pi)
    cuts = np.where(np.isfinite(cuts) & (cuts <= phi_hi), cuts, phi_hi)
    points = np.sort(np.concatenate([np.full((P, 1), phi_lo), cuts,
                                     np.full((P, 1), phi_hi)], axis=1), axis=1)
    p0, p1 = points[:, :-1], points[:, 1:]
    m = 0.5 * (p0 + p1)
    rho, dzm = a1 + r2 * np.sin(m), (Wz - d1)[:, None] - r2 * np.cos(m)
    rwc = rw[:, None]
    a4sq = a4 * a4
    exists = ((((rho - rwc) ** 2 + dzm * dzm - a4sq) * ((rho + rwc) ** 2 + dzm * dzm - a4sq)
               <= 0.0) & (p1 > p0) & (rwc > 0))
    order = np.argsort(~exists, axis=1, kind="stable")
    A = max(int(exists.sum(axis=1).max(initial=0)), 1)
    take = order[:, :A]
    return (np.take_along_axis(p0, take, 1), np.take_along_axis(p1, take, 1),
            np.take_along_axis(exists, take, 1))


def elbow_manifold(dh: np.ndarray, T: np.ndarray, phi: np.ndarray,
                   wrist_roots: tuple[int, ...] = (0, 1)) -> np.ndarray:
    """Joint solutions along the self-motion of flange poses T (P, 4, 4) at phi (P, G).

    Returns q (P, G, 2, len(wrist_roots), 7): every q1 root k1 and the given wrist roots kw,
    unfiltered by limits (the caller evaluates them as margins). phi must lie on the pose's
    arcs (``elbow_arcs``); there the q1 roots exist, and rel is clipped to them at the ends.
    The derivation is ``batch_elbow_height``'s with th2 given instead of z4, written with as
    few array operations as it allows (their count, not the array size, is the cost here):
    both q1 roots side by side on one axis; y2 . v = +-rw sin rel, x2 . v and z2 . v in
    meridian coordinates; the pose's axes turned into frame 2, then into (e1, z3, z2) with
    e1 = c3 x2 + s3 y2, for the five elements of R47 the wrist needs (x4 = s4 e1 + c4 z2,
    y4 = z3 x x4 = c4 e1 - s4 z2).
    """
    a1, _, _, beta, a4, off1, off2 = elbow_geometry(dh)
    a2, d1, d3 = float(dh[1, 0]), float(dh[0, 2]), float(dh[2, 2])
    P, G = phi.shape
    # One pose: its entries as floats (broadcasting arrays costs more); else pose[i][j] (P, 1).
    pose = T[0, :3].tolist() if P == 1 else np.moveaxis(T[:, :3, :], 0, -1)[..., None]
    (nx, ox, ax, Wx), (ny, oy, ay, Wy), (nz, oz, az, Wz) = pose
    rw2 = Wx * Wx + Wy * Wy
    th2 = np.concatenate([phi, phi], axis=1) - beta  # (P, 2G): k1 = 0, then k1 = 1
    sgn = np.repeat([1.0, -1.0], G)  # k1 = 0: th1 = phi_w - rel, y2 . v = +S; k1 = 1: mirror
    c2, s2 = np.cos(th2), np.sin(th2)
    rho = a1 + a2 * c2 + d3 * s2
    dz = (Wz - d1) - d3 * c2 + a2 * s2
    C = (rw2 - a4 * a4 + rho * rho + dz * dz) / (2.0 * rho)  # rw cos rel
    rw = np.sqrt(rw2)
    C = np.minimum(np.maximum(C, -rw), rw)
    S = np.sqrt(np.maximum(rw2 - C * C, 0.0))  # rw sin rel
    th1 = np.arctan2(Wy, Wx) - sgn * np.arctan2(S, C)
    c1, s1 = np.cos(th1), np.sin(th1)
    Cm = C - rho
    dot_x = c2 * Cm - s2 * dz
    p = np.hypot(dot_x, S)
    q4 = np.arctan2(p, s2 * Cm + c2 * dz)
    q3 = np.arctan2(sgn * S, dot_x)
    straight = p <= 1e-12 * a4
    if np.any(straight):  # elbow stretched: q3 is free, take 0 (the wrist absorbs it)
        q3 = np.where(straight, 0.0, q3)
    c3, s3, c4, s4 = np.cos(q3), np.sin(q3), np.cos(q4), np.sin(q4)
    # The approach axis a in frame 2, then along e1 and z3; n and o only along z3.
    a_x1 = c1 * ax + s1 * ay
    a_y = c1 * ay - s1 * ax
    a_x = c2 * a_x1 - s2 * az
    a_z = s2 * a_x1 + c2 * az
    a_e1 = c3 * a_x + s3 * a_y
    a13 = s4 * a_e1 + c4 * a_z
    a23 = c4 * a_e1 - s4 * a_z
    a33 = c3 * a_y - s3 * a_x
    a31 = c3 * (c1 * ny - s1 * nx) - s3 * (c2 * (c1 * nx + s1 * ny) - s2 * nz)
    a32 = c3 * (c1 * oy - s1 * ox) - s3 * (c2 * (c1 * ox + s1 * oy) - s2 * oz)
    h = np.hypot(a13, a23)
    q = np.empty((P, 2, G, len(wrist_roots), 7))
    q[..., 0] = _wrap(th1 - off1).reshape(P, 2, G, 1)
    q[..., 1] = (phi - (beta + off2))[:, None, :, None]
    q[..., 2] = q3.reshape(P, 2, G, 1)
    q[..., 3] = q4.reshape(P, 2, G, 1)
    for i, kw in enumerate(wrist_roots):  # kw = 0: cos q6 > 0; kw = 1: cos q6 < 0
        f = 1.0 if kw == 0 else -1.0
        q[:, :, :, i, 4] = np.arctan2(f * a23, f * a13).reshape(P, 2, G)
        q[:, :, :, i, 5] = np.arctan2(-a33, f * h).reshape(P, 2, G)
        q[:, :, :, i, 6] = np.arctan2(f * a32, -f * a31).reshape(P, 2, G)
    return q.transpose(0, 2, 1, 3, 4)


def elbow_point(dh: np.ndarray, T: list, phi: float, k1: int, kw: int,
                wrist: bool = True) -> tuple[float, ...]:
    """``elbow_manifold`` for one pose (nested lists), one phi and one branch: the 7 joints
    (only q1..q4 with ``wrist=False``)."""
    a1, _, _, beta, a4, off1, off2 = elbow_geometry(dh)
    a2, d1, d3 = float(dh[1, 0]), float(dh[0, 2]), float(dh[2, 2])
    (r00, r01, r02, Wx), (r10, r11, r12, Wy), (r20, r21, r22, Wz) = T[0], T[1], T[2]
    rw2 = Wx * Wx + Wy * Wy
    rw = math.sqrt(rw2)
    th2 = phi - beta
    c2, s2 = math.cos(th2), math.sin(th2)
    rho = a1 + a2 * c2 + d3 * s2
    dz = Wz - (d1 + d3 * c2 - a2 * s2)
    C = min(rw, max(-rw, (rw2 + rho * rho + dz * dz - a4 * a4) / (2.0 * rho)))
    S = math.sqrt(max(rw2 - C * C, 0.0))
    sgn = -1.0 if k1 else 1.0
    th1 = math.atan2(Wy, Wx) - sgn * math.atan2(S, C)
    c1, s1 = math.cos(th1), math.sin(th1)
    dot_x = c2 * (C - rho) - s2 * dz
    p = math.hypot(dot_x, S)
    q4 = math.atan2(p, s2 * (C - rho) + c2 * dz)
    q3 = 0.0 if p <= 1e-12 * a4 else math.atan2(sgn * S, dot_x)
    if not wrist:
        return (_wrap1(th1 - off1), th2 - off2, q3, q4)
    c3, s3, c4, s4 = math.cos(q3), math.sin(q3), math.cos(q4), math.sin(q4)
    z3x, z3y, z3z = -s3 * c2, c3, s3 * s2
    x4x, x4y, x4z = s4 * c3 * c2 + c4 * s2, s4 * s3, c4 * c2 - s4 * c3 * s2
    y4x, y4y, y4z = z3y * x4z - z3z * x4y, z3z * x4x - z3x * x4z, z3x * x4y - z3y * x4x
    ax, ay = c1 * r02 + s1 * r12, c1 * r12 - s1 * r02
    a13 = x4x * ax + x4y * ay + x4z * r22
    a23 = y4x * ax + y4y * ay + y4z * r22
    a33 = z3x * ax + z3y * ay + z3z * r22
    a31 = z3x * (c1 * r00 + s1 * r10) + z3y * (c1 * r10 - s1 * r00) + z3z * r20
    a32 = z3x * (c1 * r01 + s1 * r11) + z3y * (c1 * r11 - s1 * r01) + z3z * r21
    f = -1.0 if kw else 1.0
    return (_wrap1(th1 - off1), th2 - off2, q3, q4, math.atan2(f * a23, f * a13),
            math.atan2(-a33, f * math.hypot(a13, a23)), math.atan2(f * a32, -f * a31))


def elbow_branch_of(dh: np.ndarray, q) -> int | None:
    """The IK branch id of configuration q, in closed form; None where it is ambiguous.

    k2 is the sign of sin(phi), k1 that of -q3 (y2 . v = rw sin(phi_w - th1) has the sign of
    sin q3), kw that of -cos q6. Ambiguous within 1e-9 of a place where two roots merge
    (and at the stretched elbow, where q3 is free): ask the IK there.
    """
    _, _, _, beta, _, _, off2 = elbow_geometry(dh)
    sin_phi = math.sin(q[1] + off2 + beta)
    c6 = math.cos(q[5])
    if abs(sin_phi) <= 1e-9 or abs(q[2]) <= 1e-9 or abs(abs(q[2]) - _PI) <= 1e-9 \
            or math.sin(q[3]) <= 1e-9 or abs(c6) <= 1e-9:
        return None
    return int(sin_phi > 0.0) + 2 * int(q[2] < 0.0) + 4 * int(c6 < 0.0)


# ---------------------------------------------------------------------------------------------
# hrm7 family: feasible elbow heights of a pose, from margins along the self-motion
# ---------------------------------------------------------------------------------------------
# Every limit is a margin that is >= 0 inside: ``half_width - |wrap(q_j - centre)|`` for a joint
# (continuous across the +-pi cut, unlike q - lo and hi - q) and the caller's margins for the
# strokes. Along an arc each margin of each branch is a continuous function of phi, so the
# feasible set of a branch changes only where a margin crosses zero. The arcs are sampled on a
# fixed pattern (Chebyshev points, and geometric ones toward both ends, where the near-stretched
# elbow turns q3 and the wrist quickly); a cell whose margins change sign while every other
# margin stays >= 0 holds an interval end, found by a bracketed root search to ``xtol``.


@dataclass(frozen=True)
class ElbowLimits:
    """The limits a point of the self-motion must meet, as margins (>= 0 inside).

    ``joints``/``centre``/``half_width``: the bounded joints other than q2 (the arcs enforce q2
    through ``phi_range``); ``extra(q (..., 7)) -> (..., n_extra)`` and ``extra_single(q) ->
    sequence`` the other margins (strokes), vectorised and for one plain-float configuration.
    """

    joints: tuple[int, ...]
    centre: np.ndarray
    half_width: np.ndarray
    phi_range: tuple[float, float]
    wrist_roots: tuple[int, ...] = (0, 1)
    extra: Callable[[np.ndarray], np.ndarray] | None = None
    extra_single: Callable[[Sequence[float]], Sequence[float]] | None = None
    n_extra: int = 0

    @property
    def wraps(self) -> bool:
        """Whether some bounded joint's limits reach +-pi (its margin must wrap)."""
        return bool(np.any(np.abs(self.centre) + self.half_width >= np.pi))


def elbow_limits(dh: np.ndarray, lo: np.ndarray, hi: np.ndarray, **extra) -> ElbowLimits:
    """``ElbowLimits`` from box limits lo, hi (7,) (rad, +-inf for a continuous joint).

    Wrist roots that the q6 limits exclude everywhere are dropped (root 1 has |q6| >= pi/2).
    """
    _, _, _, beta, _, _, off2 = elbow_geometry(dh)
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    bounded = [j for j in range(7) if j != 1 and np.isfinite(lo[j]) and np.isfinite(hi[j])]
    roots = (0,) if -0.5 * np.pi < lo[5] and hi[5] < 0.5 * np.pi else (0, 1)
    return ElbowLimits(tuple(bounded), 0.5 * (lo[bounded] + hi[bounded]),
                       0.5 * (hi[bounded] - lo[bounded]),
                       (float(lo[1] + off2 + beta), float(hi[1] + off2 + beta)), roots, **extra)


def elbow_pattern(n_base: int, ratio: float, depth: int) -> np.ndarray:
    """Sample positions in [0, 1] along an arc: Chebyshev-Lobatto, plus ratio^-k from each end."""
    base = 0.5 * (1.0 - np.cos(np.pi * np.arange(n_base) / (n_base - 1)))
    ends = ratio ** -np.arange(1.0, depth + 1.0)
    return np.unique(np.concatenate([base, ends, 1.0 - ends, [0.0, 1.0]]))


def _margins(q: np.ndarray, lim: ElbowLimits) -> np.ndarray:
    """Margins (..., K) of configurations q (..., 7): the joints', then the extra ones.

    A joint whose limits stay inside (-pi, pi) needs no wrap: q jumps at +-pi only where its
    margin is negative on both sides, which creates no sign change.
    """
    d = q[..., list(lim.joints)] - lim.centre
    if lim.wraps:
        d = d - 2.0 * np.pi * np.rint(d / (2.0 * np.pi))
    m = lim.half_width - np.abs(d)
    if lim.extra is not None:
        m = np.concatenate([m, lim.extra(q)], axis=-1)
    return m


def _margin_function(dh, T: list, k1: int, kw: int, k: int, lim: ElbowLimits):
    """Margin k of branch (k1, kw) as a function of phi, for one pose in plain floats."""
    J = len(lim.joints)
    if k >= J:
        def extra(phi: float) -> float:
            return lim.extra_single(elbow_point(dh, T, phi, k1, kw))[k - J]
        return extra
    j, c, w = lim.joints[k], float(lim.centre[k]), float(lim.half_width[k])
    wrist = j > 3

    def joint(phi: float) -> float:
        return w - abs(_wrap1(elbow_point(dh, T, phi, k1, kw, wrist)[j] - c))

    def joint_inside(phi: float) -> float:  # limits inside (-pi, pi): no wrap (see _margins)
        return w - abs(elbow_point(dh, T, phi, k1, kw, wrist)[j] - c)
    return joint if abs(c) + w >= _PI else joint_inside


def elbow_feasible_point(dh, T: list, phi: float, k1: int, kw: int, lim: ElbowLimits):
    """The joints of branch (k1, kw) at phi if every margin is >= 0, else None."""
    q = elbow_point(dh, T, phi, k1, kw)
    for j, c, w in zip(lim.joints, lim.centre.tolist(), lim.half_width.tolist(), strict=True):
        if abs(_wrap1(q[j] - c)) > w:
            return None
    if lim.extra_single is not None and min(lim.extra_single(q)) < 0.0:
        return None
    return q


def within_elbow_limits(dh: np.ndarray, q, lim: ElbowLimits) -> bool:
    """Whether one configuration (plain floats) meets ``lim``: q2 through ``phi_range``, the
    other joints' margins and the extra ones."""
    _, _, _, beta, _, _, off2 = elbow_geometry(dh)
    if not lim.phi_range[0] <= q[1] + off2 + beta <= lim.phi_range[1]:
        return False
    for j, c, w in zip(lim.joints, lim.centre.tolist(), lim.half_width.tolist(), strict=True):
        if abs(_wrap1(q[j] - c)) > w:
            return False
    return lim.extra_single is None or min(lim.extra_single(q)) >= 0.0


def _boundary(f, x_ok: float, f_ok: float, x_bad: float, f_bad: float, xtol: float) -> float:
    """Where f turns from >= 0 (at x_ok) to < 0 (at x_bad): the last point found on the ok side.

    Chandrupatla's bracketing method (inverse quadratic steps where safe, else bisection),
    stopped when the bracket is below ``xtol`` (or 1e-4 of the starting one, if smaller).
    """
    a, fa, b, fb = x_bad, f_bad, x_ok, f_ok  # a: newest point, b: the other bracket end
    c, fc = a, fa
    # Next to a fold whole cells are far below 1e-12: resolve to a part in 1e4 of the cell,
    # down to a few ulps.
    xtol = max(min(xtol, 1e-4 * abs(x_ok - x_bad)), 4.0 * math.ulp(max(abs(a), abs(b))))
    t = min(0.99, max(0.01, fa / (fa - fb)))  # the secant step first
    for _ in range(100):
        if abs(b - a) <= xtol:
            break
        xt = a + t * (b - a)
        if xt in (a, b):
            break
        ft = f(xt)
        if (ft >= 0.0) == (fa >= 0.0):
            c, fc = a, fa
        else:
            c, fc = b, fb
            b, fb = a, fa
        a, fa = xt, ft
        if abs(b - a) <= xtol or abs(c - b) == 0.0:
            break
        tlim = min(0.5, xtol / abs(b - c))
        xi = (a - b) / (c - b)
        ph = (fa - fb) / (fc - fb) if fc != fb else 2.0
        if ph * ph < xi and (1.0 - ph) ** 2 < 1.0 - xi:
            t = (fa / (fb - fa) * fc / (fb - fc)
                 + (c - a) / (b - a) * fa / (fc - fa) * fb / (fc - fb))
        else:
            t = 0.5
        t = min(1.0 - tlim, max(tlim, t))
    return a if fa >= 0.0 else b


@dataclass(frozen=True)
class ElbowGrid:
    """One pose's self-motion sampled on its arcs: what the interval search and the floating
    elbow of ``solve_near`` share. Branch axis b = k1 * len(wrist_roots) + (index of kw)."""

    T: list  # the flange pose, nested lists
    arcs: list  # [(phi_start, phi_end), ...]
    phi: np.ndarray  # (A, G)
    q: np.ndarray  # (A, G, B, 7)
    margins: np.ndarray  # (A, G, B, K)
    branch: np.ndarray  # (A, B) IK branch ids

    @property
    def feasible(self) -> np.ndarray:
        return np.all(self.margins >= 0.0, axis=-1)

    def branch_roots(self, b: int, lim: ElbowLimits) -> tuple[int, int]:
        nw = len(lim.wrist_roots)
        return b // nw, lim.wrist_roots[b % nw]


#: Samples uniform in the sweep angle of q3 next to a near-stretched fold (see _sweep_samples).
SWEEP_SAMPLES = 60


def _sweep_samples(dh, W, end: float, inward: float, length: float) -> list[float]:
    """Samples next to an arc end where the near-stretched elbow sweeps q3 (and the wrist).

    Near an end S^2 = (rw sin rel)^2 ~ S0^2 + kappa delta and x2 . v ~ d0 = +-a4 sin q4, so q3
    turns by atan(S / |d0|): through 90 deg within delta ~ d0^2 / kappa, which for q4 -> 0 is
    far below the pattern's spacing. Returns phi at angles uniform over (0, 90) deg when that
    sweep lies within 1e-3 of the arc, else nothing.
    """
    a1, d1, _, beta, a4, _, _ = elbow_geometry(dh)
    a2, d3 = float(dh[1, 0]), float(dh[2, 2])
    rw2 = W[0] * W[0] + W[1] * W[1]

    def s2_dot_x(phi: float) -> tuple[float, float]:
        c2, s2 = math.cos(phi - beta), math.sin(phi - beta)
        rho = a1 + a2 * c2 + d3 * s2
        dz = W[2] - (d1 + d3 * c2 - a2 * s2)
        C = (rw2 - a4 * a4 + rho * rho + dz * dz) / (2.0 * rho)
        return rw2 - C * C, c2 * (C - rho) - s2 * dz

    step = 1e-6 * length
    S0sq, d0 = s2_dot_x(end)
    kappa = (s2_dot_x(end + inward * step)[0] - S0sq) / step
    if not kappa > 0.0 or d0 * d0 / kappa > 1e-3 * length:
        return []
    out = []
    for k in range(SWEEP_SAMPLES):
        t = math.tan(0.5 * math.pi * (k + 0.5) / SWEEP_SAMPLES)
        delta = (d0 * d0 * t * t - S0sq) / kappa
        if 0.0 < delta < 0.5 * length:
            out.append(end + inward * delta)
    return out


def elbow_grid(dh: np.ndarray, T: list, lim: ElbowLimits, pattern: np.ndarray,
               include: Sequence[float] = ()) -> ElbowGrid | None:
    """Sample the self-motion of one flange pose T (nested lists); None if it has no arc.

    Each arc gets the pattern, samples uniform in the sweep of q3 next to a near-stretched end
    (``_sweep_samples``), and ``include``: elbow heights added to every arc whose z4 range holds
    them, so that whether they are feasible is decided at them, not between samples.
    """
    W = (T[0][3], T[1][3], T[2][3])
    arcs = elbow_arcs(dh, W, *lim.phi_range)
    if not arcs:
        return None
    _, d1, r2, _, _, _, _ = elbow_geometry(dh)
    if len(include):
        c = np.clip((np.asarray(include, dtype=float) - d1) / r2, -1.0, 1.0)
        at = np.concatenate([np.arccos(c), -np.arccos(c)])
    rows = []
    for p0, p1 in arcs:
        extra = _sweep_samples(dh, W, p0, 1.0, p1 - p0) + _sweep_samples(dh, W, p1, -1.0, p1 - p0)
        if len(include):
            cand = p0 + (at - p0) % (2.0 * np.pi)
            extra += cand[cand <= p1].tolist()
        rows.append((p0 + (p1 - p0) * pattern, extra))
    n = max(len(extra) for _, extra in rows)
    phi = np.array([np.sort(np.concatenate([row, extra, np.full(n - len(extra), row[0])]))
                    if n else row for row, extra in rows])
    A, G = phi.shape
    q = elbow_manifold(dh, np.asarray(T, dtype=float)[None], phi.reshape(1, -1), lim.wrist_roots)
    q = q.reshape(A, G, -1, 7)
    nw = len(lim.wrist_roots)
    k2 = np.array([int(math.sin(0.5 * (p0 + p1)) > 0.0) for p0, p1 in arcs])
    kb = np.array([2 * (b // nw) + 4 * lim.wrist_roots[b % nw] for b in range(q.shape[2])])
    return ElbowGrid(T, arcs, phi, q, _margins(q, lim), k2[:, None] + kb[None, :])


def elbow_intervals(dh: np.ndarray, grid: ElbowGrid, lim: ElbowLimits,
                    xtol: float = 1e-12) -> list[tuple[float, float, int]]:
    """Feasible elbow-height intervals [(z_lo, z_hi, branch), ...] of one sampled pose.

    Inside a cell where only some margins change sign (every other one >= 0 at both ends) the
    roots of those are found to ``xtol`` (rad of phi, below 1e-12 m of z4) and the pieces
    between them kept where every margin is >= 0; cells with all margins >= 0 at both ends are
    whole. An end is always on the feasible side of its root.
    """
    _, d1, r2, _, _, _, _ = elbow_geometry(dh)
    M = grid.margins
    A, G, B, _ = M.shape
    ok = M >= 0.0
    feas = ok.all(axis=-1)  # (A, G, B)
    flip = ok[:, :-1] != ok[:, 1:]  # (A, G - 1, B, K)
    interesting = flip.any(axis=-1) & ~(~(ok[:, :-1] | ok[:, 1:])).any(axis=-1)
    whole = (feas[:, :-1] & feas[:, 1:]).transpose(0, 2, 1).reshape(A * B, G - 1)
    edges = np.diff(whole.view(np.int8), axis=1, prepend=0, append=0)
    rows, starts = np.nonzero(edges == 1)
    _, stops = np.nonzero(edges == -1)
    phi = grid.phi.tolist()
    segs: dict[int, list] = {}
    for r, i, j in zip(rows.tolist(), starts.tolist(), stops.tolist(), strict=True):
        segs.setdefault(r, []).append((phi[r // B][i], phi[r // B][j]))  # cells i .. j - 1
    for a, i, b in zip(*(x.tolist() for x in np.nonzero(interesting)), strict=True):
        k1, kw = grid.branch_roots(b, lim)
        segs.setdefault(a * B + b, []).extend(_split_cell(
            dh, grid.T, lim, k1, kw, phi[a][i], phi[a][i + 1], M[a, i, b].tolist(),
            M[a, i + 1, b].tolist(), np.flatnonzero(flip[a, i, b]).tolist(), xtol))
    out = []
    for r, pieces in segs.items():
        if not pieces:
            continue
        pieces.sort()
        merged = [list(pieces[0])]
        for s0, s1 in pieces[1:]:
            if s0 <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], s1)
            else:
                merged.append([s0, s1])
        br = int(grid.branch[r // B, r % B])
        for s0, s1 in merged:
            z0, z1 = d1 + r2 * math.cos(s0), d1 + r2 * math.cos(s1)
            out.append((min(z0, z1), max(z0, z1), br))
    out.sort()
    return out


def _split_cell(dh, T, lim, k1, kw, x0, x1, m0, m1, ks, xtol) -> list[tuple[float, float]]:
    """The feasible pieces of cell [x0, x1] whose margins ks change sign (the rest stay >= 0)."""
    cuts = []  # (boundary, margin index, ok on its left)
    for k in ks:
        f = _margin_function(dh, T, k1, kw, k, lim)
        if m0[k] >= 0.0:
            cuts.append((_boundary(f, x0, m0[k], x1, m1[k], xtol), k, True))
        else:
            cuts.append((_boundary(f, x1, m1[k], x0, m0[k], xtol), k, False))
    cuts.sort()
    bounds = [x0] + [c[0] for c in cuts] + [x1]
    pieces = []
    for s in range(len(cuts) + 1):
        # Piece s lies right of cuts[:s] and left of cuts[s:].
        if all(not left for _, _, left in cuts[:s]) and all(left for _, _, left in cuts[s:]):
            pieces.append((bounds[s], bounds[s + 1]))
    return pieces


def elbow_widest_middles(dh: np.ndarray, T: np.ndarray, lim: ElbowLimits,
                         pattern: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """Per flange pose (P, 4, 4): the middle z4 of its widest feasible interval of one branch.

    The vectorised, coarse sibling of ``elbow_intervals`` (same arcs, samples and margins): the
    ends are placed by linear interpolation of the margin that crosses zero in the end cell,
    which is plenty for a default elbow. NaN where nothing is feasible.
    """
    out = np.full(T.shape[0], np.nan)
    for c0 in range(0, T.shape[0], chunk):
        out[c0:c0 + chunk] = _widest_middles(dh, T[c0:c0 + chunk], lim, pattern)
    return out


def _widest_middles(dh, T, lim, pattern):
    _, d1, r2, _, _, _, _ = elbow_geometry(dh)
    P = T.shape[0]
    start, end, valid = elbow_arcs_batch(dh, T[:, :3, 3], *lim.phi_range)
    A, G = start.shape[1], len(pattern)
    phi = np.where(valid[..., None], start[..., None] + (end - start)[..., None] * pattern,
                   np.nan)  # (P, A, G)
    with np.errstate(invalid="ignore"):
        q = elbow_manifold(dh, T, phi.reshape(P, A * G), lim.wrist_roots)
        M = _margins(q, lim)
    B = q.shape[2] * q.shape[3]
    M = M.reshape(P, A, G, B, -1).transpose(0, 1, 3, 2, 4).reshape(P * A * B, G, -1)
    ph = np.broadcast_to(phi[:, :, None, :], (P, A, B, G)).reshape(P * A * B, G)
    ok = M >= 0.0
    feas = ok.all(axis=-1)
    m0, m1 = M[:, :-1], M[:, 1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(m0 / (m0 - m1), 0.0, 1.0)
    leave = np.where(ok[:, :-1] & ~ok[:, 1:], t, 1.0).min(axis=-1)  # first margin to fail
    enter = np.where(~ok[:, :-1] & ok[:, 1:], t, 0.0).max(axis=-1)  # last margin to recover
    edges = np.diff(np.pad(feas.view(np.int8), ((0, 0), (1, 1))), axis=1)
    rows, i = np.nonzero(edges == 1)
    _, j = np.nonzero(edges == -1)
    j = j - 1  # last feasible sample of the run
    if len(rows) == 0:
        return np.full(P, np.nan)
    ip, jn = np.maximum(i - 1, 0), np.minimum(j + 1, G - 1)
    p_start = np.where(i > 0, ph[rows, ip] + enter[rows, ip] * (ph[rows, i] - ph[rows, ip]),
                       ph[rows, i])
    jl = np.minimum(j, G - 2)
    p_end = np.where(j < G - 1, ph[rows, j] + leave[rows, jl] * (ph[rows, jn] - ph[rows, j]),
                     ph[rows, j])
    z0, z1 = d1 + r2 * np.cos(p_start), d1 + r2 * np.cos(p_end)
    width = np.abs(z1 - z0)
    pose = rows // (A * B)
    order = np.lexsort((-width, pose))
    first = order[np.flatnonzero(np.diff(np.concatenate([[-1], pose[order]])))]
    out = np.full(P, np.nan)
    out[pose[first]] = 0.5 * (z0[first] + z1[first])
    return out


def merge_intervals(intervals, gap: float = 1e-12) -> list[tuple[float, float]]:
    """The union of intervals [(lo, hi, ...), ...] as sorted disjoint [(lo, hi), ...]."""
    out: list[list[float]] = []
    for lo, hi, *_ in sorted(intervals):
        if out and lo <= out[-1][1] + gap:
            out[-1][1] = max(out[-1][1], hi)
        else:
            out.append([lo, hi])
    return [(float(lo), float(hi)) for lo, hi in out]


#: Samples along an arc for the exact interval search and the floating elbow: 32 Chebyshev
#: points and 30 geometric ones (ratio 3, down to 5e-15 of the arc) toward each end.
ELBOW_PATTERN = elbow_pattern(32, 3.0, 30)
#: The coarse pattern of the batched default elbow.
ELBOW_PATTERN_COARSE = elbow_pattern(24, 4.0, 10)
