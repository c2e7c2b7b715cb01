"""Forward kinematics and the geometric Jacobian for standard and modified (Craig) DH chains.

A DH table is an array of rows ``(a, alpha, d, theta_offset)`` (metres, radians); the joint
angle of row i is ``q[i] + theta_offset``. All functions take one configuration ``(dof,)`` or a
batch ``(N, dof)`` and keep that leading shape.
"""

from __future__ import annotations

import numpy as np

STANDARD = "standard"
MODIFIED = "modified"


def link_transforms(dh: np.ndarray, convention: str, q: np.ndarray) -> np.ndarray:
    """Per-link transforms ``{i-1}T{i}`` for configurations q: shape (..., dof, 4, 4).

    standard: ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``; modified: ``Rx(alpha) Tx(a) Rz(theta) Tz(d)``.
    """
    q = np.asarray(q, dtype=float)
    a, alpha, d, offset = dh[:, 0], dh[:, 1], dh[:, 2], dh[:, 3]
    th = q + offset
    ct, st = np.cos(th), np.sin(th)
    ca, sa = np.cos(alpha), np.sin(alpha)
    T = np.zeros((*q.shape, 4, 4))
    if convention == STANDARD:
        T[..., 0, 0] = ct
        T[..., 0, 1] = -st * ca
        T[..., 0, 2] = st * sa
        T[..., 0, 3] = a * ct
        T[..., 1, 0] = st
        T[..., 1, 1] = ct * ca
        T[..., 1, 2] = -ct * sa
        T[..., 1, 3] = a * st
        T[..., 2, 1] = sa
        T[..., 2, 2] = ca
        T[..., 2, 3] = d
    elif convention == MODIFIED:
        T[..., 0, 0] = ct
        T[..., 0, 1] = -st
        T[..., 0, 3] = a
        T[..., 1, 0] = st * ca
        T[..., 1, 1] = ct * ca
        T[..., 1, 2] = -sa
        T[..., 1, 3] = -sa * d
        T[..., 2, 0] = st * sa
        T[..., 2, 1] = ct * sa
        T[..., 2, 2] = ca
        T[..., 2, 3] = ca * d
    else:
        raise ValueError(f"unknown DH convention {convention!r} (use 'standard' or 'modified')")
    T[..., 3, 3] = 1.0
    return T


def frames(dh: np.ndarray, convention: str, q: np.ndarray) -> np.ndarray:
    """Base-to-frame transforms ``0T0 .. 0T{dof}``: shape (..., dof + 1, 4, 4)."""
    links = link_transforms(dh, convention, q)
    dof = dh.shape[0]
    out = np.empty((*links.shape[:-3], dof + 1, 4, 4))
    out[..., 0, :, :] = np.eye(4)
    acc = links[..., 0, :, :]
    out[..., 1, :, :] = acc
    for i in range(1, dof):
        acc = acc @ links[..., i, :, :]
        out[..., i + 1, :, :] = acc
    return out


def fk(dh: np.ndarray, convention: str, tool: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Base-to-tool transform(s): (4, 4) for one configuration, (N, 4, 4) for a batch."""
    return frames(dh, convention, q)[..., -1, :, :] @ tool


def joint_axes(dh: np.ndarray, convention: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each joint's axis direction and a point on it, in the base frame: two (..., dof, 3)."""
    F = frames(dh, convention, q)
    # Standard DH: joint i turns about z of frame i-1. Modified: about z of frame i.
    sel = F[..., :-1, :, :] if convention == STANDARD else F[..., 1:, :, :]
    return sel[..., :3, 2], sel[..., :3, 3]


def jacobian(dh: np.ndarray, convention: str, tool: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian at the tool point, base frame: rows (v, omega), shape (..., 6, dof).

    One pass over the frames (the rate-control tick computes two of these every tick).
    """
    F = frames(dh, convention, q)
    sel = F[..., :-1, :, :] if convention == STANDARD else F[..., 1:, :, :]
    axes, points = sel[..., :3, 2], sel[..., :3, 3]
    p_tool = F[..., -1, :3, :] @ tool[:, 3]
    r = p_tool[..., None, :] - points
    a0, a1, a2 = axes[..., 0], axes[..., 1], axes[..., 2]
    r0, r1, r2 = r[..., 0], r[..., 1], r[..., 2]
    return np.stack([a1 * r2 - a2 * r1, a2 * r0 - a0 * r2, a0 * r1 - a1 * r0, a0, a1, a2],
                    axis=-2)
