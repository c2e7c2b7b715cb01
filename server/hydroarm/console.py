"""The operator console: the arm in 3D (viser), the gizmo, the elbow slider, jogs, status.

viser runs its own websocket server on its own port (``--viser-port``); the console page at
``/`` on the REST port (``web/index.html``) frames it, with a big e-stop and the status around
it. Every command goes through the same ``ControlService`` calls as REST.

One operator at a time: a client takes control; others watch (their inputs are reverted).
When the operator's browser disconnects the arm holds.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import trimesh
import viser
from fastapi import FastAPI
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from . import meshes as meshlib
from .kinematics.rotations import matrix_to_quat, quat_to_matrix
from .service import ControlService

log = logging.getLogger("hydroarm.console")

DEG = np.pi / 180
GHOST_COLOR = (90, 170, 255)
GHOST_OPACITY = 0.35


def _find_dir(env: str, name: str) -> Path | None:
    """A top-level project folder (web/, meshes/): env var, the source checkout, or /app."""
    candidates = [os.environ.get(env), Path(__file__).resolve().parents[2] / name,
                  Path("/app") / name]
    for c in candidates:
        if c and Path(c).is_dir():
            return Path(c)
    return None


def _load_meshes(arm) -> tuple[list[trimesh.Trimesh], list[dict]]:
    """Link and cylinder meshes: the GLB files in meshes/<robot>/ if there, else generated."""
    links, cylinders = meshlib.link_meshes(arm), meshlib.cylinder_meshes(arm)
    folder = _find_dir("HYDROARM_MESHES", "meshes")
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
    return links, cylinders


def _pose_of(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return matrix_to_quat(T[:3, :3]), T[:3, 3]


def feasibility_strip(lo: float, hi: float, intervals: list[tuple[float, float]],
                      value: float | None, width: int = 320, height: int = 18) -> np.ndarray:
    """An RGB image of the z4 axis: feasible stretches green, infeasible red, a marker at value."""
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = (190, 60, 60)
    z = lo + (hi - lo) * (np.arange(width) + 0.5) / width
    ok = np.zeros(width, dtype=bool)
    for a, b in intervals:
        ok |= (z >= a) & (z <= b)
    img[:, ok] = (60, 170, 90)
    if value is not None and hi > lo:
        x = int(np.clip((value - lo) / (hi - lo) * width, 0, width - 1))
        img[:, max(0, x - 1):x + 2] = (20, 20, 20)
    return img


class Console:
    """The viser scene and GUI over one running ControlService."""

    def __init__(self, service: ControlService, host: str = "127.0.0.1", port: int = 8080,
                 ui_rate_hz: float = 30.0):
        self.service = service
        self.arm = service.arm
        self.host = host
        self.requested_port = port
        self.ui_rate_hz = ui_rate_hz
        self._lock = threading.RLock()
        self.operator: int | None = None
        self._dragging = False
        self._drag_refused = False
        self._last_message = "Take control to command the arm."
        self._mode = "Tool"
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._history: deque = deque(maxlen=300)
        self._shown_cmd: np.ndarray | None = None
        self._shown_meas: np.ndarray | None = None
        self._synced_target: np.ndarray | None = None
        self._client_notes: dict[int, viser.GuiMarkdownHandle] = {}
        self._intervals: list[tuple[float, float]] = []
        self._intervals_for: np.ndarray | None = None
        self.stats = {"frames": 0, "gizmo_updates": 0, "gizmo_refused": 0}

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> Console:
        self.server = viser.ViserServer(host=self.host, port=self.requested_port,
                                        label="hydroarm", verbose=False)
        self.port = self.server.get_port()
        if self.port != self.requested_port:
            log.warning("viser port %d busy: using %d", self.requested_port, self.port)
        self._build_scene()
        self._build_gui()
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)
        self.service.listeners.append(self._on_service_event)
        self._thread = threading.Thread(target=self._loop, name="hydroarm-console", daemon=True)
        self._thread.start()
        log.info("3D view on port %d", self.port)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._on_service_event in self.service.listeners:
            self.service.listeners.remove(self._on_service_event)
        self.server.stop()

    # -- scene ---------------------------------------------------------------------------------
    def _build_scene(self) -> None:
        s = self.server.scene
        arm = self.arm
        s.set_up_direction("+z")
        s.add_grid("/grid", width=4.0, height=4.0, cell_size=0.25, position=(0, 0, 0))
        links, cylinders = _load_meshes(arm)
        self._cyl_names = [c["name"] for c in cylinders]
        self._cmd_links, self._ghost_links = [], []
        for k, m in enumerate(links):
            self._cmd_links.append(s.add_mesh_trimesh(f"/cmd/link{k}", m))
            self._ghost_links.append(s.add_mesh_simple(
                f"/ghost/link{k}", m.vertices, m.faces, color=GHOST_COLOR,
                opacity=GHOST_OPACITY))
        self._cmd_cyl, self._ghost_cyl = [], []
        for i, c in enumerate(cylinders):
            self._cmd_cyl.append((s.add_mesh_trimesh(f"/cmd/cyl{i}/barrel", c["barrel"]),
                                  s.add_mesh_trimesh(f"/cmd/cyl{i}/rod", c["rod"])))
            self._ghost_cyl.append(tuple(
                s.add_mesh_simple(f"/ghost/cyl{i}/{part}", c[part].vertices, c[part].faces,
                                  color=GHOST_COLOR, opacity=GHOST_OPACITY)
                for part in ("barrel", "rod")))
        T = arm.fk(self.service.target_joints())
        wxyz, pos = _pose_of(T)
        self.gizmo = s.add_transform_controls("/gizmo", scale=0.3, line_width=3.0,
                                              depth_test=False, wxyz=wxyz, position=pos)
        self.gizmo.on_update(self._on_gizmo_event)
        self.target_marker = s.add_icosphere("/gizmo_status", radius=0.035,
                                             color=(60, 200, 90), position=pos)
        self.tool_frame = s.add_frame("/cmd/tool", axes_length=0.12, axes_radius=0.006)
        self._place_arm(self.service.target_joints(), self._cmd_links, self._cmd_cyl)
        self._place_arm(self.service.target_joints(), self._ghost_links, self._ghost_cyl)

    def _place_arm(self, q: np.ndarray, links, cyls) -> None:
        F = self.arm.frames(q)
        for k, h in enumerate(links):
            h.wxyz, h.position = _pose_of(F[k])
        for (barrel, rod), p in zip(cyls, meshlib.cylinder_poses(self.arm, q), strict=True):
            barrel.wxyz, barrel.position = _pose_of(p["barrel_transform"])
            rod.wxyz, rod.position = _pose_of(p["rod_transform"])
        if links is self._cmd_links:
            self.tool_frame.wxyz, self.tool_frame.position = _pose_of(F[-1])

    # -- GUI ---------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        g = self.server.gui
        arm = self.arm
        g.configure_theme(control_width="large", dark_mode=False)
        self.status_md = g.add_markdown("…")
        self.estop_button = g.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP,
                                         hint="Latch the e-stop: the arm freezes at once")
        self.estop_button.on_click(lambda e: self.service.estop("console e-stop",
                                                                f"console#{e.client_id}"))
        self.reset_button = g.add_button("Reset e-stop", hint="Operator only")
        self.reset_button.on_click(self._on_reset)
        with g.add_folder("Control"):
            self.take_button = g.add_button("Take control", color="green")
            self.take_button.on_click(self._on_take)
            self.release_button = g.add_button("Release control")
            self.release_button.on_click(self._on_release)
            self.message_md = g.add_markdown(self._last_message)
            self.mode_group = g.add_button_group("Command by", ("Tool", "Joints"))
            self.mode_group.on_click(self._on_mode)
        self.elbow_slider = None
        if arm.redundant:
            zlo, zhi = arm.elbow_bounds()
            with g.add_folder("Elbow height z4 (m)"):
                self.elbow_slider = g.add_slider(
                    "Elbow z4 (m)", min=round(zlo, 3), max=round(zhi, 3), step=0.001,
                    initial_value=float(np.clip(arm.elbow(self.service.target_joints()),
                                                zlo, zhi)))
                self.elbow_slider.on_update(self._on_elbow)
                self.hold_elbow = g.add_checkbox("Hold elbow while dragging", False,
                                                 hint="Off: the elbow moves least-joint-motion")
                self.elbow_strip = g.add_image(
                    feasibility_strip(zlo, zhi, [], None), label="feasible z4 (green)",
                    format="png")
        self.jogs = []
        with g.add_folder("Joints (deg)"):
            for i, name in enumerate(arm.joint_names):
                lo, hi = arm.joint_limits[i] / DEG
                s = g.add_slider(f"q{i + 1} {name}", min=round(lo, 2), max=round(hi, 2),
                                 step=0.1, initial_value=round(float(arm.home[i] / DEG), 2),
                                 disabled=True)
                s.on_update(lambda e, i=i: self._on_jog(e, i))
                self.jogs.append(s)
        self.bars = []
        with g.add_folder("Actuators"):
            self.bars_md = g.add_markdown("")
            for name, kind in zip(arm.actuator_names, arm.actuator_kinds, strict=True):
                g.add_markdown(f"{name} ({'rotary' if kind == 'rotary' else 'stroke'})")
                self.bars.append(g.add_progress_bar(0.0, color="blue"))
        with g.add_folder("Charts"):
            self.chart_pick = g.add_dropdown("Strip chart", arm.actuator_names,
                                             initial_value=arm.actuator_names[0])
            t = np.zeros(2)
            self.strip = g.add_uplot(
                (t, t, t), ({"label": "t (s)"}, {"label": "commanded", "stroke": "black"},
                             {"label": "measured", "stroke": "dodgerblue"}),
                title="commanded vs measured", aspect=2.0)
            self.wrist_plot = None
            wrist = arm.wrist()
            if wrist is not None:
                lo, hi = wrist.pitch_range()
                th = np.linspace(lo, hi, 120)
                yr = wrist.yaw_range(th) / DEG
                self._wrist_th = th / DEG
                self._wrist_yaw = yr
                self.wrist_plot = g.add_uplot(
                    (th / DEG, yr[:, 0], yr[:, 1], np.full(len(th), np.nan),
                     np.full(len(th), np.nan)),
                    ({"label": "pitch (deg)"}, {"label": "yaw min", "stroke": "firebrick"},
                     {"label": "yaw max", "stroke": "firebrick"},
                     {"label": "commanded", "stroke": "black", "points": {"show": True,
                                                                         "size": 9}},
                     {"label": "measured", "stroke": "dodgerblue",
                      "points": {"show": True, "size": 9}}),
                    title="wrist pitch/yaw envelope", aspect=1.5)

    # -- clients and control -----------------------------------------------------------------
    def _on_connect(self, client: viser.ClientHandle) -> None:
        # Look at the arm from its side, a little above the shoulder.
        tool = self.arm.fk(self.arm.home)[:3, 3]
        reach = np.array([tool[0], tool[1], 0.0])
        d = reach / max(np.linalg.norm(reach), 1e-6)
        side = np.array([d[1], -d[0], 0.0])
        center = 0.5 * tool + np.array([0.0, 0.0, 0.45])
        span = max(np.linalg.norm(tool), 1.0)
        client.camera.position = center + 1.5 * span * side - 0.2 * span * d + [0, 0, 0.5 * span]
        client.camera.look_at = center
        client.camera.up_direction = (0.0, 0.0, 1.0)
        note = client.gui.add_markdown("", order=-1)
        self._client_notes[client.client_id] = note
        self._refresh_notes()

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        self._client_notes.pop(client.client_id, None)
        with self._lock:  # gizmo events take this lock too: none slips in between
            was_operator = self.operator == client.client_id
            if was_operator:
                self.service.hold("the operator's browser disconnected")
                self.operator = None
                self._dragging = False
        if was_operator:
            self._say("Operator disconnected: holding.")
        self._refresh_notes()

    def take_control(self, client_id: int) -> tuple[bool, str]:
        with self._lock:
            if self.operator not in (None, client_id):
                return False, f"Client #{self.operator} has control."
            self.operator = client_id
        self._sync_inputs()
        self._refresh_notes()
        return True, f"Client #{client_id} has control."

    def release_control(self, client_id: int) -> None:
        with self._lock:
            if self.operator == client_id:
                self.operator = None
        self._refresh_notes()

    def _on_take(self, event) -> None:
        _, msg = self.take_control(event.client_id)
        self._say(msg)

    def _on_release(self, event) -> None:
        self.release_control(event.client_id)
        self._say("Control released.")

    def _is_operator(self, client_id: int | None) -> bool:
        return client_id is not None and client_id == self.operator

    def _refresh_notes(self) -> None:
        for cid, note in list(self._client_notes.items()):
            if self.operator is None:
                note.content = "**No operator.** Take control to command the arm."
            elif cid == self.operator:
                note.content = f"**You are the operator** (client #{cid})."
            else:
                note.content = f"**Watching.** Client #{self.operator} has control."
        for s in self.jogs:
            s.disabled = self.operator is None or self._mode != "Joints"

    def _say(self, msg: str) -> None:
        self._last_message = msg
        self.message_md.content = msg

    def _on_mode(self, event) -> None:
        if not self._is_operator(event.client_id):
            self._say("Only the operator can switch the command mode.")
            return
        self._mode = event.target.value
        self.gizmo.visible = self._mode == "Tool"
        self._sync_inputs()
        self._refresh_notes()

    def _on_reset(self, event) -> None:
        if not self._is_operator(event.client_id):
            self._say("Only the operator can reset the e-stop.")
            return
        self.service.reset_estop()
        self._sync_inputs()

    # -- commands: one path for gizmo, elbow, jogs ---------------------------------------------
    def gizmo_target(self, client_id: int | None, T: np.ndarray, phase: str) -> bool:
        """Apply a gizmo pose (the same call as POST /api/target); False if refused.

        Serialised under the console lock, so a drag's events and a disconnect never
        interleave; "end" only settles the drag (snap back if the last pose was refused).
        """
        with self._lock:
            return self._gizmo_target(client_id, T, phase)

    def _gizmo_target(self, client_id: int | None, T: np.ndarray, phase: str) -> bool:
        if not self._is_operator(client_id):
            if phase in ("end", "update"):
                self._dragging = False
                self._snap_gizmo()
            self._say("Take control to command the arm.")
            return False
        if phase == "start":
            self._dragging, self._drag_refused = True, False
            return True
        if phase == "end":
            self._dragging = False
            if self._drag_refused:
                self._snap_gizmo()
            return not self._drag_refused
        elbow = None
        if self.elbow_slider is not None and self.hold_elbow.value:
            elbow = float(self.elbow_slider.value)
        res = self.service.set_target_pose(T, elbow)
        self.stats["gizmo_updates"] += 1
        if res.accepted:
            self._drag_refused = False
            self.target_marker.color = (60, 200, 90)
            self._say("Tracking the gizmo.")
            if self.elbow_slider is not None and res.elbow is not None:
                self._set_quietly(self.elbow_slider, float(np.clip(
                    res.elbow, self.elbow_slider.min, self.elbow_slider.max)))
        else:
            self.stats["gizmo_refused"] += 1
            self._drag_refused = True
            self.target_marker.color = (220, 40, 40)
            self._say(f"Refused: {res.reason}. The arm stays at the last good pose.")
        self.target_marker.position = T[:3, 3]
        return res.accepted

    async def _on_gizmo_event(self, event) -> None:
        # async: viser awaits it on its event loop, so a drag's phases arrive in order (plain
        # callbacks run in a thread pool, possibly out of order). No await inside.
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(np.asarray(event.target.wxyz))
        T[:3, 3] = event.target.position
        try:
            self.gizmo_target(event.client_id, T, event.phase)
        except Exception:  # never let a UI event kill the viser thread pool
            log.exception("gizmo update failed")

    def _snap_gizmo(self) -> None:
        T = self.arm.fk(self.service.target_joints())
        self.gizmo.wxyz, self.gizmo.position = _pose_of(T)
        self.target_marker.position = T[:3, 3]
        self.target_marker.color = (60, 200, 90)

    def set_elbow(self, client_id: int | None, z4: float) -> bool:
        """Move the elbow, tool fixed; False (slider reverted) if not the operator or infeasible."""
        if not self._is_operator(client_id):
            self._say("Take control to command the arm.")
            self._sync_inputs()
            return False
        T = self.arm.fk(self.service.target_joints())
        res = self.service.set_target_pose(T, z4)
        if not res.accepted:
            self._say(f"Elbow z4 = {z4:.3f} m refused: {res.reason}.")
            self._sync_inputs()
            return False
        self._say(f"Elbow at z4 = {z4:.3f} m, tool held.")
        return True

    def jog(self, client_id: int | None, joint: int, value_rad: float) -> bool:
        if not self._is_operator(client_id) or self._mode != "Joints":
            self._say("Take control and choose 'Joints' to jog.")
            self._sync_inputs()
            return False
        q = self.service.target_joints()
        q[joint] = value_rad
        res = self.service.set_target_joints(q)
        if not res.accepted:
            self._say(f"Jog refused: {res.reason}.")
            self._sync_inputs()
            return False
        self._say(f"Jogging {self.arm.joint_names[joint]}.")
        return True

    def _on_elbow(self, event) -> None:
        if event.client_id is None:  # our own programmatic update
            return
        self.set_elbow(event.client_id, float(event.target.value))

    def _on_jog(self, event, i: int) -> None:
        if event.client_id is None:
            return
        self.jog(event.client_id, i, float(event.target.value) * DEG)

    def _set_quietly(self, handle, value) -> None:
        if abs(float(handle.value) - float(value)) > 1e-9:
            handle.value = value

    def _sync_inputs(self) -> None:
        """Inputs show the current target (reverting anything refused)."""
        q = self.service.target_joints()
        for s, v in zip(self.jogs, q, strict=True):
            self._set_quietly(s, float(np.clip(round(float(v / DEG), 2), s.min, s.max)))
        if self.elbow_slider is not None:
            self._set_quietly(self.elbow_slider, float(np.clip(
                self.arm.elbow(q), self.elbow_slider.min, self.elbow_slider.max)))
        if not self._dragging:
            self._snap_gizmo()

    def _on_service_event(self, event: str) -> None:
        self._sync_inputs()

    # -- the UI loop ---------------------------------------------------------------------------
    def _loop(self) -> None:
        period = 1.0 / self.ui_rate_hz
        k = 0
        t0 = time.monotonic()
        while not self._stop.wait(period):
            try:
                self._frame(k, time.monotonic() - t0)
            except Exception:
                log.exception("console frame failed")
            k += 1

    def _frame(self, k: int, t: float) -> None:
        svc = self.service
        last, fb = svc.last_setpoint(), svc.feedback()
        if last is None:
            return
        q_cmd, x_cmd = last[2].joints, last[2].actuators
        q_meas = np.asarray(fb["joints"]["position"]) if fb else None
        x_meas = np.asarray(fb["actuators"]["position"]) if fb else None
        with self.server.atomic():
            if self._shown_cmd is None or np.abs(q_cmd - self._shown_cmd).max() > 1e-6:
                self._place_arm(q_cmd, self._cmd_links, self._cmd_cyl)
                self._shown_cmd = q_cmd.copy()
            if q_meas is not None and (self._shown_meas is None or np.abs(
                    q_meas - self._shown_meas).max() > 1e-6):
                self._place_arm(q_meas, self._ghost_links, self._ghost_cyl)
                self._shown_meas = q_meas.copy()
            if not self._dragging and k % 3 == 0:
                T = self.arm.fk(svc.target_joints())
                if np.abs(T[:3, 3] - np.asarray(self.gizmo.position)).max() > 1e-4:
                    self._snap_gizmo()
        self._history.append((t, x_cmd, x_meas))
        self.stats["frames"] += 1
        if k % 3 == 0:
            target = svc.target_joints()
            if self._synced_target is None or np.abs(target - self._synced_target).max() > 1e-9:
                self._synced_target = target  # a target from REST or elsewhere: show it
                self._sync_inputs()
            self._update_status(last, fb, x_cmd)
            self._update_charts(q_cmd, q_meas)
        if k % 10 == 0:
            self._update_elbow_strip()

    def _update_status(self, last, fb, x_cmd) -> None:
        snap_estop = self.service.estop_active
        online = self.service.controller_online
        st = self.service.snapshot()
        rate = st["measured_rate_hz"]
        estop = "**E-STOP LATCHED**" if snap_estop else "clear"
        ctrl = "online" if online else "**OFFLINE**"
        self.status_md.content = (
            f"**{self.arm.id}** · controller {ctrl} · mode **{last[2].mode}** · "
            f"stream {rate:.0f}/{self.service.rate_hz:.0f} Hz · e-stop {estop}")
        lo, hi = self.arm.actuator_limits.T
        rows = []
        for i, bar in enumerate(self.bars):
            if np.isfinite(lo[i]) and np.isfinite(hi[i]) and hi[i] > lo[i]:
                bar.value = float(np.clip((x_cmd[i] - lo[i]) / (hi[i] - lo[i]) * 100, 0, 100))
            rotary = self.arm.actuator_kinds[i] == "rotary"
            val = f"{x_cmd[i] / DEG:.1f}°" if rotary else f"{x_cmd[i] * 1000:.1f} mm"
            lim = (f"[{lo[i] / DEG:.0f}, {hi[i] / DEG:.0f}]°" if rotary
                   else f"[0, {hi[i] * 1000:.0f}] mm")
            rows.append(f"| {self.arm.actuator_names[i]} | {val} | {lim} |")
        self.bars_md.content = "| actuator | now | limits |\n|---|---|---|\n" + "\n".join(rows)

    def _update_charts(self, q_cmd, q_meas) -> None:
        if len(self._history) > 2:
            i = self.arm.actuator_names.index(self.chart_pick.value)
            h = list(self._history)
            t = np.array([r[0] for r in h])
            c = np.array([r[1][i] for r in h])
            m = np.array([r[2][i] if r[2] is not None else np.nan for r in h])
            self.strip.data = (t - t[-1], c, m)
        if self.wrist_plot is not None:
            w = self.arm.wrist()
            cmd = np.full(len(self._wrist_th), np.nan)
            meas = np.full(len(self._wrist_th), np.nan)
            cmd[np.argmin(np.abs(self._wrist_th - q_cmd[w.pitch_joint] / DEG))] = \
                q_cmd[w.yaw_joint] / DEG
            if q_meas is not None:
                meas[np.argmin(np.abs(self._wrist_th - q_meas[w.pitch_joint] / DEG))] = \
                    q_meas[w.yaw_joint] / DEG
            self.wrist_plot.data = (self._wrist_th, self._wrist_yaw[:, 0], self._wrist_yaw[:, 1],
                                    cmd, meas)

    def _update_elbow_strip(self) -> None:
        if self.elbow_slider is None:
            return
        q = self.service.target_joints()
        if self._intervals_for is None or np.abs(q - self._intervals_for).max() > 1e-6:
            z = float(self.arm.elbow(q))
            self._intervals = self.arm.elbow_range(self.arm.fk(q), samples=241, include=(z,))
            self._intervals_for = q.copy()
            self.elbow_strip.image = feasibility_strip(self.elbow_slider.min,
                                                       self.elbow_slider.max,
                                                       self._intervals, z)

    # -- the page around the view --------------------------------------------------------------
    def mount(self, app: FastAPI) -> None:
        web = _find_dir("HYDROARM_WEB", "web")

        @app.get("/api/console", tags=["console"])
        def console_info() -> dict:
            return {"viser_port": self.port, "operator": self.operator,
                    "clients": sorted(self.server.get_clients()), "stats": self.stats}

        if web is None:
            @app.get("/", include_in_schema=False)
            def no_page() -> JSONResponse:
                return JSONResponse({"detail": "web/ folder not found; the 3D view is on port "
                                               f"{self.port}"}, status_code=404)
            return
        app.mount("/web", StaticFiles(directory=web), name="web")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(web / "index.html")
