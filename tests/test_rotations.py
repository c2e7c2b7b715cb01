"""Pose helpers: conversions round-trip, the paper's Eq. (37), malformed input is refused."""

from __future__ import annotations

import numpy as np
import pytest

from hydroarm.kinematics.rotations import (
    PoseError,
    check_pose,
    check_pose_single,
    matrix_to_quat,
    matrix_to_zyz,
    pose_from_position,
    quat_to_matrix,
    rotation_angle,
    zyz_to_matrix,
)

rng = np.random.default_rng(7)


def random_quats(n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.sign(q[:, :1])


def test_quaternion_round_trip():
    q = random_quats(5000)
    R = quat_to_matrix(q)
    assert np.allclose(np.swapaxes(R, 1, 2) @ R, np.eye(3), atol=1e-14)
    assert np.allclose(matrix_to_quat(R), q, atol=1e-12)


def test_quaternion_convention_is_wxyz():
    # 90 deg about z: w = cos 45, z = sin 45
    R = quat_to_matrix([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])


def test_zyz_round_trip_and_eq37():
    e = np.column_stack([rng.uniform(-np.pi, np.pi, 5000), rng.uniform(1e-3, np.pi - 1e-3, 5000),
                         rng.uniform(-np.pi, np.pi, 5000)])
    R = zyz_to_matrix(e)
    assert np.allclose(matrix_to_zyz(R), e, atol=1e-10)
    # Eq. (37) of Rong et al., element by element; the (2,1) entry is printed
    # "ca sb cg + ca sg" in the paper: the right one is "sa cb cg + ca sg".
    a, b, g = e[0]
    ca, sa, cb, sb, cg, sg = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(g), np.sin(g)
    eq37 = np.array([[ca * cb * cg - sa * sg, -ca * cb * sg - sa * cg, ca * sb],
                     [sa * cb * cg + ca * sg, -sa * cb * sg + ca * cg, sa * sb],
                     [-sb * cg, sb * sg, cb]])
    assert np.allclose(R[0], eq37, atol=1e-15)
    assert not np.isclose(R[0][1, 0], ca * sb * cg + ca * sg)


def test_zyz_degenerate_beta():
    for beta in (0.0, np.pi):
        R = zyz_to_matrix([0.3, beta, 0.4])
        assert np.allclose(zyz_to_matrix(matrix_to_zyz(R)), R, atol=1e-12)


def test_rotation_angle_small():
    R = zyz_to_matrix([0.0, 1e-10, 0.0])
    assert np.isclose(rotation_angle(np.eye(3), R), 1e-10, rtol=1e-6)


@pytest.mark.parametrize("bad, message", [
    (np.full((4, 4), np.nan), "NaN"),
    (np.eye(3), "4x4"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "not a rotation"),
    (np.diag([2.0, 1.0, 1.0, 1.0]), "not a rotation"),
    (np.vstack([np.eye(4)[:3], [1, 0, 0, 1]]), "last row"),
])
def test_bad_matrices_are_refused(bad, message):
    with pytest.raises(PoseError, match=message):
        check_pose(bad)
    with pytest.raises(PoseError, match=message):
        check_pose_single(bad)


def test_slightly_off_rotation_is_projected():
    T = np.eye(4)
    T[0, 1] = 1e-8
    P = np.asarray(check_pose_single(T))
    assert np.allclose(P[:3, :3].T @ P[:3, :3], np.eye(3), atol=1e-15)


@pytest.mark.parametrize("kwargs, message", [
    ({"quaternion": [0, 0, 0, 0]}, "unit length"),
    ({"quaternion": [1, 0, 0]}, "4 components"),
    ({"quaternion": [np.inf, 0, 0, 0]}, "NaN or infinity"),
    ({"zyz": [0, 0]}, "3 angles"),
    ({}, "exactly one"),
    ({"quaternion": [1, 0, 0, 0], "zyz": [0, 0, 0]}, "exactly one"),
])
def test_bad_orientations_are_refused(kwargs, message):
    with pytest.raises(PoseError, match=message):
        pose_from_position([0.0, 0.0, 0.0], **kwargs)
