"""Online motion generation toward the latest joint target, in actuator space.

Why actuator space: a hydraulic arm's hard limits are its cylinders' strokes and speeds. In
stroke space those limits form a box (the hrm7 wrist's pitch-dependent yaw limit included),
so a jerk-limited move between two feasible points never leaves the feasible set, which a
straight line in joint space would (the yaw envelope is not convex). Joint limits are mapped
into the same box; joint speed, acceleration and jerk limits become actuator limits through the
lever arm at the current configuration, updated every tick. ruckig does the jerk-limited
online trajectory generation.

No I/O and no threads here: ``MotionGenerator.step()`` advances one fixed tick and returns the
setpoint. The service calls it from its own loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
)

from ..actuation import LinkageCylinder, RotaryActuator, RpyWristCylinders
from ..robot import Robot

TRACK, HOLD, ESTOP = "track", "hold", "estop"
VELOCITY_HEADROOM = 0.97
#: Below this ``speed_scale`` tracking brakes to a stop (velocity interface, target speed 0)
#: instead of planning at a vanishing speed limit, whose duration overflows ruckig's range
#: (``ErrorTrajectoryDuration`` once the arm moves faster than the limit); it resumes toward
#: the target when the scale is back above it. (The same braking takes over for a tick in
#: which ruckig fails at a scaled limit.) Small: above it the arm creeps on toward a target
#: that is close to a margin, it does not stall short of it.
STOP_SCALE = 1e-3
#: How close (m or rad) a finished ruckig profile may end from its target and still be
#: snapped onto it: synchronised profiles of tiny moves on several axes end up to ~1e-9 off
#: (measured: 1.07e-9 rad, two axes 2.2e-9 from home) and ruckig then stays there, Finished.
ARRIVAL_SNAP = 1e-8


@dataclass(frozen=True)
class Setpoint:
    """One tick's command: joints (rad, rad/s) and actuators (m or rad, per second)."""

    mode: str
    joints: np.ndarray
    joint_velocity: np.ndarray
    actuators: np.ndarray
    actuator_velocity: np.ndarray
    at_target: bool
    clamped: bool  # the last-resort position clamp fired on this tick


@dataclass(frozen=True)
class Margins:
    """How far inside the hard limits the generator keeps its targets."""

    joint: float = math.radians(1.0)  # rad
    stroke: float = 0.002  # m
    rotary: float = math.radians(0.5)  # rad at the joint


def actuator_bounds(arm: Robot, margins: Margins) -> tuple[np.ndarray, np.ndarray]:
    """Per-actuator position bounds: the strokes and the joint box, both shrunk by margins.

    Continuous rotary joints are unbounded (+-inf).
    """
    lo = np.empty(len(arm.actuator_names))
    hi = np.empty(len(arm.actuator_names))
    row = 0
    for act in arm.model.actuators:
        if isinstance(act, RpyWristCylinders):
            # Pitch cylinder: the stroke and the pitch box (monotonic in pitch). Yaw cylinder:
            # the stroke only (the yaw box is the envelope of what the strokes allow).
            j = act.pitch_joint
            box = act.pitch_length(arm.joint_limits[j] + [margins.joint, -margins.joint]) - act.l0p
            lo[row] = max(margins.stroke, box.min())
            hi[row] = min(act.stroke_pitch - margins.stroke, box.max())
            lo[row + 1], hi[row + 1] = margins.stroke, act.stroke_yaw - margins.stroke
            row += 2
            continue
        j = act.joint
        if isinstance(act, RotaryActuator) and act.continuous:
            lo[row], hi[row] = -np.inf, np.inf
        else:
            m = margins.rotary if isinstance(act, RotaryActuator) else margins.joint
            q_ends = arm.joint_limits[j] + [m, -m]
            ends = (act.ratio * q_ends if isinstance(act, RotaryActuator)
                    else act.length(q_ends) - act.retracted_length)
            lo[row], hi[row] = ends.min(), ends.max()
            if isinstance(act, LinkageCylinder):
                lo[row] = max(lo[row], margins.stroke)
                hi[row] = min(hi[row], act.stroke - margins.stroke)
        row += 1
    return lo, hi


class MotionGenerator:
    """Jerk-limited tracking of the latest target at a fixed rate, never outside the limits."""

    def __init__(self, arm: Robot, rate_hz: float, q0: np.ndarray,
                 margins: Margins = Margins()):
        if not 1.0 <= rate_hz <= 10_000.0:
            raise ValueError(f"rate must be within 1..10000 Hz, got {rate_hz}")
        self.arm = arm
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / rate_hz
        self.margins = margins
        self.n = len(arm.actuator_names)
        self.lo, self.hi = actuator_bounds(arm, margins)
        self._otg = Ruckig(self.n, self.dt)
        self._inp = InputParameter(self.n)
        self._out = OutputParameter(self.n)
        self._wrist_rows = self._wrist_yaw_rows()
        joints = list(arm.actuator_joints)
        brake = float(np.max(arm.max_velocity[joints] / arm.max_acceleration[joints]
                             + arm.max_acceleration[joints] / arm.max_jerk[joints]))
        self._horizon = np.array([2 * self.dt + 0.005, 0.25 * brake, 0.5 * brake, brake])
        self._J_ahead: np.ndarray | None = None
        self._ticks_since_ahead = 0
        #: Factor in [0, 1] on every actuator's speed limit, set before each tick by whoever
        #: guards the motion (the safety envelope's speed law, ``Tracker.guard``); ruckig then
        #: brakes to it within the acceleration and jerk limits.
        self.speed_scale = 1.0
        self._guard_stop = False  # braking because speed_scale < STOP_SCALE
        self.mode = HOLD
        self.reset(q0)

    # -- commands -----------------------------------------------------------------------
    def reset(self, q: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Start again from configuration q at rest (after e-stop reset, or on feedback)."""
        x = self.arm.actuators(np.asarray(q, dtype=float))
        x = np.clip(x, self.lo, self.hi)
        self._x = x
        self._xd = np.zeros(self.n)
        self._xdd = np.zeros(self.n)
        self._target = x.copy()
        self._q = self.arm.joints_from_actuators(x)
        self._J = self.arm.actuator_jacobian(self._q)
        self._set_input(target_velocity_mode=False)
        self.mode = HOLD

    def set_target(self, q_target: np.ndarray) -> np.ndarray:
        """Track toward joints q_target (clamped into the margins); returns the joints aimed at."""
        if self.mode == ESTOP:
            raise RuntimeError("e-stop is latched: reset first")
        x = self.arm.actuators(np.asarray(q_target, dtype=float))
        # Continuous actuators: aim the short way round from where we are.
        cont = ~np.isfinite(self.lo)
        if np.any(cont):
            period = 2 * np.pi * np.abs(self._ratios[cont])
            x[cont] = self._x[cont] + (x[cont] - self._x[cont] + period / 2) % period - period / 2
        self._target = np.clip(x, self.lo, self.hi)
        self.mode = TRACK
        self._J_ahead = None
        self._set_input(target_velocity_mode=False)
        return self.arm.joints_from_actuators(self._target)

    def hold(self) -> None:
        """Come to a smooth, jerk-limited stop where the arm is, and stay there."""
        if self.mode == ESTOP:
            return
        self.mode = HOLD
        self._set_input(target_velocity_mode=True)

    def estop(self) -> None:
        """Freeze at once at the last commanded position, zero velocity. Latched."""
        self.mode = ESTOP
        self._xd[:] = 0.0
        self._xdd[:] = 0.0
        self._target = self._x.copy()

    def release(self) -> None:
        """Leave e-stop: at rest where it froze, holding."""
        if self.mode == ESTOP:
            self.reset(self._q)

    def follow(self, q_next: np.ndarray) -> Setpoint:
        """Take one tick to configuration q_next computed elsewhere (a self-motion path).

        The caller keeps q_next within the limits this generator reports (``limits_here``);
        the state (position, velocity, acceleration) stays consistent so that ordinary
        tracking can take over at any tick.
        """
        if self.mode == ESTOP:
            return self.step()
        x = self.arm.actuators(np.asarray(q_next, dtype=float))
        if np.any(x < self.lo - 1e-12) or np.any(x > self.hi + 1e-12):
            raise ValueError("self-motion step outside the actuator bounds")
        xd = (x - self._x) / self.dt
        self._xdd = (xd - self._xd) / self.dt
        self._x, self._xd = x, xd
        self._target = x.copy()
        self.mode = TRACK
        q = self.arm.joints_from_actuators(x)
        self._J = self.arm.actuator_jacobian(q)
        self._q = q
        self._set_input(target_velocity_mode=False)
        qd = np.linalg.solve(self._J, xd)
        return Setpoint(TRACK, q, qd, x.copy(), xd.copy(), False, False)

    def heading(self) -> np.ndarray:
        """The joint-velocity direction of the motion now (rad/s, any magnitude): the current
        velocity, or from rest the first step toward the target (actuator space, through the
        lever arms here); zeros at rest on the target."""
        moving = np.abs(self._xd) > 1e-12
        dx = self._xd if np.any(moving) else self._target - self._x
        if not np.any(np.abs(dx) > 1e-12):
            return np.zeros(self.arm.dof)
        return np.linalg.solve(self._J, dx)

    def limits_here(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Actuator speed, acceleration and jerk limits at the current configuration."""
        self._update_limits()
        return self._v_plain, self._a_plain, self._j_plain

    # -- read-only views for modes that drive ``follow`` (the servo) ----------------------
    def limits_last(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The limits ``limits_here`` would give, as computed by the last tick (``follow`` and
        ``step`` refresh them): no recomputation."""
        return self._v_plain, self._a_plain, self._j_plain

    def actuator_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the actuator position, velocity and acceleration now."""
        return self._x.copy(), self._xd.copy(), self._xdd.copy()

    @property
    def actuator_jacobian_here(self) -> np.ndarray:
        """d(actuators)/dq at the last commanded joints (do not modify)."""
        return self._J

    # -- the tick --------------------------------------------------------------------------
    def step(self) -> Setpoint:
        """Advance one tick and return the setpoint."""
        clamped = False
        if self.mode != ESTOP:
            self._update_limits()
            self._follow_guard()
            res = self._update()
            if res not in (Result.Working, Result.Finished):
                # Invalid input should not happen; stop where we are rather than guess.
                self._xd[:] = 0.0
                self._xdd[:] = 0.0
                self._set_input(target_velocity_mode=True)
            else:
                x = np.array(self._out.new_position)
                xd = np.array(self._out.new_velocity)
                xdd = np.array(self._out.new_acceleration)
                over = (x < self.lo) | (x > self.hi)
                if np.any(over):  # last resort: never publish outside the bounds
                    excess = np.maximum(self.lo - x, x - self.hi).max()
                    clamped = bool(excess > 1e-9)  # rounding at a bound does not count
                    x = np.clip(x, self.lo, self.hi)
                    xd[over] = 0.0
                    xdd[over] = 0.0
                if res == Result.Finished and self.mode == TRACK and not self._guard_stop \
                        and np.all(np.abs(x - self._target) < ARRIVAL_SNAP) \
                        and np.all(np.abs(xd) < ARRIVAL_SNAP):
                    x, xd, xdd = self._target.copy(), np.zeros(self.n), np.zeros(self.n)
                self._x, self._xd, self._xdd = x, xd, xdd
                self._inp.current_position = x.tolist()
                self._inp.current_velocity = xd.tolist()
                self._inp.current_acceleration = xdd.tolist()
        if self.mode == HOLD and np.all(np.abs(self._xd) < 1e-12):
            self._target = self._x.copy()  # stopped: holding here is the target
        q = self.arm.joints_from_actuators(self._x)
        J = self.arm.actuator_jacobian(q)
        qd = np.linalg.solve(J, self._xd)
        self._q, self._J = q, J
        at_target = bool(np.all(np.abs(self._x - self._target) < 1e-9)
                         and np.all(np.abs(self._xd) < 1e-9))
        return Setpoint(self.mode, q, qd, self._x.copy(), self._xd.copy(), at_target, clamped)

    @property
    def joints(self) -> np.ndarray:
        """The last commanded joints."""
        return self._q

    @property
    def target_joints(self) -> np.ndarray:
        return self.arm.joints_from_actuators(self._target)

    # -- internals ---------------------------------------------------------------------------
    @property
    def _ratios(self) -> np.ndarray:
        J = self.arm.actuator_jacobian(self.arm.home)
        return np.array([J[i, j] for i, j in enumerate(self.arm.actuator_joints)])

    def _wrist_yaw_rows(self) -> list[tuple[int, int, int]]:
        """(yaw row, pitch joint, yaw joint) of coupled wrist cylinders."""
        rows, row = [], 0
        for act in self.arm.model.actuators:
            if isinstance(act, RpyWristCylinders):
                rows.append((row + 1, act.pitch_joint, act.yaw_joint))
            row += len(act.names)
        return rows

    def _set_input(self, target_velocity_mode: bool) -> None:
        self._guard_stop = False
        inp = self._inp
        inp.current_position = self._x.tolist()
        inp.current_velocity = self._xd.tolist()
        inp.current_acceleration = self._xdd.tolist()
        if target_velocity_mode:
            inp.control_interface = ControlInterface.Velocity
            inp.target_velocity = [0.0] * self.n
            inp.target_acceleration = [0.0] * self.n
        else:
            inp.control_interface = ControlInterface.Position
            inp.target_position = self._target.tolist()
            inp.target_velocity = [0.0] * self.n
            inp.target_acceleration = [0.0] * self.n
        self._update_limits()

    def _update_limits(self) -> None:
        """Joint speed/accel/jerk limits through the lever arms here; cylinder speeds; braking room.

        For an actuator on one joint, |dx/dt| = |lever| |dq/dt|. The wrist's yaw cylinder also
        moves with pitch, so its share is reduced by the pitch term to keep |dq6/dt| in limits.
        Near a bound the speed toward it is capped so the arm can brake before it.
        """
        arm = self.arm
        # Levers here and along the path ahead, as far as it takes to slow down (a limit that
        # falls faster than ruckig can brake would be overshot). The look-ahead is refreshed
        # at most every 5 ms: levers change slowly and it is the costliest part of a tick.
        self._ticks_since_ahead += 1
        if self._J_ahead is None or self._ticks_since_ahead * self.dt >= 0.005:
            x_ahead = np.clip(self._x + self._horizon[:, None] * self._xd, self.lo, self.hi)
            self._J_ahead = arm.actuator_jacobian(arm.joints_from_actuators(x_ahead))
            self._ticks_since_ahead = 0
        Js = np.concatenate([self._J[None], self._J_ahead])
        rows = np.arange(self.n)
        lever = np.abs(Js[:, rows, list(arm.actuator_joints)]).min(axis=0)
        joints = list(arm.actuator_joints)
        # 3 % headroom: switching targets mid-move with jerk limits overshoots a speed limit by
        # up to ~0.03 % of it (measured), and the lever prediction is not exact.
        v = VELOCITY_HEADROOM * np.minimum(arm.actuator_max_speed,
                                           lever * arm.max_velocity[joints])
        a = lever * arm.max_acceleration[joints]
        j = lever * arm.max_jerk[joints]
        for row, pj, yj in self._wrist_rows:
            coupling = np.abs(Js[:, row, pj]).max()
            share = lever[row] * arm.max_velocity[yj] - coupling * arm.max_velocity[pj]
            v[row] = min(v[row], max(share, 0.1 * lever[row] * arm.max_velocity[yj]))
        v_floor = 1e-6 * np.maximum(v, 1e-9)
        if self.speed_scale < 1.0:
            v = self._scaled(v, v_floor)
        # Braking room: v^2 / (2a) + v a / (2 j) <= distance to the bound in that direction.
        room_hi = np.maximum(self.hi - self._x, 0.0)
        room_lo = np.maximum(self._x - self.lo, 0.0)
        v_hi = np.minimum(v, self._brake_speed(room_hi, a, j))
        v_lo = np.minimum(v, self._brake_speed(room_lo, a, j))
        self._v_plain, self._a_plain, self._j_plain = v, a, j
        self._inp.max_velocity = np.maximum(v_hi, v_floor).tolist()
        self._inp.min_velocity = (-np.maximum(v_lo, v_floor)).tolist()
        self._inp.max_acceleration = a.tolist()
        self._inp.max_jerk = j.tolist()

    def _follow_guard(self) -> None:
        """Tracking: brake to a stop while ``speed_scale`` < STOP_SCALE, go on toward the target
        once it is back above (the switch keeps position, velocity and acceleration)."""
        stop = self.mode == TRACK and self.speed_scale < STOP_SCALE
        if stop == self._guard_stop:
            return
        self._guard_stop = stop
        inp = self._inp
        if stop:
            inp.control_interface = ControlInterface.Velocity
            inp.target_velocity = [0.0] * self.n
        else:
            inp.control_interface = ControlInterface.Position
            inp.target_position = self._target.tolist()
            inp.target_velocity = [0.0] * self.n
        inp.target_acceleration = [0.0] * self.n

    def _scaled(self, v: np.ndarray, v_floor: np.ndarray) -> np.ndarray:
        """The speed limits times ``speed_scale`` (never below the floor ruckig needs)."""
        return np.maximum(v * max(float(self.speed_scale), 0.0), v_floor)

    def _update(self) -> Result:
        """One ruckig update; if it fails, once more without braking caps or synchronisation."""
        try:
            return self._otg.update(self._inp, self._out)
        except (RuckigError, ValueError):  # ValueError: a Result code the binding lacks
            pass
        # ruckig's time synchronisation between axes fails on rare inputs ("error in step 2");
        # each axis on its own time-optimal profile always has a solution.
        self._inp.max_velocity = self._v_plain.tolist()
        self._inp.min_velocity = (-self._v_plain).tolist()
        self._inp.synchronization = Synchronization.No
        try:
            return self._otg.update(self._inp, self._out)
        except (RuckigError, ValueError):
            pass
        finally:
            self._inp.synchronization = Synchronization.Time
        if self._guard_stop or self.speed_scale >= 1.0 or self.mode != TRACK:
            return Result.Error
        # A scaled limit ruckig cannot plan with (a duration beyond its range): brake instead.
        self._update_limits()
        self._guard_stop = True
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.target_velocity = [0.0] * self.n
        self._inp.target_acceleration = [0.0] * self.n
        try:
            return self._otg.update(self._inp, self._out)
        except (RuckigError, ValueError):
            return Result.Error

    @staticmethod
    def _brake_speed(room: np.ndarray, a: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Largest speed that can still stop within ``room`` at acceleration a and jerk j."""
        t = a / j
        # v^2/(2a) + v t / 2 = room  ->  v = a (-t/2 + sqrt(t^2/4 + 2 room / a))
        with np.errstate(invalid="ignore"):
            v = a * (-t / 2 + np.sqrt(t * t / 4 + 2 * room / a))
        return np.where(np.isfinite(room), v, np.inf)
