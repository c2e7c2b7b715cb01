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
    return arm.random_configurations(n, seed)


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


TOKEN = "test-token-0123456789"


class Stack:
    """hydroarm's dashboard (its stream in its own process), the simulated controller (its own
    process), the REST app over HTTP (with the token, Host and Origin checks), and a recorder.

    ``http`` carries the token; ``lease`` is a control lease the stack took for the tests
    (``post`` sends it), with a long ttl so that waiting for an arrival does not lapse it.
    """

    def __init__(self, robot: str, rate_hz: float = 200.0, console: bool = False,
                 lease_ttl_s: float = 120.0, controller_timeout_s: float = 1.0,
                 sim: bool = True, take_lease: bool = True, connect: list[str] | None = None,
                 stream_options: dict | None = None):
        import threading
        import time

        import httpx
        import uvicorn

        from hydroarm import bus, load_robot
        from hydroarm.api import create_app
        from hydroarm.api.auth import AccessPolicy
        from hydroarm.dashboard import Dashboard

        self.arm = load_robot(robot)
        self.rate_hz = rate_hz
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.config = bus.session_config(listen=[self.endpoint], connect=connect)
        self.dashboard = Dashboard(self.arm, self.config, rate_hz=rate_hz,
                                   lease_ttl_s=lease_ttl_s,
                                   controller_timeout_s=controller_timeout_s,
                                   stream_options=stream_options).start()
        self.sim = None
        if sim:
            self.start_sim()
        self.console = None
        if console:
            from hydroarm.console import Console

            self.console = Console(self.dashboard).start()
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.token = TOKEN
        app = create_app(self.dashboard, self.console,
                         policy=AccessPolicy(TOKEN, self.port, "127.0.0.1"))
        self.server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=self.port,
                                                    log_level="warning"))
        self._thread = threading.Thread(target=self.server.run, daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 10
        while not self.server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        self.http = httpx.Client(base_url=self.url, timeout=10, trust_env=False,
                                 headers={"Authorization": f"Bearer {TOKEN}"})
        self.rec = Recorder(robot, self.endpoint)
        self.lease = None
        if sim:
            self.wait(lambda: self.dashboard.controller_online, 10, "controller online")
        if take_lease:
            self.take_lease()

    def take_lease(self, holder: str = "tests", force: bool = True) -> str:
        r = self.http.post("/api/control", json={"holder": holder, "force": force})
        assert r.status_code == 200, r.text
        self.lease = r.json()["lease"]
        return self.lease

    def post(self, path: str, json=None, lease: str | bool | None = True, **kw):
        """POST with the token and (by default) the stack's lease."""
        headers = dict(kw.pop("headers", {}))
        if lease is True:
            lease = self.lease
        if lease:
            headers["X-Hydroarm-Lease"] = lease
        return self.http.post(path, json=json, headers=headers, **kw)

    def state(self) -> dict:
        return self.dashboard.snapshot()

    def feedback(self) -> dict | None:
        return self.state()["feedback"]

    def start_sim(self) -> None:
        from hydroarm.sim import SimProcess
        from hydroarm.stream.protocol import stream_zenoh_config

        self.sim = SimProcess(str(self.arm.model.path), stream_zenoh_config(str(self.config)),
                              log_level="WARNING").start()

    def stop_sim(self) -> None:
        self.sim.stop()
        self.sim = None

    def kill_sim(self) -> None:
        self.sim.kill()
        self.sim = None

    def at_rest(self, tol: float = 1e-7) -> bool:
        """The last setpoint is at rest (``at_target``) on the dashboard's current target.

        ``tol`` in rad: the generator arrives exactly in actuator space, and the joints it
        reports come back through the hrm7 wrist linkage's iterative inverse, which leaves a
        few 1e-9 rad (seen: 2.9e-9 after an e-stop reset)."""
        snap = self.state()
        sp = snap["setpoint"]
        return bool(sp and sp["at_target"] and np.abs(np.subtract(
            sp["joints"]["position"], snap["target"]["joints"])).max() < tol)

    def reset(self, release: bool = False) -> None:
        """Back to a known state for the next test: lease ours, e-stop clear, online, home
        (and the lease given up again if ``release``: for a console to take)."""
        self.take_lease()
        if self.state()["estop"]["active"]:
            assert self.post("/api/estop/reset").status_code == 200
        self.wait(lambda: self.dashboard.controller_online, 10, "controller online")
        r = self.post("/api/target", json={"joints": self.arm.home.tolist()})
        assert r.status_code == 200, r.text
        try:
            self.wait(self.at_rest, 30, "the arm home")
        except AssertionError as exc:  # say where it is stuck (mode, guard, setpoint)
            st = self.state()
            raise AssertionError(f"{exc}: mode {st['mode']}, setpoint {st['setpoint']}, "
                                 f"target {st['target']}, clearance {st.get('clearance')}, "
                                 f"stream {st.get('stream')}") from None
        if release:
            assert self.http.delete("/api/control", headers={
                "X-Hydroarm-Lease": self.lease}).status_code == 200
            self.lease = None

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
        self.dashboard.stop()
        if self.sim is not None:
            self.sim.stop()
