"""The front process's view of the arm: what REST and the console call.

``Dashboard`` starts the setpoint stream in its own process (``hydroarm.stream``) and turns
requests into commands for it: the expensive parts (IK for pose targets, the elbow's
feasible interval) run here, in the front, and only a joint target crosses to the stream,
where the ``Commander`` decides. Every call names its source (who asked) and carries the
control lease where moving is asked for; every outcome is an ``Outcome`` with a ``Code``.

It also owns the front's Zenoh session: e-stops are published on the ``estop`` key straight
to the controller and the stream (and told to the stream over the pipe as well), and the
audit ``events`` of both processes are collected into an ``EventLog``.
"""

from __future__ import annotations

import logging
import os
import secrets
import socket
import threading
import time
import uuid
from collections.abc import Callable

import numpy as np
import zenoh

from . import bus
from .command import Code, Event, EventLog, Outcome, digest
from .envelope import DEFAULT_MARGIN, Envelope, Scene
from .motion import Margins, actuator_bounds, self_motion_samples
from .robot import Robot
from .stream.client import StreamClient
from .stream.protocol import StreamSettings, stream_zenoh_config

log = logging.getLogger("hydroarm.dashboard")


def default_stream_cpu() -> int | None:
    """The last CPU this process may use, if it may use two or more (the stream's own)."""
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[-1] if len(cpus) >= 2 else None


def _code_of_choice(reason: str) -> Code:
    if "branch" in reason:
        return Code.BRANCH_CHANGE
    return Code.OUT_OF_REACH


class Dashboard:
    """REST and the console talk to this; it talks to the stream process."""

    def __init__(self, arm: Robot, config: zenoh.Config, *, rate_hz: float = 100.0,
                 lease_ttl_s: float = 5.0, controller_timeout_s: float = 1.0,
                 name: str | None = None, stream_cpu: int | str | None = "auto",
                 scheduling: str = "auto", log_level: str | None = None,
                 stream_options: dict | None = None,
                 scene: Scene | None = None, envelope_margin: float = DEFAULT_MARGIN,
                 envelope: bool = True):
        self.arm = arm
        self.rate_hz = float(rate_hz)
        self.lease_ttl_s = float(lease_ttl_s)
        self.name = name or f"dashboard-{socket.gethostname()}-{os.getpid()}-{secrets.token_hex(2)}"
        self._config = config
        cpu = default_stream_cpu() if stream_cpu == "auto" else stream_cpu
        self._settings = dict(
            robot=str(arm.model.path), rate_hz=self.rate_hz, lease_ttl_s=self.lease_ttl_s,
            controller_timeout_s=controller_timeout_s, name=self.name, cpu=cpu,
            scheduling=scheduling,
            log_level=log_level or logging.getLevelName(logging.getLogger().level),
            envelope=envelope, scene=(scene or Scene()).to_dict(),
            envelope_margin=float(envelope_margin))
        #: The front's copy of the envelope (the console colours links by clearance with it),
        #: kept on the stream's scene; built in ``start``, numpy (``compiled=False``).
        self.envelope: Envelope | None = None
        self._scene_version = -1
        self._initial_scene = scene or Scene()
        self.envelope_margin = float(envelope_margin)
        self._settings.update(stream_options or {})  # more StreamSettings, e.g. the ROS 2 ones
        self.events = EventLog()
        self._bounds = actuator_bounds(arm, Margins())  # those the stream's generator keeps
        self._reachable_cache: tuple | None = None
        self.stream: StreamClient | None = None
        self.session: zenoh.Session | None = None
        self._target_reply: tuple[int, np.ndarray] | None = None  # (version, joints)
        self._lock = threading.Lock()
        self.listeners: list[Callable[[dict], None]] = []  # status pushes (console, SSE)
        self._stopping = False

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> Dashboard:
        if self._settings["envelope"]:
            # The front's copy runs on numpy (the console asks it a few times a second): no
            # compiled kernels to load here; the stream process loads them (or compiles them,
            # the first time on a machine) before its first tick.
            self.envelope = Envelope(self.arm, self._initial_scene, compiled=False)
            self._scene_version = 0
        self._start_stream()
        return self

    def _start_stream(self) -> None:
        s = self.session = bus.open_session(self._config)
        robot = self.arm.id
        self._pub_estop = bus.publisher(s, bus.key(robot, "estop"))
        self._pub_events = s.declare_publisher(bus.key(robot, "events"),
                                               encoding=zenoh.Encoding.APPLICATION_JSON,
                                               congestion_control=zenoh.CongestionControl.BLOCK)
        self._sub_events = s.declare_subscriber(bus.key(robot, "events"), self._on_event)
        settings = StreamSettings(zenoh_config_json=stream_zenoh_config(str(self._config)),
                                  **self._settings)
        self.stream = StreamClient(settings)
        self.stream.listeners.append(self._on_status)
        self.stream.down_listeners.append(self._on_stream_down)
        self.stream.event_listeners.append(self.events.add)
        try:
            self.stream.start()
        except Exception:
            self._close_session()
            raise
        log.info("stream process %s (%s)", self.stream.pid, self.stream.info.get("scheduling"))

    def stop(self) -> None:
        """End the stream with a hold, then close the front's Zenoh session."""
        self._stopping = True
        if self.stream is not None:
            self.stream.stop()
        self._close_session()

    def _close_session(self) -> None:
        if self.session is not None:
            try:
                self._sub_events.undeclare()
            finally:
                self.session.close()
            self.session = None

    def __enter__(self) -> Dashboard:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- status ------------------------------------------------------------------------------
    @property
    def status(self) -> dict | None:
        return self.stream.status if self.stream is not None else None

    @property
    def stream_alive(self) -> bool:
        return self.stream is not None and self.stream.alive

    @property
    def controller_online(self) -> bool:
        st = self.status
        return bool(self.stream_alive and st and st["controller_online"])

    @property
    def estop_active(self) -> bool:
        st = self.status
        return bool(st and st["estop"]["active"])

    def wait_status(self, timeout: float = 5.0) -> dict:
        """The next status from the stream (after now)."""
        n = self.stream.status_count
        deadline = time.monotonic() + timeout
        while self.stream.status_count == n and time.monotonic() < deadline:
            time.sleep(0.002)
        return self.status

    def _on_status(self, status: dict) -> None:
        for fn in list(self.listeners):
            try:
                fn(status)
            except Exception:
                log.exception("status listener failed")

    def _on_stream_down(self, reason: str) -> None:
        if self.session is not None and not self._stopping:
            self._record(Event("stream", "front", Code.STREAM_DOWN, reason))
        for fn in list(self.listeners):
            try:
                fn(self.snapshot())
            except Exception:
                log.exception("status listener failed")

    def target_joints(self) -> np.ndarray:
        """Where the arm is going (the newest of the stream's status and our last command)."""
        st = self.status
        with self._lock:
            reply = self._target_reply
        if st is None:
            return self.arm.home.copy() if reply is None else reply[1].copy()
        t = st["target"]
        if reply is not None and reply[0] > t["version"]:
            return reply[1].copy()
        return np.asarray(t["joints"], dtype=float)

    def snapshot(self) -> dict:
        """Everything ``GET /api/state`` reports."""
        st = self.status
        alive = self.stream_alive
        if st is None:
            return {"robot": self.arm.id, "name": self.name, "controller_online": False,
                    "estop": {"active": False, "reason": "", "source": "", "since_ns": None},
                    "mode": "hold", "stream_alive": alive,
                    "stream_down": None if alive else self.stream.down,
                    "setpoint": None, "feedback": None, "target": None, "lease": None}
        lease = {k: v for k, v in st["lease"].items() if k != "digest"}
        target = dict(st["target"])
        if self.arm.redundant:
            target["elbow_reachable"] = self._reachable_elbows(st["target"])
        if lease["expires_in_s"] is not None:
            lease["expires_in_s"] = max(0.0, lease["expires_in_s"] - self.stream.status_age_s)
        return {**{k: v for k, v in st.items() if k not in ("lease", "target")},
                "lease": lease, "target": target,
                "controller_online": bool(alive and st["controller_online"]),
                "stream_alive": alive, "stream_down": None if alive else
                self.stream.down, "status_age_s": self.stream.status_age_s}

    # -- the audit trail ---------------------------------------------------------------------
    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            self.events.add(bus.decode(sample.payload.to_bytes()))
        except ValueError:
            log.warning("ignored a malformed event")

    def _record(self, event: Event) -> None:
        """An event decided here, in the front (refused before reaching the stream)."""
        (log.warning if not event.accepted else log.info)("%s", event.log_line())
        self.events.add(event.to_dict(self.arm.id))  # here at once; its Zenoh copy is dropped
        try:
            self._pub_events.put(event.encode(self.arm.id))
        except (zenoh.ZError, AttributeError) as exc:
            log.error("could not publish an event: %s", exc)

    def refuse(self, kind: str, source: str, code: Code, detail: str = "") -> Outcome:
        """Refuse a request here and record it (auth, Host/Origin, bad input...)."""
        out = Outcome.refused(code, detail)
        self._record(Event(kind, source, code, out.message))
        return out

    # -- the lease ---------------------------------------------------------------------------
    def _call(self, op: str, **kw) -> Outcome:
        if self.stream is None:
            return Outcome.refused(Code.STREAM_DOWN, "not started")
        return self.stream.call(op, **kw)

    def take_control(self, holder: str, source: str, force: bool = False) -> Outcome:
        return self._call("take", holder=holder, source=source, force=force)

    def renew(self, lease: str | None, source: str) -> Outcome:
        return self._call("renew", lease=lease, source=source)

    def release(self, lease: str | None, source: str) -> Outcome:
        return self._call("release", lease=lease, source=source)

    def control(self) -> dict:
        """Who holds the lease (never its value)."""
        snap = self.snapshot()
        return snap["lease"] or {"holder": None, "serial": 0, "ttl_s": self.lease_ttl_s,
                                 "expires_in_s": None}

    def _gate(self, lease: str | None, kind: str, source: str) -> Outcome | None:
        """The refusal a moving command gets before any work is spent on it, or None.

        A quick look at the stream's last status; when it says no, the stream itself is
        asked (a status may lag a take by a few ms), and its word is final.
        """
        st = self.status
        if not self.stream_alive:
            return self.refuse(kind, source, Code.STREAM_DOWN,
                               (self.stream.down or "") if self.stream else "")
        ok = (st is not None and not st["standby"] and not st["estop"]["active"]
              and st["controller_online"] and lease and st["lease"]["digest"] == digest(lease)
              and (st["lease"]["expires_in_s"] or 0) > self.stream.status_age_s)
        if ok:
            return None
        out = self._call("check", lease=lease)
        if out.accepted:
            return None
        self._record(Event(kind, source, out.code, out.message, out.holder))
        return out

    # -- moving ------------------------------------------------------------------------------
    def _sent(self, out: Outcome) -> Outcome:
        if out.accepted and out.joints is not None and out.version is not None:
            with self._lock:
                self._target_reply = (out.version, np.asarray(out.joints, dtype=float))
        return out

    def set_target_joints(self, q: np.ndarray, lease: str | None, source: str,
                          kind: str = "target") -> Outcome:
        """Move to joints q (rad); the stream checks the limits."""
        refusal = self._gate(lease, kind, source)
        if refusal is not None:
            return refusal
        q = np.asarray(q, dtype=float)
        return self._sent(self._call("target", joints=q, lease=lease, source=source, kind=kind))

    def set_target_pose(self, T: np.ndarray, elbow: float | None, lease: str | None,
                        source: str, kind: str = "target") -> Outcome:
        """Move the tool to pose T (4x4), on the current IK branch; hrm7: ``elbow`` holds z4,
        None lets it float (least joint motion)."""
        refusal = self._gate(lease, kind, source)
        if refusal is not None:
            return refusal
        if elbow is not None and not self.arm.redundant:
            return self.refuse(kind, source, Code.NOT_REDUNDANT)
        choice = self.arm.solve_near(np.asarray(T, dtype=float), self.target_joints(), elbow)
        if not choice.ok:
            code = _code_of_choice(choice.reason)
            out = Outcome(code, choice.reason)
            self._record(Event(kind, source, code, choice.reason))
            return out
        return self._sent(self._call("target", joints=choice.joints, lease=lease,
                                     source=source, kind=kind))

    def set_elbow(self, z4: float, lease: str | None, source: str) -> Outcome:
        """hrm7: the elbow to height z4 (m) with the tool held still at the current target pose
        (along the self-motion manifold). While an elbow move runs, a new height continues it."""
        kind = "elbow"
        if not self.arm.redundant:
            return self.refuse(kind, source, Code.NOT_REDUNDANT)
        refusal = self._gate(lease, kind, source)
        if refusal is not None:
            return refusal
        z4 = float(z4)
        if not np.isfinite(z4):
            return self.refuse(kind, source, Code.BAD_INPUT, "elbow must be a finite number (m)")
        q_ref = self.target_joints()
        T = self.arm.fk(q_ref)
        here = self.elbow_interval(q_ref)
        if here is None or not here[0] <= z4 <= here[1]:
            span = f"{z4:.4f} m; reachable from here: [{here[0]:.4f}, {here[1]:.4f}] m" \
                if here else f"{z4:.4f} m"
            return self.refuse(kind, source, Code.ELBOW_UNREACHABLE, span)
        end = self.arm.solve_near(T, q_ref, z4)
        if not end.ok or not np.all(self._bounds[0] - 1e-9 <= self.arm.actuators(end.joints)) \
                or not np.all(self.arm.actuators(end.joints) <= self._bounds[1] + 1e-9):
            return self.refuse(kind, source, Code.ELBOW_UNREACHABLE,
                               end.reason or "outside the generator's bounds")
        path = None
        if self.envelope is not None:  # the stream checks the self-motion's samples too
            try:
                path = self_motion_samples(self.arm, T, q_ref, z4)[1:-1]
            except ValueError as exc:
                return self.refuse(kind, source, Code.ELBOW_UNREACHABLE, str(exc))
        return self._sent(self._call("elbow", pose=T, elbow=z4, joints=end.joints, lease=lease,
                                     source=source, interval=here, path=path))

    def _reachable_elbows(self, target: dict) -> list[float] | None:
        """``elbow_interval`` of the target, cached per target (the snapshot is read often)."""
        key = (target["version"], tuple(target["joints"]))
        cached = self._reachable_cache
        if cached is None or cached[0] != key:
            iv = self.elbow_interval(np.asarray(target["joints"], dtype=float))
            cached = self._reachable_cache = (key, None if iv is None else list(iv))
        return cached[1]

    def elbow_interval(self, q: np.ndarray) -> tuple[float, float] | None:
        """hrm7: the elbow heights reachable from q with the tool held: the feasible z4
        interval of q's branch that holds q's own z4, under the same bounds the motion
        generator keeps (its margins), so what is reported here is what the stream flies."""
        z_now = float(self.arm.elbow(q))
        branch = self.arm.branch(q)
        for lo, hi, b in self.arm.elbow_range(self.arm.fk(q), self._bounds, branches=True,
                                              include=(z_now,)):
            if b == branch and lo - 1e-9 <= z_now <= hi + 1e-9:
                return lo, hi
        return None

    # -- the scene (ground and keep-out zones) ----------------------------------------------
    def scene(self) -> dict | None:
        """The stream's current scene (REST shape), None if it runs without an envelope."""
        if self.envelope is None:
            return None
        self._sync_scene()
        return self.envelope.scene.to_dict()

    @property
    def known_scene_version(self) -> int:
        """The version of the scene the front's envelope has (-1: no envelope)."""
        return self._scene_version

    def scene_version(self) -> int:
        """The stream's scene version (from its last status)."""
        st = self.status
        clearance = (st or {}).get("clearance")
        return clearance["scene_version"] if clearance else self._scene_version

    def _sync_scene(self) -> None:
        """Follow the stream's scene if it changed since we last looked."""
        if self.scene_version() == self._scene_version:
            return
        out = self._call("get_scene")
        if out.accepted and out.data is not None and out.version is not None:
            self._set_front_scene(out.data, out.version)

    def _set_front_scene(self, data: dict, version: int) -> None:
        with self._lock:
            if version > self._scene_version and self.envelope is not None:
                self.envelope = self.envelope.with_scene(Scene.from_dict(data))
                self._scene_version = version

    def set_scene(self, scene: Scene | dict, lease: str | None, source: str) -> Outcome:
        """Replace the ground and keep-out zones (needs the lease); the stream swaps it in at
        once. A scene the arm already violates is accepted: then only motions that increase
        the clearance are allowed."""
        data = scene.to_dict() if isinstance(scene, Scene) else scene
        out = self._call("scene", scene=data, lease=lease, source=source)
        if out.accepted and out.data is not None and out.version is not None:
            self._set_front_scene(out.data, out.version)
        return out

    def reset_estop(self, lease: str | None, source: str) -> Outcome:
        return self._call("reset_estop", lease=lease, source=source)

    # -- rate control (boom-tip) -------------------------------------------------------------
    def rate(self, kind: str, msg: dict, lease: str | None, source: str) -> Outcome:
        """A rate command (``kind`` "twist" or "joint_rates", ``msg`` the JSON of the Zenoh
        key ``command/<kind>``) with this lease: the stream takes it down the same path as one
        from Zenoh. Send it again within the dead-man timeout (~50 Hz) to keep moving.
        Nothing is checked or recorded here: the stream refuses (throttled), so a 50 Hz
        stick without the lease does not flood the audit trail."""
        if kind not in ("twist", "joint_rates") or not isinstance(msg, dict):
            return Outcome.refused(Code.BAD_INPUT, "a rate command is a twist or joint rates")
        return self._call("rate", kind=kind, msg={**msg, "lease": lease}, source=source)

    # -- stopping: open to everyone ----------------------------------------------------------
    def estop(self, reason: str, source: str) -> Outcome:
        """Latch the e-stop: over Zenoh to the controller and the stream at once, and over the
        pipe to the stream (which records the press once)."""
        reason = str(reason)[:200]
        press = uuid.uuid4().hex
        try:
            self._pub_estop.put(bus.encode_estop(robot=self.arm.id, active=True, reason=reason,
                                                 source=source, dashboard=self.name,
                                                 press=press))
        except (zenoh.ZError, AttributeError) as exc:
            log.error("could not publish the e-stop on Zenoh: %s", exc)
        return self._call("estop", reason=reason, source=source, press=press)

    def hold(self, reason: str, source: str) -> Outcome:
        return self._call("hold", reason=reason, source=source)
