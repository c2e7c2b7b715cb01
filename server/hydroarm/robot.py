"""``Robot``: one arm's kinematics and actuation behind the public contract of DESIGN.md.

``load_robot("hrm7")`` (or ``"hydm6"``, or a model file path) gives an object with FK, the
Jacobian, closed-form IK for every branch inside the limits (single and batched), the elbow
parameter of the redundant arm, and the joint <-> actuator maps. Pure numpy, no I/O after load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .actuation import RpyWristCylinders
from .kinematics import dh as dhmod
from .kinematics import ik as iksolvers
from .kinematics.rotations import check_pose, check_pose_single
from .model import ModelError, RobotModel, read_model

#: Slack (rad) when testing a computed solution against the joint limits: a configuration
#: sampled exactly on a limit comes back within rounding of it.
LIMIT_SLACK = 1e-9
#: Slack (m) on cylinder strokes, for the same reason.
STROKE_SLACK = 1e-9
#: Two IK solutions closer than this (rad, max-abs) are the same solution.
SAME_SOLUTION = 1e-9


@dataclass(frozen=True)
class Choice:
    """The IK solution picked near a reference configuration, or why none was."""

    joints: np.ndarray | None
    branch: int | None
    reason: str | None

    @property
    def ok(self) -> bool:
        return self.joints is not None


class Robot:
    """An arm: kinematics, limits and actuators from a model file."""

    def __init__(self, model: RobotModel):
        self.model = model
        self.id = model.id
        self.name = model.name
        self.dh = model.dh
        self.convention = model.convention
        self.tool = model.tool
        self.joint_names = model.joint_names
        self.joint_limits = model.joint_limits
        self.home = model.home
        self.max_velocity = model.max_velocity
        self.max_acceleration = model.max_acceleration
        self.max_jerk = model.max_jerk
        self.continuous = model.continuous
        self.dof = model.dh.shape[0]
        self._tool_inv = np.linalg.inv(model.tool)
        self._actuators = model.actuators
        self.actuator_names = tuple(n for a in self._actuators for n in a.names)
        self.actuator_kinds = tuple(a.kind for a in self._actuators for _ in a.names)
        self.actuator_joints = tuple(j for a in self._actuators for j in a.joints)
        self.actuator_limits = np.vstack([np.reshape(a.limits, (-1, 2)) for a in self._actuators])
        self.actuator_max_speed = np.concatenate(
            [np.atleast_1d(a.max_speed) for a in self._actuators])
        self._wrists = tuple(a for a in self._actuators if isinstance(a, RpyWristCylinders))
        # Box limits, with continuous joints unbounded.
        self._lo = np.where(self.continuous, -np.inf, self.joint_limits[:, 0]) - LIMIT_SLACK
        self._hi = np.where(self.continuous, np.inf, self.joint_limits[:, 1]) + LIMIT_SLACK
        self._lo_list, self._hi_list = self._lo.tolist(), self._hi.tolist()
        self._tool_is_translation = bool(np.allclose(model.tool[:3, :3], np.eye(3), atol=0))
        self._tool_translation = tuple(model.tool[:3, 3].tolist())
        family = model.ik_family
        try:
            if family == "parallel_234":
                iksolvers.check_parallel_234(self.dh, self.convention)
            elif family == "elbow_height":
                iksolvers.check_elbow_height(self.dh, self.convention)
            else:
                raise ValueError(f"unknown ik family {family!r} "
                                 "(use 'parallel_234' or 'elbow_height')")
        except ValueError as exc:
            raise ModelError(f"{model.path}: {exc}") from exc
        self.ik_family = family
        self.redundant = family == "elbow_height"

    def __repr__(self) -> str:
        return f"Robot({self.id!r}, dof={self.dof}, convention={self.convention!r})"

    # -- forward kinematics --------------------------------------------------------------
    def _joints(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape[-1:] != (self.dof,):
            raise ValueError(f"{self.id} has {self.dof} joints, got an array of shape {q.shape}")
        if not np.all(np.isfinite(q)):
            raise ValueError("joint values contain NaN or infinity")
        return q

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Base-to-tool transform: (4, 4) for q (dof,), (N, 4, 4) for q (N, dof)."""
        return dhmod.fk(self.dh, self.convention, self.tool, self._joints(q))

    def frames(self, q: np.ndarray) -> np.ndarray:
        """Base-to-link frames 0..dof then the tool: (..., dof + 2, 4, 4), for drawing."""
        F = dhmod.frames(self.dh, self.convention, self._joints(q))
        return np.concatenate([F, (F[..., -1, :, :] @ self.tool)[..., None, :, :]], axis=-3)

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian at the tool point, rows (vx, vy, vz, wx, wy, wz): (..., 6, dof)."""
        return dhmod.jacobian(self.dh, self.convention, self.tool, self._joints(q))

    # -- limits -----------------------------------------------------------------------------
    def within_limits(self, q: np.ndarray) -> np.ndarray:
        """True where q is inside the joint limits and every actuator inside its stroke."""
        q = np.asarray(q, dtype=float)
        ok = np.all((q >= self._lo) & (q <= self._hi), axis=-1)
        for wrist in self._wrists:  # the only actuators whose strokes bind inside the box
            x = wrist.positions(q)
            ok &= np.all((x >= -STROKE_SLACK) & (x <= wrist.limits[:, 1] + STROKE_SLACK), -1)
        return ok

    # -- inverse kinematics ------------------------------------------------------------------
    def _flange_poses(self, T: np.ndarray) -> np.ndarray:
        """Validated base-to-flange poses (N, 4, 4): the tool taken off."""
        T = check_pose(T).reshape(-1, 4, 4)
        if self._tool_is_translation:
            T = T.copy()
            T[:, :3, 3] -= T[:, :3, :3] @ np.asarray(self._tool_translation)
            return T
        return T @ self._tool_inv

    def _flange_pose_single(self, T) -> list[list[float]]:
        rows = check_pose_single(T)
        if self._tool_is_translation:
            tx, ty, tz = self._tool_translation
            for r in rows[:3]:
                r[3] -= r[0] * tx + r[1] * ty + r[2] * tz
            return rows
        return (np.asarray(rows) @ self._tool_inv).tolist()

    def _solve_single(self, T07: list, z4: float | None) -> list:
        """[(q tuple, branch)] inside every limit, for one flange pose."""
        if self.redundant:
            sols = iksolvers.single_elbow_height(self.dh, self._lo_list, self._hi_list, T07, z4)
        else:
            sols = iksolvers.single_parallel_234(self.dh, self._lo_list, self._hi_list, T07)
        for w in self._wrists:
            sols = [s for s in sols
                    if w.strokes_ok(s[0][w.pitch_joint], s[0][w.yaw_joint], STROKE_SLACK)]
        return sols

    def _solve_batch(self, T07: np.ndarray, z4: np.ndarray | None):
        """(q (M, dof), pose index (M,), branch (M,)) inside every limit."""
        if self.redundant:
            q, pose, branch = iksolvers.batch_elbow_height(self.dh, self._lo, self._hi, T07, z4)
        else:
            q, pose, branch = iksolvers.batch_parallel_234(self.dh, self._lo, self._hi, T07)
        if self._wrists:
            ok = self.within_limits(q)
            q, pose, branch = q[ok], pose[ok], branch[ok]
        return q, pose, branch

    def _elbow_value(self, elbow) -> float | None:
        if elbow is None:
            return None
        z4 = float(elbow)
        if not math.isfinite(z4):
            raise ValueError("elbow must be a finite number (m)")
        return z4

    def ik_branches(self, T: np.ndarray, elbow: float | None = None):
        """Every solution for one pose and its branch id: ((k, dof), (k,)).

        For the redundant arm, ``elbow`` is the elbow height z4 (m); None takes the middle of
        the widest feasible z4 interval of the pose. Malformed poses raise ``PoseError``.
        """
        T07 = self._flange_pose_single(T)
        z4 = self._elbow_value(elbow)
        if self.redundant and z4 is None:
            z4 = float(self._default_elbows(np.asarray(T07)[None])[0])
            if not math.isfinite(z4):
                return np.empty((0, self.dof)), np.empty(0, dtype=int)
        sols = self._solve_single(T07, z4)
        if not sols:
            return np.empty((0, self.dof)), np.empty(0, dtype=int)
        return np.array([s[0] for s in sols]), np.array([s[1] for s in sols])

    def ik(self, T: np.ndarray, elbow: float | None = None) -> np.ndarray:
        """Every solution inside the joint and actuator limits for one pose: (k, dof).

        k = 0 when the pose is out of reach. For the redundant arm ``elbow`` is the elbow
        height z4 (m); None takes the middle of the widest feasible z4 interval.
        """
        return self.ik_branches(T, elbow)[0]

    def ik_batch(self, Ts: np.ndarray, elbow: np.ndarray | float | None = None):
        """Vectorised IK for poses (N, 4, 4) and elbows (N,) or one elbow for all.

        Returns (solutions (M, dof), pose_index (M,)), solutions grouped by pose in order.
        """
        T07 = self._flange_poses(Ts)
        N = T07.shape[0]
        z4 = None
        if self.redundant:
            if elbow is None:
                z4 = self._default_elbows(T07)
            else:
                z4 = np.broadcast_to(np.asarray(elbow, dtype=float), (N,))
                if not np.all(np.isfinite(z4)):
                    raise ValueError("elbow contains NaN or infinity")
        q, pose, _ = self._solve_batch(T07, z4)
        order = np.argsort(pose, kind="stable")
        return q[order], pose[order]

    def _default_elbows(self, T07: np.ndarray, samples: int = 121) -> np.ndarray:
        """Per pose (N, 4, 4): the middle of the widest run of feasible sampled z4 (NaN if none)."""
        N = T07.shape[0]
        z_lo, z_hi = self.elbow_bounds()
        a4 = self.dh[3, 0]
        lo = np.maximum(z_lo, T07[:, 2, 3] - a4)
        hi = np.minimum(z_hi, T07[:, 2, 3] + a4)
        z = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, samples)  # (N, S)
        _, pose, _ = self._solve_batch(np.repeat(T07, samples, axis=0), z.reshape(-1))
        hits = np.bincount(pose, minlength=N * samples).reshape(N, samples)
        ok = (hits > 0) & (hi >= lo)[:, None]
        out = np.full(N, np.nan)
        for i in np.flatnonzero(ok.any(axis=1)):
            edges = np.flatnonzero(np.diff(np.concatenate([[0], ok[i].astype(int), [0]])))
            starts, stops = edges[::2], edges[1::2] - 1
            k = int(np.argmax(stops - starts))
            out[i] = 0.5 * (z[i, starts[k]] + z[i, stops[k]])
        return out

    # -- choosing a solution -----------------------------------------------------------------
    def distance(self, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
        """Max-abs joint distance (rad), the short way round on continuous joints."""
        d = np.asarray(q_a) - np.asarray(q_b)
        d = np.where(self.continuous, (d + np.pi) % (2 * np.pi) - np.pi, d)
        return np.max(np.abs(d), axis=-1)

    def branch(self, q: np.ndarray) -> int:
        """The IK branch id of configuration q: that of its own pose's solution equal to it."""
        q = self._joints(q)
        sols, branches = self.ik_branches(self.fk(q), self.elbow(q) if self.redundant else None)
        if len(sols) == 0:
            raise ValueError("configuration is outside the limits: it has no branch")
        return int(branches[int(np.argmin(self.distance(sols, q)))])

    def solve_near(self, T: np.ndarray, q_ref: np.ndarray, elbow: float | None = None,
                   merge_tolerance: float = 0.05) -> Choice:
        """The solution for T nearest to q_ref that needs no branch change.

        The nearest solution is taken if it is on q_ref's branch or within ``merge_tolerance``
        (rad) of q_ref (where two branches meet, crossing is continuous); otherwise the nearest
        on q_ref's branch; if there is none the target is refused: a target never flips the
        elbow or the wrist silently. Continuous joints are unwrapped next to q_ref.

        For the redundant arm, ``elbow`` holds the elbow height z4; None lets it float: the z4
        whose solution is nearest to q_ref (least joint motion) is searched around q_ref's.
        """
        q_ref = self._joints(q_ref)
        if self.redundant and elbow is None:
            return self._solve_near_floating(T, q_ref, merge_tolerance)
        sols, branches = self.ik_branches(T, elbow)
        return self._pick(sols, branches, q_ref, self.branch(q_ref), merge_tolerance)

    def _pick(self, sols, branches, q_ref, ref_branch, merge_tolerance) -> Choice:
        if len(sols) == 0:
            where = " at this elbow height" if self.redundant else ""
            return Choice(None, None, "out of reach: no solution inside the joint and "
                                      f"actuator limits{where}")
        dist = self.distance(sols, q_ref)
        i = int(np.argmin(dist))
        if branches[i] != ref_branch and dist[i] > merge_tolerance:
            same = branches == ref_branch
            if not np.any(same):
                return Choice(None, None, "needs a branch change (the arm would flip "
                                          "configuration): refused")
            i = int(np.argmin(np.where(same, dist, np.inf)))
        q = sols[i]
        wrapped = q_ref + (q - q_ref + np.pi) % (2 * np.pi) - np.pi
        return Choice(np.where(self.continuous, wrapped, q), int(branches[i]), None)

    def _solve_near_floating(self, T, q_ref, merge_tolerance) -> Choice:
        T07 = np.asarray(self._flange_pose_single(T))
        ref_branch = self.branch(q_ref)
        z_ref = float(self.elbow(q_ref))
        z_lo, z_hi = self.elbow_bounds()
        a4 = self.dh[3, 0]
        z_lo, z_hi = max(z_lo, T07[2, 3] - a4), min(z_hi, T07[2, 3] + a4)
        if z_lo > z_hi:
            return self._pick(np.empty((0, self.dof)), np.empty(0), q_ref, ref_branch, 0)
        best: Choice | None = None
        # Near q_ref's elbow first, then the whole interval; each coarse hit refined once.
        for half_width, n in ((0.05, 41), (z_hi - z_lo, 241)):
            z = np.unique(np.clip(np.append(z_ref + np.linspace(-half_width, half_width, n),
                                            z_ref), z_lo, z_hi))
            choice, z_best = self._pick_over_elbows(T07, z, q_ref, ref_branch, merge_tolerance)
            if choice.ok:
                step = 2.0 * half_width / (n - 1)
                z = np.clip(z_best + np.linspace(-step, step, 21), z_lo, z_hi)
                best = self._pick_over_elbows(T07, z, q_ref, ref_branch, merge_tolerance)[0]
                break
        return best if best is not None else choice

    def _pick_over_elbows(self, T07, z, q_ref, ref_branch, merge_tolerance):
        q, _, branch = self._solve_batch(np.broadcast_to(T07, (len(z), 4, 4)), z)
        choice = self._pick(q, branch, q_ref, ref_branch, merge_tolerance)
        if not choice.ok:
            return choice, None
        return choice, float(self.elbow(choice.joints))

    # -- redundancy: the elbow height of the 7-DOF arm -------------------------------------
    def elbow(self, q: np.ndarray) -> np.ndarray | float:
        """Elbow height z4 (m) of configuration(s): the z of DH frame 3's origin."""
        if not self.redundant:
            raise ValueError(f"{self.id} is not redundant: it has no elbow parameter")
        q = self._joints(q)
        z4 = iksolvers.elbow_of_theta2(self.dh, q[..., 1] + self.dh[1, 3])
        return float(z4) if z4.ndim == 0 else z4

    def elbow_range(self, T: np.ndarray, samples: int = 721,
                    include: tuple[float, ...] = ()) -> list[tuple[float, float]]:
        """Feasible elbow-height intervals [(lo, hi), ...] for a pose (m), limits included.

        Eq. (24) (the sphere around the wrist centre and the reach of q2) gives the outer
        interval; inside it every joint limit and the wrist strokes cut it further. Found by
        sampling (``samples`` points, plus the elbow heights in ``include``, e.g. the current
        one, so an interval narrower than the spacing around it is not missed), then each end
        refined by bisection to 1e-10 m.
        """
        if not self.redundant:
            raise ValueError(f"{self.id} is not redundant: it has no elbow parameter")
        return self._elbow_intervals(np.asarray(self._flange_pose_single(T)), samples, include)

    def elbow_bounds(self) -> tuple[float, float]:
        """The z4 reach of q2 over its limits (Eq. 24, first terms)."""
        th = np.linspace(*self.joint_limits[1], 721) + self.dh[1, 3]
        z = iksolvers.elbow_of_theta2(self.dh, th)
        return float(z.min()), float(z.max())

    def _elbow_intervals(self, T07: np.ndarray, samples: int = 721,
                         include: tuple[float, ...] = ()) -> list[tuple[float, float]]:
        a4 = self.dh[3, 0]
        z5 = T07[2, 3]
        zmin, zmax = self.elbow_bounds()
        lo, hi = max(zmin, z5 - a4), min(zmax, z5 + a4)
        if lo > hi:
            return []
        z = np.unique(np.concatenate([np.linspace(lo, hi, samples),
                                      np.clip(np.asarray(include, dtype=float), lo, hi)]))

        def feasible(zs: np.ndarray) -> np.ndarray:
            Ts = np.broadcast_to(T07, (len(zs), 4, 4))
            return np.bincount(self._solve_batch(Ts, zs)[1], minlength=len(zs)) > 0

        ok = feasible(z)
        if not np.any(ok):
            return []
        edges = np.flatnonzero(np.diff(ok.astype(int)))
        # Bisect every edge at once: a = feasible side, b = infeasible side.
        a = np.where(ok[edges], z[edges], z[edges + 1])
        b = np.where(ok[edges], z[edges + 1], z[edges])
        for _ in range(40):
            if len(a) == 0 or np.max(np.abs(a - b)) < 1e-10:
                break
            mid = 0.5 * (a + b)
            fm = feasible(mid)
            a, b = np.where(fm, mid, a), np.where(fm, b, mid)
        bounds = dict(zip(edges.tolist(), a.tolist(), strict=True))
        out, start = [], (z[0] if ok[0] else None)
        for i in range(len(z) - 1):
            if ok[i] != ok[i + 1]:
                if ok[i]:
                    out.append((float(start), float(bounds[i])))
                else:
                    start = bounds[i]
        if ok[-1]:
            out.append((float(start), float(z[-1])))
        return out

    # -- actuators ------------------------------------------------------------------------
    def actuators(self, q: np.ndarray) -> np.ndarray:
        """Actuator positions (..., n_act): strokes (m) from retracted, rotary angles (rad)."""
        q = self._joints(q)
        return np.concatenate([a.positions(q) for a in self._actuators], axis=-1)

    def joints_from_actuators(self, x: np.ndarray) -> np.ndarray:
        """Joint angles from actuator positions (..., n_act); NaN where a stroke is impossible."""
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (len(self.actuator_names),):
            raise ValueError(f"{self.id} has {len(self.actuator_names)} actuators, "
                             f"got shape {x.shape}")
        q = np.empty((*x.shape[:-1], self.dof))
        col = 0
        for a in self._actuators:
            k = len(a.names)
            vals = a.joint_values(x[..., col:col + k] if k > 1 else x[..., col])
            q[..., list(a.joints)] = vals if k > 1 else vals[..., None]
            col += k
        return q

    def actuator_jacobian(self, q: np.ndarray) -> np.ndarray:
        """d(actuator positions)/dq: (..., n_act, dof), the lever arms (m/rad) and ratios."""
        q = self._joints(q)
        J = np.zeros((*q.shape[:-1], len(self.actuator_names), self.dof))
        row = 0
        for a in self._actuators:
            k = len(a.names)
            J[..., row:row + k, list(a.joints)] = a.jacobian(q)
            row += k
        return J

    def wrist(self) -> RpyWristCylinders | None:
        """The RPY wrist mechanism, if this arm has one."""
        return self._wrists[0] if self._wrists else None


def load_robot(name_or_path: str | Path) -> Robot:
    """Load a built-in arm (``"hrm7"``, ``"hydm6"``) or a model file."""
    return Robot(read_model(name_or_path))
