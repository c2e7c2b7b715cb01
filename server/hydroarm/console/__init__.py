"""The operator console: the arm in 3D (viser), the gizmo, the elbow slider, jogs, status.

``Console`` composes the scene (``scene``), the GUI panels (``controls``), the operator's lease
(``operator``) and the page and its proxy (``page``). Every command goes through the same
``Dashboard`` calls as REST, with the operator tab's lease; a client that is not the operator
is refused by the same authority (and recorded), and its inputs are reverted.

Threads: viser's message buffer must only be written from viser's event loop, so every scene
and GUI change happens there — callbacks are coroutines, the frame loop is a task on that
loop, and other threads hand work over with ``call_soon_threadsafe``. Commands (IK, the pipe
to the stream) run off the loop on one worker thread, in the order they came.
"""

from __future__ import annotations

import asyncio
import functools
import hmac
import logging
import secrets
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import trimesh
import viser
from fastapi import FastAPI

from .. import meshes as meshlib
from ..command import Code, Outcome
from ..dashboard import Dashboard
from ..kinematics.rotations import quat_to_matrix
from .controls import DEG, Controls
from .operator import Operators
from .page import PROXY_HEADER, TAB_HEADER, mount_page, package_dir
from .rate import RatePanel
from .scene import ArmScene
from .zones import ZonePanel

log = logging.getLogger("hydroarm.console")

__all__ = ["Console"]


def load_meshes(arm) -> tuple[list[trimesh.Trimesh], list[dict]]:
    """Link and cylinder meshes: the GLB files shipped for the robot (meshes/<robot>/) if there,
    else generated from the model (a new model file gets meshes without drawing any)."""
    links, cylinders = meshlib.link_meshes(arm), meshlib.cylinder_meshes(arm)
    folder = package_dir("HYDROARM_MESHES", "meshes_data")
    if folder is not None and (folder / arm.id).is_dir():
        d = folder / arm.id
        files = sorted(d.glob("link_*.glb"), key=lambda p: int(p.stem.split("_")[1]))
        if len(files) == len(links):
            links = [trimesh.load(f, force="mesh") for f in files]
            for c in cylinders:
                for part in ("barrel", "rod"):
                    f = d / f"{c['name']}_{part}.glb"
                    if f.exists():
                        c[part] = trimesh.load(f, force="mesh")
            log.info("meshes for %s from %s", arm.id, d)
            return links, cylinders
    log.info("meshes for %s generated from its model file", arm.id)
    return links, cylinders


class Console:
    """The viser scene and GUI over one running ``Dashboard``."""

    def __init__(self, dashboard: Dashboard, port: int = 0, ui_rate_hz: float = 30.0):
        self.dashboard = dashboard
        self.arm = dashboard.arm
        self.requested_port = port
        self.ui_rate_hz = ui_rate_hz
        self.operators = Operators(dashboard)
        self.proxy_secret = secrets.token_urlsafe(24)
        #: loop_ticks: turns of the frame loop; frames: those that drew (something new came)
        self.stats = {"loop_ticks": 0, "frames": 0, "gizmo_updates": 0, "gizmo_refused": 0,
                      "refused_connections": 0}
        self._mode = "Tool"
        self._dragging = False
        self._drag_refused = False
        self._history: deque = deque(maxlen=300)
        self._notes: dict[int, viser.GuiMarkdownHandle] = {}
        self._shown_target: np.ndarray | None = None
        self._strip_for: np.ndarray | None = None
        self._strip_busy = False
        self._seen: tuple | None = None
        self._slow_t = self._charts_t = -1.0
        self._stopped = threading.Event()
        self._frames_future = None

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> Console:
        self.server = viser.ViserServer(host="127.0.0.1", port=self.requested_port,
                                        label="hydroarm", verbose=False)
        self.port = self.server.get_port()
        self._loop = self.server.get_event_loop()
        self._commands = ThreadPoolExecutor(1, thread_name_prefix="hydroarm-console-cmd")
        self._background = ThreadPoolExecutor(1, thread_name_prefix="hydroarm-console-bg")
        meshes = load_meshes(self.arm)
        self._on_loop(self._build, meshes)
        self._guard_connections()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.dashboard.listeners.append(self._on_status)
        self._frames_future = asyncio.run_coroutine_threadsafe(self._frames(), self._loop)
        log.info("3D view (viser) on 127.0.0.1:%d, served through the console page", self.port)
        return self

    def stop(self) -> None:
        self._stopped.set()
        if self._on_status in self.dashboard.listeners:
            self.dashboard.listeners.remove(self._on_status)
        if self._frames_future is not None:
            try:
                self._frames_future.result(timeout=2.0)
            except Exception:
                self._frames_future.cancel()
        self._commands.shutdown(wait=True, cancel_futures=True)
        self._background.shutdown(wait=False, cancel_futures=True)
        self.server.stop()

    def mount(self, app: FastAPI) -> None:
        mount_page(app, self)

    def _on_loop(self, fn, *args):
        """Run fn on viser's event loop and wait for it (for start-up only)."""
        async def run():
            return fn(*args)
        return asyncio.run_coroutine_threadsafe(run(), self._loop).result(timeout=30)

    def _later(self, fn, *args) -> None:
        """Run fn on viser's event loop soon (from any thread)."""
        if not self._stopped.is_set():
            self._loop.call_soon_threadsafe(fn, *args)

    async def _off_loop(self, fn, *args):
        """Run a command (IK, a call to the stream) on the command thread, in order."""
        return await asyncio.get_running_loop().run_in_executor(self._commands, fn, *args)

    # -- building ----------------------------------------------------------------------------
    def _build(self, meshes) -> None:
        q0 = self.dashboard.target_joints()
        self.scene = ArmScene(self.server, self.arm, q0, meshes)
        self.controls = c = Controls(self.server, self.arm, q0)
        self.rate_panel = RatePanel(self.server, self.arm)
        self.zones = ZonePanel(self, meshes) if self.dashboard.envelope is not None else None
        self.scene.gizmo.on_update(self._on_gizmo)
        c.estop_button.on_click(self._on_estop)
        c.reset_button.on_click(self._on_reset)
        c.take_button.on_click(functools.partial(self._on_take, force=False))
        c.takeover_button.on_click(functools.partial(self._on_take, force=True))
        c.release_button.on_click(self._on_release)
        c.mode_group.on_click(self._on_mode)
        if c.elbow_slider is not None:
            c.elbow_slider.on_update(self._on_elbow)
        for i, s in enumerate(c.jogs):  # partial, not lambda: viser must see a coroutine
            s.on_update(functools.partial(self._on_jog, joint=i))

    def _guard_connections(self) -> None:
        """Close every viser connection that did not come through our proxy, before viser
        sends it anything. (viser has no public hook for the handshake: this uses its
        websocket server's connect callbacks, which run before the scene is streamed, and
        refuses to run the 3D view unguarded if those internals are not there.)"""
        ws = getattr(self.server, "_websock_server", None)
        live = getattr(ws, "_live_connections", None)
        if ws is None or live is None or not hasattr(ws, "on_client_connect"):
            raise RuntimeError("this viser version hides its connections: the 3D view can't "
                               "be guarded, so it is not started")

        async def check(conn) -> None:
            raw = live.get(conn.client_id)
            headers = getattr(getattr(raw, "request", None), "headers", None) or {}
            given = headers.get(PROXY_HEADER, "")
            if not hmac.compare_digest(given.encode(), self.proxy_secret.encode()):
                self.stats["refused_connections"] += 1
                log.warning("closed a 3D-view connection that did not come through the console "
                            "page (Origin %r)", headers.get("Origin"))
                self.dashboard.refuse("access", f"viser client #{conn.client_id}",
                                      Code.FOREIGN_ORIGIN, "direct connection to the 3D view")
                if raw is not None:
                    await raw.close(1008, "open the console page")
                return
            self.operators.connected(conn.client_id, headers.get(TAB_HEADER, ""))

        ws.on_client_connect(check)

    # -- clients -----------------------------------------------------------------------------
    async def _on_connect(self, client: viser.ClientHandle) -> None:
        tool = self.arm.fk(self.arm.home)[:3, 3]
        reach = np.array([tool[0], tool[1], 0.0])
        d = reach / max(np.linalg.norm(reach), 1e-6)
        side = np.array([d[1], -d[0], 0.0])
        center = 0.5 * tool + np.array([0.0, 0.0, 0.45])
        span = max(np.linalg.norm(tool), 1.0)
        client.camera.position = center + 1.5 * span * side - 0.2 * span * d + [0, 0, 0.5 * span]
        client.camera.look_at = center
        client.camera.up_direction = (0.0, 0.0, 1.0)
        self._notes[client.client_id] = client.gui.add_markdown("", order=-1)
        self._refresh_notes()

    async def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self._notes.pop(client.client_id, None)
        self._dragging = False
        if await self._off_loop(self.operators.disconnected, client.client_id):
            self.controls.say("Operator disconnected: holding.")
        self._refresh_notes()

    def _refresh_notes(self) -> None:
        ops = self.operators
        operator = ops.operator_tab
        holder = (self.dashboard.control() or {}).get("holder")
        for cid, note in list(self._notes.items()):
            tab = ops.tab_of(cid)
            if operator is not None and tab == operator:
                text = f"**You are the operator** (client #{cid})."
            elif holder:
                text = f"**Watching.** {holder} has control."
            else:
                text = "**No operator.** Take control to command the arm."
            if note.content != text:
                note.content = text

    def info(self) -> dict:
        return {"viser_port": self.port, "operator": self.dashboard.control().get("holder"),
                "clients": len(self.operators.clients()), "stats": self.stats}

    def tab_action(self, tab: str, action: str) -> Outcome:
        """The page's own buttons (any thread): take, takeover, release, reset."""
        ops = self.operators
        if action in ("take", "takeover"):
            out = ops.take(tab, None, force=action == "takeover")
        elif action == "release":
            out = ops.release(tab)
        else:
            out = self.dashboard.reset_estop(ops.lease_of(tab), f"console {tab[:8]} page")
        self._later(self._after_command, out.message if out.accepted else
                    f"Refused: {out.message}")
        return out

    def rate(self, tab: str, kind: str, body: dict) -> tuple[Outcome, dict]:
        """A rate command from the page of ``tab`` (any thread): to the stream with the tab's
        lease if it is the operator (else refused there, like any client without it), down
        the same path as the Zenoh key. Returns the outcome and the panel's settings (what
        the page scales its sticks by)."""
        out = self.dashboard.rate(kind, body, self.operators.lease_of(tab),
                                  f"console {tab[:8]} page")
        return out, self.rate_settings()

    def rate_settings(self) -> dict:
        panel = getattr(self, "rate_panel", None)
        return panel.settings() if panel is not None else {}

    def _after_command(self, message: str) -> None:
        self.controls.say(message)
        self._refresh_notes()
        self._sync_inputs()

    # -- GUI callbacks (on viser's loop) -------------------------------------------------------
    def _source(self, client_id: int | None) -> str:
        tab = self.operators.tab_of(client_id)
        return f"console tab {tab[:8] if tab else '?'} (client #{client_id})"

    def _lease(self, client_id: int | None) -> str | None:
        return self.operators.lease_of(self.operators.tab_of(client_id))

    async def _on_estop(self, event) -> None:
        out = await self._off_loop(self.dashboard.estop, "console e-stop",
                                   self._source(event.client_id))
        self.controls.say("E-STOP latched." if out.accepted else
                          f"E-stop sent on Zenoh; the stream did not answer: {out.message}")

    async def _on_reset(self, event) -> None:
        out = await self._off_loop(self.dashboard.reset_estop, self._lease(event.client_id),
                                   self._source(event.client_id))
        self._after_command("E-stop released: holding." if out.accepted else
                            f"Reset refused: {out.message}")

    async def _on_take(self, event, force: bool) -> None:
        tab = self.operators.tab_of(event.client_id)
        if not tab:
            self.controls.say("Open the console page to take control.")
            return
        out = await self._off_loop(self.operators.take, tab, event.client_id, force)
        self._after_command(f"{out.holder} has control." if out.accepted else
                            f"Refused: {out.message}.")

    async def _on_release(self, event) -> None:
        tab = self.operators.tab_of(event.client_id)
        out = await self._off_loop(self.operators.release, tab)
        self._after_command("Control released: holding." if out.accepted else
                            f"Refused: {out.message}")

    async def _on_mode(self, event) -> None:
        if not self.operators.is_operator(self.operators.tab_of(event.client_id)):
            self.controls.say("Only the operator can switch the command mode.")
            return
        self._mode = event.target.value
        self.scene.gizmo.visible = self._mode == "Tool"
        self._sync_inputs()

    async def _on_gizmo(self, event) -> None:
        """Gizmo drags: viser awaits this on its loop, so a drag's phases arrive in order; the
        IK and the call to the stream run on the command thread, also in order."""
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(np.asarray(event.target.wxyz))
        T[:3, 3] = event.target.position
        await self._gizmo(event.client_id, T, event.phase)

    def gizmo_target(self, client_id: int | None, T: np.ndarray, phase: str) -> bool:
        """A gizmo event as if from viser client ``client_id`` (any thread; for tests and
        benchmarks): the same path as a real drag. True if accepted."""
        return asyncio.run_coroutine_threadsafe(self._gizmo(client_id, np.asarray(T), phase),
                                                self._loop).result(timeout=10)

    async def _gizmo(self, cid: int | None, T: np.ndarray, phase: str) -> bool:
        if phase == "start":
            self._dragging, self._drag_refused = True, False
            return True
        if phase == "end":
            self._dragging = False
            if self._drag_refused:
                self.scene.snap_gizmo(self.dashboard.target_joints())
            return not self._drag_refused
        elbow = None
        c = self.controls
        if c.elbow_slider is not None and c.hold_elbow.value:
            elbow = float(c.elbow_slider.value)
        out = await self._off_loop(self.dashboard.set_target_pose, T, elbow, self._lease(cid),
                                   self._source(cid), "gizmo")
        self.stats["gizmo_updates"] += 1
        self.scene.mark(T[:3, 3], out.accepted)
        if out.accepted:
            self._drag_refused = False
            c.say("Tracking the gizmo.")
            if c.elbow_slider is not None and out.elbow is not None:
                c.elbow_slider.value = float(np.clip(out.elbow, c.elbow_slider.min,
                                                     c.elbow_slider.max))
        else:
            self.stats["gizmo_refused"] += 1
            self._drag_refused = True
            c.say(f"Refused: {out.message}. The arm stays at the last good pose.")
            if out.code in (Code.NO_LEASE, Code.STALE_LEASE):
                self._dragging = False
                self.scene.snap_gizmo(self.dashboard.target_joints())
        return out.accepted

    async def _on_elbow(self, event) -> None:
        if event.client_id is None:  # our own programmatic update
            return
        z4 = float(event.target.value)
        out = await self._off_loop(self.dashboard.set_elbow, z4, self._lease(event.client_id),
                                   self._source(event.client_id))
        if out.accepted:
            self.controls.say(f"Elbow to z4 = {z4:.3f} m, tool held.")
        else:
            self.controls.say(f"Elbow z4 = {z4:.3f} m refused: {out.message}.")
            self._sync_inputs()

    async def _on_jog(self, event, joint: int) -> None:
        if event.client_id is None:
            return
        if self._mode != "Joints":
            self.controls.say("Choose 'Joints' to jog.")
            self._sync_inputs()
            return
        q = self.dashboard.target_joints()
        q[joint] = float(event.target.value) * DEG
        out = await self._off_loop(self.dashboard.set_target_joints, q,
                                   self._lease(event.client_id), self._source(event.client_id),
                                   "jog")
        if out.accepted:
            self.controls.say(f"Jogging {self.arm.joint_names[joint]}.")
        else:
            self.controls.say(f"Jog refused: {out.message}.")
            self._sync_inputs()

    def _sync_inputs(self) -> None:
        """Inputs show the current target (reverting anything refused); the gizmo too."""
        q = self.dashboard.target_joints()
        jogs = self.operators.operator_tab is not None and self._mode == "Joints"
        self.controls.show_inputs(q, jogs)
        self._shown_target = q
        if not self._dragging:
            self.scene.snap_gizmo(q)

    # -- status and the frame loop -------------------------------------------------------------
    def _on_status(self, status: dict) -> None:
        """From the stream client's reader thread: nothing to do here, the frames read it."""

    def _renew_and_check(self) -> None:
        """On the background thread: keep the operator's lease; notice when it is gone."""
        out = self.operators.renew()
        if out is None or out.accepted or out.code is Code.STREAM_DOWN:
            return
        if out.holder:
            msg = f"Control was taken over by {out.holder}: you are watching."
        else:
            msg = "The control lease lapsed: the arm holds. Take control again to command it."
        self._later(self._after_command, msg)

    def _elbow_strip(self, q: np.ndarray) -> None:
        """On the background thread: the feasible z4 intervals of q's pose, then draw."""
        try:
            z = float(self.arm.elbow(q))
            intervals = self.arm.elbow_range(self.arm.fk(q), samples=241, include=(z,))
            self._later(self.controls.show_elbow_strip, intervals, z)
        finally:
            self._strip_busy = False

    async def _frames(self) -> None:
        period = 1.0 / self.ui_rate_hz
        renew_every = max(1, int(self.dashboard.lease_ttl_s / 4 / period))
        k = 0
        t0 = time.monotonic()
        while not self._stopped.is_set():
            await asyncio.sleep(period)
            self.stats["loop_ticks"] += 1
            try:
                self._frame(k, time.monotonic() - t0)
            except Exception:
                log.exception("console frame failed")
            if k % renew_every == 0 or (k % 10 == 0 and self.operators.mismatch(
                    self.dashboard.status)):
                self._background.submit(self._renew_and_check)
            k += 1

    def _frame(self, k: int, t: float) -> None:
        st = self.dashboard.status
        if st is None or st["setpoint"] is None:
            return
        seen = (self.dashboard.stream.status_count, self.dashboard.stream_alive)
        if seen == self._seen and k % 30:  # nothing new from the stream: nothing to draw
            return
        self._seen = seen
        sp, fb = st["setpoint"], st["feedback"]
        q_cmd = np.asarray(sp["joints"]["position"])
        x_cmd = np.asarray(sp["actuators"]["position"])
        q_meas = np.asarray(fb["joints"]["position"]) if fb else None
        x_meas = np.asarray(fb["actuators"]["position"]) if fb else None
        target = self.dashboard.target_joints()
        slow = t - self._slow_t >= 0.1  # panels, charts and the gizmo check at ~10 Hz
        with self.server.atomic():
            self.scene.show_commanded(q_cmd)
            if q_meas is not None:
                self.scene.show_measured(q_meas)
            if not self._dragging and slow and self.scene.gizmo_off_target(target):
                self.scene.snap_gizmo(target)
        self.stats["frames"] += 1
        if not slow:
            return
        charts = t - self._charts_t >= 0.2
        self._slow_t = t
        self._history.append((t, x_cmd, x_meas))
        if self._shown_target is None or np.abs(target - self._shown_target).max() > 1e-9:
            self._sync_inputs()  # a target from REST or elsewhere: show it
        self.controls.show_status(self.dashboard.snapshot())
        if self.zones is not None:
            self.zones.frame(st, q_cmd)
        self.controls.show_actuators(x_cmd)
        self.rate_panel.show(st.get("rate"), q_cmd, sp["joints"]["velocity"])
        self._refresh_notes()
        if charts:
            self._charts_t = t
            self.controls.show_charts(list(self._history), q_cmd, q_meas)
        if self.controls.elbow_slider is not None and not self._strip_busy and (
                self._strip_for is None or np.abs(target - self._strip_for).max() > 1e-6):
            self._strip_busy = True
            self._strip_for = target
            self._background.submit(self._elbow_strip, target)
