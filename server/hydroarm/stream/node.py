"""The stream node: the one publisher of setpoints, in a process of its own.

Every tick (``rate_hz``) it steps the ``Commander`` (lease lapse, controller silence, then the
``Tracker``) and publishes ``setpoint/joints`` and ``setpoint/actuators`` with the same ``seq``
and ``stamp_ns``. It computes each setpoint just before its deadline and publishes at the
deadline, so the publish time does not wander with the cost of the computation. It also
holds the e-stop latch (any Zenoh peer may raise it on ``estop``), watches the controller
(liveliness + ``state``), publishes the audit ``events`` and takes commands from the front
over a pipe. If the front goes away the arm holds, then the node ends.

``seq`` counts scheduled ticks: a stall that skips ticks shows as a gap (and in the
``skipped_ticks`` counter), it is never hidden.
"""

from __future__ import annotations

import collections
import functools
import gc
import logging
import math
import sys
import threading
import time

import numpy as np
import zenoh

from .. import bus, load_robot
from ..command import Code, Commander, Outcome
from ..command.safety import Safety
from ..envelope import Envelope, Scene
from ..motion import ESTOP, HOLD, Setpoint, Tracker
from .protocol import StreamSettings

log = logging.getLogger("hydroarm.stream")

#: After a stall the stream publishes the ticks it owes back to back, up to this much; beyond
#: it the ticks are skipped (seq jumps, ``skipped_ticks`` counts them).
MAX_CATCH_UP_S = 0.05
#: Accepted commands of these kinds are logged at DEBUG (the audit trail has every one).
MOTION_COMMANDS = frozenset({"target", "gizmo", "jog", "elbow", "renew", "lease.renew"})
#: How long before a deadline the setpoint of that tick is computed (at most this fraction
#: of a period): publishing at the deadline then costs only the put.
COMPUTE_LEAD_S = 0.0015
COMPUTE_LEAD_FRACTION = 0.8


class _Mailbox:
    """Replies (in order) and the newest status, sent by one thread so that a front that
    does not read can only ever block that thread, never the tick."""

    def __init__(self, conn):
        self._conn = conn
        self._cv = threading.Condition()
        self._replies: collections.deque = collections.deque()
        self._status: dict | None = None
        self.closed = False

    def reply(self, msg: tuple) -> None:
        with self._cv:
            self._replies.append(msg)
            self._cv.notify()

    def status(self, status: dict) -> None:
        with self._cv:
            self._status = status
            self._cv.notify()

    def close(self) -> None:
        with self._cv:
            self.closed = True
            self._cv.notify()

    def run(self) -> None:
        while True:
            with self._cv:
                while not self._replies and self._status is None and not self.closed:
                    self._cv.wait()
                if self.closed and not self._replies:
                    return
                replies, self._replies = list(self._replies), collections.deque()
                status, self._status = self._status, None
            try:
                for msg in replies:
                    self._conn.send(msg)
                if status is not None:
                    self._conn.send(("status", status))
            except (OSError, EOFError, BrokenPipeError):
                return  # the front is gone; the reader notices and holds


class StreamNode:
    """Zenoh, the commander and the tick loop of one robot's setpoint stream."""

    def __init__(self, settings: StreamSettings, conn, prioritize=None):
        """``prioritize()`` raises the process's priority and says what took; it is called
        just before the Zenoh session opens (its threads inherit it)."""
        self.settings = settings
        self.conn = conn
        self.scheduling = "default scheduling"
        self.arm = arm = load_robot(settings.robot)
        self.rate_hz = float(settings.rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.name = settings.name
        self.lock = threading.Lock()
        self.tracker = Tracker(arm, self.rate_hz, arm.home)
        self.commander = Commander(arm, self.tracker, lease_ttl_s=settings.lease_ttl_s,
                                   controller_timeout_s=settings.controller_timeout_s,
                                   name=settings.name, rate_timeout_s=settings.rate_timeout_s,
                                   safety=self._safety(settings))
        #: counts the statuses made (full or a command's light one), under the lock: the front
        #: drops a full status made before a command's answer that it has already applied
        self._status_made = 0
        self.stats = {"ticks": 0, "late_ticks": 0, "skipped_ticks": 0, "max_late_s": 0.0,
                      "clamps": 0, "started_ns": time.time_ns(), "rate_messages": 0,
                      "rate_malformed": 0, "rate_refused": 0}
        self._intervals = collections.deque(maxlen=max(100, int(self.rate_hz)))
        self._stop = threading.Event()
        self._front_gone = False
        self._seq = 0
        self._last: tuple[int, int, Setpoint] | None = None
        self._encoded: tuple[Setpoint, str, str] | None = None
        self._status_every = max(1, round(self.rate_hz / settings.status_hz))
        self._rest_factor = max(1, round(settings.status_hz / 5.0))
        self.mailbox = _Mailbox(conn)
        robot = arm.id
        cfg = zenoh.Config.from_json5(settings.zenoh_config_json)
        self.ros2 = None  # ROS 2 hook: the rmw_zenoh participant (ros2_bridge.py), --ros2
        if settings.ros2:
            from .ros2_bridge import Ros2Bridge, session_config
            session_config(cfg)
        if prioritize is not None:  # after the imports and the model, before Zenoh's threads
            self.scheduling = prioritize()
        self.session = s = bus.open_session(cfg)
        if settings.ros2:
            self.ros2 = Ros2Bridge(self)
        self._pub_joints = bus.publisher(s, bus.key(robot, "setpoint/joints"))
        self._pub_actuators = bus.publisher(s, bus.key(robot, "setpoint/actuators"))
        self._pub_estop = bus.publisher(s, bus.key(robot, "estop"))
        self._pub_events = s.declare_publisher(bus.key(robot, "events"),
                                               encoding=zenoh.Encoding.APPLICATION_JSON,
                                               congestion_control=zenoh.CongestionControl.BLOCK)
        # One robot, one stream: dashboards are ordered by start time (the token's key); the
        # oldest drives, the others stand by until it is gone.
        self.token_id = f"{time.time_ns():019d}-{self.name}"
        self._dashboards: set[str] = set()
        self._other_controllers: set[str] = set()
        self._elect(self._existing_dashboards())
        self._subs = [
            s.declare_subscriber(bus.key(robot, "state"), self._on_state),
            s.declare_subscriber(bus.key(robot, "estop"), self._on_estop),
            s.declare_subscriber(bus.key(robot, "command/twist"),
                                 functools.partial(self._on_rate, "twist")),
            s.declare_subscriber(bus.key(robot, "command/joint_rates"),
                                 functools.partial(self._on_rate, "joint_rates")),
            s.liveliness().declare_subscriber(bus.key(robot, "alive/controller"),
                                              self._on_controller_alive, history=True),
            s.liveliness().declare_subscriber(bus.key(robot, "alive/dashboard/**"),
                                              self._on_dashboard_alive, history=True),
            s.liveliness().declare_subscriber(f"{bus.PREFIX}/*/alive/controller",
                                              self._on_any_controller, history=True),
        ]
        self._token = s.liveliness().declare_token(
            bus.key(robot, f"alive/dashboard/{self.token_id}"))
        pos_units, _ = bus.actuator_units(arm.actuator_kinds)
        act_continuous = [bool(arm.continuous[j]) and k == "rotary"
                          for k, j in zip(arm.actuator_kinds, arm.actuator_joints, strict=True)]
        self._templates = (
            bus.setpoint_template(robot=robot, kind="joints", names=arm.joint_names,
                                  units=["rad"] * arm.dof, source=self.name,
                                  continuous=arm.continuous),
            bus.setpoint_template(robot=robot, kind="actuators", names=arm.actuator_names,
                                  units=pos_units, actuator_kinds=arm.actuator_kinds,
                                  source=self.name, continuous=act_continuous),
        )

    # -- one robot, one stream -------------------------------------------------------------
    def _existing_dashboards(self) -> set[str]:
        """Dashboards already up for this robot (asked once before the first tick, so a second
        dashboard never publishes a single setpoint before it knows it must stand by)."""
        found = set()
        try:
            for reply in self.session.liveliness().get(
                    bus.key(self.arm.id, "alive/dashboard/**"), timeout=0.5):
                if reply.ok is not None:
                    found.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        except zenoh.ZError as exc:
            log.warning("could not ask for other dashboards: %s", exc)
        return found

    def _elect(self, others: set[str]) -> None:
        self._dashboards = {d for d in others if d != self.token_id}
        older = sorted(d for d in self._dashboards if d < self.token_id)
        active = older[0].split("-", 1)[1] if older else None
        if older and not self.commander.standby:
            log.warning("dashboard %s already drives %s: this one (%s) stands by until it is "
                        "gone", active, self.arm.id, self.name)
        self.commander.set_standby(bool(older), active)
        self.active_dashboard = active or self.name

    def _on_dashboard_alive(self, sample: zenoh.Sample) -> None:
        token = str(sample.key_expr).rsplit("/", 1)[-1]
        if token == self.token_id:
            return
        with self.lock:
            others = set(self._dashboards)
            if sample.kind == zenoh.SampleKind.PUT:
                others.add(token)
            else:
                others.discard(token)
            self._elect(others)

    def _on_any_controller(self, sample: zenoh.Sample) -> None:
        """Controllers of other robots on this network: said when ours is missing."""
        robot = str(sample.key_expr).split("/")[1]
        if robot == self.arm.id:
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                if robot not in self._other_controllers:
                    log.warning("a controller for %s is online on this network; this dashboard "
                                "drives %s", robot, self.arm.id)
                self._other_controllers.add(robot)
            else:
                self._other_controllers.discard(robot)

    # -- Zenoh callbacks (Zenoh's threads) -------------------------------------------------
    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            msg = bus.decode(sample.payload.to_bytes())
            q = np.asarray(msg["joints"]["position"], dtype=float)
            if q.shape != (self.arm.dof,) or not np.all(np.isfinite(q)):
                raise ValueError("bad joints")
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("ignored a malformed controller state: %s", exc)
            return
        with self.lock:
            if self.ros2 is None or self.ros2.native_state_allowed():  # ROS 2 hook
                self.commander.on_controller_state(msg, time.monotonic())

    def _on_controller_alive(self, sample: zenoh.Sample) -> None:
        with self.lock:
            if self.ros2 is not None:  # ROS 2 hook: it decides which controller counts
                self.ros2.on_native_token(sample.kind == zenoh.SampleKind.PUT, time.monotonic())
                return
            self.commander.on_controller_token(sample.kind == zenoh.SampleKind.PUT,
                                               time.monotonic())

    def _on_estop(self, sample: zenoh.Sample) -> None:
        """Any peer may raise the e-stop; only a reset through the commander releases it."""
        try:
            msg = bus.decode(sample.payload.to_bytes())
        except ValueError:
            return
        source = str(msg.get("source", "?"))[:200]
        if self.commander.standby and source == self.active_dashboard:
            with self.lock:  # the active dashboard's latch is the latch: no flapping
                self.commander.mirror_estop(msg.get("active") is True,
                                            str(msg.get("reason", ""))[:200], source,
                                            bus.now_ns())
            return
        if msg.get("active") is True and msg.get("source") != self.name:
            relayed = msg.get("dashboard") is not None  # a press our front (or another) relays
            with self.lock:
                self.commander.estop(str(msg.get("reason", "remote e-stop"))[:200],
                                     source if relayed else f"zenoh {source}", bus.now_ns(),
                                     record_repeat=False, press=_press_id(msg))

    def _on_rate(self, kind: str, sample: zenoh.Sample) -> None:
        """A rate command from any peer (``command/twist``, ``command/joint_rates``): read,
        then to the commander under the lock (cheap: a running rate motion just takes the new
        rates; the servo's work is done in the tick)."""
        now = time.monotonic()
        try:
            msg = bus.decode(sample.payload.to_bytes())
        except ValueError as exc:
            with self.lock:
                self.stats["rate_messages"] += 1
                self.stats["rate_malformed"] += 1
                self.stats["rate_refused"] += 1
                self.commander.refuse_rate(kind, f"zenoh command/{kind}",
                                           f"not a JSON object: {exc}"[:200], now)
            return
        name = msg.get("source")
        source = f"zenoh {name[:64]}" if isinstance(name, str) and name else \
            f"zenoh command/{kind}"
        with self.lock:
            self._rate(kind, msg, source, now)

    def _rate(self, kind: str, msg, source: str, now: float) -> Outcome:
        """Every rate command, from Zenoh or the front, takes this one path (lock held)."""
        st = self.stats
        st["rate_messages"] += 1
        out = self.commander.rate(kind, msg, source, now)
        if not out.accepted:
            st["rate_refused"] += 1
            if out.code is Code.BAD_INPUT:
                st["rate_malformed"] += 1
        return out

    # -- commands from the front (the reader thread) ---------------------------------------
    def _serve_front(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv()
            except (EOFError, OSError):
                self._on_front_gone()
                return
            if not (isinstance(msg, tuple) and len(msg) == 4 and msg[0] == "call"):
                log.warning("ignored a malformed message from the front")
                continue
            _, call_id, op, kwargs = msg
            try:
                result, status = self._handle(op, kwargs)
            except Exception as exc:  # a bad call must never take the stream down
                log.exception("front call %s failed", op)
                result = Outcome.refused(Code.BAD_INPUT, f"{type(exc).__name__}: {exc}")
                status = None
            # The status after the call travels with the answer: the caller's next look at the
            # state already shows what its command did.
            self.mailbox.reply(("reply", call_id, result, status))

    def _safety(self, settings: StreamSettings) -> Safety | None:
        """The safety envelope of the arm against the initial scene, its kernels compiled (or
        loaded from numba's cache) before the first tick."""
        if not settings.envelope:
            return None
        env = Envelope(self.arm, Scene.from_dict(settings.scene or {}))
        log.info("envelope ready: %d zones, margin %.3f m (kernels in %.2f s)",
                 len(env.scene.zones), settings.envelope_margin, env.warm_up())
        return Safety(env, self.tracker, margin=settings.envelope_margin)

    def _prepare(self, op: str, kw: dict):
        """The costly, pure part of a command, done before it takes the lock so the tick never
        waits on it: a motion's collision check (the kernels run without the GIL), a new
        scene's compilation. The commander uses the result, or redoes it if the scene changed
        in between."""
        c = self.commander
        if c.safety is None or op not in ("target", "elbow", "scene"):
            return None
        if op == "scene":
            return c.prepare_scene(kw["scene"])
        with self.lock:
            if c.lease_check(kw.get("lease"), time.monotonic()) is not None:
                return None  # refused anyway
            check = c.motion_check(kw["joints"], kw.get("path"))
        return check.run() if check is not None else None

    def _handle(self, op: str, kw: dict):
        prepared = self._prepare(op, kw)
        now = time.monotonic()
        c = self.commander
        with self.lock:
            recorded = len(c.pending_events)
            if op == "take":
                out = c.take(kw["holder"], kw["source"], now, bool(kw.get("force")))
            elif op == "renew":
                out = c.renew(kw.get("lease"), kw["source"], now)
            elif op == "release":
                out = c.release(kw.get("lease"), kw["source"], now)
            elif op == "target":
                out = c.target_joints(kw["joints"], kw.get("lease"), kw["source"], now,
                                      kw.get("kind", "target"), check=prepared)
            elif op == "elbow":
                out = c.elbow(kw["pose"], kw["elbow"], kw["joints"], kw.get("lease"),
                              kw["source"], now, kw.get("interval"), path=kw.get("path"),
                              check=prepared)
            elif op == "rate":
                out = self._rate(str(kw["kind"]), kw["msg"], kw["source"], now)
            elif op == "scene":
                out = c.set_scene(prepared or kw["scene"], kw.get("lease"), kw["source"], now)
            elif op == "get_scene":
                out = c.scene()
            elif op == "hold":
                out = c.hold(kw.get("reason", "hold requested"), kw["source"])
            elif op == "estop":
                c.estop(str(kw.get("reason", "operator"))[:200], kw["source"], bus.now_ns(),
                        press=kw.get("press"))
                out = Outcome(Code.OK, "e-stop latched")
            elif op == "check":
                out = c.lease_check(kw.get("lease"), now) or Outcome(Code.OK)
            elif op == "reset_estop":
                out = c.reset_estop(kw.get("lease"), kw["source"], now)
            elif op == "stop":
                c.hold("the dashboard is stopping", kw.get("source", "front"))
                self._stopping_t = now
                out = Outcome(Code.OK, "stopping with a hold")
            else:
                out = Outcome.refused(Code.BAD_INPUT, f"unknown op {op!r}")
            status = self._reply_status(now)
            if op == "scene":  # what GET /api/state says right after PUT /api/scene
                status["clearance"] = c.envelope_status()
            if len(c.pending_events) > recorded:  # GET /api/events right after shows them
                status["events"] = [e.to_dict(self.arm.id)
                                    for e in c.pending_events[recorded:]]
        return out, status

    def _reply_status(self, now: float) -> dict:
        """What changes with a command (lock held): target, lease, latch, mode. Light, so a
        command handled just before a deadline keeps the tick waiting for the GIL as short as
        can be; the front merges it into the last full status."""
        c, target = self.commander, self.tracker.target
        info = c.lease.info(now)
        self._status_made += 1
        return {"partial": True, "status_seq": self._status_made, "mode": c.mode,
                "standby": c.standby,
                "controller_online": c.controller.online, "estop": c.estop_latch.to_dict(),
                "lease": {**info.to_dict(), "digest": info.digest},
                "target": {"joints": target.tolist(), "version": self.tracker.version,
                           "elbow_move": self.tracker.elbow_move is not None}}

    def _on_front_gone(self) -> None:
        with self.lock:
            if not self._front_gone:
                self._front_gone = True
                lease = self.commander.lease
                lease.expire(math.inf)  # nobody can renew it any more
                self.commander.hold("the dashboard's front process went away", "stream")
                self._stopping_t = time.monotonic()

    # -- status for the front ----------------------------------------------------------------
    def _status(self, now: float) -> dict:
        """Everything the front shows (called with the lock held)."""
        c, arm = self.commander, self.arm
        last = self._last
        setpoint = None
        if last is not None:
            seq, stamp, sp = last
            setpoint = {
                "seq": seq, "stamp_ns": stamp, "mode": sp.mode, "at_target": sp.at_target,
                "joints": {"names": list(arm.joint_names), "position": sp.joints.tolist(),
                           "velocity": sp.joint_velocity.tolist()},
                "actuators": {"names": list(arm.actuator_names),
                              "position": sp.actuators.tolist(),
                              "velocity": sp.actuator_velocity.tolist()},
            }
        window = self._intervals
        rate = len(window) / sum(window) if len(window) > 2 and sum(window) > 0 else 0.0
        info = c.lease.info(now)
        target = self.tracker.target
        self._status_made += 1
        return {
            "status_seq": self._status_made,
            "robot": arm.id, "name": self.name, "epoch": c.epoch,
            "controller_online": c.controller.online,
            "estop": c.estop_latch.to_dict(), "mode": c.mode, "standby": c.standby,
            "active_dashboard": self.active_dashboard,
            "other_controllers": sorted(self._other_controllers),
            "rate_hz": self.rate_hz, "measured_rate_hz": rate,
            "lease": {**info.to_dict(), "digest": info.digest},
            "target": {"joints": target.tolist(), "version": self.tracker.version,
                       "elbow": float(arm.elbow(target)) if arm.redundant else None,
                       "elbow_move": self.tracker.elbow_move is not None},
            "setpoint": setpoint, "feedback": c.controller.feedback,
            "rate": self._rate_status(),
            "clearance": c.envelope_status(),
            "stream": {**self.stats, "refused": c.stats.refused, "accepted": c.stats.accepted,
                       "lease_lapses": c.stats.lease_lapses, "scheduling": self.scheduling,
                       "elbow_aborts": self.tracker.elbow_aborts,
                       "pid": _pid()},
        }

    def _rate_status(self) -> dict | None:
        """The rate motion, if one runs: what was commanded and how much of it is followed."""
        session, move = self.commander.rate_session, self.tracker.rate_move
        if session is None and move is None:
            return None
        out = {"active": session is not None and session.stopping is None,
               "source": session.source if session else None,
               "command": session.command if session else None,
               "messages": session.messages if session else 0,
               "stopping": session.stopping if session else None,
               "timeout_s": self.commander.rate_timeout_s}
        if move is not None:
            cond = move.cond
            out.update(scale=float(move.scale), limited_by=move.limited_by,
                       guard_scale=float(move.guard_scale),
                       cond=float(cond) if math.isfinite(cond) else None,
                       braking=bool(move.stopping), reason=move.reason)
        return out

    # -- the tick loop ---------------------------------------------------------------------
    def _compute(self, now: float) -> tuple[Setpoint, list, bool]:
        with self.lock:
            sp = self.commander.tick(now)
            events = self.commander.take_events() if self.commander.pending_events else []
            estop_changed, self.commander.estop_changed = self.commander.estop_changed, False
        return sp, events, estop_changed

    def _encode(self, sp: Setpoint) -> tuple[str, str]:
        cached = self._encoded
        sync = (self.commander.epoch, self.commander.synced_to)
        if cached is not None and cached[0] is sp and cached[3] == sync:  # at rest: the same
            return cached[1], cached[2]
        tj, ta = self._templates
        j = tj.fill(sp.mode, sp.joints, sp.joint_velocity, *sync)
        a = ta.fill(sp.mode, sp.actuators, sp.actuator_velocity, *sync)
        self._encoded = (sp, j, a, sync)
        return j, a

    def _publish_events(self, events) -> None:
        robot = self.arm.id
        for ev in events:
            if not ev.accepted or ev.kind.startswith("estop"):
                log.warning("%s", ev.log_line())
            elif ev.kind in MOTION_COMMANDS:  # many a second while dragging: the trail has them
                log.debug("%s", ev.log_line())
            else:
                log.info("%s", ev.log_line())
            try:
                self._pub_events.put(ev.encode(robot))
            except zenoh.ZError as exc:
                log.error("could not publish an event: %s", exc)

    def _publish_estop(self) -> None:
        e = self.commander.estop_latch
        try:
            self._pub_estop.put(bus.encode_estop(robot=self.arm.id, active=e.active,
                                                 reason=e.reason, source=self.name))
        except zenoh.ZError as exc:
            log.error("could not publish the e-stop: %s", exc)
        if self.ros2 is not None:  # ROS 2 hook
            self.ros2.publish_estop(e.active)

    def run(self) -> None:
        reader = threading.Thread(target=self._serve_front, name="stream-front", daemon=True)
        sender = threading.Thread(target=self.mailbox.run, name="stream-mailbox", daemon=True)
        # A command handler or a Zenoh callback holding the GIL when the tick wakes hands it
        # over within this (Python's default is 5 ms).
        sys.setswitchinterval(0.0002)
        self._stopping_t: float | None = None
        sender.start()
        self.conn.send(("ready", {"pid": _pid(), "scheduling": self.scheduling}))
        reader.start()
        gc.collect()
        gc.freeze()  # what exists now (modules, the model) is never scanned again
        log.info("streaming %s setpoints at %.0f Hz (%s)", self.arm.id, self.rate_hz,
                 self.scheduling)
        try:
            self._loop()
        finally:
            self._close()
            sender.join(2.0)  # the last replies (the answer to "stop") reach the front

    def _loop(self) -> None:
        dt = self.dt
        lead = min(COMPUTE_LEAD_S, COMPUTE_LEAD_FRACTION * dt)
        t0 = time.perf_counter() + dt
        tick = 0
        last_estop_pub = 0.0
        last_pub = None
        while True:
            deadline = t0 + tick * dt
            _sleep_until(deadline - lead)
            now = time.monotonic()
            sp, events, estop_changed = self._compute(now)
            j, a = self._encode(sp)
            if self.ros2 is not None:  # ROS 2 hook: its CDR before the deadline
                self.ros2.prepare(sp)
            _sleep_until(deadline)
            stamp = bus.now_ns()
            seq = tick + 1
            standby = self.commander.standby
            if not standby:  # one robot, one stream: a standing-by dashboard publishes nothing
                self._pub_joints.put(j % (seq, stamp))
                self._pub_actuators.put(a % (seq, stamp))
            t_pub = time.perf_counter()
            if self.ros2 is not None:  # ROS 2 hook: its puts right after the JSON ones
                self.ros2.publish(stamp)
            late = t_pub - deadline
            st = self.stats
            st["ticks"] += 1
            st["clamps"] += int(sp.clamped)
            if late > 0.5 * dt:
                st["late_ticks"] += 1
            if late > st["max_late_s"]:
                st["max_late_s"] = late
            if last_pub is not None:
                self._intervals.append(t_pub - last_pub)
            last_pub = t_pub
            self._last = (seq, stamp, sp)
            self._seq = seq
            if events:
                self._publish_events(events)
            latched = self.commander.estop_latch.active
            if not standby and (estop_changed or (latched and now - last_estop_pub > 1.0)):
                self._publish_estop()
                last_estop_pub = now
            # The full status for the front: at status_hz while anything moves, at 5 Hz at
            # rest (only the controller's feedback drifts then).
            resting = self.tracker.resting and not self.commander.pending_events
            if tick % (self._status_every * (self._rest_factor if resting else 1)) == 0:
                with self.lock:
                    status = self._status(now)
                self.mailbox.status(status)
            if self._stopping_t is not None and (self._at_rest(sp) or now - self._stopping_t
                                                 > 2.0):
                log.info("stream stopped with a hold")
                return
            tick += 1
            behind = int((time.perf_counter() - t0) / dt) - tick
            if behind * dt > MAX_CATCH_UP_S:  # stalled: skip ahead rather than burst, say so
                tick += behind
                st["skipped_ticks"] += behind

    @staticmethod
    def _at_rest(sp: Setpoint) -> bool:
        return sp.mode in (HOLD, ESTOP) and bool(np.all(np.abs(sp.actuator_velocity) < 1e-9))

    def _close(self) -> None:
        self._stop.set()
        try:
            if self.ros2 is not None:  # ROS 2 hook
                self.ros2.close()
            self._token.undeclare()
            for sub in self._subs:
                sub.undeclare()
        finally:
            self.session.close()
        self.mailbox.close()


def _press_id(msg: dict) -> str | None:
    press = msg.get("press")
    return str(press)[:64] if press is not None else None


def _pid() -> int:
    import os

    return os.getpid()


def _sleep_until(t: float) -> None:
    """Sleep until perf_counter() reaches t (the process's timer slack is 1 ns: plain sleeps
    are precise, and a SCHED_FIFO process must not spin)."""
    remaining = t - time.perf_counter()
    while remaining > 0:
        time.sleep(remaining)
        remaining = t - time.perf_counter()
