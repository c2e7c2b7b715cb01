"""Shared fixtures: the two arms and reproducible random configurations inside their limits."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from hydroarm import Robot, load_robot

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="session", params=["hydm6", "hrm7"])
def arm(request) -> Robot:
    return load_robot(request.param)


@pytest.fixture(scope="session")
def hrm7() -> Robot:
    return load_robot("hrm7")


@pytest.fixture(scope="session")
def hydm6() -> Robot:
    return load_robot("hydm6")


@pytest.fixture(scope="module")
def browser():
    """Debian's chromium driven by Playwright (no browser download); CI must have it."""
    if not os.path.exists(CHROMIUM):
        if os.environ.get("CI"):
            pytest.fail("chromium is not installed (.ci/run installs Debian's chromium)")
        pytest.skip("chromium not installed")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def random_configs(arm: Robot, n: int, seed: int = 0) -> np.ndarray:
    """n configurations uniformly inside the joint box and every actuator stroke."""
    rng = np.random.default_rng(seed)
    lo, hi = arm.joint_limits.T
    out = np.empty((0, arm.dof))
    while len(out) < n:
        q = rng.uniform(lo, hi, (2 * n, arm.dof))
        out = np.vstack([out, q[arm.within_limits(q)]])
    return out[:n]


# -- a running stack: service + simulator + REST app + a Zenoh subscriber, all on loopback -----
def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Recorder:
    """A real Zenoh session in the test process that records what the service publishes."""

    def __init__(self, robot: str, endpoint: str):
        import threading

        import zenoh

        from hydroarm import bus

        self._lock = threading.Lock()
        self.joints: list[dict] = []
        self.actuators: list[dict] = []
        self.estops: list[dict] = []
        self.states: list[dict] = []
        self.alive: list[tuple[str, str]] = []
        self.session = zenoh.open(bus.session_config(listen=[], connect=[endpoint]))

        def rec(store):
            def cb(sample):
                msg = bus.decode(sample.payload.to_bytes())
                with self._lock:
                    store.append(msg)
            return cb

        s = self.session
        self._subs = [
            s.declare_subscriber(bus.key(robot, "setpoint/joints"), rec(self.joints)),
            s.declare_subscriber(bus.key(robot, "setpoint/actuators"), rec(self.actuators)),
            s.declare_subscriber(bus.key(robot, "estop"), rec(self.estops)),
            s.declare_subscriber(bus.key(robot, "state"), rec(self.states)),
            s.liveliness().declare_subscriber(
                bus.key(robot, "alive/**"),
                lambda smp: self.alive.append((str(smp.key_expr), str(smp.kind))), history=True),
        ]

    def clear(self) -> None:
        with self._lock:
            self.joints.clear()
            self.actuators.clear()
            self.estops.clear()
            self.states.clear()

    def snapshot(self) -> tuple[list, list]:
        with self._lock:
            return list(self.joints), list(self.actuators)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


class Stack:
    """hydroarm's service, the simulated controller, the REST app over HTTP, and a recorder."""

    def __init__(self, robot: str, rate_hz: float = 200.0, console: bool = False):
        import threading
        import time

        import httpx
        import uvicorn

        from hydroarm import bus, load_robot
        from hydroarm.api import create_app
        from hydroarm.service import ControlService

        self.arm = load_robot(robot)
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.service = ControlService(self.arm, bus.session_config(listen=[self.endpoint]),
                                      rate_hz=rate_hz).start()
        self.sim = None
        self.start_sim()
        self.console = None
        if console:
            from hydroarm.console import Console

            self.console = Console(self.service, port=free_port()).start()
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        app = create_app(self.service, self.console)
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port,
                                                    log_level="warning"))
        self._thread = threading.Thread(target=self.server.run, daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 10
        while not self.server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        self.http = httpx.Client(base_url=self.url, timeout=10)
        self.rec = Recorder(robot, self.endpoint)
        self.wait(lambda: self.service.controller_online, 5, "controller online")

    def start_sim(self) -> None:
        from hydroarm import bus
        from hydroarm.sim import SimulatedController

        self.sim = SimulatedController(
            self.arm, bus.session_config(listen=[], connect=[self.endpoint])).start()

    def stop_sim(self) -> None:
        self.sim.stop()
        self.sim = None

    def at_rest(self, tol: float = 1e-9) -> bool:
        """The last setpoint is at rest (``at_target``) on the service's current target."""
        snap = self.service.snapshot()
        sp = snap["setpoint"]
        return bool(sp and sp["at_target"] and np.abs(np.subtract(
            sp["joints"]["position"], snap["target"]["aimed"])).max() < tol)

    @staticmethod
    def wait(cond, timeout: float, what: str) -> None:
        import time

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return
            time.sleep(0.01)
        raise AssertionError(f"timed out waiting for {what}")

    def close(self) -> None:
        self.http.close()
        self.server.should_exit = True
        self._thread.join(timeout=5)
        if self.console is not None:
            self.console.stop()
        self.rec.close()
        self.service.stop()
        if self.sim is not None:
            self.sim.stop()
