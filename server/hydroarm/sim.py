"""The simulated hydraulic controller: just another Zenoh peer.

It subscribes to ``setpoint/actuators`` and ``estop``, moves each actuator like a
valve-controlled cylinder or rotary actuator (velocity feed-forward plus a first-order position
loop, speed-limited, with a small leakage drift), maps actuators back to joints, publishes
``state`` at its own rate, and declares ``alive/controller``. If setpoints stop for longer
than its watchdog, or on e-stop, it holds: valves closed, only leakage moves the arm.

One source: it follows the setpoints of one dashboard (their ``source``) and ignores any other
until that one has been silent for the watchdog time or its ``alive/dashboard/<id>`` token is
gone; an e-stop release is taken only from the dashboard it follows (anyone may latch one).
This is the controller contract of the README.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from . import bus
from .robot import Robot

log = logging.getLogger("hydroarm.sim")

#: The joint velocities are solved from the actuator speeds with the Jacobian at q; at rest the
#: arm only creeps (leakage), so one Jacobian serves until a joint moved this far (rad): a
#: relative error in the reported velocity of about this size, none in the positions.
JACOBIAN_REUSE_RAD = 1e-4


@dataclass(frozen=True)
class SimSettings:
    rate_hz: float = 100.0  # state publishing and integration rate
    watchdog_s: float = 0.25  # hold if no setpoint for this long
    time_constant_s: float = 0.05  # position loop
    leak_cylinder_m_s: float = 5e-5  # retracting drift of each cylinder under load
    leak_rotary_rad_s: float = 2e-5


def step_actuators(x: np.ndarray, x_cmd: np.ndarray | None, v_cmd: np.ndarray | None,
                   holding: bool, dt: float, settings: SimSettings, max_speed: np.ndarray,
                   limits: np.ndarray, leak: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One integration step of the actuator servo model: new positions and velocities."""
    if holding or x_cmd is None:
        v = np.zeros_like(x)
    else:
        v = v_cmd + (x_cmd - x) / settings.time_constant_s
        v = np.clip(v, -max_speed, max_speed)
    v = v - leak
    x_new = np.clip(x + v * dt, limits[:, 0], limits[:, 1])
    return x_new, (x_new - x) / dt


class SimulatedController:
    """A controller peer on its own Zenoh session and thread."""

    def __init__(self, arm: Robot, config: zenoh.Config, settings: SimSettings = SimSettings(),
                 q0: np.ndarray | None = None):
        self.arm = arm
        self.settings = settings
        self._config = config
        self._lock = threading.Lock()
        self._x = arm.actuators(arm.home if q0 is None else q0)
        self._xd = np.zeros_like(self._x)
        self._cmd: tuple[np.ndarray, np.ndarray, int, float] | None = None  # x, v, seq, t
        self._following: str | None = None  # the dashboard whose setpoints it follows
        self._ignored: set[str] = set()
        self._estop = False
        self.instance = f"sim-{socket.gethostname()}-{os.getpid()}-{time.time_ns() % 10**9}"
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._session: zenoh.Session | None = None
        kinds = arm.actuator_kinds
        continuous = np.array([k == "rotary" and bool(arm.continuous[j])
                               for k, j in zip(kinds, arm.actuator_joints, strict=True)])
        self._limits = np.where(continuous[:, None], [[-np.inf, np.inf]], arm.actuator_limits)
        self._leak = np.array([settings.leak_rotary_rad_s if k == "rotary"
                               else settings.leak_cylinder_m_s for k in kinds])

    # -- lifecycle -------------------------------------------------------------------------
    def start(self) -> SimulatedController:
        robot = self.arm.id
        self._session = bus.open_session(self._config)
        s = self._session
        self._state_pub = bus.publisher(s, bus.key(robot, "state"))
        self._subs = [
            s.declare_subscriber(bus.key(robot, "setpoint/actuators"), self._on_setpoint),
            s.declare_subscriber(bus.key(robot, "estop"), self._on_estop),
            s.liveliness().declare_subscriber(bus.key(robot, "alive/dashboard/**"),
                                              self._on_dashboard_alive),
        ]
        self._token = s.liveliness().declare_token(bus.key(robot, "alive/controller"))
        self._thread = threading.Thread(target=self._run, name="hydroarm-sim", daemon=True)
        self._thread.start()
        log.info("simulated controller for %s running at %.0f Hz", robot, self.settings.rate_hz)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._session is not None:
            try:
                self._token.undeclare()
                for sub in self._subs:
                    sub.undeclare()
                self._state_pub.undeclare()
            finally:
                self._session.close()
            self._session = None

    def __enter__(self) -> SimulatedController:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- callbacks (Zenoh threads) -----------------------------------------------------------
    def _on_setpoint(self, sample: zenoh.Sample) -> None:
        try:
            msg = bus.decode(sample.payload.to_bytes())
            if msg.get("names") != list(self.arm.actuator_names):
                raise ValueError("actuator names do not match this arm")
            x = np.asarray(msg["position"], dtype=float)
            v = np.asarray(msg["velocity"], dtype=float)
            if x.shape != self._x.shape or v.shape != x.shape or not (
                    np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
                raise ValueError("bad position/velocity arrays")
            seq = int(msg["seq"])
            source = str(msg.get("source", ""))
            synced_to = msg.get("controller", self.instance)
        except (ValueError, KeyError, TypeError) as exc:
            log.warning("ignored a malformed setpoint: %s", exc)
            return
        now = time.monotonic()
        with self._lock:  # Zenoh keeps one publisher's order: the latest arrival wins
            cmd = self._cmd
            silent = cmd is None or now - cmd[3] > self.settings.watchdog_s
            if self._following is None or (source != self._following and silent):
                if self._following != source:
                    log.info("following the setpoints of %s", source or "(no source)")
                self._following = source
                self._ignored.discard(source)
            if source != self._following:
                if source not in self._ignored:
                    self._ignored.add(source)
                    log.warning("ignoring setpoints from %s: following %s", source,
                                self._following)
                return
            if synced_to is not None and synced_to != self.instance:
                return  # computed for another controller (before the dashboard re-synced to
                #         this one): following it would drive the arm from where it is not
            self._cmd = (x, v, seq, now)

    def _on_dashboard_alive(self, sample: zenoh.Sample) -> None:
        """The dashboard it follows went away: free to follow another at once."""
        if sample.kind != zenoh.SampleKind.DELETE:
            return
        gone = str(sample.key_expr).rsplit("/", 1)[-1].split("-", 1)[-1]
        with self._lock:
            if self._following is not None and self._following == gone:
                log.info("the dashboard it followed (%s) is gone", gone)
                self._following = None
                self._cmd = None

    def _on_estop(self, sample: zenoh.Sample) -> None:
        try:
            msg = bus.decode(sample.payload.to_bytes())
            active = bool(msg["active"])
        except (ValueError, KeyError, TypeError):
            return
        with self._lock:
            if not active and self._following is not None and (
                    msg.get("source") != self._following):
                return  # only the dashboard it follows releases it
            if active != self._estop:
                log.warning("e-stop %s", "latched: holding" if active else "released")
            self._estop = active

    # -- the loop ----------------------------------------------------------------------------
    def _run(self) -> None:
        dt = 1.0 / self.settings.rate_hz
        next_t = time.monotonic()
        arm = self.arm
        q_jac = jac = None  # the actuator Jacobian, reused while the joints stay near q_jac
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                cmd, estop = self._cmd, self._estop
            stale = cmd is None or now - cmd[3] > self.settings.watchdog_s
            holding = estop or stale
            x_cmd, v_cmd = (cmd[0], cmd[1]) if cmd is not None else (None, None)
            self._x, self._xd = step_actuators(
                self._x, x_cmd, v_cmd, holding, dt, self.settings, arm.actuator_max_speed,
                self._limits, self._leak)
            q = arm.joints_from_actuators(self._x)
            ok = np.all(np.isfinite(q))
            if ok and (q_jac is None or np.abs(q - q_jac).max() > JACOBIAN_REUSE_RAD):
                q_jac, jac = q, arm.actuator_jacobian(q)  # ~0.8 ms: most of an idle tick
            qd = np.linalg.solve(jac, self._xd) if ok else np.zeros_like(q)
            self._seq += 1
            mode = "estop" if estop else ("holding" if stale else "following")
            try:
                self._state_pub.put(bus.encode_state(
                    robot=arm.id, seq=self._seq, stamp_ns=bus.now_ns(), mode=mode,
                    source=self.instance, following=self._following,
                    joint_names=arm.joint_names, joints=q, joint_velocity=qd,
                    actuator_names=arm.actuator_names, actuators=self._x,
                    actuator_velocity=self._xd, setpoint_seq=None if cmd is None else cmd[2]))
            except zenoh.ZError as exc:  # session closing
                log.debug("state not published: %s", exc)
            next_t += dt
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.monotonic()


def _simulator(robot: str, config_json: str, settings: SimSettings) -> SimulatedController:
    from . import load_robot

    return SimulatedController(load_robot(robot), zenoh.Config.from_json5(config_json),
                               settings).start()


class SimProcess:
    """The built-in simulated controller as its own process: like a real controller, another
    Zenoh peer, and nothing it does takes the interpreter from the dashboard."""

    def __init__(self, robot: str, config_json: str, settings: SimSettings = SimSettings(),
                 log_level: str = "INFO"):
        self._args = (robot, config_json, settings)
        self._log_level = log_level
        self._child = None

    def start(self, timeout: float = 30.0) -> SimProcess:
        from .children import Child

        self._child = Child("hydroarm-sim", _simulator, *self._args, log_level=self._log_level)
        if not self._child.wait_ready(timeout):
            self._child.kill()
            raise RuntimeError("the simulated controller did not start")
        return self

    def stop(self, timeout: float = 5.0) -> None:
        if self._child is not None:
            self._child.stop(timeout)
            self._child = None

    def kill(self) -> None:
        """Die like a crashed controller (SIGKILL): no goodbye, the token just vanishes."""
        if self._child is not None:
            self._child.kill()
            self._child = None

    @property
    def pid(self) -> int | None:
        return self._child.pid if self._child is not None else None
