"""REST API (FastAPI). Radians and metres everywhere; OpenAPI at /openapi.json, docs at /docs.

Malformed or non-finite input answers 422 with a message saying what is wrong; a target that
can't be flown (out of reach, branch change, e-stop, controller offline) answers 409 with the
reason. Neither ever reaches the setpoint stream.
"""

from __future__ import annotations

import logging
from typing import Annotated, Any

import numpy as np
from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse, RedirectResponse
from pydantic import BaseModel, ConfigDict, Field, model_validator

from .kinematics.rotations import (
    PoseError,
    check_pose,
    matrix_to_quat,
    matrix_to_zyz,
    pose_from_position,
)
from .robot import Robot
from .service import ControlService

log = logging.getLogger("hydroarm.api")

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
        if n > MAX_BATCH:
            raise ValueError(f"at most {MAX_BATCH} poses per call")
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
    elbow: Finite | None = Field(None, description="hrm7: hold this elbow height z4 (m); "
                                                   "null: least joint motion")
    joints: list[Finite] | None = Field(None, description="rad")

    @model_validator(mode="after")
    def _one_form(self) -> TargetBody:
        if (self.pose is None) == (self.joints is None):
            raise ValueError("give either 'pose' or 'joints'")
        if self.joints is not None and self.elbow is not None:
            raise ValueError("'elbow' goes with 'pose', not with 'joints'")
        return self


class EstopBody(Strict):
    reason: str = Field("operator", max_length=200)


def pose_dict(T: np.ndarray) -> dict:
    """A pose in all three forms."""
    return {"position": T[:3, 3].tolist(), "quaternion": matrix_to_quat(T[:3, :3]).tolist(),
            "zyz": matrix_to_zyz(T[:3, :3]).tolist(), "matrix": T.tolist()}


def robot_dict(arm: Robot) -> dict:
    units, _ = _units(arm)
    actuators = []
    for i, name in enumerate(arm.actuator_names):
        actuators.append({
            "name": name, "kind": arm.actuator_kinds[i], "joint": arm.actuator_joints[i],
            "unit": units[i], "limits": arm.actuator_limits[i].tolist(),
            "max_speed": float(arm.actuator_max_speed[i]),
            "continuous": bool(arm.continuous[arm.actuator_joints[i]]) and
            arm.actuator_kinds[i] == "rotary",
        })
    out: dict[str, Any] = {
        "id": arm.id, "name": arm.name, "dof": arm.dof, "convention": arm.convention,
        "joint_names": list(arm.joint_names), "joint_limits": arm.joint_limits.tolist(),
        "continuous": arm.continuous.tolist(), "home": arm.home.tolist(),
        "max_velocity": arm.max_velocity.tolist(),
        "max_acceleration": arm.max_acceleration.tolist(), "max_jerk": arm.max_jerk.tolist(),
        "dh": arm.dh.tolist(), "tool": arm.tool.tolist(), "actuators": actuators,
        "redundant": arm.redundant,
    }
    if arm.redundant:
        out["elbow_bounds"] = list(arm.elbow_bounds())
    return out


def _units(arm: Robot) -> tuple[list[str], list[str]]:
    pos = ["rad" if k == "rotary" else "m" for k in arm.actuator_kinds]
    return pos, [u + "/s" for u in pos]


def _finite_joints(arm: Robot, joints: list[float]) -> np.ndarray:
    q = np.asarray(joints, dtype=float)
    if q.shape != (arm.dof,):
        raise PoseError(f"{arm.id} has {arm.dof} joints, got {q.size}")
    return q


def create_app(service: ControlService, console: Any = None) -> FastAPI:
    """The FastAPI app over one running service (and optionally the 3D console)."""
    arm = service.arm
    app = FastAPI(title="hydroarm", version="0.1.0",
                  description="REST API of the hydroarm teleoperation dashboard. Radians and "
                              "metres everywhere.")

    @app.exception_handler(PoseError)
    async def _pose_error(_: Request, exc: PoseError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    @app.exception_handler(ValueError)
    async def _value_error(_: Request, exc: ValueError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(exc)})

    @app.get("/healthz")
    def healthz() -> dict:
        last = service.last_setpoint()
        return {"status": "ok", "robot": arm.id, "controller_online": service.controller_online,
                "estop": service.estop_active, "seq": last[0] if last else 0}

    @app.get("/api/robot")
    def robot() -> dict:
        return robot_dict(arm)

    @app.post("/api/fk")
    def fk(body: JointsBody) -> dict:
        q = _finite_joints(arm, body.joints)
        out = {"pose": pose_dict(arm.fk(q)), "actuators": arm.actuators(q).tolist(),
               "within_limits": bool(arm.within_limits(q))}
        if arm.redundant:
            out["elbow"] = float(arm.elbow(q))
        return out

    @app.post("/api/ik")
    def ik(body: IkBody) -> dict:
        T = body.pose.to_matrix()
        seed = None if body.seed is None else _finite_joints(arm, body.seed)
        sols, branches = arm.ik_branches(T, body.elbow)
        if seed is not None and len(sols):
            order = np.argsort(arm.distance(sols, seed))
            sols, branches = sols[order], branches[order]
        solutions = []
        for q, b in zip(sols, branches, strict=True):
            s = {"joints": q.tolist(), "actuators": arm.actuators(q).tolist(), "branch": int(b)}
            if arm.redundant:
                s["elbow"] = float(arm.elbow(q))
            solutions.append(s)
        reason = None
        if not solutions:
            reason = "out of reach: no solution inside the joint and actuator limits"
            if arm.redundant and body.elbow is not None:
                reason += " at this elbow height"
        out: dict[str, Any] = {"reachable": bool(solutions), "solutions": solutions,
                               "reason": reason}
        if arm.redundant and body.elbow_range:
            out["elbow_range"] = [list(iv) for iv in arm.elbow_range(T)]
        return out

    @app.post("/api/ik/batch")
    def ik_batch(body: IkBatchBody) -> dict:
        Ts = body.to_matrices()
        sols, idx = arm.ik_batch(Ts, body.elbows)
        reachable = np.zeros(len(Ts), dtype=bool)
        reachable[idx] = True
        return {"count": len(Ts), "reachable": reachable.tolist(), "pose_index": idx.tolist(),
                "joints": sols.tolist(),
                "actuators": arm.actuators(sols).tolist() if len(sols) else []}

    @app.get("/api/state")
    def state() -> dict:
        return service.snapshot()

    @app.post("/api/target", responses={409: {"description": "target refused, with the reason"}})
    def target(body: TargetBody):
        if body.joints is not None:
            res = service.set_target_joints(_finite_joints(arm, body.joints))
        else:
            res = service.set_target_pose(body.pose.to_matrix(), body.elbow)
        if not res.accepted:
            return JSONResponse(status_code=409, content={"accepted": False,
                                                          "reason": res.reason})
        return {"accepted": True, "joints": res.joints.tolist(), "elbow": res.elbow,
                "reason": None}

    @app.post("/api/estop")
    def estop(body: EstopBody | None = None) -> dict:
        service.estop(body.reason if body else "operator", "rest")
        return {"estop": service.snapshot()["estop"]}

    @app.post("/api/estop/reset")
    def estop_reset() -> dict:
        released = service.reset_estop()
        return {"released": released, "estop": service.snapshot()["estop"]}

    if console is not None:
        console.mount(app)
    else:
        @app.get("/", include_in_schema=False)
        def index() -> RedirectResponse:
            return RedirectResponse("/docs")

    return app
