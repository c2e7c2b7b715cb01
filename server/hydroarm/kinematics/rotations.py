"""Rotation and pose helpers: 4x4 matrices, quaternions (w, x, y, z), z-y-z Euler angles.

Everything is vectorised over leading axes and does no I/O. Malformed input raises
``PoseError`` (a ``ValueError``) with a message that says what is wrong.
"""

from __future__ import annotations

import math

import numpy as np

#: How far a rotation matrix may be from orthonormal, or a quaternion from unit length,
#: before it is refused rather than projected.
ROTATION_TOLERANCE = 1e-6


class PoseError(ValueError):
    """A pose that cannot be used: wrong shape, non-finite, or not a rotation."""


def _at(bad: np.ndarray) -> str:
    """' at index i' of the first True in a batch mask (empty for a single item): errors in a
    batch name the offending pose."""
    bad = np.asarray(bad)
    if bad.ndim == 0:
        return ""
    idx = np.argwhere(bad)
    if len(idx) == 0:
        return ""
    i = tuple(int(v) for v in idx[0])
    return f" at index {i[0] if len(i) == 1 else list(i)}"


def _finite(name: str, value: np.ndarray, item_ndim: int = 1) -> np.ndarray:
    """As floats; refused (naming the first bad index of a batch) if NaN or infinite."""
    arr = np.asarray(value, dtype=float)
    ok = np.isfinite(arr)
    if not np.all(ok):
        bad = ~ok.reshape((*arr.shape[:arr.ndim - item_ndim], -1)).all(axis=-1) \
            if arr.ndim >= item_ndim else ~ok
        raise PoseError(f"{name} contains NaN or infinity{_at(bad)}")
    return arr


def rot_x(angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about x for an array of angles (rad): shape (..., 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([o, z, z, z, c, -s, z, s, c], axis=-1).reshape((*np.shape(c), 3, 3))


def rot_y(angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about y: shape (..., 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([c, z, s, z, o, z, -s, z, c], axis=-1).reshape((*np.shape(c), 3, 3))


def rot_z(angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about z: shape (..., 3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(c), np.zeros_like(c)
    return np.stack([c, -s, z, s, c, z, z, z, o], axis=-1).reshape((*np.shape(c), 3, 3))


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) (w, x, y, z) to rotation matrices. Near-unit input is normalised."""
    q = _finite("quaternion", quat_wxyz)
    if q.shape[-1] != 4:
        raise PoseError(f"quaternion must have 4 components (w, x, y, z), got shape {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    bad = np.abs(norm[..., 0] - 1.0) > 1e-3
    if np.any(bad):
        first = norm[..., 0][bad].ravel()[0]
        raise PoseError(f"quaternion must be unit length{_at(bad)}, got norm {first:.6g}")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return m.reshape((*q.shape[:-1], 3, 3))


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices to unit quaternions (w, x, y, z) with w >= 0 (Shepperd's method)."""
    R = np.asarray(rot, dtype=float)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.diagonal(R, axis1=1, axis2=2)
    # Candidate 4*q_i^2 for each component; pick the largest for stability.
    cand = np.stack([1 + tr, 1 + 2 * diag[:, 0] - tr, 1 + 2 * diag[:, 1] - tr,
                     1 + 2 * diag[:, 2] - tr], axis=1)
    best = np.argmax(cand, axis=1)
    q = np.empty((R.shape[0], 4))
    r = R
    for k in range(4):
        sel = best == k
        if not np.any(sel):
            continue
        s = 2.0 * np.sqrt(cand[sel, k])
        rs = r[sel]
        if k == 0:
            q[sel] = np.stack([s / 4, (rs[:, 2, 1] - rs[:, 1, 2]) / s,
                               (rs[:, 0, 2] - rs[:, 2, 0]) / s, (rs[:, 1, 0] - rs[:, 0, 1]) / s], 1)
        elif k == 1:
            q[sel] = np.stack([(rs[:, 2, 1] - rs[:, 1, 2]) / s, s / 4,
                               (rs[:, 0, 1] + rs[:, 1, 0]) / s, (rs[:, 0, 2] + rs[:, 2, 0]) / s], 1)
        elif k == 2:
            q[sel] = np.stack([(rs[:, 0, 2] - rs[:, 2, 0]) / s, (rs[:, 0, 1] + rs[:, 1, 0]) / s,
                               s / 4, (rs[:, 1, 2] + rs[:, 2, 1]) / s], 1)
        else:
            q[sel] = np.stack([(rs[:, 1, 0] - rs[:, 0, 1]) / s, (rs[:, 0, 2] + rs[:, 2, 0]) / s,
                               (rs[:, 1, 2] + rs[:, 2, 1]) / s, s / 4], 1)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape((*batch, 4))


def zyz_to_matrix(zyz: np.ndarray) -> np.ndarray:
    """z-y-z Euler angles (alpha, beta, gamma) in rad to R = Rz(alpha) Ry(beta) Rz(gamma).

    This is Eq. (37) of Rong et al. 2014; the paper prints the (2,1) element as
    ``ca*sb*cg + ca*sg``, which should read ``sa*cb*cg + ca*sg`` (checked numerically).
    """
    e = _finite("zyz", zyz)
    if e.shape[-1] != 3:
        raise PoseError(f"zyz must have 3 angles (alpha, beta, gamma), got shape {e.shape}")
    return rot_z(e[..., 0]) @ rot_y(e[..., 1]) @ rot_z(e[..., 2])


def matrix_to_zyz(rot: np.ndarray) -> np.ndarray:
    """Rotation matrices to z-y-z Euler angles with beta in [0, pi].

    At beta = 0 or pi only alpha + gamma (or alpha - gamma) is defined; gamma is then 0.
    """
    R = np.asarray(rot, dtype=float)
    beta = np.arctan2(np.hypot(R[..., 0, 2], R[..., 1, 2]), R[..., 2, 2])
    regular = np.sin(beta) > 1e-12
    # beta = 0: R = Rz(alpha + gamma); beta = pi: R = Rz(alpha) Ry(pi) Rz(gamma). Put it in alpha.
    alpha_flat = np.where(R[..., 2, 2] > 0, np.arctan2(R[..., 1, 0], R[..., 0, 0]),
                          np.arctan2(-R[..., 0, 1], -R[..., 0, 0]))
    alpha = np.where(regular, np.arctan2(R[..., 1, 2], R[..., 0, 2]), alpha_flat)
    gamma = np.where(regular, np.arctan2(R[..., 2, 1], -R[..., 2, 0]), 0.0)
    return np.stack([alpha, beta, gamma], axis=-1)


def check_rotation(rot: np.ndarray, name: str = "rotation") -> np.ndarray:
    """Return ``rot`` as a proper rotation (projected with SVD if slightly off); refuse others."""
    R = _finite(name, rot, item_ndim=2)
    if R.shape[-2:] != (3, 3):
        raise PoseError(f"{name} must be 3x3, got shape {R.shape}")
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    det = np.linalg.det(R)
    bad = (err > ROTATION_TOLERANCE) | (det <= 0)
    if np.any(bad):
        raise PoseError(
            f"{name} is not a rotation matrix{_at(bad)} (orthonormality error "
            f"{np.ravel(err[bad])[0]:.3g}, determinant {np.ravel(det[bad])[0]:.6g})")
    if np.any(err > 1e-12):
        u, _, vt = np.linalg.svd(R)
        R = u @ vt
    return R


def make_pose(rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Homogeneous transforms from rotations (..., 3, 3) and positions (..., 3)."""
    R = np.asarray(rotation, dtype=float)
    p = np.asarray(position, dtype=float)
    batch = np.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def check_pose(T: np.ndarray) -> np.ndarray:
    """Validate transform(s) (..., 4, 4): finite, a proper rotation block, last row 0 0 0 1."""
    M = _finite("matrix", T, item_ndim=2)
    if M.shape[-2:] != (4, 4):
        raise PoseError(f"pose matrix must be 4x4, got shape {M.shape}")
    bad_row = np.any(np.abs(M[..., 3, :] - np.array([0, 0, 0, 1.0])) > 1e-9, axis=-1)
    if np.any(bad_row):
        raise PoseError(f"pose matrix last row must be [0, 0, 0, 1]{_at(bad_row)}")
    R = M[..., :3, :3]
    # Orthonormality from the six column dot products (cheaper than R^T R for big batches).
    c0, c1, c2 = R[..., :, 0], R[..., :, 1], R[..., :, 2]
    err = np.max(np.abs(np.stack([
        np.sum(c0 * c0, -1) - 1, np.sum(c1 * c1, -1) - 1, np.sum(c2 * c2, -1) - 1,
        np.sum(c0 * c1, -1), np.sum(c0 * c2, -1), np.sum(c1 * c2, -1)])))
    det_ok = np.all(np.sum(np.cross(c0, c1) * c2, -1) > 0)
    if err <= 1e-12 and det_ok:
        out = M.copy()
        out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
        return out
    return make_pose(check_rotation(R, "pose rotation"), M[..., :3, 3])


def pose_from_position(position: np.ndarray, *, quaternion: np.ndarray | None = None,
                       zyz: np.ndarray | None = None) -> np.ndarray:
    """A pose from a position and exactly one of a quaternion (w, x, y, z) or z-y-z angles."""
    p = _finite("position", position)
    if p.shape[-1] != 3:
        raise PoseError(f"position must have 3 components, got shape {p.shape}")
    if (quaternion is None) == (zyz is None):
        raise PoseError("give exactly one orientation: quaternion or zyz")
    R = quat_to_matrix(quaternion) if quaternion is not None else zyz_to_matrix(zyz)
    return make_pose(R, p)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between R_a and R_b, accurate for tiny angles."""
    D = np.swapaxes(R_a, -1, -2) @ R_b
    vee = np.stack([D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0],
                    D[..., 1, 0] - D[..., 0, 1]], axis=-1)
    tr = np.trace(D, axis1=-2, axis2=-1)
    return np.arctan2(0.5 * np.linalg.norm(vee, axis=-1), 0.5 * (tr - 1.0))


def check_pose_single(T) -> list[list[float]]:
    """``check_pose`` for one 4x4 pose in plain floats (the interactive path): nested lists.

    Falls back to the numpy version (which projects slightly-off rotations) when needed.
    """
    M = np.asarray(T, dtype=float)
    if M.shape != (4, 4):
        return check_pose(M).tolist()  # raises the right error for a wrong shape
    rows = M.tolist()
    flat = rows[0] + rows[1] + rows[2] + rows[3]
    if not all(math.isfinite(v) for v in flat):
        raise PoseError("matrix contains NaN or infinity")
    (r00, r01, r02, _), (r10, r11, r12, _), (r20, r21, r22, _), last = rows
    err = max(abs(r00 * r00 + r10 * r10 + r20 * r20 - 1.0),
              abs(r01 * r01 + r11 * r11 + r21 * r21 - 1.0),
              abs(r02 * r02 + r12 * r12 + r22 * r22 - 1.0),
              abs(r00 * r01 + r10 * r11 + r20 * r21),
              abs(r00 * r02 + r10 * r12 + r20 * r22),
              abs(r01 * r02 + r11 * r12 + r21 * r22))
    det = (r00 * (r11 * r22 - r12 * r21) - r01 * (r10 * r22 - r12 * r20)
           + r02 * (r10 * r21 - r11 * r20))
    if err > 1e-12 or det <= 0 or last != [0.0, 0.0, 0.0, 1.0]:
        return check_pose(M).tolist()
    return rows
