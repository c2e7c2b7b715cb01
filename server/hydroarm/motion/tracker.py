"""What the stream follows, one tick at a time: a joint target, the elbow along the
self-motion manifold with the tool held, or a rate command. Pure: no I/O, no threads, no clock.

Three explicit modes of motion, never switched silently:

* ``track(q)``: jerk-limited, time-optimal motion to joints q in actuator space
  (``MotionGenerator``);
* ``elbow(T, z4)``: the redundant arm's elbow to height z4 with the tool held at pose T exactly
  (``ElbowMove``); a new ``elbow`` call while one runs for the same pose continues from where
  the profile is (a dragged slider), it does not restart or leave the manifold;
* ``rate(cmd)``: the tool (or the joints) follows a commanded velocity (``ServoMove``), with a
  dead-man: it brakes to rest along its path when commands stop coming.

Every mode drives the one ``MotionGenerator`` (``follow`` for the elbow and rate paths), so any
hand-over between modes is continuous in position, velocity and acceleration.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..robot import Robot
from .elbow import ElbowMove
from .generator import ESTOP, HOLD, STOP_SCALE, TRACK, Margins, MotionGenerator, Setpoint
from .servo import RATE, RateCommand, ServoMove, ServoSettings

log = logging.getLogger("hydroarm.motion")

#: Two poses closer than this (max-abs over the 4x4) are the same held pose.
SAME_POSE = 1e-9
#: A rate command starts at once if no actuator moves faster than this share of its speed
#: limit; a faster motion is braked first (its straight-line continuation may be a poor path).
RATE_ENTRY_SHARE = 0.1


class Tracker:
    """The motion generator and, when the elbow moves, the self-motion path."""

    def __init__(self, arm: Robot, rate_hz: float, q0: np.ndarray, margins: Margins | None = None):
        self.arm = arm
        self.gen = MotionGenerator(arm, rate_hz, q0, margins or Margins())
        self.elbow_move: ElbowMove | None = None
        self.last: Setpoint | None = None
        self._target = self.gen.joints.copy()
        self.stopped_reason: str | None = None  # why the last elbow move ended early, if it did
        self.elbow_aborts = 0  # elbow moves that could not go on along the manifold
        self.version = 0  # counts commands: a reader can tell which target is newer
        self._quiet = False  # at rest and nothing commanded since: the next tick is the same
        self.rate_move: ServoMove | None = None
        self.servo_settings = ServoSettings()
        self.rate_ended: str | None = None  # why the last rate session ended (once, for events)
        self._rate_pending: list | None = None  # [command, age s] waiting for the arm to slow
        #: The speed guard (the safety envelope's per-tick hook): ``guard(q, direction)`` ->
        #: a factor in [0, 1] on the speed of a motion at joints q heading along ``direction``
        #: (rad/s; only its direction counts). None: nothing guards. See ``_apply_guard``.
        self.guard: Callable[[np.ndarray, np.ndarray], float] | None = None

    # -- reading ----------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        if (self.rate_move is not None or self._rate_pending is not None) \
                and self.gen.mode != ESTOP:
            return RATE
        return self.gen.mode

    @property
    def rate_active(self) -> bool:
        """A rate motion runs (or waits for the arm to slow down to start)."""
        return self.rate_move is not None or self._rate_pending is not None

    @property
    def joints(self) -> np.ndarray:
        """The last commanded joints."""
        return self.gen.joints

    @property
    def target(self) -> np.ndarray:
        """Where the arm is going: the joint target, the elbow move's end, or (holding) here."""
        if (self.elbow_move is None and self.gen.mode == HOLD) or self.rate_move is not None \
                or self._rate_pending is not None:
            return self.gen.joints
        return self._target

    @property
    def resting(self) -> bool:
        """At rest and nothing commanded since: the next tick will be this one again."""
        return self._quiet

    @property
    def at_rest(self) -> bool:
        """Arrived and still: nothing left to do."""
        return (self.elbow_move is None and self.rate_move is None
                and self._rate_pending is None and self.last is not None and self.last.at_target)

    # -- commands ---------------------------------------------------------------------------
    def track(self, q: np.ndarray) -> np.ndarray:
        """Move to joints q (clamped into the generator's margins); returns the joints aimed at."""
        self._touched()
        self.elbow_move = None
        self._end_rate("a joint target took over")
        self._target = self.gen.set_target(q)
        return self._target

    def elbow(self, T: np.ndarray, z4: float, q_end: np.ndarray,
              interval: tuple[float, float] | None = None) -> bool:
        """Move the elbow to z4 with the tool held at T; ``q_end`` is the IK solution there,
        ``interval`` the feasible z4 interval of the branch (under the generator's bounds).

        Starts a self-motion path if the arm is at rest at T, or re-aims the running one if it
        holds the same T. False (nothing changes) otherwise: the caller refuses the command.
        """
        self._touched()
        T = np.asarray(T, dtype=float)
        move = self.elbow_move
        if move is not None and np.abs(move.T - T).max() < SAME_POSE:
            move.retarget(z4, interval)
        elif self.at_rest and np.abs(self.arm.fk(self.gen.joints) - T).max() < 1e-6:
            self.elbow_move = ElbowMove(self.gen, T, self.gen.joints, z4, interval)
        else:
            return False
        self._target = np.asarray(q_end, dtype=float).copy()
        self.stopped_reason = None
        return True

    def hold(self) -> None:
        """A jerk-limited stop where the arm is; an elbow path brakes on its manifold, so the
        tool stays where it is held."""
        self._touched()
        self._rate_pending = None
        if self.rate_move is not None and self.gen.mode != ESTOP:
            self.rate_move.stop("hold")  # braking along its path: the tool keeps its line
            return
        if self.elbow_move is not None and self.gen.mode != ESTOP:
            self.elbow_move.stop()
            self._target = self.gen.joints.copy()
            return
        self.gen.hold()

    def estop(self) -> None:
        """Freeze at once (latched until ``release``)."""
        self._touched()
        self.elbow_move = None
        self._end_rate("e-stop")
        self.gen.estop()
        self._target = self.gen.joints.copy()

    def release(self) -> None:
        """Leave e-stop: at rest where it froze, holding."""
        self._touched()
        self.gen.release()
        self._target = self.gen.joints.copy()

    def reset(self, q: np.ndarray) -> None:
        """Start again at rest from configuration q (the controller's measured state)."""
        self._touched()
        self.elbow_move = None
        self._end_rate("reset")
        self.gen.reset(q)
        self._target = self.gen.joints.copy()

    def _touched(self) -> None:
        self._quiet = False
        self.version += 1

    # -- the tick ---------------------------------------------------------------------------
    def step(self) -> Setpoint:
        """Advance one tick: the elbow path if one runs, else ordinary tracking.

        At rest with nothing commanded since, the tick is the last one again (the same
        object): the generator would compute exactly that, and an idle stream costs little.
        """
        if self._quiet:
            return self.last
        if self._rate_pending is not None and self.rate_move is None:
            self._rate_start_pending()
        if self.rate_move is not None and self.gen.mode != ESTOP:
            return self._rate_step(self.rate_move)
        self._apply_guard()
        move = self.elbow_move
        if move is None or self.gen.mode == ESTOP:
            sp = self.gen.step()
        else:
            try:
                sp = self.gen.follow(move.step())
            except ValueError as exc:
                # The manifold can't be followed further (should not happen: the interval the
                # front checked is the generator's). Brake jerk-limited in actuator space: the
                # tool may leave its pose by a fraction of a mm, the speed never steps to zero.
                log.error("elbow move stopped off its path: %s", exc)
                self.stopped_reason = str(exc)
                self.elbow_aborts += 1
                self.elbow_move = None
                self.gen.hold()
                sp = self.gen.step()
                move = None
            if move is not None and move.done:
                self.elbow_move = None
                self.gen.reset(move.q)  # at rest where the path ended (residual speed ~1e-6)
                self._target = self.gen.set_target(move.q)
        self.last = sp
        self._quiet = sp.at_target and self.elbow_move is None and not sp.clamped
        return sp

    # -- rate control (boom-tip servo) -----------------------------------------------------
    def rate(self, cmd: RateCommand) -> bool:
        """Follow the rate command ``cmd`` (it lives ``servo_settings.timeout_s``: send it again
        to keep moving). From rest or a slow motion it starts at once; a faster one (a joint
        target, an elbow move) first brakes where it is (jerk-limited, on the elbow's manifold)
        and the rate motion starts from there: continuous either way. False while the e-stop
        is latched."""
        if self.gen.mode == ESTOP:
            return False
        self._touched()
        move = self.rate_move
        if move is not None and not move.done:
            move.command(cmd)
            return True
        if self.elbow_move is None and self._slow_enough():
            self.rate_move = ServoMove(self.gen, cmd, self.servo_settings)
            self.rate_ended = None
            self._rate_pending = None
            return True
        if self._rate_pending is None:  # the stick takes over: stop the running motion first
            if self.elbow_move is not None:
                self.elbow_move.stop()
            else:
                self.gen.hold()
        self._rate_pending = [cmd, 0.0]
        return True

    def _slow_enough(self) -> bool:
        """Slow enough to hand over to rate control straight away."""
        _, xd, _ = self.gen.actuator_state()
        v = self.gen.limits_last()[0]
        return bool(np.all(np.abs(xd) <= RATE_ENTRY_SHARE * v))

    def rate_stop(self, reason: str) -> None:
        """End the rate session: brake to rest along the path (jerk-limited)."""
        self._rate_pending = None
        if self.rate_move is not None:
            self._touched()
            self.rate_move.stop(reason)

    def _rate_start_pending(self) -> None:
        """A rate command waiting for the arm to slow down: start it, or drop it if it went
        stale meanwhile (the dead-man)."""
        pending = self._rate_pending
        pending[1] += self.gen.dt
        if pending[1] > self.servo_settings.timeout_s or self.gen.mode == ESTOP:
            self._rate_pending = None
            return
        if self.elbow_move is None and self._slow_enough():
            self.rate_move = ServoMove(self.gen, pending[0], self.servo_settings)
            self.rate_move.age = pending[1]
            self.rate_ended = None
            self._rate_pending = None

    def _end_rate(self, reason: str) -> None:
        self._rate_pending = None
        if self.rate_move is not None:
            self.rate_move = None
            self.rate_ended = reason

    def _rate_step(self, move: ServoMove) -> Setpoint:
        # the speed guard: the servo applies it to its own rates (the generator only follows)
        move.guard = self.guard
        self.gen.speed_scale = 1.0
        try:
            sp = self.gen.follow(move.step())
        except ValueError as exc:
            # No solution along the path (should not happen: the servo stops short of the
            # limits): stop in actuator space, jerk-limited, from the consistent state.
            log.warning("rate motion stopped: %s", exc)
            self._end_rate(f"stopped: {exc}")
            self.gen.hold()
            sp = self.gen.step()
        else:
            sp = replace(sp, mode=RATE)  # what the setpoints say: a recorder can tell
            if move.done:
                self._end_rate(move.reason or "stopped")
                self.gen.reset(move.q)  # at rest where the path ended (residual ~1e-12)
        self.last = sp
        self._quiet = False
        return sp

    # -- the speed guard ----------------------------------------------------------------------
    def _apply_guard(self, direction: np.ndarray | None = None) -> float:
        """Ask ``guard`` how fast this tick may move, and set the generator's speed scale.

        The one hook every mode of motion goes through, once per tick before it moves (``step``
        calls it for tracking and elbow moves). ``direction`` is the joint velocity the mode
        would command at full speed; None: the motion now (the generator's velocity) or, from
        rest, toward where it is going (the joint target; an elbow move's end). The scale
        multiplies every actuator's speed limit (``MotionGenerator.speed_scale``), which
        ruckig brakes to within the acceleration and jerk limits; ``limits_here`` (the elbow
        profile's limits) shows it too. A rate-control mode calls this with its commanded
        joint rates and must also multiply the velocity it commands by the returned scale:
        ruckig's velocity interface does not apply the speed limits. Below ``STOP_SCALE``
        tracking brakes to a stop until the scale recovers, and an elbow move brakes on its
        manifold and ends. Holding and e-stop are never slowed (they stop).
        """
        gen = self.gen
        moving = self.elbow_move is not None or gen.mode == TRACK
        if self.guard is None or not moving or gen.mode == ESTOP:
            gen.speed_scale = 1.0
            return 1.0
        if direction is None:
            last = self.last
            if last is not None and last.mode == TRACK and not last.at_target and \
                    np.abs(last.joint_velocity).max() > 1e-12:
                direction = last.joint_velocity  # moving: as the last tick left it
            else:
                direction = gen.heading()  # from rest: toward the target
                if self.elbow_move is not None and not np.any(direction):
                    direction = self._target - gen.joints  # an elbow move from rest
        scale = float(self.guard(gen.joints, direction))
        gen.speed_scale = scale
        move = self.elbow_move
        if move is not None and scale < STOP_SCALE and not move.stopping:
            move.stop()  # brake on the manifold (the tool stays held); the move ends there
            self.stopped_reason = "stopped by the safety envelope"
        return scale
