"""The one command authority: who may move the arm, and what becomes of each command.

``Commander`` owns the control lease, the e-stop latch and the controller's online state,
and applies accepted commands to the ``Tracker`` the stream steps. Every command source — REST,
the console, Zenoh rate commands, ROS — arrives here with its lease and its source; stopping
(``estop``, ``hold``) needs no lease, moving and releasing the e-stop do. Each call returns an
``Outcome`` (a ``Code`` and a message) and records an ``Event`` in ``pending_events`` for the
caller to publish.

Pure: no I/O, no threads, time passed in. The stream process calls it under one lock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..motion import ESTOP, Tracker
from ..robot import Robot
from .events import Event
from .lease import Lease, digest
from .rate import RateError, describe, lease_of, parse
from .reasons import Code
from .safety import PathCheck, PreparedScene, Safety

#: A refused rate command of the same kind, source and code is recorded once per this (s):
#: a stick publisher without the lease sends 50 a second, the audit trail keeps a count.
RATE_REFUSAL_EVERY_S = 1.0


@dataclass(frozen=True)
class Outcome:
    """What became of a command: accepted (with what it aims at) or refused (why)."""

    code: Code
    message: str = ""
    holder: str | None = None
    lease: str | None = None  # only when a lease was granted
    ttl_s: float | None = None
    joints: tuple[float, ...] | None = None  # the joints now aimed at
    elbow: float | None = None
    version: int | None = None  # the tracker's command count after this one
    data: dict | None = None  # what a reading command answers (the scene)

    @property
    def accepted(self) -> bool:
        return self.code is Code.OK

    @classmethod
    def refused(cls, code: Code, detail: str = "", holder: str | None = None) -> Outcome:
        return cls(code, code.text + (f" ({detail})" if detail else ""), holder=holder)


@dataclass
class EstopLatch:
    active: bool = False
    reason: str = ""
    source: str = ""
    since_ns: int | None = None

    def to_dict(self) -> dict:
        return {"active": self.active, "reason": self.reason, "source": self.source,
                "since_ns": self.since_ns}


@dataclass
class ControllerLink:
    """Is the controller there? Its liveliness token AND a fresh ``state`` from it.

    Feedback belongs to one controller's life: it is dropped when its token goes, and the
    command is re-synced (bumpless) from the first state that arrives after it is back.
    """

    timeout_s: float = 1.0
    token: bool = False
    online: bool = False
    feedback: dict | None = None
    feedback_t: float = -math.inf
    needs_resync: bool = True
    source: str | None = None  # the controller instance the feedback comes from


@dataclass
class Stats:
    accepted: int = 0
    refused: int = 0
    lease_lapses: int = 0
    extra: dict = field(default_factory=dict)


@dataclass
class RateSession:
    """One rate motion, from its first enabled message to its stop (for the audit trail:
    its start and its end are events, the messages in between are counted)."""

    kind: str  # "twist" | "joint_rates"
    source: str
    holder: str | None
    started: float
    last_t: float  # when its newest message came (the dead-man's clock)
    messages: int = 1
    command: dict = field(default_factory=dict)  # the newest command (describe())
    stopping: str | None = None  # why it is braking, once it is


class Commander:
    """Lease, e-stop latch, controller state, and the commands that move the arm."""

    def __init__(self, arm: Robot, tracker: Tracker, *, lease_ttl_s: float = 5.0,
                 controller_timeout_s: float = 1.0, name: str = "dashboard",
                 rate_timeout_s: float = 0.1, safety: Safety | None = None):
        self.arm = arm
        #: The safety envelope (ground, keep-out zones, the arm's own bodies): every moving
        #: command is checked along its motion, and it guards the tracker's speed every tick.
        self.safety = safety
        self.tracker = tracker
        if not rate_timeout_s > 0:
            raise ValueError(f"rate timeout must be positive, got {rate_timeout_s}")
        self.rate_timeout_s = float(rate_timeout_s)
        tracker.servo_settings = replace(tracker.servo_settings, timeout_s=self.rate_timeout_s)
        self.rate_session: RateSession | None = None  # the rate motion running, if any
        self._rate_refusals: dict[tuple, list] = {}  # (kind, source, code) -> [last t, count]
        self.lease = Lease(lease_ttl_s)
        self.estop_latch = EstopLatch()
        self.controller = ControllerLink(timeout_s=controller_timeout_s)
        self.name = name
        self.standby = False  # another dashboard drives this robot
        self.stats = Stats()
        self.pending_events: list[Event] = []
        self.estop_changed = False  # the shell publishes the latch when set, then clears it
        self._presses: list[str] = []  # ids of recent e-stop presses (one press, two paths)
        self.epoch = 0  # counts re-syncs to the measured state (a setpoint jump to the arm)
        self.synced_to: str | None = None  # the controller instance the command was synced to

    # -- events ----------------------------------------------------------------------------
    def _record(self, kind: str, source: str, outcome: Outcome, **detail) -> Outcome:
        if outcome.accepted:
            self.stats.accepted += 1
        else:
            self.stats.refused += 1
        self.pending_events.append(Event(kind, source, outcome.code, outcome.message,
                                         self.lease.holder, detail))
        return outcome

    def take_events(self) -> list[Event]:
        events, self.pending_events = self.pending_events, []
        return events

    # -- the lease --------------------------------------------------------------------------
    def _expire(self, now: float) -> None:
        holder = self.lease.holder
        if self.lease.expire(now):
            self.stats.lease_lapses += 1
            self.tracker.hold()
            self._record("lease.lapse", "stream", Outcome(
                Code.OK, f"{holder} went quiet for {self.lease.ttl_s:g} s: lease lapsed, "
                         "holding"))

    def take(self, holder: str, source: str, now: float, force: bool = False) -> Outcome:
        self._expire(now)
        code, value, previous = self.lease.take(holder, now, force)
        if code is not Code.OK:
            return self._record("lease.take", source, Outcome.refused(
                code, f"held by {previous}", previous), force=force)
        if previous is not None:  # a take-over: the new holder does not inherit a motion
            self.tracker.hold()
        msg = f"{holder} took control" + (f" over from {previous}" if previous else "")
        return self._record("lease.takeover" if previous else "lease.take", source, Outcome(
            Code.OK, msg, holder, value, self.lease.ttl_s), previous=previous)

    def renew(self, lease: str | None, source: str, now: float) -> Outcome:
        self._expire(now)
        code = self.lease.check(lease, now)
        if code is not Code.OK:
            return self._record("lease.renew", source, self._lease_refusal(code))
        return Outcome(Code.OK, "renewed", self.lease.holder, ttl_s=self.lease.ttl_s)

    def release(self, lease: str | None, source: str, now: float) -> Outcome:
        self._expire(now)
        holder = self.lease.holder
        code = self.lease.release(lease, now)
        if code is not Code.OK:
            return self._record("lease.release", source, self._lease_refusal(code))
        self.tracker.hold()
        return self._record("lease.release", source, Outcome(
            Code.OK, f"{holder} released control: holding"))

    def _lease_refusal(self, code: Code) -> Outcome:
        holder = self.lease.holder
        return Outcome.refused(code, f"held by {holder}" if holder else "nobody holds it",
                               holder)

    def _may_move(self, lease: str | None, now: float) -> Outcome | None:
        """None if a moving command may proceed, else the refusal (lease checked first)."""
        if self.standby:
            return Outcome.refused(Code.STANDBY)
        self._expire(now)
        code = self.lease.check(lease, now)
        if code is not Code.OK:
            return self._lease_refusal(code)
        if self.estop_latch.active:
            return Outcome.refused(Code.ESTOP_LATCHED)
        if not self.controller.online:
            return Outcome.refused(Code.CONTROLLER_OFFLINE)
        return None

    def lease_check(self, lease: str | None, now: float) -> Outcome | None:
        """The refusal a moving command with this lease would get now (None: it may move).

        Used by the front before it spends time on IK: nothing is recorded or renewed.
        """
        if self.standby:
            return Outcome.refused(Code.STANDBY)
        info = self.lease.info(now)
        if not lease:
            return self._lease_refusal(Code.NO_LEASE)
        if info.digest is None or digest(lease) != info.digest or info.expires_in_s <= 0:
            return self._lease_refusal(Code.STALE_LEASE)
        if self.estop_latch.active:
            return Outcome.refused(Code.ESTOP_LATCHED)
        if not self.controller.online:
            return Outcome.refused(Code.CONTROLLER_OFFLINE)
        return None

    # -- moving commands --------------------------------------------------------------------
    def target_joints(self, q, lease: str | None, source: str, now: float,
                      kind: str = "target", check: PathCheck | None = None) -> Outcome:
        """Move to joints q (rad), inside every joint and stroke limit, clear of collisions
        along the way (``check``: the motion check already run outside the lock, if any)."""
        refusal = self._may_move(lease, now)
        if refusal is None:
            q = np.asarray(q, dtype=float)
            if q.shape != (self.arm.dof,) or not np.all(np.isfinite(q)):
                refusal = Outcome.refused(Code.BAD_INPUT,
                                          f"joints must be {self.arm.dof} finite numbers (rad)")
            elif not self.arm.within_limits(q):
                refusal = Outcome.refused(Code.OUTSIDE_LIMITS)
            else:
                refusal = self._envelope_refusal(q, check)
        if refusal is not None:
            return self._record(kind, source, refusal)
        aimed = self.tracker.track(q)
        return self._record(kind, source, Outcome(
            Code.OK, holder=self.lease.holder, joints=tuple(aimed.tolist()),
            elbow=self._elbow_of(aimed), version=self.tracker.version))

    def elbow(self, T, z4: float, q_end, lease: str | None, source: str,
              now: float, interval: tuple[float, float] | None = None, path=None,
              check: PathCheck | None = None) -> Outcome:
        """Elbow to z4 with the tool held at T (q_end: the IK solution there, ``path``: samples
        of the self-motion toward it, ``interval``: the reachable z4 around the start, all
        from the front); checked like a target."""
        refusal = self._may_move(lease, now)
        if refusal is None and not self.arm.redundant:
            refusal = Outcome.refused(Code.NOT_REDUNDANT)
        if refusal is None:
            q_end = np.asarray(q_end, dtype=float)
            if not (math.isfinite(z4) and q_end.shape == (self.arm.dof,)
                    and np.all(np.isfinite(q_end)) and self.arm.within_limits(q_end)):
                refusal = Outcome.refused(Code.BAD_INPUT, "elbow end outside the limits")
            else:
                refusal = self._envelope_refusal(q_end, check, path)
                if refusal is None and not self.tracker.elbow(
                        np.asarray(T, dtype=float), float(z4), q_end, interval):
                    refusal = Outcome.refused(Code.BUSY)
        if refusal is not None:
            return self._record("elbow", source, refusal, elbow=z4)
        return self._record("elbow", source, Outcome(
            Code.OK, holder=self.lease.holder, joints=tuple(q_end.tolist()), elbow=float(z4),
            version=self.tracker.version), elbow=z4)

    def reset_estop(self, lease: str | None, source: str, now: float) -> Outcome:
        """Release a latched e-stop (needs the lease); the arm then holds where it is."""
        self._expire(now)
        if self.standby:
            return self._record("estop.reset", source, Outcome.refused(Code.STANDBY))
        code = self.lease.check(lease, now)
        if code is not Code.OK:
            return self._record("estop.reset", source, self._lease_refusal(code))
        if not self.estop_latch.active:
            return self._record("estop.reset", source, Outcome.refused(Code.NOT_ESTOPPED))
        self.tracker.release()
        link = self.controller
        if link.online and link.feedback is not None:
            self._resync()
        self.estop_latch = EstopLatch()
        self.estop_changed = True
        return self._record("estop.reset", source, Outcome(
            Code.OK, "e-stop released: holding", self.lease.holder))

    # -- rate control ----------------------------------------------------------------------
    def rate(self, kind: str, msg, source: str, now: float) -> Outcome:
        """A rate command (``kind`` "twist" or "joint_rates", ``msg`` the decoded JSON object
        with its ``lease``; see ``command.rate``): follow it for ``rate_timeout_s``.

        Needs the lease like any moving command; refused ones change nothing. ``enable``
        false, or a message from the holder that cannot be followed (not finite, wrong
        size), brings a running rate motion to a jerk-limited stop. Events: the start and
        the stop of a rate motion and its refusals (throttled), not every message."""
        refusal = self._may_move(lease_of(msg), now)
        if refusal is not None:
            return self._refuse_rate(kind, source, refusal, now)
        try:
            enable, cmd = parse(kind, msg, self.arm.dof, self.arm.redundant)
        except RateError as exc:
            self._stop_rate(f"malformed command from {source}", now)
            return self._refuse_rate(kind, source, Outcome.refused(Code.BAD_INPUT, str(exc)),
                                     now)
        if not enable:
            self._stop_rate(f"enable released by {source}", now)
            return Outcome(Code.OK, "enable false: stopping", self.lease.holder,
                           version=self.tracker.version)
        self._check_rate_end()
        session = self.rate_session
        if not self.tracker.rate(cmd):
            return self._refuse_rate(kind, source, Outcome.refused(Code.ESTOP_LATCHED), now)
        described = describe(cmd)
        if session is None or session.kind != kind or session.stopping is not None:
            if session is not None:  # a change of kind (or a restart while braking)
                self._end_rate_session(session.stopping or f"{kind} took over")
            self.rate_session = RateSession(kind, source, self.lease.holder, now, now,
                                            command=described)
            self._record("rate.start", source, Outcome(
                Code.OK, f"{kind} from {source}", self.lease.holder,
                version=self.tracker.version), command=described)
        else:
            session.last_t = now
            session.messages += 1
            session.command = described
        return Outcome(Code.OK, "following", self.lease.holder, version=self.tracker.version)

    def refuse_rate(self, kind: str, source: str, detail: str, now: float) -> Outcome:
        """A rate message that could not even be read (not JSON): refused, recorded like the
        others (throttled); it moves nothing and stops nothing (whose it is, is unknown)."""
        return self._refuse_rate(kind, source, Outcome.refused(Code.BAD_INPUT, detail), now)

    def _refuse_rate(self, kind: str, source: str, out: Outcome, now: float) -> Outcome:
        """Record a refused rate command, at most once a second per kind, source and code."""
        self.stats.refused += 1
        key = (kind, source, out.code)
        seen = self._rate_refusals.get(key)
        if seen is None or now - seen[0] >= RATE_REFUSAL_EVERY_S:
            suppressed = seen[1] if seen is not None else 0
            self._rate_refusals[key] = [now, 0]
            if len(self._rate_refusals) > 64:  # many sources: forget the oldest
                oldest = min(self._rate_refusals, key=lambda k: self._rate_refusals[k][0])
                self._rate_refusals.pop(oldest)
            self.stats.refused -= 1  # _record counts it
            self._record(f"rate.{kind}", source, out, suppressed=suppressed)
        else:
            seen[1] += 1
        return out

    def _stop_rate(self, reason: str, now: float) -> None:
        session = self.rate_session
        if session is not None and session.stopping is None:
            session.stopping = reason
            self.tracker.rate_stop(reason)
        self._check_rate_end()

    def _check_rate_end(self) -> None:
        """Record the end of the rate session once the tracker has left rate control (stopped,
        e-stopped, held, or a target took over)."""
        session = self.rate_session
        if session is not None and not self.tracker.rate_active:
            self._end_rate_session(self.tracker.rate_ended or session.stopping or "ended")

    def _end_rate_session(self, reason: str) -> None:
        session, self.rate_session = self.rate_session, None
        self._record("rate.stop", session.source, Outcome(
            Code.OK, f"{session.kind}: {reason}", self.lease.holder),
            messages=session.messages)

    # -- stopping: open to everyone ---------------------------------------------------------
    def estop(self, reason: str, source: str, now_ns: int, record_repeat: bool = True,
              press: str | None = None) -> bool:
        """Latch the e-stop (the setpoint freezes at once). True if it was not latched.

        A press while latched changes nothing but is recorded (unless ``record_repeat`` is
        False: peers re-publish a latched e-stop every second). A press that arrives twice
        (over Zenoh and from the front, same ``press`` id) is recorded once."""
        if press is not None:
            if press in self._presses:
                return False
            self._presses = [*self._presses[-15:], press]
        first = not self.estop_latch.active
        self.tracker.estop()
        if first:
            self.estop_latch = EstopLatch(True, reason, source, now_ns)
            self.estop_changed = True
        if first or record_repeat:
            self._record("estop", source, Outcome(
                Code.OK, reason if first else f"{reason} (already latched)"))
        return first

    def hold(self, reason: str, source: str) -> Outcome:
        """A smooth stop where the arm is (an operator left, the front went away, ...)."""
        self.tracker.hold()
        if self.rate_session is not None and self.rate_session.stopping is None:
            self.rate_session.stopping = reason
        return self._record("hold", source, Outcome(Code.OK, reason))

    # -- one robot, one stream ---------------------------------------------------------------
    def set_standby(self, standby: bool, active: str | None) -> None:
        """Another (older) dashboard drives this robot: stand by, command nothing, until it is
        gone; then take over from where the arm really is (a resync, like a controller's
        return)."""
        if standby == self.standby:
            return
        self.standby = standby
        if standby:
            self.tracker.hold()
            self._record("standby", "stream", Outcome(
                Code.STANDBY, f"dashboard {active} drives this robot: standing by"))
        else:
            link = self.controller
            if link.online and link.feedback is not None and not self.estop_latch.active:
                self._resync()
            else:
                link.needs_resync = True
            self._record("standby", "stream", Outcome(
                Code.OK, "no older dashboard any more: this one drives the robot"))

    def mirror_estop(self, active: bool, reason: str, source: str, now_ns: int) -> None:
        """In standby: the active dashboard's latch is the latch (one shared state)."""
        if active:
            self.estop(reason, source, now_ns, record_repeat=False)
        elif self.estop_latch.active:
            self.tracker.release()
            self.estop_latch = EstopLatch()
            self._record("estop.reset", source, Outcome(
                Code.OK, "released by the active dashboard"))

    # -- the controller ---------------------------------------------------------------------
    def on_controller_token(self, alive: bool, now: float) -> None:
        link = self.controller
        link.token = alive
        if not alive:
            link.feedback = None  # its feedback dies with it
            link.feedback_t = -math.inf
            link.source = None
            if link.online:
                self._set_online(False, "its liveliness token went away")

    def on_controller_state(self, msg: dict, now: float) -> None:
        link = self.controller
        source = str(msg.get("source", ""))
        if link.online and link.source is not None and source != link.source:
            # Another controller instance answers (a restart faster than its token's DELETE):
            # what the old one measured is not where this arm is. Start again from its state.
            self._set_online(False, f"controller {link.source} replaced by {source}")
        link.feedback = msg
        link.feedback_t = now
        link.source = source
        if link.token and not link.online:
            self._set_online(True)

    def _set_online(self, online: bool, why: str = "") -> None:
        link = self.controller
        link.online = online
        if online:
            if link.needs_resync and not self.estop_latch.active and not self.standby:
                self._resync()
            link.needs_resync = False
            self._record("controller", "stream", Outcome(Code.OK, "controller online"))
        else:
            self.tracker.hold()
            link.needs_resync = True
            self._record("controller", "stream", Outcome(
                Code.CONTROLLER_OFFLINE, f"controller OFFLINE ({why}): holding"))

    def _resync(self) -> None:
        """Bumpless start: command where the arm really is (its last measured state)."""
        q = np.asarray(self.controller.feedback["joints"]["position"], dtype=float)
        gen = self.tracker.gen
        if not self.arm.within_limits(q):
            q = self.arm.joints_from_actuators(np.clip(self.arm.actuators(q), gen.lo, gen.hi))
        self.tracker.reset(q)
        self.epoch += 1
        self.synced_to = self.controller.source

    # -- the tick ---------------------------------------------------------------------------
    def tick(self, now: float):
        """Time-driven changes (lease lapse, controller silence), then one motion tick."""
        self._expire(now)
        link = self.controller
        if link.online and now - link.feedback_t > link.timeout_s:
            self._set_online(False, f"no state for {link.timeout_s:g} s")
        session = self.rate_session
        if session is not None and session.stopping is None \
                and now - session.last_t > self.rate_timeout_s:
            # the dead-man by the clock (the servo also counts ticks: a stalled stream that
            # skips ticks still stops on time)
            self._stop_rate(f"no rate command for {1e3 * self.rate_timeout_s:.0f} ms "
                            "(dead-man)", now)
        sp = self.tracker.step()
        if session is not None:
            self._check_rate_end()
        return sp

    # -- the safety envelope ------------------------------------------------------------------
    def motion_check(self, q_to, path=None) -> PathCheck | None:
        """The snapshot of a motion check (cheap, under the lock) for the caller to ``run()``
        outside it, then hand to ``target_joints`` / ``elbow``; None without an envelope or
        for input those refuse anyway."""
        if self.safety is None:
            return None
        q_to = np.asarray(q_to, dtype=float)
        if q_to.shape != (self.arm.dof,) or not np.all(np.isfinite(q_to)):
            return None
        return self.safety.check(q_to, path)

    def _envelope_refusal(self, q_to: np.ndarray, check: PathCheck | None,
                          path=None) -> Outcome | None:
        if self.safety is None:
            return None
        verdict = self.safety.refusal(q_to, check, path)
        return None if verdict is None else Outcome.refused(*verdict)

    def prepare_scene(self, data) -> PreparedScene | None:
        """Validate and compile a scene (pure, outside the lock) for ``set_scene``."""
        return None if self.safety is None else self.safety.prepare_scene(data)

    def set_scene(self, data, lease: str | None, source: str, now: float) -> Outcome:
        """Replace the ground and keep-out zones (needs the lease, like any command): ``data``
        a dict of the REST shape, a Scene, or what ``prepare_scene`` made of one. Swapped at
        once: every later tick and command sees the new scene."""
        self._expire(now)
        refusal = Outcome.refused(Code.STANDBY) if self.standby else None
        if refusal is None:
            code = self.lease.check(lease, now)
            if code is not Code.OK:
                refusal = self._lease_refusal(code)
        if refusal is None and self.safety is None:
            refusal = Outcome.refused(Code.BAD_INPUT, "this stream runs without an envelope")
        prepared = None
        if refusal is None:
            prepared = data if isinstance(data, PreparedScene) else self.prepare_scene(data)
            if prepared.error:
                refusal = Outcome.refused(Code.BAD_INPUT, prepared.error)
        if refusal is not None:
            return self._record("scene", source, refusal)
        text = self.safety.set_scene(prepared)
        scene = prepared.scene
        return self._record("scene", source, Outcome(
            Code.OK, text, self.lease.holder, data=scene.to_dict(),
            version=self.safety.version), zones=[z.name for z in scene.zones],
            ground_z=scene.ground_z, scene_version=self.safety.version)

    def scene(self) -> Outcome:
        """The current scene (``data``) and its version; reading needs no lease."""
        if self.safety is None:
            return Outcome(Code.OK, "no envelope", data=None)
        return Outcome(Code.OK, data=self.safety.scene.to_dict(), version=self.safety.version)

    def envelope_status(self) -> dict | None:
        """Clearance at the commanded joints and the guard's verdict, for the status."""
        return None if self.safety is None else self.safety.status(self.tracker.joints)

    # -- reading ----------------------------------------------------------------------------
    def _elbow_of(self, q: np.ndarray) -> float | None:
        return float(self.arm.elbow(q)) if self.arm.redundant else None

    @property
    def mode(self) -> str:
        return ESTOP if self.estop_latch.active else self.tracker.mode
