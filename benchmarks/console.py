"""Console benchmark: gizmo and REST target latency, and CPU, with a real browser attached.

Runs hydroarm in this process (service at 100 Hz, the built-in simulated controller, the 3D
console and the REST app over uvicorn: the test suite's ``Stack``, everything on 127.0.0.1)
and attaches Debian's headless Chromium to the console page; the operator takes control there.
Every gizmo update comes from a real mouse drag (Playwright) on the gizmo's translate arrow.

Measured:

* gizmo update to first setpoint: the arm at rest, the mouse moves a few pixels along the
  arrow (the drag held, alternating between two points); from the entry of
  ``Console.gizmo_target`` (wrapped in this process) to the stamp (``stamp_ns``, at publish)
  and to the arrival at a Zenoh subscriber in this process of the first ``track`` setpoint whose
  position differs from the one before. Also end to end, from just before the mouse event
  (``page.mouse.move``) to the same setpoint, and the browser + websocket + viser leg alone;
* the peer, POST /api/target with the same two poses the gizmo produced: from just before the
  HTTP call, and from the entry of ``ControlService.set_target_pose`` in the REST handler;
* CPU: this process (hydroarm's threads, broken down, plus the benchmark's own main thread:
  Playwright calls, bookkeeping) and the browser's processes (Chromium, Playwright's node
  driver, from /proc), in four windows: idle without a browser; idle with the operator's
  browser attached; the operator dragging with the mouse (a move asked for every 25 ms, but
  ``page.mouse.move`` returns only when Chromium has handled the event, and with software
  WebGL that takes a few hundred ms during a drag, so this is as fast as the browser goes);
  and 20 Hz gizmo updates (viser's browser throttle sends at most one per 50 ms) fed straight
  into ``Console.gizmo_target`` from a thread, along the same path, the browser attached.

Run from the repository root::

    python benchmarks/console.py            # full run, ~5 minutes
    python benchmarks/console.py --quick    # ~1 minute
    python benchmarks/console.py --json     # also print one JSON object as the last line

Exit status 0 when every measurement ran, 1 if one could not (no browser, no drag reached the
server, ...).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import shutil
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from _common import fmt, http_client, loadavg, machine, print_machine, restore_sigint, stats
from hydroarm import bus
from hydroarm.kinematics.rotations import matrix_to_quat, quat_to_matrix

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from conftest import Stack  # noqa: E402  (the test suite's in-process stack)

ROBOT = "hrm7"
RATE_HZ = 100.0
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
BROWSER_ARGS = ["--no-sandbox", "--disable-background-networking",
                "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1100, "height": 760}
GIZMO_SCALE = 0.3  # Console._build_scene
STEP_PX = 3.0  # gizmo latency: the mouse alternates between 1 and 2 steps out along the arrow
DRAG_PERIOD_S = 0.025  # continuous drag: one mouse move every 25 ms
DRAG_AMPLITUDE_PX = 20.0
DRAG_CYCLE_S = 2.0
CLK_TCK = os.sysconf("SC_CLK_TCK")


# -- what arrives and what the server saw ------------------------------------------------------
class Arrivals:
    """Every ``setpoint/joints`` message a Zenoh subscriber in this process receives."""

    def __init__(self, endpoint: str, robot: str):
        self.rows: list[tuple[int, bytes]] = []  # (time_ns at arrival, payload)
        self.session = zenoh.open(bus.session_config(listen=[], connect=[endpoint]))
        self._sub = self.session.declare_subscriber(
            bus.key(robot, "setpoint/joints"),
            lambda s: self.rows.append((time.time_ns(), s.payload.to_bytes())))

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


@dataclass
class Setpoints:
    """The decoded arrivals: arrival and stamp (ns), seq, mode, joint positions."""

    arrival: np.ndarray
    stamp: np.ndarray
    track: np.ndarray
    q: np.ndarray

    @classmethod
    def of(cls, rows: list[tuple[int, bytes]]) -> Setpoints:
        msgs = [json.loads(p) for _, p in rows]
        return cls(np.array([t for t, _ in rows], dtype=np.int64),
                   np.array([m["stamp_ns"] for m in msgs], dtype=np.int64),
                   np.array([m["mode"] == "track" for m in msgs]),
                   np.array([m["position"] for m in msgs], dtype=float))

    def first_move(self, t_ns: int, within_ns: int = 2_000_000_000) -> int | None:
        """Index of the first track setpoint stamped after t_ns that differs from the one before."""
        i = max(int(np.searchsorted(self.stamp, t_ns, side="right")), 1)
        while i < len(self.stamp) and self.stamp[i] <= t_ns + within_ns:
            if self.track[i] and np.abs(self.q[i] - self.q[i - 1]).max() > 1e-12:
                return i
            i += 1
        return None


@dataclass
class Call:
    """One wrapped call: entry and exit (time_ns), its first argument's detail, the result."""

    t_in: int
    t_out: int = 0
    phase: str = ""
    client: int | None = None
    accepted: bool | None = None
    T: np.ndarray | None = None


@dataclass
class Probe:
    """Wraps ``console.gizmo_target`` and ``service.set_target_pose`` on the instances."""

    gizmo: list[Call] = field(default_factory=list)
    pose: list[Call] = field(default_factory=list)

    def install(self, stack: Stack) -> None:
        console, service = stack.console, stack.service
        gizmo_target, set_target_pose = console.gizmo_target, service.set_target_pose

        def gizmo(client_id: int | None, T: np.ndarray, phase: str) -> bool:
            c = Call(time.time_ns(), phase=phase, client=client_id, T=np.array(T))
            self.gizmo.append(c)
            c.accepted = gizmo_target(client_id, T, phase)
            c.t_out = time.time_ns()
            return c.accepted

        def pose(T: np.ndarray, elbow: float | None = None) -> Any:
            c = Call(time.time_ns(), T=np.array(T))
            self.pose.append(c)
            res = set_target_pose(T, elbow)
            c.accepted, c.t_out = res.accepted, time.time_ns()
            return res

        console.gizmo_target = gizmo  # _on_gizmo_event looks it up on the instance
        service.set_target_pose = pose  # so do the REST handler and the console


# -- CPU ---------------------------------------------------------------------------------------
def _ticks(stat_path: str) -> int | None:
    """utime + stime (clock ticks) from a /proc .../stat file; None if it is gone."""
    try:
        with open(stat_path) as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[11]) + int(fields[12])


def _comm(path: str) -> str:
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return "?"


def thread_ticks() -> dict[int, tuple[str, int]]:
    """CPU ticks of each of this process's threads, with its (Python or OS) name."""
    names = {t.native_id: t.name for t in threading.enumerate()}
    out: dict[int, tuple[str, int]] = {}
    for tid in os.listdir("/proc/self/task"):
        ticks = _ticks(f"/proc/self/task/{tid}/stat")
        if ticks is not None:
            name = names.get(int(tid))
            if name is None:
                name = "native: " + re.sub(r"[-_]?\d+$", "", _comm(f"/proc/self/task/{tid}/comm"))
            out[int(tid)] = (re.sub(r"[-_]\d+", "", name), ticks)
    return out


def group_delta(t0: dict[int, tuple[str, int]], t1: dict[int, tuple[str, int]]
                ) -> dict[str, int]:
    """Ticks used between two readings (by thread or process id), summed per name; ids that
    ended in between are lost, ones that started count from zero."""
    out: dict[str, int] = {}
    for i, (name, ticks) in t1.items():
        out[name] = out.get(name, 0) + ticks - t0.get(i, (name, 0))[1]
    return out


def browser_processes() -> dict[int, tuple[str, int]]:
    """CPU ticks of this process's descendants (Chromium, Playwright's node driver)."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parent[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    kids: set[int] = set()
    frontier = [os.getpid()]
    while frontier:
        p = frontier.pop()
        for c, pp in parent.items():
            if pp == p and c not in kids:
                kids.add(c)
                frontier.append(c)
    out: dict[int, tuple[str, int]] = {}
    for pid in kids:
        ticks = _ticks(f"/proc/{pid}/stat")
        if ticks is not None:
            comm = _comm(f"/proc/{pid}/comm")
            kind = "chromium" if "chrom" in comm else (
                "playwright driver (node)" if comm.startswith("node") else comm)
            out[pid] = (kind, ticks)
    return out


@dataclass
class CpuWindow:
    """CPU of this process (total and per thread group) and of the browser over a window."""

    label: str
    seconds: float = 0.0
    process_pct: float = 0.0
    threads_pct: dict[str, float] = field(default_factory=dict)
    browser_pct: dict[str, float] = field(default_factory=dict)
    gizmo_updates: int = 0
    late_ticks: int = 0
    ticks: int = 0
    frames: int = 0

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@contextlib.contextmanager
def cpu_window(label: str, stack: Stack, probe: Probe) -> Iterator[CpuWindow]:
    """Measure CPU over the with-block."""
    w = CpuWindow(label)
    th0, br0 = thread_ticks(), browser_processes()
    st0 = dict(stack.service.snapshot()["stream"])
    n0, f0 = len(probe.gizmo), stack.console.stats["frames"]
    cpu0, t0 = time.process_time(), time.perf_counter()
    yield w
    cpu1, t1 = time.process_time(), time.perf_counter()
    th1, br1 = thread_ticks(), browser_processes()
    st1 = stack.service.snapshot()["stream"]
    w.seconds = t1 - t0
    w.process_pct = 100.0 * (cpu1 - cpu0) / w.seconds
    to_pct = 100.0 / CLK_TCK / w.seconds
    w.threads_pct = {k: v * to_pct for k, v in group_delta(th0, th1).items()}
    w.browser_pct = {k: v * to_pct for k, v in group_delta(br0, br1).items()}
    w.gizmo_updates = sum(c.phase == "update" for c in probe.gizmo[n0:])
    w.late_ticks = st1["late_ticks"] - st0["late_ticks"]
    w.ticks = st1["ticks"] - st0["ticks"]
    w.frames = stack.console.stats["frames"] - f0


# -- the browser and the gizmo on screen -------------------------------------------------------
@dataclass(frozen=True)
class View:
    """A client's camera as the server knows it (OpenCV convention) and the iframe's box."""

    R: np.ndarray
    position: np.ndarray
    fov: float
    width: int
    height: int
    box: dict[str, float]

    def project(self, p: np.ndarray) -> np.ndarray | None:
        """Page coordinates (CSS px) of world point p; None if behind the camera."""
        c = self.R.T @ (np.asarray(p, dtype=float) - self.position)
        if c[2] <= 1e-3:
            return None
        f = 0.5 * self.height / np.tan(0.5 * self.fov)
        s = self.box["width"] / self.width
        return np.array([self.box["x"] + s * (0.5 * self.width + f * c[0] / c[2]),
                         self.box["y"] + s * (0.5 * self.height + f * c[1] / c[2])])

    def inside(self, xy: np.ndarray, margin: float = 40.0, right: float = 460.0) -> bool:
        """On the canvas, clear of viser's control panel on the right."""
        b = self.box
        return bool(b["x"] + margin < xy[0] < b["x"] + b["width"] - right
                    and b["y"] + margin < xy[1] < b["y"] + b["height"] - margin)


def gizmo_pose(stack: Stack) -> np.ndarray:
    g = stack.console.gizmo
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.asarray(g.wxyz, dtype=float))
    T[:3, 3] = g.position
    return T


def aim_and_read(stack: Stack, client_id: int, T: np.ndarray, box: dict[str, float],
                 distance: float = 1.0, pan: float = 0.25) -> View:
    """Look at the gizmo from equal angles to its axes (from above, panned left of the middle),
    then read the camera back once the client has stopped moving it."""
    cam = stack.console.server.get_clients()[client_id].camera
    signs = [np.array([a, b, c]) for a in (1, -1) for b in (1, -1) for c in (1, -1)]
    d = max((T[:3, :3] @ s / np.sqrt(3) for s in signs), key=lambda v: v[2])
    right = np.cross(-d, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    cam.up_direction = (0.0, 0.0, 1.0)
    cam.position = T[:3, 3] + distance * d + pan * right
    cam.look_at = T[:3, 3] + pan * right
    last = None
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        time.sleep(0.25)
        now = (tuple(np.round(cam.position, 6)), tuple(np.round(cam.wxyz, 6)), cam.image_width)
        if now == last and cam.image_width > 0:
            break
        last = now
    return View(quat_to_matrix(np.asarray(cam.wxyz, dtype=float)),
                np.asarray(cam.position, dtype=float), float(cam.fov), int(cam.image_width),
                int(cam.image_height), box)


def wait(cond: Callable[[], bool], timeout: float, poll: float = 0.002) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll)
    return False


def go_home(stack: Stack) -> None:
    stack.service.set_target_joints(stack.arm.home)
    if not wait(stack.at_rest, 30, 0.01):
        raise RuntimeError("the arm did not come to rest at home")
    home = stack.arm.fk(stack.arm.home)
    if not wait(lambda: np.abs(gizmo_pose(stack) - home).max() < 1e-6, 5, 0.01):
        raise RuntimeError("the gizmo did not come back home")


@dataclass
class Grip:
    """A drag in progress on one arrow: where it started and the on-screen unit step."""

    axis: int
    p0: np.ndarray
    u: np.ndarray  # page px per px along the arrow, in the direction that stays reachable
    px_per_m: float
    sign: float  # +1: out along the arrow, -1: back


def grab_arrow(page: Any, stack: Stack, probe: Probe, client_id: int,
               box: dict[str, float]) -> Grip:
    """Press the mouse on a translate arrow and move it once: the drag is held on return.

    Tries each arrow at a few points along it (the longest on screen first) until a move
    reaches the server as a gizmo update that translates along that arrow.
    """
    T = gizmo_pose(stack)
    tried: list[str] = []
    order = []
    view = aim_and_read(stack, client_id, T, box)
    for axis in range(3):
        a = T[:3, axis]
        q = stack.arm.solve_near(_moved(T, 0.05 * a), stack.service.target_joints())
        sign = 1.0 if q.ok else -1.0
        p0, p1 = view.project(T[:3, 3] + 0.85 * GIZMO_SCALE * a), view.project(
            T[:3, 3] + (0.85 * GIZMO_SCALE + sign * 0.05) * a)
        if p0 is not None and p1 is not None:
            order.append((float(np.linalg.norm(p1 - p0)) / 0.05, axis, sign))
    order.sort(reverse=True)
    for px_per_m, axis, sign in order:
        for frac in (0.85, 0.7, 0.95):
            view = aim_and_read(stack, client_id, T, box)  # a missed drag orbits the camera
            a = T[:3, axis]
            p0 = view.project(T[:3, 3] + frac * GIZMO_SCALE * a)
            p1 = view.project(T[:3, 3] + (frac * GIZMO_SCALE + sign * 0.01) * a)
            if p0 is None or p1 is None or not view.inside(p0):
                continue
            u = (p1 - p0) / np.linalg.norm(p1 - p0)
            n0 = len(probe.gizmo)
            page.mouse.move(*p0)
            time.sleep(0.15)
            page.mouse.down()
            for k in range(1, 6):
                page.mouse.move(*(p0 + 2 * k * u))
                time.sleep(0.06)
            time.sleep(0.3)
            ups = [c for c in probe.gizmo[n0:] if c.phase == "update" and c.accepted]
            d = (ups[-1].T[:3, 3] - T[:3, 3]) if ups else np.zeros(3)
            along = float(d @ a) * sign
            tried.append(f"axis {axis} at {frac:g}: {len(ups)} updates, {along * 1000:.1f} mm")
            if ups and along > 0 and np.linalg.norm(d - along * sign * a) < 0.2 * along:
                return Grip(axis, p0, u, px_per_m, sign)
            page.mouse.up()
            time.sleep(0.2)
            if ups:
                go_home(stack)
    raise RuntimeError("no drag reached the server along an arrow: " + "; ".join(tried))


def _moved(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += d
    return out


# -- the measurements --------------------------------------------------------------------------
#: In the viser frame: every pointermove's event timestamp (when the browser took the input)
#: and when the page's JS saw it, both as epoch ms (this process's time.time_ns() / 1e6).
JS_POINTER_LOG = """() => { if (window.__hydroarm_pm) return; window.__hydroarm_pm = [];
  window.addEventListener('pointermove', (e) => window.__hydroarm_pm.push(
    [performance.timeOrigin + e.timeStamp, performance.timeOrigin + performance.now()]),
    {capture: true}); }"""


@dataclass
class Sample:
    """One command from rest: when it left, when the server had it, the setpoint it made."""

    t_send: int  # just before page.mouse.move / the HTTP call (time_ns)
    t_server: int | None = None  # gizmo_target / set_target_pose entry
    t_done: int | None = None  # ... and exit
    t_reply: int | None = None  # page.mouse.move returned / HTTP reply received
    t_input: int | None = None  # the browser's timestamp of the pointer event
    t_js: int | None = None  # the page's JS saw the event
    stamp: int | None = None  # first setpoint reflecting it: stamp_ns
    arrival: int | None = None  # ... and arrival here


def settle(stack: Stack, rng: np.random.Generator) -> bool:
    """Wait for rest, then a random fraction of two ticks (to sample every tick phase)."""
    ok = wait(stack.at_rest, 5.0)
    time.sleep(rng.uniform(0.0, 2.0 / RATE_HZ))
    return ok


def measure_gizmo(page: Any, stack: Stack, probe: Probe, grip: Grip, n: int,
                  rng: np.random.Generator) -> tuple[list[Sample], list[np.ndarray], int]:
    """n gizmo updates from rest, the drag held; returns the samples, the two poses, misses."""
    samples: list[Sample] = []
    poses: list[np.ndarray] = []
    missed = 0
    for k in range(n + 2):  # the first two (one of each pose) are warm-up
        if not settle(stack, rng):
            missed += 1
            continue
        p = grip.p0 + STEP_PX * (1 + k % 2) * grip.u
        n0 = len(probe.gizmo)
        s = Sample(time.time_ns())
        page.mouse.move(float(p[0]), float(p[1]))
        s.t_reply = time.time_ns()
        if not wait(lambda n0=n0: any(c.phase == "update" and c.t_out
                                      for c in probe.gizmo[n0:]), 2.0, 0.001):
            missed += 1
            continue
        c = next(c for c in probe.gizmo[n0:] if c.phase == "update")
        if not c.accepted:
            missed += 1
            continue
        s.t_server, s.t_done = c.t_in, c.t_out
        if k < 2:
            poses.append(c.T)
            continue
        samples.append(s)
        wait(lambda: not stack.at_rest(), 0.5, 0.001)  # the move has begun
    return samples, poses, missed


def fill_pointer_times(samples: list[Sample], log: list[list[float]]) -> None:
    """Each sample's pointer event: the first the page saw after the mouse call began."""
    seen = np.array([r[1] for r in log]) * 1e6 if log else np.zeros(0)
    for s in samples:
        i = int(np.searchsorted(seen, s.t_send))
        if i < len(log) and (s.t_server is None or seen[i] <= s.t_server):
            s.t_input, s.t_js = int(log[i][0] * 1e6), int(seen[i])


def measure_rest(stack: Stack, probe: Probe, poses: list[np.ndarray], n: int,
                 rng: np.random.Generator) -> tuple[list[Sample], int]:
    """n POST /api/target from rest, alternating between the gizmo's two poses."""
    bodies = [json.dumps({"pose": {"position": T[:3, 3].tolist(),
                                   "quaternion": matrix_to_quat(T[:3, :3]).tolist()},
                          "elbow": None}).encode() for T in poses]
    samples: list[Sample] = []
    missed = 0
    with http_client(stack.url) as client:
        client.get("/healthz")
        for k in range(n + 2):
            if not settle(stack, rng):
                missed += 1
                continue
            n0 = len(probe.pose)
            s = Sample(time.time_ns())
            r = client.post("/api/target", content=bodies[k % 2],
                            headers={"content-type": "application/json"})
            s.t_reply = time.time_ns()
            if r.status_code != 200 or len(probe.pose) <= n0:
                missed += 1
                continue
            c = probe.pose[n0]
            s.t_server, s.t_done = c.t_in, c.t_out
            if k >= 2:
                samples.append(s)
            wait(lambda: not stack.at_rest(), 0.5, 0.001)
    return samples, missed


def fill_setpoints(samples: list[Sample], sp: Setpoints) -> None:
    """The first setpoint reflecting each sample's command."""
    for s in samples:
        if s.t_server is None:
            continue
        i = sp.first_move(s.t_server)
        if i is not None:
            s.stamp, s.arrival = int(sp.stamp[i]), int(sp.arrival[i])


def ms(pairs: list[tuple[int | None, int | None]]) -> dict[str, Any]:
    """Stats (ms) of b - a over the pairs where both are known."""
    return stats([(b - a) / 1e6 for a, b in pairs if a is not None and b is not None])


def latency_table(gz: list[Sample], rest: list[Sample]) -> dict[str, dict[str, Any]]:
    """Every leg of both paths, ms."""
    g = {
        "gizmo_target entry -> setpoint stamp": [(s.t_server, s.stamp) for s in gz],
        "gizmo_target entry -> setpoint arrival": [(s.t_server, s.arrival) for s in gz],
        "gizmo_target duration (IK inside)": [(s.t_server, s.t_done) for s in gz],
        "mouse event -> setpoint stamp (end to end)": [(s.t_send, s.stamp) for s in gz],
        "mouse event -> setpoint arrival (end to end)": [(s.t_send, s.arrival) for s in gz],
        "  mouse call -> browser input timestamp": [(s.t_send, s.t_input) for s in gz],
        "  browser input timestamp -> page JS sees it": [(s.t_input, s.t_js) for s in gz],
        "  page JS -> gizmo_target entry (ws, viser)": [(s.t_js, s.t_server) for s in gz],
        "  page.mouse.move call, whole": [(s.t_send, s.t_reply) for s in gz],
    }
    r = {
        "set_target_pose entry -> setpoint stamp": [(s.t_server, s.stamp) for s in rest],
        "set_target_pose entry -> setpoint arrival": [(s.t_server, s.arrival) for s in rest],
        "set_target_pose duration (IK inside)": [(s.t_server, s.t_done) for s in rest],
        "before POST -> setpoint stamp (end to end)": [(s.t_send, s.stamp) for s in rest],
        "before POST -> setpoint arrival (end to end)": [(s.t_send, s.arrival) for s in rest],
        "  before POST -> set_target_pose entry": [(s.t_send, s.t_server) for s in rest],
        "  HTTP round trip": [(s.t_send, s.t_reply) for s in rest],
    }
    return {**{f"gizmo: {k}": ms(v) for k, v in g.items()},
            **{f"REST: {k}": ms(v) for k, v in r.items()}}


def drag_continuously(page: Any, grip: Grip, seconds: float) -> int:
    """Mouse moves every DRAG_PERIOD_S (or as fast as the browser takes them) along the
    arrow, back and forth; returns how many."""
    t0 = time.perf_counter()
    k = 0
    while (t := time.perf_counter() - t0) < seconds:
        p = grip.p0 + _offset_px(t) * grip.u
        page.mouse.move(float(p[0]), float(p[1]))
        k += 1
        time.sleep(max(0.0, t0 + k * DRAG_PERIOD_S - time.perf_counter()))
    return k


def _offset_px(t: float) -> float:
    """The continuous drag: from STEP_PX out to STEP_PX + DRAG_AMPLITUDE_PX and back."""
    return STEP_PX + DRAG_AMPLITUDE_PX * (1.0 - np.cos(2 * np.pi * t / DRAG_CYCLE_S)) / 2


@contextlib.contextmanager
def injected_updates(stack: Stack, client_id: int, T0: np.ndarray, axis: np.ndarray,
                     px_per_m: float, seconds: float, rate_hz: float = 20.0
                     ) -> Iterator[threading.Event]:
    """What viser hands the console for a steady 20 Hz drag, without the browser: start,
    updates along the arrow (the same path as the mouse drag), end, in a thread of its own.

    Yields an event set when the drag is over; the thread stays alive until the with-block
    ends, so that a CPU window inside the block still sees its time in /proc.
    """
    console = stack.console
    done, release = threading.Event(), threading.Event()

    def go() -> None:
        T = T0
        console.gizmo_target(client_id, T0, "start")
        t0 = time.perf_counter()
        k = 0
        while (t := time.perf_counter() - t0) < seconds:
            T = _moved(T0, _offset_px(t) / px_per_m * axis)
            console.gizmo_target(client_id, T, "update")
            k += 1
            time.sleep(max(0.0, t0 + k / rate_hz - time.perf_counter()))
        console.gizmo_target(client_id, T, "end")
        done.set()
        release.wait(30.0)

    th = threading.Thread(target=go, name="bench-injector", daemon=True)
    th.start()
    try:
        yield done
    finally:
        release.set()
        th.join(5.0)


# -- the run -----------------------------------------------------------------------------------
def run(n: int, seconds: float, seed: int) -> dict[str, Any]:
    """Everything, on one stack and one browser."""
    from playwright.sync_api import sync_playwright

    if not os.path.exists(CHROMIUM):
        raise RuntimeError(f"chromium not found at {CHROMIUM}")
    rng = np.random.default_rng(seed)
    with contextlib.redirect_stdout(io.StringIO()):  # viser's banner
        stack = Stack(ROBOT, rate_hz=RATE_HZ, console=True)
    stack.rec.close()  # the suite's recorder decodes every message: ours only stores them
    arrivals = Arrivals(stack.endpoint, ROBOT)
    stack.rec = arrivals  # Stack.close closes it
    probe = Probe()
    probe.install(stack)
    windows: list[CpuWindow] = []
    out: dict[str, Any] = {}
    try:
        print(f"idle, no browser ({seconds:g} s) ...", flush=True)
        time.sleep(1.0)
        with cpu_window("idle, no browser", stack, probe) as w:
            time.sleep(seconds)
        windows.append(w)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
            page = browser.new_context(viewport=VIEWPORT).new_page()
            page.goto(stack.url + "/")
            frame = page.frame_locator("#viewer")
            take = frame.get_by_role("button", name="Take control")
            take.wait_for(timeout=60_000)
            take.click(timeout=60_000)
            frame.get_by_text("You are the operator").wait_for(timeout=30_000)
            client_id = stack.console.operator
            box = page.locator("#viewer").bounding_box()
            if client_id is None or box is None:
                raise RuntimeError("the browser did not become the operator")
            viser_frame = next(f for f in page.frames
                               if f.url.startswith(f"http://127.0.0.1:{stack.console.port}"))
            viser_frame.evaluate(JS_POINTER_LOG)
            go_home(stack)
            grip = grab_arrow(page, stack, probe, client_id, box)
            out["grip"] = {"axis": "xyz"[grip.axis], "px_per_m": grip.px_per_m,
                           "step_mm": 1000 * STEP_PX / grip.px_per_m}
            print(f"gizmo: {n} updates from rest (arrow {'xyz'[grip.axis]}, "
                  f"{STEP_PX:g} px = {1000 * STEP_PX / grip.px_per_m:.1f} mm steps) ...",
                  flush=True)
            gz, poses, gz_missed = measure_gizmo(page, stack, probe, grip, n, rng)
            page.mouse.up()
            time.sleep(0.5)  # the drag's end (one more set_target_pose) out of the way
            if len(poses) < 2:
                raise RuntimeError("the gizmo warm-up updates did not arrive")
            fill_pointer_times(gz, viser_frame.evaluate("() => window.__hydroarm_pm"))
            print(f"REST: {n} POST /api/target from rest, the same two poses ...", flush=True)
            rest, rest_missed = measure_rest(stack, probe, poses, n, rng)
            fill_setpoints(gz + rest, Setpoints.of(list(arrivals.rows)))
            out["latency_ms"] = latency_table(gz, rest)
            out["samples"] = {"gizmo": len(gz), "gizmo_missed": gz_missed,
                              "gizmo_no_setpoint": sum(s.stamp is None for s in gz),
                              "rest": len(rest), "rest_missed": rest_missed,
                              "rest_no_setpoint": sum(s.stamp is None for s in rest)}

            go_home(stack)
            print(f"idle, operator's browser attached ({seconds:g} s) ...", flush=True)
            time.sleep(1.0)
            with cpu_window("idle, browser attached", stack, probe) as w:
                time.sleep(seconds)
            windows.append(w)
            print(f"operator dragging with the mouse ({seconds:g} s) ...", flush=True)
            grip = grab_arrow(page, stack, probe, client_id, box)
            with cpu_window("mouse drag", stack, probe) as w:
                moves = drag_continuously(page, grip, seconds)
            page.mouse.up()
            windows.append(w)
            out["drag"] = {"mouse_moves": moves, "mouse_hz": moves / w.seconds}
            go_home(stack)
            print(f"20 Hz gizmo updates into Console.gizmo_target, browser attached "
                  f"({seconds:g} s) ...", flush=True)
            T0 = gizmo_pose(stack)
            time.sleep(1.0)
            axis = grip.sign * T0[:3, grip.axis]
            with injected_updates(stack, client_id, T0, axis, grip.px_per_m, seconds) as done, \
                    cpu_window("20 Hz injected", stack, probe) as w:
                done.wait(seconds + 30.0)
            windows.append(w)
            go_home(stack)
            browser.close()
        out["console_stats"] = dict(stack.console.stats)
        out["stream"] = dict(stack.service.snapshot()["stream"])
    finally:
        stack.close()
    out["cpu"] = [w.as_dict() for w in windows]
    return out


# -- the report --------------------------------------------------------------------------------
#: Thread names as Python or the OS knows them -> what they are.
THREAD_LABELS = {
    "MainThread": "benchmark main (Playwright)",
    "bench-injector": "bench-injector (runs gizmo_target)",
    "hydroarm-stream": "hydroarm-stream (setpoint loop)",
    "hydroarm-console": "hydroarm-console (UI loop)",
    "hydroarm-sim": "hydroarm-sim (simulated controller)",
    "Thread (<lambda>)": "viser event loop",
    "Thread (run)": "uvicorn",
    "Thread (pyo3-closure)": "Zenoh Python callbacks",
    "ThreadPoolExecutor": "viser callbacks (gizmo_target)",
    "AnyIO worker thread": "FastAPI sync handlers",
}


def print_report(res: dict[str, Any], n: int) -> None:
    s = res["samples"]
    print(f"\n(a, b) Target to first setpoint, ms: the arm at rest before each command, stream "
          f"{RATE_HZ:g} Hz, {n} commands asked per path\n"
          f"  gizmo: {s['gizmo']} measured, {s['gizmo_missed']} lost, {s['gizmo_no_setpoint']} "
          f"without a moving setpoint; REST: {s['rest']} measured, {s['rest_missed']} lost, "
          f"{s['rest_no_setpoint']} without a moving setpoint")
    print(f"  {'leg':<52} {'n':>4} {'p50':>8} {'p90':>8} {'p99':>8} {'max':>8}")
    for name, st in res["latency_ms"].items():
        print(f"  {name:<52} {st['n']:>4} {fmt(st['p50']):>8} {fmt(st['p90']):>8} "
              f"{fmt(st['p99']):>8} {fmt(st['max']):>8}")
    print("  stamp = the setpoint's stamp_ns (at publish); arrival = at a Zenoh subscriber in "
          "this process;\n  first setpoint = the first 'track' one whose position differs "
          "from the one before; mouse event =\n  just before page.mouse.move (Playwright -> "
          "CDP -> Chromium); browser/JS times from performance.timeOrigin.")

    rows = res["cpu"]
    print("\n(c) CPU, % of one core, per window (this process: hydroarm's threads + the "
          "benchmark's; browser: /proc of the children)")
    names = sorted({k for w in rows for k in w["threads_pct"]},
                   key=lambda k: -max(w["threads_pct"].get(k, 0.0) for w in rows))
    bnames = sorted({k for w in rows for k in w["browser_pct"]})
    print(f"  {'':<42}" + "".join(f"{w['label']:>23}" for w in rows))

    def line(label: str, vals: list[float | None], spec: str = ".1f") -> None:
        print(f"  {label:<42}" + "".join(f"{fmt(v, spec):>23}" for v in vals))

    line("window (s)", [w["seconds"] for w in rows])
    line("gizmo updates / s at the server", [w["gizmo_updates"] / w["seconds"] for w in rows])
    line("this process, total", [w["process_pct"] for w in rows])
    line("  all but the benchmark's main thread", [
        w["process_pct"] - w["threads_pct"].get("MainThread", 0.0) for w in rows])
    for k in names:
        vals = [w["threads_pct"].get(k) for w in rows]
        if max(v or 0.0 for v in vals) >= 0.5:
            line(f"  {THREAD_LABELS.get(k, k)}", vals)
    line("  threads under 0.5 % each, together", [sum(
        v for k, v in w["threads_pct"].items()
        if max(x["threads_pct"].get(k, 0.0) for x in rows) < 0.5) for w in rows])
    for k in bnames:
        line(f"browser: {k}", [w["browser_pct"].get(k) for w in rows])
    line("browser, total", [sum(w["browser_pct"].values()) if w["browser_pct"] else None
                            for w in rows])
    line("stream late ticks", [w["late_ticks"] for w in rows], ".0f")
    line("console UI frames / s", [w["frames"] / w["seconds"] for w in rows])
    d = res["drag"]
    print(f"  mouse drag: {d['mouse_moves']} page.mouse.move calls ({d['mouse_hz']:.1f}/s; asked "
          f"for one per {1000 * DRAG_PERIOD_S:g} ms, each call returns when Chromium has\n"
          "  handled the event); 20 Hz injected: the same path along the arrow, straight into "
          "Console.gizmo_target\n  from a benchmark thread (viser's websocket and dispatch "
          "left out), the browser attached and watching.\n  native: = threads Python did "
          "not start (Zenoh's runtime, for 3 sessions: the service, the simulator\n  and this "
          "benchmark's subscriber). The simulator runs in this process, as in `hydroarm serve`.")
    print(f"\nconsole stats {res['console_stats']}\nstream {res['stream']}")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--updates", type=int, default=200, help="commands per path (default 200)")
    p.add_argument("--seconds", type=float, default=10.0, help="each CPU window (default 10)")
    p.add_argument("--quick", action="store_true", help="30 commands, 3 s windows")
    p.add_argument("--seed", type=int, default=0, help="random tick phase of the commands")
    p.add_argument("--json", action="store_true", help="one JSON object as the last line")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    restore_sigint()
    args = parse_args(argv)
    n, seconds = (30, 3.0) if args.quick else (args.updates, args.seconds)
    info = machine()
    info.update(viser=_version("viser"), playwright=_version("playwright"),
                chromium=_chromium_version(), git=_git_state())
    print_machine("hydroarm console benchmark (gizmo, REST, CPU; a browser attached)", info)
    print(f"viser {info['viser']}, playwright {info['playwright']}, {info['chromium']}\n"
          f"hydroarm {info['git']}; robot {ROBOT}, stream {RATE_HZ:g} Hz, in this process; "
          f"viewport {VIEWPORT['width']}x{VIEWPORT['height']}, software WebGL\n")
    errors: list[str] = []
    res: dict[str, Any] = {}
    try:
        res = run(n, seconds, args.seed)
        print_report(res, n)
    except Exception as exc:
        errors.append(f"{type(exc).__name__}: {exc}")
        print(f"PROBLEM: {errors[-1]}")
    info["loadavg_end"] = loadavg()
    print(f"\nload average at the end (1/5/15 min): {info['loadavg_end']}")
    if args.json:
        print(json.dumps({"machine": info, "updates": n, "seconds": seconds, **res,
                          "errors": errors}, default=str))
    return 1 if errors else 0


def _version(pkg: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(pkg)
    except metadata.PackageNotFoundError:
        return None


def _run(cmd: list[str]) -> str:
    import subprocess

    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=20,
                              cwd=ROOT).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _chromium_version() -> str:
    return _run([CHROMIUM, "--version"]) or "chromium ?"


def _git_state() -> str:
    """The commit of the checkout and whether hydroarm's sources differ from it (read only)."""
    head = _run(["git", "rev-parse", "--short", "HEAD"]) or "?"
    dirty = _run(["git", "status", "--porcelain", "--", "server"])
    return f"{head}{' + uncommitted changes in server/' if dirty else ''}"


if __name__ == "__main__":
    sys.exit(main())
