"""The REST API's bodies (strict pydantic models) and answers (plain dicts).

Radians and metres everywhere. Unknown fields, wrong shapes and non-finite numbers are refused
(422) with a message naming what is wrong.
"""

from __future__ import annotations

from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ..bus import actuator_units
from ..kinematics.rotations import (
    PoseError,
    check_pose,
    matrix_to_quat,
    matrix_to_zyz,
    pose_from_position,
)
from ..robot import Robot

MAX_BATCH = 100_000

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]
Matrix4 = Annotated[list[Vec4], Field(min_length=4, max_length=4)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Pose(Strict):
    """A pose: ``matrix`` (4x4), or ``position`` with ``quaternion`` (w, x, y, z) or ``zyz``."""

    position: Vec3 | None = Field(None, description="m, base frame")
    quaternion: Vec4 | None = Field(None, description="unit quaternion (w, x, y, z)")
    zyz: Vec3 | None = Field(None, description="z-y-z Euler angles (alpha, beta, gamma), rad")
    matrix: Matrix4 | None = Field(None, description="homogeneous base->tool transform")

    @model_validator(mode="after")
    def _one_form(self) -> Pose:
        if self.matrix is not None:
            if self.position is not None or self.quaternion is not None or self.zyz is not None:
                raise ValueError("give either 'matrix' or 'position' with an orientation")
        elif self.position is None:
            raise ValueError("a pose needs 'matrix', or 'position' with 'quaternion' or 'zyz'")
        elif (self.quaternion is None) == (self.zyz is None):
            raise ValueError("give exactly one orientation: 'quaternion' or 'zyz'")
        return self

    def to_matrix(self) -> np.ndarray:
        if self.matrix is not None:
            return check_pose(np.array(self.matrix))
        return pose_from_position(self.position, quaternion=self.quaternion, zyz=self.zyz)


class JointsBody(Strict):
    joints: list[Finite] = Field(..., description="joint angles, rad")


class IkBody(Strict):
    pose: Pose
    elbow: Finite | None = Field(None, description="hrm7 elbow height z4 (m); null: the middle "
                                                   "of the widest feasible interval")
    seed: list[Finite] | None = Field(None, description="joints (rad): sort solutions by "
                                                        "distance to it, nearest first")
    elbow_range: bool = Field(False, description="hrm7: also return the pose's feasible z4 "
                                                 "intervals (costs ~6 ms)")


class IkBatchBody(Strict):
    """Many poses as arrays: ``matrices`` (N x 4 x 4) or ``positions`` with
    ``quaternions`` or ``zyz`` (N x 3 / N x 4)."""

    matrices: list[Matrix4] | None = None
    positions: list[Vec3] | None = None
    quaternions: list[Vec4] | None = None
    zyz: list[Vec3] | None = None
    elbows: list[Finite] | Finite | None = Field(None, description="hrm7: one z4 per pose, one "
                                                                   "for all, or null")

    @model_validator(mode="after")
    def _one_form(self) -> IkBatchBody:
        if self.matrices is not None:
            if self.positions is not None or self.quaternions is not None or self.zyz is not None:
                raise ValueError("give either 'matrices' or 'positions' with orientations")
            n = len(self.matrices)
        else:
            if self.positions is None or (self.quaternions is None) == (self.zyz is None):
                raise ValueError("give 'matrices', or 'positions' with exactly one of "
                                 "'quaternions' or 'zyz'")
            n = len(self.positions)
            other = self.quaternions if self.quaternions is not None else self.zyz
            if len(other) != n:
                raise ValueError("positions and orientations must have the same length")
        if n == 0:
            raise ValueError("no poses: give at least one")
        if n > MAX_BATCH:
            raise ValueError(f"at most {MAX_BATCH} poses per call, got {n}")
        if isinstance(self.elbows, list) and len(self.elbows) != n:
            raise ValueError("elbows must have one value per pose")
        return self

    def to_matrices(self) -> np.ndarray:
        if self.matrices is not None:
            return check_pose(np.array(self.matrices, dtype=float).reshape(-1, 4, 4))
        p = np.array(self.positions, dtype=float).reshape(-1, 3)
        if self.quaternions is not None:
            return pose_from_position(p, quaternion=np.array(self.quaternions).reshape(-1, 4))
        return pose_from_position(p, zyz=np.array(self.zyz).reshape(-1, 3))


class TargetBody(Strict):
    """Either a ``pose`` (with an optional ``elbow``) or ``joints``."""

    pose: Pose | None = None
    elbow: Finite | None = Field(None, description="hrm7: hold this elbow height z4 (m) at the "
                                                   "end; null: least joint motion. To move "
                                                   "the elbow with the tool held still, use "
                                                   "POST /api/elbow")
    joints: list[Finite] | None = Field(None, description="rad")

    @model_validator(mode="after")
    def _one_form(self) -> TargetBody:
        if (self.pose is None) == (self.joints is None):
            raise ValueError("give either 'pose' or 'joints'")
        if self.joints is not None and self.elbow is not None:
            raise ValueError("'elbow' goes with 'pose', not with 'joints'")
        return self


class ElbowBody(Strict):
    elbow: Finite = Field(..., description="hrm7 elbow height z4 (m): moved along the "
                                           "self-motion manifold, the tool held still")


class EstopBody(Strict):
    reason: str = Field("operator", max_length=200)


class HoldBody(Strict):
    reason: str = Field("hold requested", max_length=200)


class ControlBody(Strict):
    holder: str | None = Field(None, max_length=80, description="a name for who holds the "
                                                                "lease (shown to others)")
    force: bool = Field(False, description="take the lease over from its holder (logged)")


def pose_dict(T: np.ndarray) -> dict:
    """A pose in all three forms."""
    return {"position": T[:3, 3].tolist(), "quaternion": matrix_to_quat(T[:3, :3]).tolist(),
            "zyz": matrix_to_zyz(T[:3, :3]).tolist(), "matrix": T.tolist()}


#: How positions of continuous joints are published (here, in setpoints and in state).
CONTINUOUS_CONVENTION = ("continuous joints (and their actuators) turn without end: their "
                         "position is unbounded (multi-turn, 2*pi rad per turn at the joint), "
                         "never wrapped, and they have no limits (null)")


def robot_dict(arm: Robot) -> dict:
    units, _ = actuator_units(arm.actuator_kinds)
    actuators = []
    for i, name in enumerate(arm.actuator_names):
        continuous = bool(arm.continuous[arm.actuator_joints[i]]) and \
            arm.actuator_kinds[i] == "rotary"
        actuators.append({
            "name": name, "kind": arm.actuator_kinds[i], "joint": arm.actuator_joints[i],
            "unit": units[i], "limits": None if continuous else arm.actuator_limits[i].tolist(),
            "max_speed": float(arm.actuator_max_speed[i]), "continuous": continuous,
        })
    limits = [None if c else lim for c, lim in zip(arm.continuous.tolist(),
                                                   arm.joint_limits.tolist(), strict=True)]
    out: dict[str, Any] = {
        "id": arm.id, "name": arm.name, "dof": arm.dof, "convention": arm.convention,
        "joint_names": list(arm.joint_names), "joint_limits": limits,
        "continuous": arm.continuous.tolist(), "continuous_convention": CONTINUOUS_CONVENTION,
        "home": arm.home.tolist(),
        "max_velocity": arm.max_velocity.tolist(),
        "max_acceleration": arm.max_acceleration.tolist(), "max_jerk": arm.max_jerk.tolist(),
        "dh": arm.dh.tolist(), "tool": arm.tool.tolist(), "actuators": actuators,
        "redundant": arm.redundant,
    }
    if arm.redundant:
        out["elbow_bounds"] = list(arm.elbow_bounds())
    return out


def joints_array(arm: Robot, joints: list[float]) -> np.ndarray:
    """A validated body's joints as an array of the arm's length (PoseError -> 422)."""
    q = np.asarray(joints, dtype=float)
    if q.shape != (arm.dof,):
        raise PoseError(f"{arm.id} has {arm.dof} joints, got {q.size}")
    return q
