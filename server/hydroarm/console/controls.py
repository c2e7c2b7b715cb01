"""The console's GUI panels: status, e-stop, control, elbow, jogs, actuators, charts.

Building and showing only; what a button or slider does is wired by ``Console``. Like the
scene, every method runs on viser's event loop.
"""

from __future__ import annotations

import numpy as np
import viser

from ..robot import Robot

DEG = np.pi / 180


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


def wrap_angle(a: float) -> float:
    """An angle into (-pi, pi]."""
    return float(np.pi - (np.pi - a) % (2 * np.pi))


def set_quietly(handle, value) -> None:
    """Set a GUI value only if it differs (setting one fires its on_update, client None)."""
    if abs(float(handle.value) - float(value)) > 1e-9:
        handle.value = value


class Controls:
    """The GUI of one console, shared by every client (per-client notes aside)."""

    def __init__(self, server: viser.ViserServer, arm: Robot, q0: np.ndarray):
        g = server.gui
        self.arm = arm
        g.configure_theme(control_width="large", dark_mode=False)
        self.status_md = g.add_markdown("…")
        self.estop_button = g.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP,
                                         hint="Latch the e-stop: the arm freezes at once")
        self.reset_button = g.add_button("Reset e-stop", hint="Operator only")
        with g.add_folder("Control"):
            self.take_button = g.add_button("Take control", color="green")
            self.takeover_button = g.add_button(
                "Take over", color="orange", hint="Take the lease from its holder (logged)")
            self.release_button = g.add_button("Release control")
            self.message_md = g.add_markdown("Take control to command the arm.")
            self.mode_group = g.add_button_group("Command by", ("Tool", "Joints"))
        self.elbow_slider = self.hold_elbow = self.elbow_strip = None
        if arm.redundant:
            zlo, zhi = arm.elbow_bounds()
            with g.add_folder("Elbow height z4 (m)"):
                self.elbow_slider = g.add_slider(
                    "Elbow z4 (m)", min=round(zlo, 3), max=round(zhi, 3), step=0.001,
                    initial_value=float(np.clip(arm.elbow(q0), zlo, zhi)))
                self.hold_elbow = g.add_checkbox("Hold elbow while dragging", False,
                                                 hint="Off: the elbow moves least-joint-motion")
                self.elbow_strip = g.add_image(feasibility_strip(zlo, zhi, [], None),
                                               label="feasible z4 (green)", format="png")
        self.jogs = []
        with g.add_folder("Joints (deg)"):
            for i, name in enumerate(arm.joint_names):
                lo, hi = arm.joint_limits[i] / DEG
                self.jogs.append(g.add_slider(
                    f"q{i + 1} {name}", min=round(lo, 2), max=round(hi, 2), step=0.1,
                    initial_value=round(float(q0[i] / DEG), 2), disabled=True))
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
                self._wrist_th = th / DEG
                self._wrist_yaw = wrist.yaw_range(th) / DEG
                self.wrist_plot = g.add_uplot(
                    (self._wrist_th, self._wrist_yaw[:, 0], self._wrist_yaw[:, 1],
                     np.full(len(th), np.nan), np.full(len(th), np.nan)),
                    ({"label": "pitch (deg)"}, {"label": "yaw min", "stroke": "firebrick"},
                     {"label": "yaw max", "stroke": "firebrick"},
                     {"label": "commanded", "stroke": "black",
                      "points": {"show": True, "size": 9}},
                     {"label": "measured", "stroke": "dodgerblue",
                      "points": {"show": True, "size": 9}}),
                    title="wrist pitch/yaw envelope", aspect=1.5)
        self._status_text = ""

    # -- showing ----------------------------------------------------------------------------
    def say(self, msg: str) -> None:
        if self.message_md.content != msg:
            self.message_md.content = msg

    def show_status(self, snap: dict) -> None:
        st = snap
        estop = "**E-STOP LATCHED**" if st["estop"]["active"] else "clear"
        if not snap.get("stream_alive", True):
            ctrl = "**STREAM DOWN**"
        elif st.get("standby"):
            ctrl = f"**STANDBY** ({st.get('active_dashboard')} drives this robot)"
        else:
            ctrl = "online" if st["controller_online"] else "**OFFLINE**"
            others = st.get("other_controllers") or []
            if not st["controller_online"] and others:
                ctrl += (f" (a controller for {', '.join(others)} is online; this dashboard "
                         f"drives {self.arm.id})")
        holder = (st.get("lease") or {}).get("holder")
        text = (f"**{self.arm.id}** · controller {ctrl} · mode **{st['mode']}** · stream "
                f"{st.get('measured_rate_hz', 0):.0f}/{st.get('rate_hz', 0):.0f} Hz · "
                f"e-stop {estop} · lease: {holder or 'nobody'}")
        if text != self._status_text:
            self.status_md.content = self._status_text = text

    def show_inputs(self, q_target: np.ndarray, jogs_enabled: bool) -> None:
        """Sliders show the current target (reverting anything refused); a continuous joint's
        slider shows its angle within a turn (its position counts turns: see /api/robot)."""
        for j, (s, v) in enumerate(zip(self.jogs, q_target, strict=True)):
            if self.arm.continuous[j]:
                v = wrap_angle(v)
            set_quietly(s, float(np.clip(round(float(v / DEG), 2), s.min, s.max)))
            if s.disabled == jogs_enabled:
                s.disabled = not jogs_enabled
        if self.elbow_slider is not None:
            set_quietly(self.elbow_slider, float(np.clip(
                self.arm.elbow(q_target), self.elbow_slider.min, self.elbow_slider.max)))

    def show_actuators(self, x_cmd: np.ndarray) -> None:
        arm = self.arm
        lo, hi = arm.actuator_limits.T
        rows = []
        for i, bar in enumerate(self.bars):
            rotary = arm.actuator_kinds[i] == "rotary"
            continuous = rotary and bool(arm.continuous[arm.actuator_joints[i]])
            if continuous:  # the bar shows the angle within a turn
                value = (wrap_angle(x_cmd[i]) + np.pi) / (2 * np.pi) * 100
            elif np.isfinite(lo[i]) and np.isfinite(hi[i]) and hi[i] > lo[i]:
                value = float(np.clip((x_cmd[i] - lo[i]) / (hi[i] - lo[i]) * 100, 0, 100))
            else:
                value = bar.value
            if abs(bar.value - value) > 0.05:
                bar.value = float(value)
            val = f"{x_cmd[i] / DEG:.1f}°" if rotary else f"{x_cmd[i] * 1000:.1f} mm"
            if continuous:
                turns = x_cmd[i] / (2 * np.pi)
                val = f"{wrap_angle(x_cmd[i]) / DEG:.1f}° ({turns:+.2f} turns)"
                rows.append(f"| {arm.actuator_names[i]} | {val} | continuous |")
                continue
            lim = (f"[{lo[i] / DEG:.0f}, {hi[i] / DEG:.0f}]°" if rotary
                   else f"[0, {hi[i] * 1000:.0f}] mm")
            rows.append(f"| {arm.actuator_names[i]} | {val} | {lim} |")
        text = "| actuator | now | limits |\n|---|---|---|\n" + "\n".join(rows)
        if self.bars_md.content != text:
            self.bars_md.content = text

    def show_charts(self, history: list, q_cmd: np.ndarray, q_meas: np.ndarray | None) -> None:
        if len(history) > 2:
            i = self.arm.actuator_names.index(self.chart_pick.value)
            t = np.array([r[0] for r in history])
            c = np.array([r[1][i] for r in history])
            m = np.array([r[2][i] if r[2] is not None else np.nan for r in history])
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
            self.wrist_plot.data = (self._wrist_th, self._wrist_yaw[:, 0],
                                    self._wrist_yaw[:, 1], cmd, meas)

    def show_elbow_strip(self, intervals: list[tuple[float, float]], z: float) -> None:
        if self.elbow_slider is not None:
            self.elbow_strip.image = feasibility_strip(self.elbow_slider.min,
                                                       self.elbow_slider.max, intervals, z)
