"""``Robot``: one arm's kinematics and actuation behind the public contract of DESIGN.md.

``load_robot("hrm7")`` (or ``"hydm6"``, or a model file path) gives an object with FK, the
Jacobian, closed-form IK for every branch inside the limits (single and batched), the elbow
parameter of the redundant arm, and the joint <-> actuator maps. Pure numpy, no I/O after load.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from . import selection
from .actuation import RpyWristCylinders
from .kinematics import dh as dhmod
from .kinematics import ik as iksolvers
from .kinematics.rotations import check_pose, check_pose_single
from .model import ModelError, RobotModel, read_model
from .selection import Choice

__all__ = ["Choice", "Robot", "load_robot"]

#: Slack (rad) when testing a computed solution against the joint limits: a configuration
#: sampled exactly on a limit comes back within rounding of it.
LIMIT_SLACK = 1e-9
#: Slack (m) on cylinder strokes, for the same reason.
STROKE_SLACK = 1e-9
#: ``ik_batch`` solves this many poses at a time (bounded working memory for any N).
IK_BATCH_CHUNK = 4096
#: Two IK solutions closer than this (rad, max-abs) are the same solution.
SAME_SOLUTION = 1e-9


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
        self._continuous_list = [bool(c) for c in self.continuous]
        self._stroke_slack = STROKE_SLACK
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
        self._default_elbow_limits = self._build_elbow_limits(None) if self.redundant else None
        self._bounded_elbow_limits: dict = {}  # actuator_bounds (as bytes) -> ElbowLimits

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

    def random_configurations(self, n: int, rng: np.random.Generator | int = 0) -> np.ndarray:
        """(n, dof) configurations drawn uniformly inside the joint box (continuous joints:
        their declared turn) and every actuator stroke, by rejection; ``rng`` a generator or a
        seed. For tests, benchmarks and scripts that want valid configurations to try."""
        rng = np.random.default_rng(rng)
        lo, hi = self.joint_limits.T
        out = np.empty((0, self.dof))
        while len(out) < n:
            q = rng.uniform(lo, hi, (2 * max(n, 1), self.dof))
            out = np.vstack([out, q[self.within_limits(q)]])
        return out[:n]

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
            z4 = float(selection.default_elbows(self, np.asarray(T07)[None])[0])
            if not math.isfinite(z4):
                return np.empty((0, self.dof)), np.empty(0, dtype=int)
            sols = self._solve_single(T07, z4)
            if not sols:  # the coarse middle missed: take the exact intervals' (see ik_batch)
                sols = self._solve_single(T07, selection.exact_default_elbow(self, T07))
        else:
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

    def ik_batch(self, Ts: np.ndarray, elbow: np.ndarray | float | None = None,
                 chunk: int = IK_BATCH_CHUNK):
        """Vectorised IK for poses (N, 4, 4) and elbows (N,) or one elbow for all.

        Returns (solutions (M, dof), pose_index (M,)), solutions grouped by pose in order.
        Solved ``chunk`` poses at a time, so the working memory does not grow with N.
        """
        Ts = np.asarray(Ts, dtype=float)
        if Ts.ndim == 3 and len(Ts) > chunk:
            z_all = None if elbow is None else np.broadcast_to(
                np.asarray(elbow, dtype=float), (len(Ts),))
            parts = [self._ik_batch(Ts[i:i + chunk], None if z_all is None
                                    else z_all[i:i + chunk]) for i in range(0, len(Ts), chunk)]
            starts = range(0, len(Ts), chunk)
            return (np.concatenate([q for q, _ in parts]),
                    np.concatenate([p + i for (_, p), i in zip(parts, starts, strict=True)]))
        return self._ik_batch(Ts, elbow)

    def _ik_batch(self, Ts: np.ndarray, elbow):
        T07 = self._flange_poses(Ts)
        N = T07.shape[0]
        z4 = None
        if self.redundant:
            if elbow is None:
                z4 = selection.default_elbows(self, T07)
            else:
                z4 = np.broadcast_to(np.asarray(elbow, dtype=float), (N,))
                if not np.all(np.isfinite(z4)):
                    raise ValueError("elbow contains NaN or infinity")
        q, pose, _ = self._solve_batch(T07, z4)
        if self.redundant and elbow is None:
            # A coarse default middle that has no solution (a dip the coarse samples missed):
            # the exact intervals' middle instead.
            missed = np.setdiff1d(np.flatnonzero(np.isfinite(z4)), pose)
            if len(missed):
                z_fix = np.array([selection.exact_default_elbow(self, T07[i]) for i in missed])
                q2, p2, _ = self._solve_batch(T07[missed], z_fix)
                q, pose = np.concatenate([q, q2]), np.concatenate([pose, missed[p2]])
        order = np.argsort(pose, kind="stable")
        return q[order], pose[order]

    # -- choosing a solution -----------------------------------------------------------------
    def distance(self, q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
        """Max-abs joint distance (rad), the short way round on continuous joints."""
        d = np.asarray(q_a) - np.asarray(q_b)
        d = np.where(self.continuous, (d + np.pi) % (2 * np.pi) - np.pi, d)
        return np.max(np.abs(d), axis=-1)

    def branch(self, q: np.ndarray) -> int:
        """The IK branch id of configuration q: that of its own pose's solution equal to it."""
        return selection.branch_of(self, q)

    def solve_near(self, T: np.ndarray, q_ref: np.ndarray, elbow: float | None = None,
                   merge_tolerance: float = selection.MERGE_TOLERANCE,
                   ref_branch: int | None = None) -> Choice:
        """The solution for T nearest to q_ref that needs no branch change.

        The nearest solution is taken if it is on q_ref's branch or within ``merge_tolerance``
        (rad) of q_ref (where two branches meet, crossing is continuous); otherwise the nearest
        on q_ref's branch; if there is none the target is refused: a target never flips the
        elbow or the wrist silently. Continuous joints are unwrapped next to q_ref.

        For the redundant arm, ``elbow`` holds the elbow height z4; None lets it float: the
        feasible z4 whose solution is nearest to q_ref (least joint motion) over the pose's
        whole self-motion. The policy lives in ``hydroarm.selection``. ``ref_branch``: q_ref's
        branch when the caller knows it (the last ``Choice.branch`` of a path it follows).
        """
        return selection.solve_near(self, T, q_ref, elbow, merge_tolerance, ref_branch)

    # -- redundancy: the elbow height of the 7-DOF arm -------------------------------------
    def elbow(self, q: np.ndarray) -> np.ndarray | float:
        """Elbow height z4 (m) of configuration(s): the z of DH frame 3's origin."""
        if not self.redundant:
            raise ValueError(f"{self.id} is not redundant: it has no elbow parameter")
        q = self._joints(q)
        z4 = iksolvers.elbow_of_theta2(self.dh, q[..., 1] + self.dh[1, 3])
        return float(z4) if z4.ndim == 0 else z4

    def elbow_range(self, T: np.ndarray,
                    actuator_bounds: tuple[np.ndarray, np.ndarray] | None = None, *,
                    branches: bool = False, include: tuple[float, ...] = (),
                    samples: int | None = None) -> list[tuple]:
        """Feasible elbow-height intervals of a pose (m), every limit included.

        Returns the union ``[(lo, hi), ...]``, sorted and disjoint; with ``branches=True``
        the intervals of each IK branch ``[(lo, hi, branch), ...]`` (sorted by lo), which is
        what a move of z4 with the tool held can use: the solution is continuous along one
        branch's interval, and branches meet only at the interval ends where z4 is extremal.

        ``actuator_bounds=(lo, hi)``: per-actuator position bounds (n_act,) to use instead of
        the strokes (e.g. the tighter ones the motion generator keeps); a z4 is then feasible
        where some solution has ``lo <= actuators(q) <= hi`` and q inside the joint box.

        The ends are computed, not sampled: Eq. (24)'s outer interval is tightened to the
        folds of the self-motion (circle intersections, closed form), and every joint limit
        and stroke limit is a margin along the self-motion whose zeros are found to 1e-12
        (``kinematics.ik.elbow_intervals``). That holds every z4 whose solutions are isolated;
        closer than ~1e-6 rad to the stretched elbow (q4 = 0) the feasible z4 near the fold
        are a few ulps wide, which no double-precision sampling resolves. ``include``: elbow
        heights decided by the IK itself (e.g. the current one): each one where ``ik`` finds a
        solution inside the limits is in the result, as a point if nothing wider holds it.
        ``samples`` is ignored (kept for callers of the sampled version).
        """
        if not self.redundant:
            raise ValueError(f"{self.id} is not redundant: it has no elbow parameter")
        T07 = self._flange_pose_single(T)
        lim = self._elbow_limits(actuator_bounds)
        include = tuple(self._elbow_value(z) for z in include)
        grid = iksolvers.elbow_grid(self.dh, T07, lim, iksolvers.ELBOW_PATTERN, include)
        if grid is None:
            return []
        intervals = iksolvers.elbow_intervals(self.dh, grid, lim)
        for z in include:  # decided by the IK itself: reported wherever it finds a solution
            for q, branch in self._solve_single(T07, z):
                if iksolvers.within_elbow_limits(self.dh, q, lim) and not any(
                        lo <= z <= hi and b == branch for lo, hi, b in intervals):
                    intervals.append((z, z, branch))
        intervals.sort()
        return intervals if branches else iksolvers.merge_intervals(intervals)

    def elbow_bounds(self) -> tuple[float, float]:
        """The z4 reach of q2 over its limits (Eq. 24, first terms), in closed form."""
        _, d1, r2, beta, _, _, off2 = iksolvers.elbow_geometry(self.dh)
        p0, p1 = self.joint_limits[1] + off2 + beta
        z = [d1 + r2 * math.cos(p0), d1 + r2 * math.cos(p1)]
        for extremum in (0.0, math.pi):  # z4 = d1 +- r2 where phi passes 0 or pi
            if p0 + (extremum - p0) % (2 * math.pi) <= p1:
                z.append(d1 + r2 * math.cos(extremum))
        return float(min(z)), float(max(z))

    def _elbow_limits(self, actuator_bounds=None) -> iksolvers.ElbowLimits:
        """The limits for ``actuator_bounds`` (None: the strokes), built once per bounds."""
        if actuator_bounds is None:
            return self._default_elbow_limits
        key = tuple(np.asarray(b, dtype=float).tobytes() for b in actuator_bounds)
        lim = self._bounded_elbow_limits.get(key)
        if lim is None:
            lim = self._build_elbow_limits(actuator_bounds)
            if len(self._bounded_elbow_limits) >= 8:  # callers use one or two bounds
                self._bounded_elbow_limits.clear()
            self._bounded_elbow_limits[key] = lim
        return lim

    def _build_elbow_limits(self, actuator_bounds) -> iksolvers.ElbowLimits:
        """The limits along the self-motion as margins (``kinematics.ik.ElbowLimits``).

        The joint box with the IK's slack; a single-joint actuator's bounds (monotone in its
        joint) as a tighter box; a wrist's pitch stroke, monotone in pitch over the pitch
        range (its singularity G11 = 0 lies outside, Eq. 14; checked here), as a pitch
        interval too; the yaw stroke, which depends on pitch and yaw, as a margin. Without
        ``actuator_bounds`` the strokes are those ``within_limits`` checks (the wrists').
        """
        lo, hi = self._lo.copy(), self._hi.copy()
        if actuator_bounds is not None:
            a_lo, a_hi = (np.asarray(b, dtype=float).reshape(-1) for b in actuator_bounds)
            n = len(self.actuator_names)
            if a_lo.shape != (n,) or a_hi.shape != (n,):
                raise ValueError(f"actuator_bounds must be two arrays of {n} bounds")
        wrists, col = [], 0
        for act in self._actuators:
            k = len(act.names)
            if isinstance(act, RpyWristCylinders):
                stroke = np.asarray(act.limits, dtype=float)
                b_lo, b_hi = stroke[:, 0] - STROKE_SLACK, stroke[:, 1] + STROKE_SLACK
                if actuator_bounds is not None:
                    b_lo = np.maximum(b_lo, a_lo[col:col + k])
                    b_hi = np.minimum(b_hi, a_hi[col:col + k])
                j = act.pitch_joint
                th = np.linspace(*self.joint_limits[j], 65)
                pitch_monotone = bool(np.all(np.diff(act.pitch_length(th)) > 0)
                                      or np.all(np.diff(act.pitch_length(th)) < 0))
                if pitch_monotone:
                    lo[j], hi[j] = self._joint_interval(
                        j, lo[j], hi[j], lambda t, w=act: w.pitch_length(t) - w.l0p,
                        act.pitch_from_stroke, b_lo[0], b_hi[0])
                wrists.append((act, b_lo, b_hi, not pitch_monotone))
            elif actuator_bounds is not None and k == 1:
                j = act.joints[0]

                def x_of_q(qj, act=act, j=j):
                    q = np.zeros((len(qj), self.dof))
                    q[:, j] = qj
                    return act.positions(q)[:, 0]
                lo[j], hi[j] = self._joint_interval(j, lo[j], hi[j], x_of_q, act.joint_values,
                                                    a_lo[col], a_hi[col])
            elif actuator_bounds is not None:
                raise ValueError(f"actuator {act.names} of kind {act.kind!r}: no bounds rule")
            col += k
        extra = {}
        if wrists:
            margins, margins_single, n_extra = _stroke_margins(wrists)
            extra = dict(extra=margins, extra_single=margins_single, n_extra=n_extra)
        return iksolvers.elbow_limits(self.dh, lo, hi, **extra)

    def _joint_interval(self, j: int, q_lo: float, q_hi: float, x_of_q, q_of_x, x_lo: float,
                        x_hi: float) -> tuple[float, float]:
        """[q_lo, q_hi] narrowed to where x_lo <= x(q_j) <= x_hi, x monotone in q_j."""
        x = np.array([x_lo, x_hi], dtype=float)
        if self.continuous[j]:
            if not np.all(np.isfinite(x)):
                return q_lo, q_hi
        else:
            x_box = x_of_q(np.asarray(self.joint_limits[j], dtype=float))
            x = np.clip(x, x_box.min(), x_box.max())
        ends = np.asarray(q_of_x(x), dtype=float)
        return max(q_lo, float(ends.min())), min(q_hi, float(ends.max()))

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


def _squared_lengths(w: RpyWristCylinders):
    """|AB|^2 and |CD|^2 of a wrist as ``k0 + k1 sin th + k2 cos th`` and
    ``m0 + m1 sin ps cos th + m2 cos ps`` (Eqs. 7, 8 expanded; Eqs. 9, 10 are the same)."""
    k = (w.b ** 2 + w.x_A ** 2 + w.y_A ** 2 + (w.z_B - w.z_A) ** 2, -2.0 * w.b * w.x_A,
         2.0 * w.b * w.y_A)
    m = (w.d ** 2 + w.x_C ** 2 + w.z_C ** 2, -2.0 * w.d * w.x_C, -2.0 * w.d * w.z_C)
    return k, m


def _stroke_margins(wrists):
    """Stroke margins of the wrists [(wrist, lo (2,), hi (2,), with_pitch), ...], vectorised
    and for one configuration in plain floats: ``half width - |L^2 - centre|`` over the squared
    cylinder lengths [(l0 + lo)^2, (l0 + hi)^2], zero where a stroke is at a bound (cheaper than
    the strokes, same zeros). The yaw stroke always; the pitch stroke when it is not already a
    pitch interval. Returns (margins, margins_single, count)."""
    terms = []
    for w, lo, hi, with_pitch in wrists:
        k, m = _squared_lengths(w)
        Lp = ((w.l0p + lo[0]) ** 2, (w.l0p + hi[0]) ** 2)
        Ly = ((w.l0y + lo[1]) ** 2, (w.l0y + hi[1]) ** 2)
        terms.append((w.pitch_joint, w.yaw_joint, with_pitch, *k, *m,
                      float(0.5 * (Lp[0] + Lp[1])), float(0.5 * (Lp[1] - Lp[0])),
                      float(0.5 * (Ly[0] + Ly[1])), float(0.5 * (Ly[1] - Ly[0]))))

    def margins(q: np.ndarray) -> np.ndarray:
        out = []
        for jp, jy, with_pitch, k0, k1, k2, m0, m1, m2, cp, hp, cy, hy in terms:
            th, ps = q[..., jp], q[..., jy]
            ct = np.cos(th)
            if with_pitch:
                out.append(hp - np.abs(k0 + k1 * np.sin(th) + k2 * ct - cp))
            out.append(hy - np.abs(m0 + m1 * np.sin(ps) * ct + m2 * np.cos(ps) - cy))
        return np.stack(out, axis=-1)

    def margins_single(q) -> list[float]:
        out = []
        for jp, jy, with_pitch, k0, k1, k2, m0, m1, m2, cp, hp, cy, hy in terms:
            th, ps = q[jp], q[jy]
            ct = math.cos(th)
            if with_pitch:
                out.append(hp - abs(k0 + k1 * math.sin(th) + k2 * ct - cp))
            out.append(hy - abs(m0 + m1 * math.sin(ps) * ct + m2 * math.cos(ps) - cy))
        return out
    return margins, margins_single, sum(2 if t[2] else 1 for t in terms)


def load_robot(name_or_path: str | Path) -> Robot:
    """Load a built-in arm (``"hrm7"``, ``"hydm6"``) or a model file."""
    return Robot(read_model(name_or_path))
