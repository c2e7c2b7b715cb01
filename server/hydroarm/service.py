"""The control service: targets in, a fixed-rate setpoint stream out, controller state back.

One object serves REST, the 3D console and the tests through the same calls
(``set_target_pose``, ``set_target_joints``, ``estop``, ``reset_estop``, ``snapshot``). The
motion generator runs in its own thread at the configured rate; every tick publishes
``setpoint/joints`` and ``setpoint/actuators`` with the same ``seq`` and ``stamp_ns``.
"""

from __future__ import annotations

import gc
import logging
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from . import bus
from .motion import ESTOP, HOLD, ElbowMove, MotionGenerator, Setpoint
from .robot import Robot

log = logging.getLogger("hydroarm.service")

#: After a stall the stream publishes the ticks it owes back to back, up to this much; beyond
#: it the ticks are skipped (seq jumps, ``stream.skipped_ticks`` counts them).
MAX_CATCH_UP_S = 0.05


@dataclass(frozen=True)
class TargetResult:
    """What became of a target: accepted (with the joints aimed at) or refused (why)."""

    accepted: bool
    joints: np.ndarray | None = None
    elbow: float | None = None
    reason: str | None = None


class ControlService:
    """Owns the motion generator, the Zenoh session and the stream thread."""

    def __init__(self, arm: Robot, config: zenoh.Config, rate_hz: float = 100.0,
                 controller_timeout_s: float = 1.0, name: str = "dashboard"):
        self.arm = arm
        self.rate_hz = float(rate_hz)
        self.controller_timeout_s = controller_timeout_s
        self.name = name
        self._config = config
        self._lock = threading.RLock()
        self._gen = MotionGenerator(arm, rate_hz, arm.home)
        self._target_q = arm.home.copy()
        self._target_pose: np.ndarray | None = None
        self._elbow_move: ElbowMove | None = None
        self._seq = 0
        self._last: tuple[int, int, Setpoint] | None = None
        self._feedback: dict | None = None
        self._feedback_t = 0.0
        self._controller_token = False
        self._online = False
        self._resync = True  # take the controller's measured state when it (re)appears
        self._estop = {"active": False, "reason": "", "source": "", "since_ns": None}
        self._stats = {"ticks": 0, "late_ticks": 0, "skipped_ticks": 0, "max_late_s": 0.0,
                       "clamps": 0, "refused_targets": 0}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        self._rate_window: list[float] = []
        self.listeners: list = []  # callables(event: str) for the UI

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> ControlService:
        robot = self.arm.id
        self._session = s = bus.open_session(self._config)
        self._pub_joints = bus.publisher(s, bus.key(robot, "setpoint/joints"))
        self._pub_actuators = bus.publisher(s, bus.key(robot, "setpoint/actuators"))
        self._pub_estop = bus.publisher(s, bus.key(robot, "estop"))
        self._subs = [
            s.declare_subscriber(bus.key(robot, "state"), self._on_state),
            s.declare_subscriber(bus.key(robot, "estop"), self._on_estop),
            s.liveliness().declare_subscriber(bus.key(robot, "alive/controller"),
                                              self._on_controller_alive, history=True),
        ]
        self._token = s.liveliness().declare_token(bus.key(robot, f"alive/{self.name}"))
        self._units = bus.actuator_units(self.arm.actuator_kinds)
        # The stream thread must get the interpreter within a fraction of a tick even while a
        # REST handler computes: Python's default switch interval is 5 ms.
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.2 / self.rate_hz, 0.0005))
        # A full garbage collection walks every live object while holding the interpreter;
        # over a large heap that is a stall of tens of ms. Objects alive at start-up (modules,
        # the model, meshes) are moved out of the collector's way.
        gc.freeze()
        self._thread = threading.Thread(target=self._run, name="hydroarm-stream", daemon=True)
        self._thread.start()
        log.info("streaming %s setpoints at %.0f Hz", robot, self.rate_hz)
        return self

    def stop(self) -> None:
        """End the stream with a hold: stop smoothly (at most 2 s), publish, close."""
        with self._lock:
            self._gen.hold()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and self._thread is not None and self._thread.is_alive():
            last = self._last
            if last is not None and last[2].mode in (HOLD, ESTOP) and np.all(
                    np.abs(last[2].actuator_velocity) < 1e-9):
                break
            time.sleep(0.01)
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10.0)  # never close the session under the stream
            if self._thread.is_alive():
                log.error("the stream thread did not stop; leaving the Zenoh session open")
                return
        if self._session is not None:
            try:
                self._token.undeclare()
                for sub in self._subs:
                    sub.undeclare()
            finally:
                self._session.close()
            self._session = None
        gc.unfreeze()  # give start-up's objects back to the collector
        log.info("stream stopped with a hold; Zenoh session closed")

    def __enter__(self) -> ControlService:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- commands (REST, UI, tests) -----------------------------------------------------------
    def _refuse_reason(self) -> str | None:
        if self._estop["active"]:
            return "e-stop is latched: reset it first"
        if not self._online:
            return "controller offline: holding"
        return None

    def set_target_pose(self, T: np.ndarray, elbow: float | None = None) -> TargetResult:
        """Move the tool to pose T (4x4); the elbow height (hrm7) held if given, else free.

        Refused (nothing changes) when out of reach, when it needs a branch change, on
        e-stop, or while the controller is offline.
        """
        T = np.asarray(T, dtype=float)
        with self._lock:
            reason = self._refuse_reason()
            q_ref = self._target_q.copy()
            settled = self._last is not None and self._last[2].at_target
        if reason is None and elbow is not None and self.arm.redundant and settled and \
                self._same_pose(T, self.arm.fk(q_ref)):
            return self._start_elbow_move(T, q_ref, float(elbow))
        if reason is None:
            choice = self.arm.solve_near(T, q_ref, elbow)
            reason = choice.reason
        if reason is not None:
            return self._refused(reason)
        with self._lock:
            reason = self._refuse_reason()  # may have changed while solving
            if reason is not None:
                return self._refused(reason)
            self._elbow_move = None
            aimed = self._gen.set_target(choice.joints)
            self._target_q = choice.joints
            self._target_pose = T
        return TargetResult(True, aimed, self._elbow_of(choice.joints))

    @staticmethod
    def _same_pose(A: np.ndarray, B: np.ndarray) -> bool:
        return bool(np.abs(A - B).max() < 1e-6)

    def _start_elbow_move(self, T: np.ndarray, q_ref: np.ndarray, z: float) -> TargetResult:
        """Elbow only, tool held: follow the self-motion manifold to z (see ElbowMove)."""
        z_now = float(self.arm.elbow(q_ref))
        intervals = self.arm.elbow_range(T, samples=241, include=(z_now, z))
        here = [iv for iv in intervals if iv[0] - 1e-9 <= z_now <= iv[1] + 1e-9]
        if not here or not here[0][0] - 1e-9 <= z <= here[0][1] + 1e-9:
            span = f" (reachable from here: [{here[0][0]:.3f}, {here[0][1]:.3f}] m)" if here \
                else ""
            return self._refused(f"elbow height {z:.3f} m can't be reached with the tool "
                                 f"held{span}")
        end = self.arm.solve_near(T, q_ref, z)
        if not end.ok:
            return self._refused(end.reason)
        with self._lock:
            reason = self._refuse_reason()
            if reason is not None:
                return self._refused(reason)
            self._elbow_move = ElbowMove(self._gen, T, self._gen.joints, z)
            self._target_q = end.joints
            self._target_pose = T
        return TargetResult(True, end.joints, z)

    def set_target_joints(self, q: np.ndarray) -> TargetResult:
        """Move to joints q (rad), which must be inside every joint and stroke limit."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.arm.dof,) or not np.all(np.isfinite(q)):
            return self._refused(f"joints must be {self.arm.dof} finite numbers (rad)")
        if not self.arm.within_limits(q):
            return self._refused("joints outside the joint or actuator limits")
        with self._lock:
            reason = self._refuse_reason()
            if reason is not None:
                return self._refused(reason)
            self._elbow_move = None
            aimed = self._gen.set_target(q)
            self._target_q = q.copy()
            self._target_pose = self.arm.fk(q)
        return TargetResult(True, aimed, self._elbow_of(q))

    def hold(self, reason: str = "hold requested") -> None:
        """Stop smoothly where the arm is (e.g. the operator's browser went away)."""
        with self._lock:
            self._elbow_move = None
            self._gen.hold()
            self._target_q = self._gen.joints.copy()
        log.info("holding: %s", reason)

    def estop(self, reason: str = "operator", source: str | None = None) -> None:
        """Latch the e-stop: the stream freezes at once; tell every peer."""
        with self._lock:
            first = not self._estop["active"]
            self._elbow_move = None
            self._gen.estop()
            if first:
                self._estop = {"active": True, "reason": reason, "source": source or self.name,
                               "since_ns": bus.now_ns()}
        if first:
            log.warning("E-STOP latched (%s)", reason)
            self._publish_estop()
            self._notify("estop")

    def reset_estop(self) -> bool:
        """Release a latched e-stop; the arm then holds where it is. False if none was set."""
        with self._lock:
            if not self._estop["active"]:
                return False
            self._gen.release()
            if self._feedback is not None and self._online:
                self._resync_from_feedback()
            self._target_q = self._gen.joints.copy()
            self._estop = {"active": False, "reason": "", "source": "", "since_ns": None}
        log.warning("e-stop reset: holding")
        self._publish_estop()
        self._notify("estop")
        return True

    # -- reading -------------------------------------------------------------------------
    @property
    def controller_online(self) -> bool:
        return self._online

    @property
    def estop_active(self) -> bool:
        return bool(self._estop["active"])

    def last_setpoint(self) -> tuple[int, int, Setpoint] | None:
        return self._last

    def feedback(self) -> dict | None:
        return self._feedback

    def target_joints(self) -> np.ndarray:
        with self._lock:
            return self._target_q.copy()

    def snapshot(self) -> dict:
        """Everything GET /api/state reports."""
        arm = self.arm
        with self._lock:
            last, fb, estop = self._last, self._feedback, dict(self._estop)
            target_q = self._target_q.copy()
            aimed = target_q if self._elbow_move is not None else self._gen.target_joints
            stats = dict(self._stats)
            window = list(self._rate_window)
        setpoint = None
        if last is not None:
            seq, stamp, sp = last
            setpoint = {
                "seq": seq, "stamp_ns": stamp, "mode": sp.mode, "at_target": sp.at_target,
                "joints": {"names": list(arm.joint_names), "position": sp.joints.tolist(),
                           "velocity": sp.joint_velocity.tolist()},
                "actuators": {"names": list(arm.actuator_names), "position": sp.actuators.tolist(),
                              "velocity": sp.actuator_velocity.tolist()},
            }
        rate = (len(window) - 1) / (window[-1] - window[0]) if len(window) > 2 else 0.0
        return {
            "robot": arm.id, "controller_online": self._online, "estop": estop,
            "mode": setpoint["mode"] if setpoint else HOLD,
            "rate_hz": self.rate_hz, "measured_rate_hz": rate,
            "target": {"joints": target_q.tolist(), "aimed": aimed.tolist(),
                       "elbow": self._elbow_of(target_q)},
            "setpoint": setpoint, "feedback": fb, "stream": stats,
        }

    # -- internals -----------------------------------------------------------------------------
    def _elbow_of(self, q: np.ndarray) -> float | None:
        return float(self.arm.elbow(q)) if self.arm.redundant else None

    def _refused(self, reason: str) -> TargetResult:
        self._stats["refused_targets"] += 1
        return TargetResult(False, reason=reason)

    def _notify(self, event: str) -> None:
        for fn in list(self.listeners):
            try:
                fn(event)
            except Exception:  # a UI listener must never break the service
                log.exception("listener failed")

    def _publish_estop(self) -> None:
        e = self._estop
        try:
            self._pub_estop.put(bus.encode_estop(robot=self.arm.id, active=bool(e["active"]),
                                                 reason=str(e["reason"]),
                                                 source=str(e["source"] or self.name)))
        except zenoh.ZError as exc:
            log.error("could not publish the e-stop: %s", exc)

    def _on_estop(self, sample: zenoh.Sample) -> None:
        """Any peer may raise the e-stop; only our own reset releases it."""
        try:
            msg = bus.decode(sample.payload.to_bytes())
        except ValueError:
            return
        if msg.get("active") is True and msg.get("source") != self.name:
            self.estop(str(msg.get("reason", "remote e-stop")), str(msg.get("source", "remote")))

    def _on_state(self, sample: zenoh.Sample) -> None:
        try:
            msg = bus.decode(sample.payload.to_bytes())
            q = np.asarray(msg["joints"]["position"], dtype=float)
            if q.shape != (self.arm.dof,) or not np.all(np.isfinite(q)):
                raise ValueError("bad joints")
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("ignored a malformed controller state: %s", exc)
            return
        with self._lock:
            self._feedback = msg
            self._feedback_t = time.monotonic()
            if self._controller_token and not self._online:
                self._set_online(True)

    def _on_controller_alive(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            self._controller_token = alive
            if not alive and self._online:
                self._set_online(False, "its liveliness token went away")
            elif alive and not self._online and self._feedback is not None and (
                    time.monotonic() - self._feedback_t < self.controller_timeout_s):
                self._set_online(True)

    def _set_online(self, online: bool, why: str = "") -> None:
        """Called with the lock held."""
        self._online = online
        if online:
            log.info("controller online")
            if self._resync and not self._estop["active"]:
                self._resync_from_feedback()
            self._resync = False
        else:
            log.warning("controller OFFLINE (%s): holding", why)
            self._elbow_move = None
            self._gen.hold()
            self._target_q = self._gen.joints.copy()
            self._resync = True
        self._notify("controller")

    def _resync_from_feedback(self) -> None:
        """Bumpless start: command where the arm really is (lock held)."""
        q = np.asarray(self._feedback["joints"]["position"], dtype=float)
        if not self.arm.within_limits(q):
            q = self.arm.joints_from_actuators(np.clip(
                self.arm.actuators(q), self._gen.lo, self._gen.hi))
        self._gen.reset(q)
        self._target_q = self._gen.joints.copy()

    def _run(self) -> None:
        """The stream: at each tick compute the setpoint, publish it, then sleep.

        ``seq`` counts scheduled ticks: if the machine stalls and ticks are skipped, the gap
        shows in ``seq`` (and in ``stream.skipped_ticks``), it is not hidden.
        """
        dt = 1.0 / self.rate_hz
        arm, robot = self.arm, self.arm.id
        joint_units = ["rad"] * arm.dof
        pos_units, _ = self._units
        t0 = time.perf_counter()
        tick = 0
        last_estop_pub = 0.0
        while not self._stop.is_set():
            _sleep_until(t0 + tick * dt)
            late = time.perf_counter() - (t0 + tick * dt)
            now = time.monotonic()
            with self._lock:
                if self._online and now - self._feedback_t > self.controller_timeout_s:
                    self._set_online(False, f"no state for {self.controller_timeout_s} s")
                sp = self._next_setpoint()
            stamp = bus.now_ns()
            seq = self._seq = tick + 1
            self._pub_joints.put(bus.encode_setpoint(
                robot=robot, seq=seq, stamp_ns=stamp, kind="joints", mode=sp.mode,
                names=arm.joint_names, position=sp.joints, velocity=sp.joint_velocity,
                units=joint_units))
            self._pub_actuators.put(bus.encode_setpoint(
                robot=robot, seq=seq, stamp_ns=stamp, kind="actuators", mode=sp.mode,
                names=arm.actuator_names, position=sp.actuators, velocity=sp.actuator_velocity,
                units=pos_units, actuator_kinds=arm.actuator_kinds))
            with self._lock:
                self._last = (seq, stamp, sp)
                st = self._stats
                st["ticks"] += 1
                st["clamps"] += int(sp.clamped)
                if late > 0.5 * dt:
                    st["late_ticks"] += 1
                st["max_late_s"] = max(st["max_late_s"], late)
                self._rate_window.append(now)
                if len(self._rate_window) > max(20, int(self.rate_hz)):
                    del self._rate_window[0]
            if self._estop["active"] and now - last_estop_pub > 1.0:
                self._publish_estop()
                last_estop_pub = now
            tick += 1
            behind = int((time.perf_counter() - t0) / dt) - tick
            if behind * dt > MAX_CATCH_UP_S:  # stalled: skip ahead rather than burst, say so
                tick += behind
                self._stats["skipped_ticks"] += behind

    def _next_setpoint(self) -> Setpoint:
        """One tick: the elbow move if one runs (lock held), else ordinary tracking."""
        move = self._elbow_move
        if move is None:
            return self._gen.step()
        try:
            sp = self._gen.follow(move.step())
        except ValueError as exc:
            # Stop on the manifold (a braking stop in actuator space would move the tool).
            log.warning("elbow move stopped: %s", exc)
            move.done = True
            self._target_q = move.q.copy()
            sp = None
        if move.done:
            self._elbow_move = None
            self._gen.reset(move.q)  # at rest where the path ended (residual speed ~1e-6)
            self._gen.set_target(move.q)
            if sp is None:
                sp = self._gen.step()
        return sp


def _sleep_until(t: float) -> None:
    """Sleep until perf_counter() reaches t: coarse sleep, then a short spin for the last 0.4 ms."""
    while True:
        remaining = t - time.perf_counter()
        if remaining <= 0:
            return
        if remaining > 0.0006:
            time.sleep(remaining - 0.0004)
        else:
            time.sleep(0)  # yield the GIL while spinning
