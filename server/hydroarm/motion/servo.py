"""Rate control: the tool (or the joints) follows a commanded velocity, one tick at a time.

A boom-tip operator commands a velocity, not a place: a tool twist (linear m/s and angular
rad/s, in the base or the tool frame; hrm7 also an elbow rate, m/s of z4) or joint rates
(rad/s). ``ServoMove`` turns the newest command into the next tick's configuration; the
``Tracker`` hands it to ``MotionGenerator.follow``, so the generator's state stays consistent
and every hand-over to tracking, elbow moves or holds is continuous. Pure: no I/O, no
threads, no clock (the dead-man timeout counts ticks).

How a tick is made:

* The rates ``u`` (in the command's own coordinates) are a jerk-limited state (ruckig,
  velocity interface, phase-synchronised: a constant command is reached along a straight
  line, so the direction of the motion is the command's from the first tick). Their target
  is the command scaled *as a whole* by one factor: the speed the actuator and joint limits
  allow here (through the lever arms: the generator's own limits, ``limits_last``), and near a
  singularity a slow-down. The acceleration and jerk of each rate come from the actuator
  limits through the same map, so no actuator exceeds its own.
* Before a tick is taken, the stop it leaves possible is checked: braking from the new state
  (jerk-limited, along the same path) must end inside every actuator bound and short of the
  singularity threshold; if not, the tick brakes instead. So the arm slows and stops at a
  limit without crossing it, and the command's direction is never bent to slide along it.
* The pose is integrated exactly (no drift): position plus rotation increments of the
  ruckig profile. The configuration is the closed-form IK of that pose nearest the previous
  one on its branch (``arm.solve_near``), with the hrm7 elbow height held (plus the commanded
  elbow rate). With ``elbow="float"`` the hrm7 elbow takes the least joint motion instead:
  the pseudo-inverse step corrected by Newton iterations onto the exact integrated pose
  (residual < 1e-10), which also passes the folds of the z4 parametrisation (q3 = 0, q4 = 0)
  where the held-elbow IK cannot go. A zero angular command keeps the orientation bit for bit.
* Dead-man: a command lives ``timeout_s``; then (or on ``stop``) the rates brake to zero
  along the path (jerk-limited, the tool keeps its line) and the move is ``done``.

Singularities: the condition number of the Jacobian that maps the command to joint rates
(hydm6: J; hrm7 with the elbow held: J with the z4 row; hrm7 floating: J) is watched. Past
``slow`` the speed is scaled down linearly (while moving toward the singularity), and the stop
check keeps it below ``stop``. The thresholds per arm are in ``SINGULARITY`` (measured:
``benchmarks/servo.py``; README).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from .generator import STOP_SCALE, MotionGenerator

RATE = "rate"
TWIST, JOINTS = "twist", "joints"
BASE, TOOL = "base", "tool"
HOLD_ELBOW, FLOAT_ELBOW = "hold", "float"
DEG = math.pi / 180.0
#: The singularity probe: this far (rad, max over the joints) along the command's direction.
PROBE_STEP = 1e-4
#: The look-ahead points, as fractions of the braking distance from the commanded speed.
AHEAD = (0.4, 0.8, 1.2)
#: The look-ahead is refreshed this often: the probe, and one of the points (so each point
#: every len(AHEAD) periods; all of them every tick at slower stream rates); all at once when
#: the command turns. The maps here (the Jacobian, its inverse) every LOCAL_PERIOD_S.
PLAN_PERIOD_S = 0.004
LOCAL_PERIOD_S = 0.002
#: A rate (m/s, rad/s) and its rate below these when rate control starts are rest.
REST_RATE = 1e-7
REST_RATE_D = 1e-5
#: Look-ahead aimed within this (cosine) of the command's direction still counts.
SAME_DIRECTION = 0.98
#: The share of the acceleration limits the path's curvature may use at constant speed (the
#: rest, ``ServoSettings.accel_share``, is for speeding up and braking along the path).
CURVATURE_SHARE = 0.3
#: An acceleration above its budget is brought back inside within this (s).
UNWIND_S = 0.1
#: A wall ahead (a bound, the end of the solutions, the singularity threshold) is approached
#: no faster than braking on this share of the capacity would allow.
WALL_SHARE = 0.5


@dataclass(frozen=True)
class Singularity:
    """Condition-number thresholds: slow down past ``slow``, never go past ``stop``."""

    slow: float
    stop: float


#: Thresholds per arm and Jacobian (see the module docstring and README for the measurements).
#: Keys: (model id, "J" | "J+z4"). Unknown arms get MoveIt Servo's defaults.
SINGULARITY: dict[tuple[str, str], Singularity] = {
    ("hydm6", "J"): Singularity(40.0, 80.0),
    ("hrm7", "J"): Singularity(150.0, 300.0),
    ("hrm7", "J+z4"): Singularity(100.0, 300.0),
}
DEFAULT_SINGULARITY = Singularity(17.0, 30.0)


@dataclass(frozen=True)
class ServoSettings:
    """How the servo follows rate commands."""

    timeout_s: float = 0.1  # dead-man: a command older than this brakes the arm to a stop
    speed_share: float = 0.95  # of the generator's actuator speed limits (already 3 % inside)
    accel_share: float = 0.6  # of the acceleration limits (the lever arms change on the way)
    jerk_share: float = 0.6
    stroke_margin: float = 0.0005  # m inside the generator's bounds: the stop is predicted
    rotary_margin: float = 0.2 * DEG  # rad at the joint, same reason
    singularity: dict = field(default_factory=lambda: dict(SINGULARITY))

    def thresholds(self, arm_id: str, jacobian: str) -> Singularity:
        return self.singularity.get((arm_id, jacobian), DEFAULT_SINGULARITY)


@dataclass(frozen=True)
class RateCommand:
    """One checked rate command (what the servo follows until the next one or the timeout).

    ``kind`` "twist": ``linear`` (3,) m/s and ``angular`` (3,) rad/s of the tool point in
    ``frame`` "base" or "tool"; hrm7: ``elbow_rate`` m/s of z4 with ``elbow`` "hold", or
    ``elbow`` "float" (least joint motion; ``elbow_rate`` is then ignored). ``kind`` "joints":
    ``velocity`` (dof,) rad/s.
    """

    kind: str = TWIST
    linear: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame: str = BASE
    elbow_rate: float = 0.0
    elbow: str = HOLD_ELBOW
    velocity: tuple[float, ...] = ()


@dataclass
class _Local:
    """The maps at the current configuration."""

    G: np.ndarray  # d(joints)/d(rates), (dof, m)
    M: np.ndarray  # d(actuators)/d(rates), (n_act, m)
    cond: float  # condition number of the watched Jacobian (nan for joint rates)
    pinv: np.ndarray | None = None  # base-frame J^+ (float elbow: the Newton correction)
    null: np.ndarray | None = None  # unit self-motion direction (float elbow)


def _snap(u: np.ndarray, ud: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entering rates that are rest but for rounding (a finished move leaves ~1e-9) made
    exactly zero: a rate that is not commanded but carries 1e-9 would have to unwind on a
    budget of ~1e-9 (its share, ``_rate_limits``), so the profile could not be phase-
    synchronised and the time-synchronised one would crawl for seconds."""
    still = (np.abs(u) <= REST_RATE) & (np.abs(ud) <= REST_RATE_D)
    u, ud = u.copy(), ud.copy()
    u[still] = 0.0
    ud[still] = 0.0
    return u, ud


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector w (Rodrigues)."""
    th = math.sqrt(float(w @ w))
    if th == 0.0:
        return np.eye(3)
    K = _skew(w / th)
    return np.eye(3) + math.sin(th) * K + (1.0 - math.cos(th)) * (K @ K)


def _orthonormal(R: np.ndarray) -> np.ndarray:
    """R re-orthonormalised (integrated rotations gather rounding: keep them exact)."""
    x, y = R[:, 0], R[:, 1]
    err = 0.5 * float(x @ y)
    x2, y2 = x - err * y, y - err * x
    z2 = np.cross(x2, y2)
    return np.column_stack([x2 / np.linalg.norm(x2), y2 / np.linalg.norm(y2),
                            z2 / np.linalg.norm(z2)])


def _along(L: np.ndarray, d: np.ndarray, rows: np.ndarray) -> tuple[float, float, float]:
    """Speed, acceleration and jerk allowed along the unit rate direction d by the limit
    rows (3, r) (speed, acceleration, jerk) of the map L (r x rates)."""
    need = np.abs(L @ d)
    ok = need > 1e-12
    if not ok.any():
        return math.inf, math.inf, math.inf
    m = (rows[:, ok] / need[ok]).min(axis=1)
    return float(m[0]), float(m[1]), float(m[2])


def _nu(cond: float) -> float:
    """1/cond^2: about linear in the distance to a fold of the held elbow's IK (where cond
    grows like 1/sqrt(distance)) and convex toward a plain singularity (cond ~ 1/distance),
    so extrapolating it linearly is never late."""
    return 1.0 / (cond * cond) if cond > 0 else math.inf


def _brake_speed(room: float, a: float, j: float) -> float:
    """Largest speed that still stops within ``room`` at acceleration a and jerk j
    (``MotionGenerator._brake_speed`` for one axis)."""
    if room <= 0.0:
        return 0.0
    if not (math.isfinite(a) and math.isfinite(j)):
        return math.inf
    t = a / j
    return a * (-t / 2 + math.sqrt(t * t / 4 + 2 * room / a))


def _curvature_speed(x1: np.ndarray, x2: np.ndarray, h: float, a: np.ndarray) -> float:
    """The path speed at which the path's curvature alone (x'' from x' = x1 here and x2 one
    path step h on) uses CURVATURE_SHARE of the acceleration limits a."""
    curv = np.abs(x2 - x1) / h
    with np.errstate(divide="ignore"):
        return float(np.min(np.where(curv > 1e-12, np.sqrt(CURVATURE_SHARE * a / curv),
                                     np.inf)))


def elbow_gradient(arm, q: np.ndarray) -> np.ndarray:
    """d z4 / dq (dof,) of the redundant arm: z4 = d1 + d3 cos th2 - a2 sin th2 depends on
    q2 only (``kinematics.ik.elbow_of_theta2``)."""
    dh = arm.dh
    th2 = float(q[1] + dh[1, 3])
    g = np.zeros(arm.dof)
    g[1] = -dh[2, 2] * math.sin(th2) - dh[1, 0] * math.cos(th2)
    return g


class ServoMove:
    """Follow rate commands from the generator's current state (see the module docstring)."""

    def __init__(self, gen: MotionGenerator, cmd: RateCommand,
                 settings: ServoSettings | None = None):
        self.gen = gen
        self.arm = arm = gen.arm
        self.dt = gen.dt
        self.settings = s = settings or ServoSettings()
        self.q = gen.joints.copy()
        self.T = arm.fk(self.q)
        self.z4 = float(arm.elbow(self.q)) if arm.redundant else None
        J_home = arm.actuator_jacobian(arm.home)
        margin = np.array([s.rotary_margin * abs(float(J_home[i, arm.actuator_joints[i]]))
                           if k == "rotary" else s.stroke_margin
                           for i, k in enumerate(arm.actuator_kinds)])
        self.lo, self.hi = gen.lo + margin, gen.hi - margin
        self._vj = 0.97 * arm.max_velocity  # the joint rows of the limits
        # what is refreshed how often (ticks): at 1 kHz one of them a tick, all every tick at
        # 250 Hz and below
        self._every = {"local": max(1, round(LOCAL_PERIOD_S / self.dt)),
                       "probe": max(1, round(PLAN_PERIOD_S / self.dt)),
                       "point": max(1, round(PLAN_PERIOD_S / self.dt)),
                       "all_points": self.dt >= PLAN_PERIOD_S}
        self.done = False
        self.stopping = False
        self.reason: str | None = None  # why it is stopping / stopped
        self.age = 0.0  # s since the last command
        self.ticks = 0
        # what the last tick saw (for the status and the console)
        self.scale = 0.0  # the fraction of the command being followed
        self.limited_by: str | None = None
        #: the safety envelope's speed guard (``Tracker.guard``): (q, joint direction) -> a
        #: factor in [0, 1] on the speed limits; None: nothing guards
        self.guard = None
        self.guard_scale = 1.0
        self.cond = math.nan
        self._key: tuple | None = None
        self._switch: RateCommand | None = None  # a command in other coordinates, waiting
        self._null_prev: np.ndarray | None = None
        self._branch: int | None = None  # the IK branch of self.q, once a step has chosen it
        self._chosen_branch: int | None = None
        self._odometer = 0.0  # path length travelled (rate units), for the look-ahead
        self._brake_length = 0.0  # how far the last stop check's brake went
        self._dir: np.ndarray | None = None  # the command's direction (unit) this tick
        self._loc: _Local | None = None
        self._probe: dict | None = None
        self.command(cmd)

    # -- commands -------------------------------------------------------------------------
    def command(self, cmd: RateCommand) -> None:
        """Follow ``cmd`` from now on (the dead-man timer restarts). A command in other
        coordinates (the frame, joint rates or twist, the elbow held or floating) first brings
        the motion in the old ones to rest along its path, then starts."""
        key = self._key_of(cmd)
        self.age = 0.0
        self.stopping = False
        self.reason = None
        if key != self._key:
            if self._key is not None and (self._u.any() or self._ud.any()):
                self._switch = cmd  # brake first (see step)
                self._xi = np.zeros(self.m)
                return
            self._setup(key)
        self._switch = None
        self._cmd = cmd
        self._xi = self._rates_of(cmd)

    def stop(self, reason: str) -> None:
        """Brake to rest along the path (jerk-limited); ``done`` once still."""
        if not self.stopping:
            self.stopping = True
            self.reason = reason

    @property
    def kind(self) -> str:
        return self._key[0]

    @property
    def frame(self) -> str | None:
        return self._key[1]

    @property
    def elbow_mode(self) -> str | None:
        return self._key[2]

    @property
    def rates(self) -> np.ndarray:
        """The rates being followed now (command coordinates)."""
        return self._u.copy()

    # -- the tick -------------------------------------------------------------------------
    def step(self) -> np.ndarray:
        """The next configuration (raises ValueError if the path has no solution: the caller
        then stops in actuator space)."""
        self.ticks += 1
        self.age += self.dt
        s = self.settings
        if not self.stopping and self.age > s.timeout_s + 1e-9:
            self.stop(f"no rate command for {1e3 * s.timeout_s:.0f} ms (dead-man)")
        if self._switch is not None and not self._u.any() and not self._ud.any():
            cmd, self._switch = self._switch, None  # at rest: now in the new coordinates
            age = self.age
            self.command(cmd)
            self.age = age
        xi = np.zeros(self.m) if self.stopping else self._xi
        if not xi.any() and not self._u.any() and not self._ud.any():
            self.scale, self.limited_by = 0.0, None
            if self.stopping:
                self.done = True
            return self.q  # at rest, nothing asked: nothing to compute
        every = self._every
        if self._loc is None or self.ticks % every["local"] == 0 or self._key[2] == FLOAT_ELBOW:
            # (the floating elbow's least-motion step needs this tick's pseudo-inverse: a
            # stale one changes the self-motion's share from tick to tick, a jerk)
            self._loc = self._local()
        loc = self._loc
        self.cond = loc.cond
        v, a, j = self.gen.limits_last()
        L = np.vstack([loc.M, loc.G])
        rows = np.array([np.concatenate([s.speed_share * v, self._vj]),
                         s.accel_share * np.concatenate([a, self.arm.max_acceleration]),
                         s.jerk_share * np.concatenate([j, self.arm.max_jerk])])
        # the command scaled as a whole: the speed the limits allow here and ahead
        sigma, limited, walls = 1.0, None, None
        norm = float(np.linalg.norm(xi))
        if norm > 0.0:
            d = self._dir = xi / norm
            v_here, a_here, j_here = _along(L, d, rows)
            self._plan(loc, d, v_here, a_here, j_here, rows)
            probe = self._probe
            v_allowed, why = v_here, "speed"
            if probe["v_curv"] < v_allowed:
                v_allowed, why = probe["v_curv"], "curvature"
            if v_allowed < norm:
                sigma, limited = v_allowed / norm, why
            th = self._thresholds()
            approaching = probe["slope"] < 0.0
            if th is not None and approaching and loc.cond > th.slow:  # MoveIt Servo's rule
                sigma_s = float(np.clip((th.stop - loc.cond) / (th.stop - th.slow), 0.0, 1.0))
                if sigma_s < sigma:
                    sigma, limited = sigma_s, "singularity"
            # approach a wall ahead no faster than braking on half the capacity allows; the
            # capacity falls like 1/gain toward a singularity: brake on what is left there
            walls = self._walls(d, _nu(loc.cond))
            wall, why, _, a_min, j_min = walls
            if math.isfinite(wall):
                shrink = min(1.0, loc.cond / th.stop) if th is not None and (
                    approaching or why == "singularity") else 1.0
                cap = _brake_speed(wall, WALL_SHARE * shrink * min(a_here, a_min),
                                   WALL_SHARE * shrink * min(j_here, j_min))
                if cap < sigma * norm:
                    sigma, limited = cap / norm, why
            # the safety envelope's speed guard: a factor on the speed limits for a motion
            # along the command's joint direction (``Tracker.guard``), like the generator's
            # ``speed_scale``; below STOP_SCALE the rates brake to rest
            if self.guard is not None:
                dq = loc.G @ d
                g = float(self.guard(self.q, dq)) if np.any(dq) else 1.0
                self.guard_scale = g
                cap = 0.0 if g < STOP_SCALE else g * v_here
                if cap < sigma * norm:
                    sigma, limited = cap / norm, "safety envelope"
        else:
            self._dir = None
        target = sigma * xi
        A, Jk = self._rate_limits(L, target, rows)
        new = self._profile(target, A, Jk)
        if target.any():
            why = self._unsafe(new, A, Jk, loc, walls)
            if why is not None:
                new = self._profile(np.zeros(self.m), A, Jk)
                limited, sigma = why, 0.0
        delta, u, ud, finished = new
        q_next = self._advance(delta, loc)
        self._u, self._ud = u, ud
        self.scale, self.limited_by = sigma, limited
        if (self.stopping or self._switch is not None) and finished \
                and not np.any(np.abs(u) > 1e-12):
            self._u[:] = 0.0
            self._ud[:] = 0.0
            self.done = self.stopping
        return q_next

    # -- the rates and their limits ---------------------------------------------------------
    @property
    def m(self) -> int:
        return len(self._u)

    def _key_of(self, cmd: RateCommand) -> tuple:
        if cmd.kind == JOINTS:
            return (JOINTS, None, None)
        if cmd.kind != TWIST:
            raise ValueError(f"unknown rate command kind {cmd.kind!r}")
        if cmd.frame not in (BASE, TOOL):
            raise ValueError(f"frame must be 'base' or 'tool', got {cmd.frame!r}")
        elbow = None
        if self.arm.redundant:
            if cmd.elbow not in (HOLD_ELBOW, FLOAT_ELBOW):
                raise ValueError(f"elbow must be 'hold' or 'float', got {cmd.elbow!r}")
            elbow = cmd.elbow
        return (TWIST, cmd.frame, elbow)

    def _rates_of(self, cmd: RateCommand) -> np.ndarray:
        if cmd.kind == JOINTS:
            v = np.asarray(cmd.velocity, dtype=float)
            if v.shape != (self.arm.dof,):
                raise ValueError(f"joint rates must be {self.arm.dof} numbers (rad/s)")
            return v
        xi = np.concatenate([np.asarray(cmd.linear, dtype=float),
                             np.asarray(cmd.angular, dtype=float)])
        if self.arm.redundant:  # 7th rate: z4 (held elbow) or the self-motion (floating)
            xi = np.append(xi, float(cmd.elbow_rate) if cmd.elbow == HOLD_ELBOW else 0.0)
        return xi

    def _thresholds(self) -> Singularity | None:
        if self._key[0] == JOINTS:
            return None
        return self.settings.thresholds(self.arm.id,
                                        "J+z4" if self._key[2] == HOLD_ELBOW else "J")

    def _rate_limits(self, L: np.ndarray, target: np.ndarray, rows: np.ndarray):
        """Per-rate acceleration and jerk limits from the actuator and joint budgets.

        Moving along one direction d (the state and the target collinear: a steady command,
        speeding up, braking) the rates change along d only, and the exact budget along it
        applies: |L_r d| rho <= a_r. Otherwise (the command turned) each rate gets a share
        so that any combination stays inside: sum_k |L_rk| A_k <= a_r."""
        u, ud = self._u, self._ud
        ref = target if target.any() else u
        n = float(np.linalg.norm(ref))
        A = Jk = None
        if n > 0.0:
            d = ref / n
            tol = 1e-6 * (float(np.abs(u).max()) + float(np.abs(ud).max()) + n)
            if (np.abs(u - (u @ d) * d).max() <= tol and np.abs(ud - (ud @ d) * d).max() <= tol
                    and (not target.any() or np.abs(target - (target @ d) * d).max() <= tol)):
                _, alpha, beta = _along(L, d, rows)
                w = np.abs(d) + 1e-9
                A, Jk = alpha * w, beta * w
        if A is None:
            w = np.abs(target) + np.abs(u) + 0.1 * np.abs(ud)
            w = w / max(float(w.max()), 1e-300) + 1e-9
            absL = np.abs(L)
            spend = absL @ w
            A = float(np.min(rows[1] / spend)) * w
            Jk = float(np.min(rows[2] / spend)) * w
            # each rate may still unwind the acceleration it carries (the command turned, the
            # frame changed) at the pace of its own axis' budget, jerk/acceleration
            with np.errstate(divide="ignore", invalid="ignore"):
                pace = np.nanmin(rows[2][:, None] / absL, axis=0) / np.nanmin(
                    rows[1][:, None] / absL, axis=0)
            Jk = np.maximum(Jk, np.where(np.isfinite(pace), np.abs(ud) * pace, 0.0))
        # The budgets move with the configuration. A braking acceleration must still unwind
        # before its rate crosses zero (else the arm would stop, then accelerate backwards):
        # jerk >= ud^2 / (2 |u|) for those rates; an acceleration above a shrunk budget is
        # taken down, not cut.
        braking = (u * ud < 0.0) & (u * target >= 0.0)  # (reversing: crossing zero is meant)
        with np.errstate(divide="ignore", invalid="ignore"):
            unwind = np.where(braking, ud * ud / (2.0 * np.abs(u)), 0.0)
        # (an ordinary stop ends with unwind ~ Jk; within a few ticks of zero an overshoot is
        # a few um/s at most: left alone, a jerk spike would be worse)
        collapsed = (unwind > 1.5 * Jk) & (np.abs(u) > 3.0 * self.dt * np.abs(ud))
        Jk = np.where(collapsed, np.minimum(unwind, 1e6), Jk)
        # an acceleration above its budget (entering at speed, the budget shrunk) is brought
        # back inside within UNWIND_S
        Jk = np.maximum(Jk, (np.abs(ud) - A) / UNWIND_S)
        return np.maximum(A, np.abs(ud) * (1.0 + 1e-9) + 1e-12), Jk

    # -- the maps from rates to joints --------------------------------------------------------
    def _setup(self, key: tuple) -> None:
        """(Re)start the rate state in ``key``'s coordinates from the generator's motion now:
        entering rate control, or changing frame or kind mid-motion, is continuous."""
        self._key = key
        m = self.arm.dof if key[0] == JOINTS else (7 if self.arm.redundant else 6)
        self._otg = Ruckig(m, self.dt)
        self._inp = InputParameter(m)
        self._out = OutputParameter(m)
        self._brake = InputParameter(m)
        self._traj = Trajectory(m)
        for inp in (self._inp, self._brake):
            inp.control_interface = ControlInterface.Velocity
            inp.synchronization = Synchronization.Phase
            inp.max_velocity = [1e9] * m
            inp.target_acceleration = [0.0] * m
        self._brake.target_velocity = [0.0] * m
        self._ahead: list[dict | None] = [None] * len(AHEAD)
        self._probe = None
        self._loc = None
        _, xd, xdd = self.gen.actuator_state()
        Ja = self.gen.actuator_jacobian_here
        qd, qdd = np.linalg.solve(Ja, xd), np.linalg.solve(Ja, xdd)
        if key[0] == JOINTS:
            self._u, self._ud = _snap(qd, qdd)
            return
        self._null_prev = None

        def rate_map(q: np.ndarray) -> np.ndarray:  # joint rates -> these rates (base frame)
            J = self.arm.jacobian(q)
            if not self.arm.redundant:
                return J
            if key[2] == HOLD_ELBOW:
                return np.vstack([J, elbow_gradient(self.arm, q)[None]])
            return np.vstack([J, self._maps(q, J, self.T, track=False)[3][None]])

        A = rate_map(self.q)
        u = A @ qd
        # d/dt (A qd) = A qdd + (dA/dt) qd: the second term is large entering at speed
        h = 1e-6 / max(float(np.abs(qd).max()), 1e-300)
        ud = A @ qdd + ((rate_map(self.q + h * qd) - A) / h) @ qd if qd.any() else A @ qdd
        if key[1] == TOOL:
            R = self.T[:3, :3]
            for vec in (u, ud):
                vec[0:3] = R.T @ vec[0:3]
                vec[3:6] = R.T @ vec[3:6]
        self._u, self._ud = _snap(u, ud)

    def _maps(self, q: np.ndarray, J: np.ndarray, T: np.ndarray, track: bool = True):
        """(G, cond, J^+, self-motion direction) at q with Jacobian J and pose T, in the
        command's coordinates; ``track``: this is the arm's own configuration (the
        self-motion direction keeps its sign from tick to tick)."""
        arm = self.arm
        pinv = null = None
        if arm.redundant and self._key[2] == FLOAT_ELBOW:
            U, sv, Vt = np.linalg.svd(J)
            pinv = (Vt[:6].T / sv) @ U.T
            ref = self._null_prev if self._null_prev is not None else elbow_gradient(arm, q)
            null = Vt[6] if float(Vt[6] @ ref) >= 0 else -Vt[6]
            if track:
                self._null_prev = null
            G = np.column_stack([pinv, null])
        else:
            Jw = np.vstack([J, elbow_gradient(arm, q)[None]]) if arm.redundant else J
            U, sv, Vt = np.linalg.svd(Jw)
            G = (Vt.T / sv) @ U.T if sv[-1] > 0 else np.full((arm.dof, arm.dof), np.inf)
        if self._key[1] == TOOL:
            R = T[:3, :3]
            G = G.copy()
            G[:, 0:3] = G[:, 0:3] @ R
            G[:, 3:6] = G[:, 3:6] @ R
        cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
        return G, cond, pinv, null

    def _along_at(self, q: np.ndarray, J: np.ndarray, T: np.ndarray, d: np.ndarray):
        """(G d, cond) at q with Jacobian J and pose T: the joint rates of the rate direction
        d there, for the look-ahead (a solve, not the whole map)."""
        arm = self.arm
        if arm.redundant and self._key[2] == FLOAT_ELBOW:
            G, cond, *_ = self._maps(q, J, T, track=False)
            return G @ d, cond
        if self._key[1] == TOOL:
            R = T[:3, :3]
            d = np.concatenate([R @ d[0:3], R @ d[3:6], d[6:]])
        Jw = np.vstack([J, elbow_gradient(arm, q)[None]]) if arm.redundant else J
        sv = np.linalg.svd(Jw, compute_uv=False)
        if not sv[-1] > 0:
            return np.full(arm.dof, np.inf), math.inf
        return np.linalg.solve(Jw, d), float(sv[0] / sv[-1])

    def _local(self) -> _Local:
        """G = d(joints)/d(rates), M = d(actuators)/d(rates) and the condition number here."""
        Jact = self.gen.actuator_jacobian_here
        if self._key[0] == JOINTS:
            return _Local(np.eye(self.arm.dof), Jact, math.nan)
        G, cond, pinv, null = self._maps(self.q, self.arm.jacobian(self.q), self.T)
        return _Local(G, Jact @ G, cond, pinv, null)

    # -- the look-ahead -----------------------------------------------------------------------
    def _plan(self, loc: _Local, d: np.ndarray, v_here: float, a_here: float, j_here: float,
              rows: np.ndarray) -> None:
        """This tick's share of the look-ahead for the command direction d (unit):

        * the probe, one ``PROBE_STEP`` along the command's joint direction: the slope of
          1/cond^2 (approaching a singularity?) and the path's curvature in actuator space
          x'': at path speed s' the actuators accelerate by x'' s'^2 even at constant speed,
          so s' is kept under sqrt(CURVATURE_SHARE a / |x''|) (time-optimal path
          parametrisation's velocity limit; near a fold of the held elbow's IK this is what
          slows the tool first), and under the speed limit where the filter will be once it
          has turned its acceleration round;
        * the points ``AHEAD`` (fractions of the braking distance) along the command, solved
          exactly: actuator positions, 1/cond^2 and the speed allowed there; where there is
          no solution or a bound is passed, the farthest distance that is still fine.

        Refreshed within ``PLAN_PERIOD_S``, spread over the ticks; all at once when the
        command turns.
        """
        twist = self._key[0] == TWIST
        probe_stale = self._probe is None or float(self._probe["d"] @ d) < SAME_DIRECTION
        stale = [i for i, e in enumerate(self._ahead)
                 if e is None or float(e["d"] @ d) < SAME_DIRECTION]
        every, k = self._every, self.ticks
        if probe_stale or stale:
            do_probe, points = True, list(range(len(AHEAD)))
        else:
            do_probe = k % every["probe"] == 1 % every["probe"]
            points = []
            if k % every["point"] == 3 % every["point"]:
                points = (list(range(len(AHEAD))) if every["all_points"]
                          else [(k // every["point"]) % len(AHEAD)])
        if not do_probe and not points:
            return
        speed = max(float(np.linalg.norm(self._u)), v_here)
        horizon = max(1.3 * self._brake_length,
                      speed * speed / (2 * a_here) + speed * a_here / (2 * j_here))
        horizon = min(horizon + 2 * self.dt * speed, 2.0 * speed)  # a 2 s look at most
        cfgs = []
        for i in points:
            ell = AHEAD[i] * horizon
            q_i, T_i, _ = self._configuration(d * ell, loc)
            cfgs.append((i, ell, q_i, T_i))
        if not twist:
            if do_probe:
                self._probe = {"d": d, "slope": 0.0, "v_curv": math.inf, "x_curv": None,
                               "dirq": None}
            for i, ell, q_i, T_i in cfgs:
                self._ahead[i] = self._entry(d, ell, q_i, T_i, None, None, None, rows)
            return
        dq = loc.G @ d
        size = float(np.max(np.abs(dq)))
        if size == 0.0 or not math.isfinite(size):  # singular here: the stop check brakes
            self._probe = {"d": d, "slope": -1.0, "v_curv": 0.0, "x_curv": None, "dirq": None}
            return
        h_q = PROBE_STEP * dq / size  # the probe step in joints, max-norm PROBE_STEP
        h_s = PROBE_STEP / size  # the same step as path length
        batch = [self.q + h_q] if do_probe else []
        for _, _, q_i, _ in cfgs:
            if q_i is not None:
                batch += [q_i, q_i + h_q]
        Jb = self.arm.jacobian(np.stack(batch)) if batch else None
        k = 0
        Jact = self.gen.actuator_jacobian_here
        if do_probe:
            k = 1
            gd_p, c_p = self._along_at(batch[0], Jb[0], self.T, d)
            x1 = np.concatenate([loc.M @ d, dq])
            x2 = np.concatenate([Jact @ gd_p, gd_p])
            v_curv = _curvature_speed(x1, x2, h_s, rows[1] / self.settings.accel_share)
            # the speed limit falling on the way (lever arms, gains): where the rates will
            # be once the filter has turned its acceleration round, ~2 a/j from now
            dv = (_along(x2[:, None], np.ones(1), rows)[0] - v_here) / h_s
            if dv < 0.0:  # (at the speed now: its fixed point v = v_here / (1 - dv k) > 0)
                ahead = float(np.linalg.norm(self._u)) * (2.0 * a_here / j_here + 2.0 * self.dt)
                v_curv = min(v_curv, max(v_here + dv * ahead, 0.0))
            self._probe = {"d": d, "slope": (_nu(c_p) - _nu(loc.cond)) / PROBE_STEP,
                           "v_curv": v_curv, "x_curv": (x2[:len(loc.M)] - x1[:len(loc.M)]) / h_s,
                           "dirq": h_q / PROBE_STEP}
        for i, ell, q_i, T_i in cfgs:
            pair = ()  # a twist point without a solution
            if q_i is not None:
                pair = (Jb[k], Jb[k + 1])
                k += 2
            self._ahead[i] = self._entry(d, ell, q_i, T_i, pair, h_q, h_s, rows)

    def _entry(self, d, ell, q_i, T_i, pair, h_q, h_s, rows) -> dict:
        """One look-ahead point (see ``_plan``)."""
        th = self._thresholds()
        entry = {"d": d, "ell": ell, "odo": self._odometer, "x": None, "nu": math.nan,
                 "v": 0.0, "a": math.inf, "j": math.inf, "why": "speed ahead"}
        x_i = None if q_i is None else self.arm.actuators(q_i)
        if x_i is None or np.any((x_i > self.hi) | (x_i < self.lo)):
            # the path's end before this point: the farthest distance still solvable and
            # inside the bounds (bisection), a wall
            why = (f"no solution ahead ({T_i})" if x_i is None else
                   "limit " + self.arm.actuator_names[int(np.flatnonzero(
                       (x_i > self.hi) | (x_i < self.lo))[0])])
            lo_ok, hi_bad, ok = 0.0, ell, None
            for _ in range(5):
                mid = 0.5 * (lo_ok + hi_bad)
                q_m, T_m, _ = self._configuration(d * mid, self._loc)
                x_m = None if q_m is None else self.arm.actuators(q_m)
                if x_m is None or np.any((x_m > self.hi) | (x_m < self.lo)):
                    hi_bad = mid
                else:
                    lo_ok, ok = mid, (q_m, T_m)
            entry.update(ell=lo_ok, why=why)
            if ok is not None and pair is not None:  # how singular it is there (a fold?)
                _, c_ok = self._along_at(ok[0], self.arm.jacobian(ok[0]), ok[1], d)
                entry["nu_end"] = _nu(c_ok)
            return entry
        entry["x"] = x_i
        Jact = self.gen.actuator_jacobian_here
        if pair is None:  # joint rates: straight in joint space
            v_i, a_i, j_i = _along(np.vstack([Jact, np.eye(self.arm.dof)]), d, rows)
            entry.update(v=v_i, a=a_i, j=j_i)
            return entry
        gd_i, c_i = self._along_at(q_i, pair[0], T_i, d)
        gd_ip, _ = self._along_at(q_i + h_q, pair[1], T_i, d)
        x1 = np.concatenate([Jact @ gd_i, gd_i])
        v_i, a_i, j_i = _along(x1[:, None], np.ones(1), rows)
        v_c = _curvature_speed(x1, np.concatenate([Jact @ gd_ip, gd_ip]), h_s,
                               rows[1] / self.settings.accel_share)
        entry.update(v=min(v_i, v_c), nu=_nu(c_i), a=a_i, j=j_i,
                     why="speed ahead" if v_i <= v_c else "curvature ahead")
        if th is not None and th.slow < c_i < th.stop and c_i > self.cond:
            entry.update(v=entry["v"] * (th.stop - c_i) / (th.stop - th.slow),
                         why="singularity")
        return entry

    def _walls(self, d: np.ndarray, nu_here: float):
        """The path ahead along d as the look-ahead saw it: (distance of the first wall, why,
        speed profile [(distance, allowed speed, why)], the smallest acceleration and jerk
        capacity before the wall). A wall is where an actuator bound is crossed
        (interpolated between points), the path has no solution, or 1/cond^2 (linear in
        the distance to a fold, so interpolated) falls to the singularity threshold's."""
        x_here = self.gen.actuator_state()[0]
        th = self._thresholds()
        nu_stop = _nu(th.stop) if th is not None else 0.0
        pts = []
        for e in self._ahead:
            if e is not None and float(e["d"] @ d) >= SAME_DIRECTION:
                s_e = e["ell"] - (self._odometer - e["odo"])
                if s_e > 0.0:
                    pts.append((s_e, e))
        pts.sort(key=lambda p: p[0])
        wall, why = math.inf, None
        speeds = []
        a_min = j_min = math.inf
        s_prev, x_prev, nu_prev = 0.0, x_here, nu_here
        for s_e, e in pts:
            if e["x"] is None:
                nu_end = e.get("nu_end", math.nan)
                if th is not None and math.isfinite(nu_end) and nu_end < nu_stop \
                        and nu_end < nu_prev:
                    f = (nu_prev - nu_stop) / (nu_prev - nu_end) if nu_prev > nu_stop else 0.0
                    s_e, e = s_prev + f * (s_e - s_prev), {"why": "singularity"}
                if s_e < wall:
                    wall, why = s_e, e["why"]
                break
            x = e["x"]
            for bound, up in ((self.hi, True), (self.lo, False)):
                hit = ((x > bound) & (x > x_prev)) if up else ((x < bound) & (x < x_prev))
                if hit.any():
                    before = (x_prev <= bound) if up else (x_prev >= bound)
                    f = np.where(before & hit, (bound - x_prev) / np.where(
                        x != x_prev, x - x_prev, 1.0), 0.0)
                    i = int(np.argmin(np.where(hit, f, np.inf)))
                    s_hit = s_prev + float(f[i]) * (s_e - s_prev)
                    if s_hit < wall:
                        wall, why = s_hit, f"limit {self.arm.actuator_names[i]}"
            if th is not None and math.isfinite(e["nu"]) and e["nu"] < nu_stop \
                    and e["nu"] < nu_prev:
                f = (nu_prev - nu_stop) / (nu_prev - e["nu"]) if nu_prev > nu_stop else 0.0
                s_hit = s_prev + f * (s_e - s_prev)
                if s_hit < wall:
                    wall, why = s_hit, "singularity"
            a_min, j_min = min(a_min, e["a"]), min(j_min, e["j"])
            if s_e >= wall:
                break
            speeds.append((s_e, e["v"], e["why"]))
            s_prev, x_prev = s_e, x
            if math.isfinite(e["nu"]):
                nu_prev = e["nu"]
        return wall, why, speeds, a_min, j_min

    # -- the filter and the stop check --------------------------------------------------------
    def _profile(self, target: np.ndarray, A: np.ndarray, Jk: np.ndarray):
        """One ruckig tick toward the target rates: (increment, rates, their rates, finished)."""
        inp = self._inp
        inp.current_position = [0.0] * self.m
        inp.current_velocity = self._u.tolist()
        inp.current_acceleration = self._ud.tolist()
        inp.target_velocity = target.tolist()
        inp.max_acceleration = A.tolist()
        inp.max_jerk = Jk.tolist()
        res = self._run(lambda: self._otg.update(inp, self._out), inp)
        if res not in (Result.Working, Result.Finished):
            raise ValueError("the rate profile could not be computed")
        out = self._out
        delta = np.array(out.new_position)
        u = np.array(out.new_velocity)
        ud = np.array(out.new_acceleration)
        # rates neither commanded nor moving stay exactly zero (orientation held bit for bit)
        idle = (target == 0.0) & (self._u == 0.0) & (self._ud == 0.0)
        delta[idle] = u[idle] = ud[idle] = 0.0
        return delta, u, ud, res == Result.Finished

    @staticmethod
    def _run(call, inp):
        """A ruckig call; phase synchronisation first, then time, then none."""
        for sync in (Synchronization.Phase, Synchronization.Time, Synchronization.No):
            inp.synchronization = sync
            try:
                return call()
            except (RuckigError, ValueError):
                continue
            finally:
                inp.synchronization = Synchronization.Phase
        return Result.Error

    def _brake_displacement(self, u: np.ndarray, ud: np.ndarray, A: np.ndarray,
                            Jk: np.ndarray) -> np.ndarray:
        """Where braking from rates u, ud (jerk-limited, to zero) ends, relative to here."""
        b = self._brake
        b.current_position = [0.0] * self.m
        b.current_velocity = u.tolist()
        b.current_acceleration = ud.tolist()
        b.max_acceleration = np.maximum(A, np.abs(ud) * (1.0 + 1e-9) + 1e-12).tolist()
        b.max_jerk = Jk.tolist()
        res = self._run(lambda: self._otg.calculate(b, self._traj), b)
        if res not in (Result.Working, Result.Finished):
            return np.full(self.m, np.inf)
        return np.array(self._traj.at_time(self._traj.duration)[0])

    def _unsafe(self, new, A, Jk, loc: _Local, walls) -> str | None:
        """Why taking ``new`` would leave no stop short of a limit (None: it is safe).

        The stop is the jerk-limited brake from the new state: it must end short of the
        first wall the look-ahead saw and stay under the speeds it allows on the way; inside
        every bound by the local (second-order) prediction too; and short of the
        singularity threshold by the probe's slope of 1/cond^2."""
        delta, u, ud, _ = new
        P = delta + self._brake_displacement(u, ud, A, Jk)
        if not np.all(np.isfinite(P)):
            return "braking"
        self._brake_length = float(np.linalg.norm(P))
        d = self._dir
        if walls is not None and d is not None:
            wall, why, speeds, _, _ = walls
            if float(P @ d) >= wall:
                return why
            if speeds:
                traj = self._traj
                step = float(delta @ d)
                for t in np.linspace(0.0, traj.duration, 7)[1:]:
                    p, v, _ = traj.at_time(t)
                    s_at = step + float(np.asarray(p) @ d)
                    v_at = float(np.asarray(v) @ d)
                    for s_e, allowed, reason in speeds:
                        if s_at >= s_e and v_at > allowed * (1 + 1e-9) + 1e-12:
                            return reason
        x, _, _ = self.gen.actuator_state()
        dx = loc.M @ P
        probe = self._probe
        if probe is not None and probe["x_curv"] is not None and d is not None:
            s_stop = float(P @ d)  # the gain grows on the way
            dx = dx + 0.5 * probe["x_curv"] * s_stop * abs(s_stop)
        x_stop = x + dx
        over = ((x_stop > self.hi) & (dx > 0)) | ((x_stop < self.lo) & (dx < 0))
        if over.any():
            return "limit " + self.arm.actuator_names[int(np.flatnonzero(over)[0])]
        th = self._thresholds()
        if th is not None and probe is not None and probe["dirq"] is not None \
                and probe["slope"] < 0.0:
            dirq = probe["dirq"]
            s_stop = float((loc.G @ P) @ dirq) / float(dirq @ dirq)  # the stop, along it
            if _nu(loc.cond) + probe["slope"] * max(s_stop, 0.0) < _nu(th.stop):
                return "singularity"
        return None

    # -- the path -----------------------------------------------------------------------------
    def _pose_after(self, delta: np.ndarray) -> np.ndarray:
        """The reference pose after the task-space increment delta (exact: no drift; a zero
        angular increment leaves the rotation untouched)."""
        dv, dw = delta[0:3], delta[3:6]
        T = self.T.copy()
        R, p = T[:3, :3], T[:3, 3]
        if self._key[1] == BASE:
            T[:3, 3] = p + dv
            if dw.any():
                T[:3, :3] = _orthonormal(_exp_so3(dw) @ R)
        elif dw.any():
            T[:3, 3] = p + (R @ _exp_so3(0.5 * dw)) @ dv
            T[:3, :3] = _orthonormal(R @ _exp_so3(dw))
        else:
            T[:3, 3] = p + R @ dv
        return T

    def _configuration(self, delta: np.ndarray, loc: _Local):
        """(q, pose, z4) after the increment delta, or (None, reason, None) if none exists."""
        arm = self.arm
        kind, _, elbow = self._key
        if kind == JOINTS:
            return self.q + delta, None, None
        T = self._pose_after(delta)
        if arm.redundant and elbow == FLOAT_ELBOW:
            return self._newton(self.q + loc.G @ delta, T, loc.pinv), T, None
        z4 = self.z4 + float(delta[6]) if arm.redundant else None
        # (the branch of self.q is the one the last step chose: no IK to find it again)
        choice = arm.solve_near(T, self.q, z4, ref_branch=self._branch)
        if not choice.ok:
            return None, choice.reason, None
        self._chosen_branch = choice.branch
        return choice.joints, T, z4

    def _advance(self, delta: np.ndarray, loc: _Local) -> np.ndarray:
        """Integrate the increment: the next reference pose and its configuration."""
        arm = self.arm
        self._chosen_branch = None
        q, T, z4 = self._configuration(delta, loc)
        if q is None:
            raise ValueError(f"rate path: {T}")
        self._branch = self._chosen_branch  # None (recomputed) for paths without IK
        if T is None:
            T = arm.fk(q)
        if z4 is None and arm.redundant:
            z4 = float(arm.elbow(q))
        self.T, self.q, self.z4 = T, q, z4
        self._odometer += float(np.linalg.norm(delta))
        return q

    def _newton(self, q: np.ndarray, T: np.ndarray, pinv: np.ndarray) -> np.ndarray:
        """q corrected onto pose T exactly (J^+ of the tick's start: converges ~100x/step)."""
        for _ in range(6):
            F = self.arm.fk(q)
            dp = T[:3, 3] - F[:3, 3]
            D = T[:3, :3] @ F[:3, :3].T
            dr = 0.5 * np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
            if max(np.abs(dp).max(), np.abs(dr).max()) < 1e-12:
                break
            q = q + pinv @ np.concatenate([dp, dr])
        return q
