"""Console benchmark: a mouse drag in a real browser to the first setpoint, its REST peer, CPU.

Runs ``hydroarm serve --rate 100`` (console on, built-in simulator: a real subprocess, with a
token made for the run), subscribes to ``setpoint/joints`` over Zenoh from this process, and
attaches Debian's headless Chromium (Playwright) to the console page with ``?token=``; the
operator takes control with the page's own *Take control* button. Only the public surface is
used: REST, the page in the browser, the Zenoh stream.

The gizmo is aimed at through the operator's own camera, read from the camera messages the
viser client sends (Playwright's websocket ``framesent`` events, decoded with msgpack); the
camera is moved with the mouse (right-drag pans, the wheel zooms) until the gizmo sits left of
viser's panel and its arrows are long enough to grab. The gizmo's pose is FK of the target in
``GET /api/state``.

Measured:

* mouse event to first setpoint: the arm at rest, the drag held on a translate arrow, the mouse
  moves a few pixels along it (alternating between two points); from just before
  ``page.mouse.move`` to the stamp (``stamp_ns``, at publish) and the arrival here of the first
  ``track`` setpoint that differs from the one before. Legs: the browser's input timestamp and
  the page's JS (a pointer log in the 3D view's frame), and the command's acceptance by the
  stream process (its audit event's ``stamp_ns``, ``GET /api/events``);
* the peer, ``POST /api/target`` with the two poses the gizmo produced (the lease taken over
  from the console by REST for it): from just before the call, with the same legs;
* CPU per process (front, stream, sim; Chromium and Playwright's driver), % of one core:
  idle without a browser; idle with the operator's browser attached; the operator dragging
  with the mouse (a move asked for every 25 ms; ``page.mouse.move`` returns once Chromium has
  handled the event, which with software WebGL is slower, so this is as fast as it goes).

Gone with the move to a ``serve`` subprocess: "gizmo update at the server -> first setpoint",
which needed a wrapper around ``Console.gizmo_target`` inside the server, and the 20 Hz
injected updates into it. The nearest public point is the stream's acceptance (its event).

Run from the repository root::

    python benchmarks/console.py            # 200 commands per path, 10 s CPU windows (~6 min)
    python benchmarks/console.py --quick    # 30 commands, 4 s windows (~2 min)
    python benchmarks/console.py --json     # also one JSON object as the last line

Exit status 0 when every measurement ran, 1 if one could not (no browser, no drag reached the
server, ...).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import msgspec  # viser's wire format (msgpack); installed with viser
import numpy as np
import zenoh

from _common import (
    CHROMIUM,
    CHROMIUM_ARGS,
    LEASE_HEADER,
    CpuMeters,
    Server,
    cmdline,
    descendants,
    fmt,
    loadavg,
    machine,
    print_machine,
    restore_sigint,
    stats,
    take_lease,
    viser_subprotocol,
)
from hydroarm import bus, load_robot
from hydroarm.kinematics.rotations import matrix_to_quat, quat_to_matrix

ROOT = Path(__file__).resolve().parents[1]
ROBOT = "hrm7"
RATE_HZ = 100.0
VIEWPORT = {"width": 1100, "height": 760}
GIZMO_SCALE = 0.3  # hydroarm.console.scene: add_transform_controls(..., scale=0.3)
PANEL_PX = 460.0  # viser's control panel floats over the right of the canvas
MIN_ARROW_PX = 70.0  # zoom until the longest arrow on screen is at least this long
STEP_PX = 3.0  # latency: the mouse alternates between 1 and 2 steps out along the arrow
DRAG_PERIOD_S = 0.025  # continuous drag: one mouse move every 25 ms
DRAG_AMPLITUDE_PX = 20.0
DRAG_CYCLE_S = 2.0
#: How long to wait for the arm to come to rest, or to start moving after a command (a loaded
#: machine's software-WebGL Chromium can take seconds to handle one mouse event).
SETTLE_S = 10.0


# -- what arrives, what the server says ------------------------------------------------------
class Arrivals:
    """Every ``setpoint/joints`` message a Zenoh subscriber in this process receives."""

    def __init__(self, endpoint: str, robot: str):
        self.rows: list[tuple[int, bytes]] = []  # (time_ns at arrival, payload)
        self.session = zenoh.open(bus.session_config(listen=[], connect=[endpoint]))
        self._sub = self.session.declare_subscriber(
            bus.key(robot, "setpoint/joints"),
            lambda s: self.rows.append((time.time_ns(), s.payload.to_bytes())))

    def last(self) -> dict | None:
        return json.loads(self.rows[-1][1]) if self.rows else None

    def at_rest(self) -> bool:
        m = self.last()
        return m is not None and max(abs(v) for v in m["velocity"]) < 1e-12

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


@dataclass
class Setpoints:
    """The decoded arrivals: arrival and stamp (ns), track or not, joint positions."""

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
        """Index of the first track setpoint stamped after t_ns that differs from the one
        before."""
        i = max(int(np.searchsorted(self.stamp, t_ns, side="right")), 1)
        while i < len(self.stamp) and self.stamp[i] <= t_ns + within_ns:
            if self.track[i] and np.abs(self.q[i] - self.q[i - 1]).max() > 1e-12:
                return i
            i += 1
        return None


def wait(cond: Callable[[], bool], timeout: float, poll: float = 0.002) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(poll)
    return False


def target_pose(client: httpx.Client, arm: Any) -> np.ndarray:
    """FK of the stream's target: where the gizmo sits when nobody drags it."""
    return arm.fk(np.asarray(client.get("/api/state").json()["target"]["joints"], dtype=float))


def accepted_events(client: httpx.Client, kind: str) -> np.ndarray:
    """stamp_ns of every accepted command of this kind in the audit trail, oldest first."""
    ev = client.get("/api/events", params={"limit": 1000, "kind": kind}).json()["events"]
    return np.sort(np.array([e["stamp_ns"] for e in ev if e["accepted"] and e["kind"] == kind],
                            dtype=np.int64))


# -- the operator's camera, as the browser reports it ----------------------------------------
@dataclass(frozen=True)
class View:
    """A client's camera (OpenCV convention: +z ahead, +y down the image) and the canvas's
    box on the page (CSS px)."""

    R: np.ndarray
    position: np.ndarray
    fov: float  # vertical, rad
    width: int  # canvas, device px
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

    def inside(self, xy: np.ndarray, margin: float = 40.0) -> bool:
        """On the canvas, clear of viser's control panel on the right."""
        b = self.box
        return bool(b["x"] + margin < xy[0] < b["x"] + b["width"] - PANEL_PX
                    and b["y"] + margin < xy[1] < b["y"] + b["height"] - margin)


class Camera:
    """The newest ``ViewerCameraMessage`` the page sent over its websocket."""

    def __init__(self, page: Any):
        self.page = page
        self.latest: dict | None = None
        self.count = 0
        page.on("websocket", lambda ws: ws.on("framesent", self._on_frame))

    def _on_frame(self, payload: str | bytes) -> None:
        if not isinstance(payload, bytes | bytearray):
            return
        try:
            m = msgspec.msgpack.decode(payload)
        except msgspec.DecodeError:
            return
        if isinstance(m, dict) and m.get("type") == "ViewerCameraMessage":
            self.latest = m
            self.count += 1

    def settle(self, quiet_ms: int = 600, timeout_s: float = 15.0) -> None:
        """Until no camera message for ``quiet_ms`` (Playwright delivers events only while
        it is called: wait with the page, not with time.sleep)."""
        deadline = time.monotonic() + timeout_s
        n = -1
        while self.count != n and time.monotonic() < deadline:
            n = self.count
            self.page.wait_for_timeout(quiet_ms)

    def view(self, box: dict[str, float]) -> View:
        c = self.latest
        if c is None:
            raise RuntimeError("the page sent no camera message")
        return View(quat_to_matrix(np.asarray(c["wxyz"], dtype=float)),
                    np.asarray(c["position"], dtype=float), float(c["fov"]),
                    int(c["image_width"]), int(c["image_height"]), box)


def right_drag(page: Any, start: np.ndarray, end: np.ndarray, steps: int = 10) -> None:
    """Pan the camera (camera-controls: the right button trucks)."""
    page.mouse.move(float(start[0]), float(start[1]))
    page.mouse.down(button="right")
    for k in range(1, steps + 1):
        p = start + (end - start) * k / steps
        page.mouse.move(float(p[0]), float(p[1]))
        page.wait_for_timeout(20)
    page.mouse.up(button="right")


def fresh_view(page: Any, cam: Camera, box: dict[str, float]) -> View:
    """The camera once it has stopped, made current with a 1 px pan: the client's last
    message after a damped zoom can lag the camera it shows."""
    cam.settle()
    corner = np.array([box["x"] + 120.0, box["y"] + box["height"] - 120.0])
    right_drag(page, corner, corner + np.array([1.0, 0.0]), steps=1)
    cam.settle()
    return cam.view(box)


def frame_gizmo(page: Any, cam: Camera, box: dict[str, float], T: np.ndarray) -> View:
    """Pan and zoom with the mouse until the gizmo sits left of the panel, arrows long."""
    goal = np.array([box["x"] + 0.35 * box["width"], box["y"] + 0.55 * box["height"]])
    # Where a pan starts and ends (around one of these, the one farthest from the gizmo):
    # on the canvas, left of the panel, never on the gizmo.
    mids = [np.array([box["x"] + 0.3 * box["width"], box["y"] + 0.85 * box["height"]]),
            np.array([box["x"] + 0.12 * box["width"], box["y"] + 0.55 * box["height"]]),
            np.array([box["x"] + 0.45 * box["width"], box["y"] + 0.3 * box["height"]])]
    view = fresh_view(page, cam, box)
    for _ in range(8):
        o = view.project(T[:3, 3])
        if o is None:
            raise RuntimeError("the gizmo is behind the operator's camera")
        arrows = [view.project(T[:3, 3] + GIZMO_SCALE * T[:3, i]) for i in range(3)]
        longest = max(float(np.linalg.norm(a - o)) for a in arrows if a is not None)
        if np.linalg.norm(goal - o) > 25.0:
            d = np.clip(goal - o, -200.0, 200.0)
            mid = max(mids, key=lambda m: float(np.linalg.norm(m - o)))
            right_drag(page, mid - d / 2, mid + d / 2)
        elif longest < MIN_ARROW_PX:
            page.mouse.move(float(goal[0]), float(goal[1]))
            for _ in range(3):
                page.mouse.wheel(0, -150)
                page.wait_for_timeout(80)
        else:
            return view
        view = fresh_view(page, cam, box)
    return view


# -- dragging the gizmo --------------------------------------------------------------------
@dataclass
class Grip:
    """A drag in progress on one arrow: where it started and the on-screen unit step."""

    axis: int
    p0: np.ndarray
    u: np.ndarray  # page px per px along the arrow, in the direction that stays reachable
    px_per_m: float
    sign: float


def _moved(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] += d
    return out


def grab_arrow(page: Any, cam: Camera, box: dict[str, float], client: httpx.Client,
               arm: Any) -> Grip:
    """Press the mouse on a translate arrow and move it a little: the drag is held on return.

    Tries each arrow at a few points along it (the longest on screen first) until a move
    reaches the server as a new target along that arrow.
    """
    tried: list[str] = []
    for _attempt in range(3):
        T = target_pose(client, arm)
        view = frame_gizmo(page, cam, box, T)
        q_now = np.asarray(client.get("/api/state").json()["target"]["joints"], dtype=float)
        order = []
        for axis in range(3):
            a = T[:3, axis]
            sign = 1.0 if arm.solve_near(_moved(T, 0.05 * a), q_now).ok else -1.0
            p0 = view.project(T[:3, 3] + 0.85 * GIZMO_SCALE * a)
            p1 = view.project(T[:3, 3] + (0.85 * GIZMO_SCALE + sign * 0.05) * a)
            if p0 is not None and p1 is not None:
                order.append((float(np.linalg.norm(p1 - p0)) / 0.05, axis, sign))
        order.sort(reverse=True)
        for px_per_m, axis, sign in order:
            for frac in (0.85, 0.7, 0.95):
                a = T[:3, axis]
                p0 = view.project(T[:3, 3] + frac * GIZMO_SCALE * a)
                p1 = view.project(T[:3, 3] + (frac * GIZMO_SCALE + sign * 0.01) * a)
                if p0 is None or p1 is None or not view.inside(p0):
                    continue
                u = (p1 - p0) / np.linalg.norm(p1 - p0)
                page.mouse.move(*p0)
                page.wait_for_timeout(150)
                page.mouse.down()
                for k in range(1, 6):
                    page.mouse.move(*(p0 + 2 * k * u))
                    page.wait_for_timeout(60)
                page.wait_for_timeout(400)
                d = target_pose(client, arm)[:3, 3] - T[:3, 3]
                along = float(d @ a) * sign
                tried.append(f"axis {axis} at {frac:g}: {along * 1000:.1f} mm along")
                if along > 0 and np.linalg.norm(d - along * sign * a) < 0.2 * along:
                    return Grip(axis, p0, u, px_per_m, sign)
                page.mouse.up()
                page.wait_for_timeout(300)
                if np.linalg.norm(d) > 1e-9 or along == 0.0:
                    break  # the target or the camera moved: frame it again
            else:
                continue
            break
    raise RuntimeError("no drag reached the server along an arrow: " + "; ".join(tried))


#: In the 3D view's frame: every pointermove's event timestamp (when the browser took the
#: input) and when the page's JS saw it, both as epoch ms (comparable with time.time_ns()).
JS_POINTER_LOG = """() => { if (window.__hydroarm_pm) return; window.__hydroarm_pm = [];
  window.addEventListener('pointermove', (e) => window.__hydroarm_pm.push(
    [performance.timeOrigin + e.timeStamp, performance.timeOrigin + performance.now()]),
    {capture: true}); }"""


@dataclass
class Sample:
    """One command from rest: when it left, when the stream took it, the setpoint it made."""

    t_send: int  # just before page.mouse.move / the HTTP call (time_ns)
    t_reply: int | None = None  # page.mouse.move returned / HTTP reply received
    t_input: int | None = None  # the browser's timestamp of the pointer event
    t_js: int | None = None  # the page's JS saw the event
    t_accepted: int | None = None  # the stream accepted the command (its event's stamp_ns)
    stamp: int | None = None  # first setpoint reflecting it: stamp_ns
    arrival: int | None = None  # ... and arrival here


def settle(arrivals: Arrivals, rng: np.random.Generator) -> bool:
    """Wait for rest, then a random fraction of two ticks (to sample every tick phase)."""
    ok = wait(arrivals.at_rest, SETTLE_S)
    time.sleep(rng.uniform(0.0, 2.0 / RATE_HZ))
    return ok


def measure_gizmo(page: Any, arrivals: Arrivals, client: httpx.Client, arm: Any, grip: Grip,
                  n: int, rng: np.random.Generator
                  ) -> tuple[list[Sample], list[np.ndarray], dict[str, int]]:
    """n gizmo updates from rest, the drag held (after two warm-up updates, which give the
    two poses); returns the samples, the poses, and the misses by kind."""
    samples: list[Sample] = []
    poses: list[np.ndarray] = []
    missed = {"not at rest": 0, "no update at the console": 0, "update, same target": 0,
              f"update, no move within {SETTLE_S:g} s": 0}
    k = 0
    for _ in range(2 * n + 10):
        if len(samples) >= n:
            break
        if not settle(arrivals, rng):
            missed["not at rest"] += 1
            continue
        p = grip.p0 + STEP_PX * (1 + k % 2) * grip.u
        k += 1
        n0 = len(arrivals.rows)
        g0 = client.get("/api/console").json()["stats"]["gizmo_updates"]
        T0 = target_pose(client, arm)
        s = Sample(time.time_ns())
        page.mouse.move(float(p[0]), float(p[1]))
        s.t_reply = time.time_ns()
        if not wait(lambda n0=n0: not arrivals.at_rest() and len(arrivals.rows) > n0,
                    SETTLE_S):
            if client.get("/api/console").json()["stats"]["gizmo_updates"] == g0:
                missed["no update at the console"] += 1
            elif np.abs(target_pose(client, arm) - T0).max() < 1e-9:
                missed["update, same target"] += 1
            else:
                missed[f"update, no move within {SETTLE_S:g} s"] += 1
            continue
        if len(poses) < 2:
            wait(arrivals.at_rest, SETTLE_S)
            poses.append(target_pose(client, arm))
            continue
        samples.append(s)
    return samples, poses, missed


def measure_rest(url: str, token: str, arrivals: Arrivals, poses: list[np.ndarray], n: int,
                 rng: np.random.Generator) -> tuple[list[Sample], dict[str, int]]:
    """n POST /api/target from rest, alternating between the gizmo's two poses, with a lease
    taken over from the console (renewed before a command if the arm took long to settle, as
    a script would; taken again if it lapsed anyway); returns the samples and the misses."""
    bodies = [json.dumps({"pose": {"position": T[:3, 3].tolist(),
                                   "quaternion": matrix_to_quat(T[:3, :3]).tolist()},
                          "elbow": None}).encode() for T in poses]
    samples: list[Sample] = []
    missed: dict[str, int] = {}

    def miss(why: str) -> None:
        missed[why] = missed.get(why, 0) + 1

    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"},
                      timeout=30.0, trust_env=False) as c:
        lease = take_lease(c, "console benchmark (REST peer)")
        last = time.monotonic()
        k = 0
        for _ in range(2 * n + 10):
            if len(samples) >= n:
                break
            if not settle(arrivals, rng):
                miss("not at rest")
                continue
            if time.monotonic() - last > 2.0 and c.post(
                    "/api/control/renew", headers={LEASE_HEADER: lease}).status_code != 200:
                lease = take_lease(c, "console benchmark (REST peer)")
                miss("lease lapsed (taken again)")
                time.sleep(rng.uniform(0.0, 2.0 / RATE_HZ))
            s = Sample(time.time_ns())
            r = c.post("/api/target", content=bodies[k % 2],
                       headers={LEASE_HEADER: lease, "content-type": "application/json"})
            s.t_reply = time.time_ns()
            last = time.monotonic()
            if r.status_code != 200:
                miss(f"HTTP {r.status_code} {r.json().get('code', '')}".strip())
                continue
            k += 1
            if k > 2:
                samples.append(s)
            wait(lambda: not arrivals.at_rest(), 0.5, 0.001)
        c.request("DELETE", "/api/control", headers={LEASE_HEADER: lease})
    return samples, missed


def fill(samples: list[Sample], sp: Setpoints, accepted: np.ndarray) -> None:
    """Each sample's acceptance (the first accepted event after it left) and first setpoint."""
    for s in samples:
        i = int(np.searchsorted(accepted, s.t_send, side="right"))
        if i < len(accepted):
            s.t_accepted = int(accepted[i])
        j = sp.first_move(s.t_send)
        if j is not None:
            s.stamp, s.arrival = int(sp.stamp[j]), int(sp.arrival[j])


def fill_pointer_times(samples: list[Sample], log: list[list[float]]) -> None:
    """Each sample's pointer event: the first the page saw after the mouse call began."""
    seen = np.array([r[1] for r in log]) * 1e6 if log else np.zeros(0)
    for s in samples:
        i = int(np.searchsorted(seen, s.t_send))
        if i < len(log) and (s.t_reply is None or seen[i] <= s.t_reply + 1e9):
            s.t_input, s.t_js = int(log[i][0] * 1e6), int(seen[i])


def ms(pairs: list[tuple[int | None, int | None]]) -> dict[str, Any]:
    """Stats (ms) of b - a over the pairs where both are known."""
    return stats([(b - a) / 1e6 for a, b in pairs if a is not None and b is not None])


def latency_table(gz: list[Sample], rest: list[Sample]) -> dict[str, dict[str, Any]]:
    g = {
        "mouse event -> setpoint stamp (end to end)": [(s.t_send, s.stamp) for s in gz],
        "mouse event -> setpoint arrival (end to end)": [(s.t_send, s.arrival) for s in gz],
        "  mouse call -> browser input timestamp": [(s.t_send, s.t_input) for s in gz],
        "  browser input -> page JS sees it": [(s.t_input, s.t_js) for s in gz],
        "  page JS -> accepted by the stream": [(s.t_js, s.t_accepted) for s in gz],
        "  accepted by the stream -> setpoint stamp": [(s.t_accepted, s.stamp) for s in gz],
        "  page.mouse.move call, whole": [(s.t_send, s.t_reply) for s in gz],
    }
    r = {
        "before POST -> setpoint stamp (end to end)": [(s.t_send, s.stamp) for s in rest],
        "before POST -> setpoint arrival (end to end)": [(s.t_send, s.arrival) for s in rest],
        "  before POST -> accepted by the stream": [(s.t_send, s.t_accepted) for s in rest],
        "  accepted by the stream -> setpoint stamp": [(s.t_accepted, s.stamp) for s in rest],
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
        off = STEP_PX + DRAG_AMPLITUDE_PX * (1.0 - np.cos(2 * np.pi * t / DRAG_CYCLE_S)) / 2
        p = grip.p0 + off * grip.u
        page.mouse.move(float(p[0]), float(p[1]))
        k += 1
        time.sleep(max(0.0, t0 + k * DRAG_PERIOD_S - time.perf_counter()))
    return k


# -- CPU -------------------------------------------------------------------------------------
@dataclass
class CpuWindow:
    label: str
    seconds: float = 0.0
    pct: dict[str, float] = field(default_factory=dict)
    late_ticks: int = 0
    gizmo_updates: int = 0


def browser_pids(server_pids: set[int]) -> dict[str, list[int]]:
    """This process's descendants that are the browser (Chromium, Playwright's node driver)."""
    out: dict[str, list[int]] = {"chromium": [], "playwright driver (node)": []}
    for p in descendants(os.getpid()):
        if p in server_pids:
            continue
        cmd = cmdline(p)
        if "chrom" in cmd:
            out["chromium"].append(p)
        elif "node" in cmd or "playwright" in cmd:
            out["playwright driver (node)"].append(p)
    return out


def cpu_window(label: str, seconds: float, server: Server, procs: dict[str, int],
               client: httpx.Client, work: Callable[[], None] | None = None) -> CpuWindow:
    """CPU per process over ``seconds`` (or over ``work()``)."""
    server_pids = {server.pid, *procs.values(), *descendants(server.pid)}
    groups = {**{k: [v] for k, v in procs.items()}, **browser_pids(server_pids)}
    s0 = client.get("/api/state").json()["stream"]
    g0 = client.get("/api/console").json()["stats"]["gizmo_updates"]
    meters = CpuMeters(groups)
    t0 = time.perf_counter()
    if work is None:
        time.sleep(seconds)
    else:
        work()
    w = CpuWindow(label, time.perf_counter() - t0, meters.percent())
    s1 = client.get("/api/state").json()["stream"]
    w.late_ticks = s1["late_ticks"] - s0["late_ticks"]
    w.gizmo_updates = client.get("/api/console").json()["stats"]["gizmo_updates"] - g0
    return w


# -- the run ---------------------------------------------------------------------------------
def run(n: int, seconds: float, seed: int, work_dir: Path) -> dict[str, Any]:
    from playwright.sync_api import sync_playwright

    if not os.path.exists(CHROMIUM):
        raise RuntimeError(f"chromium not found at {CHROMIUM}")
    rng = np.random.default_rng(seed)
    arm = load_robot(ROBOT)
    out: dict[str, Any] = {}
    windows: list[CpuWindow] = []
    server = Server(RATE_HZ, ROBOT, work_dir, console=True)
    arrivals = None
    try:
        server.start(timeout=60)
        procs = server.processes()
        out["processes"] = procs
        arrivals = Arrivals(server.endpoint, ROBOT)
        client = server.client()
        print(f"idle, no browser ({seconds:g} s) ...", flush=True)
        time.sleep(1.0)
        windows.append(cpu_window("idle, no browser", seconds, server, procs, client))
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_context(viewport=VIEWPORT).new_page()
            cam = Camera(page)
            page.goto(f"{server.url}/?token={server.token}")
            frame = page.frame_locator("#viewer")

            def take_control() -> None:
                take = frame.get_by_role("button", name="Take control")
                take.wait_for(timeout=60_000)
                take.click(timeout=60_000)
                frame.get_by_text("You are the operator").wait_for(timeout=30_000)
                if not wait(lambda: str(client.get("/api/control").json().get("holder")
                                        ).startswith("console"), 10, 0.05):
                    raise RuntimeError("the console did not get the lease")

            take_control()
            with contextlib.suppress(Exception):  # viser's "software WebGL" toast: out of the way
                frame.locator(".mantine-Notification-closeButton").first.click(timeout=3000)
            box = page.locator("#viewer").bounding_box()
            if box is None:
                raise RuntimeError("the 3D view's frame has no box")
            viser_frame = next(f for f in page.frames if "/viser/tab/" in f.url)
            viser_frame.evaluate(JS_POINTER_LOG)
            wait(arrivals.at_rest, 30)
            grip = grab_arrow(page, cam, box, client, arm)
            out["grip"] = {"axis": "xyz"[grip.axis], "px_per_m": grip.px_per_m,
                           "step_mm": 1000 * STEP_PX / grip.px_per_m}
            print(f"gizmo: {n} updates from rest (arrow {'xyz'[grip.axis]}, "
                  f"{STEP_PX:g} px = {1000 * STEP_PX / grip.px_per_m:.1f} mm steps) ...",
                  flush=True)
            gz, poses, gz_missed = measure_gizmo(page, arrivals, client, arm, grip, n, rng)
            page.mouse.up()
            time.sleep(0.5)
            if len(poses) < 2:
                raise RuntimeError("the gizmo's warm-up updates did not move the arm")
            fill_pointer_times(gz, viser_frame.evaluate("() => window.__hydroarm_pm"))
            fill(gz, Setpoints.of(list(arrivals.rows)), accepted_events(client, "gizmo"))

            print(f"REST: {n} POST /api/target from rest, the same two poses (the lease taken "
                  "over from the console) ...", flush=True)
            rest, rest_missed = measure_rest(server.url, server.token, arrivals, poses, n, rng)
            fill(rest, Setpoints.of(list(arrivals.rows)), accepted_events(client, "target"))
            out["latency_ms"] = latency_table(gz, rest)
            out["samples"] = {"gizmo": len(gz), "gizmo_missed": sum(gz_missed.values()),
                              "gizmo_missed_by_kind": gz_missed,
                              "gizmo_no_setpoint": sum(s.stamp is None for s in gz),
                              "rest": len(rest), "rest_missed": sum(rest_missed.values()),
                              "rest_missed_by_kind": rest_missed,
                              "rest_no_setpoint": sum(s.stamp is None for s in rest)}

            take_control()
            wait(arrivals.at_rest, 30)
            print(f"idle, operator's browser attached ({seconds:g} s) ...", flush=True)
            time.sleep(1.0)
            windows.append(cpu_window("idle, browser attached", seconds, server, procs,
                                      client))
            print(f"operator dragging with the mouse ({seconds:g} s) ...", flush=True)
            grip = grab_arrow(page, cam, box, client, arm)
            moves = [0]

            def drag() -> None:
                moves[0] = drag_continuously(page, grip, seconds)

            w = cpu_window("mouse drag", seconds, server, procs, client, drag)
            page.mouse.up()
            windows.append(w)
            out["drag"] = {"mouse_moves": moves[0], "mouse_hz": moves[0] / w.seconds}
            out["console_stats"] = client.get("/api/console").json()["stats"]
            out["stream"] = client.get("/api/state").json()["stream"]
            browser.close()
        client.close()
    finally:
        if arrivals is not None:
            arrivals.close()
        server.stop()
    out["cpu"] = [w.__dict__ for w in windows]
    out["serve_exit"] = server.returncode
    out["log"] = str(server.log_path)
    out["log_findings"] = server.log_findings()
    return out


# -- the report ------------------------------------------------------------------------------
def print_report(res: dict[str, Any], n: int) -> None:
    s = res["samples"]
    print(f"\n(a, b) Command to first setpoint, ms: the arm at rest before each command, stream "
          f"{RATE_HZ:g} Hz, {n} commands asked per path\n"
          f"  gizmo: {s['gizmo']} measured, {s['gizmo_missed']} lost "
          f"({s['gizmo_missed_by_kind']}), {s['gizmo_no_setpoint']} without a moving setpoint;"
          f"\n  REST: {s['rest']} measured, {s['rest_missed']} lost "
          f"({s['rest_missed_by_kind']}), {s['rest_no_setpoint']} without a moving setpoint")
    print(f"  {'leg':<58} {'n':>4} {'p50':>8} {'p90':>8} {'p99':>8} {'max':>8}")
    for name, st in res["latency_ms"].items():
        print(f"  {name:<58} {st['n']:>4} {fmt(st['p50']):>8} {fmt(st['p90']):>8} "
              f"{fmt(st['p99']):>8} {fmt(st['max']):>8}")
    print("  stamp = the setpoint's stamp_ns (at publish); arrival = at a Zenoh subscriber in "
          "this process;\n  first setpoint = the first 'track' one whose position differs "
          "from the one before; mouse event =\n  just before page.mouse.move (Playwright -> "
          "CDP -> Chromium); browser/JS times from performance.timeOrigin;\n  accepted by the "
          "stream = stamp_ns of the command's audit event (GET /api/events), made in the\n  "
          "stream process when its commander accepts the target (after IK in the front and "
          "the pipe).")
    rows = res["cpu"]
    names = list(dict.fromkeys(k for w in rows for k in w["pct"]))
    print("\n(c) CPU, % of one core, per process and window")
    print(f"  {'':<36}" + "".join(f"{w['label']:>24}" for w in rows))

    def line(label: str, vals: list[float | None], spec: str = ".1f") -> None:
        print(f"  {label:<36}" + "".join(f"{fmt(v, spec):>24}" for v in vals))

    line("window (s)", [w["seconds"] for w in rows])
    line("gizmo updates / s at the console", [w["gizmo_updates"] / w["seconds"] for w in rows])
    for k in names:
        line(k, [w["pct"].get(k) for w in rows])
    line("server (front + stream + sim)", [sum(w["pct"].get(k, 0.0) for k in
                                                ("front", "stream", "sim")) for w in rows])
    line("stream late ticks", [w["late_ticks"] for w in rows], ".0f")
    d = res["drag"]
    print(f"  mouse drag: {d['mouse_moves']} page.mouse.move calls ({d['mouse_hz']:.1f}/s; asked "
          f"for one per {1000 * DRAG_PERIOD_S:g} ms, each call returns when Chromium has\n"
          "  handled the event). The 20 Hz gizmo updates injected inside the server are "
          "gone: they needed private hooks.")
    print(f"\nconsole stats {res['console_stats']}")
    st = res["stream"]
    print(f"stream: {st['ticks']} ticks, {st['late_ticks']} late, {st['skipped_ticks']} "
          f"skipped, {st['scheduling']}")
    print(f"serve: exit {res['serve_exit']}, log {res['log']}: "
          f"{len(res['log_findings'])} warning/error lines")
    for ln in res["log_findings"][:5]:
        print(f"    {ln[:160]}")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--updates", type=int, default=200, help="commands per path (default 200)")
    p.add_argument("--seconds", type=float, default=10.0, help="each CPU window (default 10)")
    p.add_argument("--quick", action="store_true", help="30 commands, 4 s windows")
    p.add_argument("--seed", type=int, default=0, help="random tick phase of the commands")
    p.add_argument("--json", action="store_true", help="one JSON object as the last line")
    return p.parse_args(argv)


def _run(cmd: list[str]) -> str:
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=20,
                              cwd=ROOT).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def main(argv: Sequence[str] | None = None) -> int:
    restore_sigint()
    args = parse_args(argv)
    n, seconds = (30, 4.0) if args.quick else (args.updates, args.seconds)
    info = machine()
    from importlib import metadata

    info.update(viser=viser_subprotocol(), playwright=metadata.version("playwright"),
                chromium=_run([CHROMIUM, "--version"]) or "chromium ?",
                git=_run(["git", "rev-parse", "--short", "HEAD"]) or "?")
    print_machine("hydroarm console benchmark (mouse in a browser, REST peer, CPU)", info)
    print(f"{info['viser']}, playwright {info['playwright']}, {info['chromium']}; hydroarm "
          f"{info['git']}\nserver: hydroarm serve --robot {ROBOT} --rate {RATE_HZ:g} (console, "
          f"built-in simulator; a subprocess); viewport {VIEWPORT['width']}x"
          f"{VIEWPORT['height']}, software WebGL\n")
    work_dir = Path(os.environ.get("HYDROARM_BENCH_LOGS")
                    or tempfile.mkdtemp(prefix="hydroarm-bench-console-"))
    errors: list[str] = []
    res: dict[str, Any] = {}
    try:
        res = run(n, seconds, args.seed, work_dir)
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


if __name__ == "__main__":
    sys.exit(main())
