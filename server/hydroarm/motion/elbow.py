"""The redundant arm's elbow along its self-motion manifold, with the tool held exactly."""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError

from .generator import MotionGenerator


class ElbowMove:
    """Move the redundant arm's elbow height to z_target with the tool held exactly.

    The path is the self-motion manifold of the fixed tool pose T, parametrised by z4: a
    one-axis jerk-limited profile on z4 (ruckig), and every tick the IK solution at z4(t)
    nearest the previous one. The z4 limits come from the actuator limits through dx/dz4,
    evaluated every tick, so no actuator exceeds its speed. Between ticks the tool does not
    move at all: each setpoint is an exact IK solution of T.
    """

    def __init__(self, gen: MotionGenerator, T: np.ndarray, q_start: np.ndarray,
                 z_target: float, interval: tuple[float, float] | None = None):
        self.gen = gen
        self.arm = gen.arm
        self.T = np.asarray(T, dtype=float)
        self.q = np.asarray(q_start, dtype=float)
        self.z_target = float(z_target)
        # The feasible z4 interval of this branch under the generator's bounds (from
        # Robot.elbow_range with actuator_bounds): differences never step outside it, so a
        # target next to an end is flown, not refused by a sample beyond the end.
        self.interval = (-np.inf, np.inf) if interval is None else (float(interval[0]),
                                                                    float(interval[1]))
        self._otg = Ruckig(1, gen.dt)
        self._inp = InputParameter(1)
        self._out = OutputParameter(1)
        self._inp.current_position = [float(self.arm.elbow(self.q))]
        self._inp.current_velocity = [0.0]
        self._inp.current_acceleration = [0.0]
        self._inp.target_position = [self.z_target]
        self.done = False
        self.stopping = False
        self._ticks = 0
        self._refresh = max(1, round(0.02 / gen.dt))  # path look-ahead every 20 ms
        self._sens_ahead = np.zeros(gen.n)

    def retarget(self, z_target: float, interval: tuple[float, float] | None = None) -> None:
        """Aim at a new elbow height without stopping: the profile continues from its
        current z4, speed and acceleration (a dragged slider sends a stream of these)."""
        self.z_target = float(z_target)
        if interval is not None:
            self.interval = (float(interval[0]), float(interval[1]))
        self._inp.control_interface = ControlInterface.Position
        self._inp.target_position = [self.z_target]
        self.stopping = False
        self._ticks = 0  # refresh the look-ahead toward the new end at the next step
        self.done = False

    def stop(self) -> None:
        """Brake the elbow to rest on the manifold (jerk-limited; the tool stays held)."""
        self.z_target = float(self._inp.current_position[0])
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.target_velocity = [0.0]
        self._inp.target_acceleration = [0.0]
        self._ticks = 0
        self.stopping = True

    def _sensitivity(self, z: float) -> np.ndarray:
        """|dx/dz4| by differences along the manifold (actuator units per m): central inside
        the interval, one-sided within h of an end."""
        h = 1e-4
        lo, hi = self.interval
        a, b = max(z - h, lo), min(z + h, hi)
        if b - a < 1e-7:  # an interval of a point: nothing to move along
            return np.zeros(self.gen.n)
        sols = []
        for zz in (a, b):
            c = self.arm.solve_near(self.T, self.q, zz)
            if not c.ok:
                return np.full(self.gen.n, np.nan)
            sols.append(self.arm.actuators(c.joints))
        return np.abs(sols[1] - sols[0]) / (b - a)

    def _path_sensitivity(self, z: float) -> np.ndarray:
        """The largest |dx/dz4| between here and the target: the speed must suit the worst
        stretch ahead (it grows without bound toward a fold of the z4 parametrisation)."""
        pts = np.linspace(z, self.z_target, 6)
        return np.max([self._sensitivity(p) for p in pts], axis=0)

    def step(self) -> np.ndarray:
        """The next configuration; sets ``done`` when z4 has arrived."""
        z = self._inp.current_position[0]
        if self._ticks % self._refresh == 0:
            self._sens_ahead = self._path_sensitivity(z)
        self._ticks += 1
        sens = np.maximum(self._sensitivity(z), self._sens_ahead)
        v, a, j = self.gen.limits_here()
        if not np.all(np.isfinite(sens)):
            raise ValueError("the elbow path left the feasible set")
        with np.errstate(divide="ignore"):
            vz = float(np.min(np.where(sens > 1e-9, 0.9 * v / sens, np.inf)))
            az = float(np.min(np.where(sens > 1e-9, 0.5 * a / sens, np.inf)))
            jz = float(np.min(np.where(sens > 1e-9, 0.5 * j / sens, np.inf)))
        self._inp.max_velocity = [min(vz, 0.5)]
        self._inp.max_acceleration = [min(az, 2.0)]
        self._inp.max_jerk = [min(jz, 20.0)]
        try:
            res = self._otg.update(self._inp, self._out)
        except (RuckigError, ValueError):  # ValueError: a Result code the binding lacks
            res = Result.Error
        if res not in (Result.Working, Result.Finished):
            raise ValueError("the elbow profile could not be computed")
        z_next = self._out.new_position[0]
        self._out.pass_to_input(self._inp)
        choice = self.arm.solve_near(self.T, self.q, z_next)
        if not choice.ok:
            raise ValueError(f"no solution at z4 = {z_next:.4f} m: {choice.reason}")
        self.q = choice.joints
        self.done = res == Result.Finished
        return self.q


def self_motion_samples(arm, T: np.ndarray, q_start: np.ndarray, z_end: float,
                        max_step: float = 0.02, max_samples: int = 2000) -> np.ndarray:
    """Configurations (N, dof) along the self-motion of pose T from q_start to elbow height
    z_end, as an elbow move follows it (each the IK solution nearest the one before), spaced
    so that no joint moves more than ``max_step`` rad between two: what the safety envelope
    checks before an elbow move starts. Raises ValueError where the manifold breaks off."""
    q = np.asarray(q_start, dtype=float)
    z0 = float(arm.elbow(q))
    n = max(2, int(np.ceil(abs(z_end - z0) / 0.002)))  # 2 mm of elbow height per sample
    while True:
        out = [q]
        for z in np.linspace(z0, z_end, n + 1)[1:]:
            c = arm.solve_near(T, out[-1], float(z))
            if not c.ok:
                raise ValueError(f"no solution at z4 = {z:.4f} m: {c.reason}")
            out.append(c.joints)
        qs = np.array(out)
        gap = float(np.max(np.abs(np.diff(qs, axis=0))))
        if gap <= max_step or n >= max_samples:
            return qs
        n = min(max_samples, int(np.ceil(n * gap / max_step)) + 1)
