"""The console's rate panel: fly the tool with a gamepad or the keyboard (hold-to-run).

The browser page reads the sticks (Gamepad API, standard mapping) and the keys and sends rate
commands, ~50 a second while the enable is held, to ``POST /api/console/tab/<tab>/rate/twist``:
the JSON of the Zenoh key ``command/twist``, which the console passes to the stream with the
operator tab's lease (``Dashboard.rate``: the same path as the Zenoh key). This panel holds
what the page scales the sticks by — the speed (percent of the limits), the frame, the hrm7
elbow mode — and shows the commanded and the actual tool speed. Building and showing run on
viser's loop like the other panels.
"""

from __future__ import annotations

import numpy as np
import viser

from ..motion.servo import elbow_gradient
from ..robot import Robot

#: What the page's inputs do (shown in the panel; the README has the same table).
HELP = """**Hold-to-run.** Gamepad: hold a shoulder button (LB or RB). Left stick: x (up =
forward) and y; right stick: z (up) and yaw; triggers: elbow height down / up (hrm7).
Keyboard: hold **Shift**, then W/S x, A/D y, R/F z, Q/E yaw, T/G elbow. Release = stop.
"""


def full_scale(arm: Robot, q: np.ndarray | None = None) -> tuple[float, float, float]:
    """(linear m/s, angular rad/s, elbow m/s) that 100 % of the speed slider means: the
    largest speed along any single base axis that every joint and actuator speed limit
    allows at q (home by default), through the Jacobian's least-norm inverse. The stream
    scales any command that is too fast as a whole, so the slider is a share of what the
    arm can do, not a promise."""
    q = arm.home if q is None else np.asarray(q, dtype=float)
    J = arm.jacobian(q)
    G = np.linalg.pinv(J)  # (dof, 6): joint rates per unit twist
    Ja = arm.actuator_jacobian(q)
    vq, vx = np.asarray(arm.max_velocity), np.asarray(arm.actuator_max_speed)

    def along(g: np.ndarray) -> float:
        need_q, need_x = np.abs(g), np.abs(Ja @ g)
        with np.errstate(divide="ignore"):
            return float(min(np.min(np.where(need_q > 1e-12, vq / need_q, np.inf)),
                             np.min(np.where(need_x > 1e-12, vx / need_x, np.inf))))

    linear = min(along(G[:, k]) for k in range(3))
    angular = min(along(G[:, k]) for k in range(3, 6))
    elbow = 0.0
    if arm.redundant:  # z4 moves with q2 only: its speed limit through dz4/dq2
        g2 = abs(float(elbow_gradient(arm, q)[1]))
        elbow = float(vq[1] * g2) if g2 > 0 else 0.0
    return 0.97 * linear, 0.97 * angular, 0.97 * elbow


class RatePanel:
    """Speed slider, frame toggle, elbow mode, the live speeds."""

    def __init__(self, server: viser.ViserServer, arm: Robot):
        g = server.gui
        self.arm = arm
        self.full = full_scale(arm)
        with g.add_folder("Rate control (stick)"):
            self.help_md = g.add_markdown(HELP)
            self.speed = g.add_slider("Speed (% of limits)", min=1, max=100, step=1,
                                      initial_value=25)
            self.frame = g.add_button_group("Frame", ("base", "tool"))
            self.frame_value = "base"
            self.frame_md = g.add_markdown("Frame: **base**")
            self.elbow = None
            if arm.redundant:
                self.elbow = g.add_dropdown("Elbow while flying", ("hold", "float"),
                                            initial_value="hold",
                                            hint="hold: keep z4 (triggers move it); float: "
                                                 "least joint motion")
            self.speeds_md = g.add_markdown("Stick idle.")
        self.frame.on_click(self._on_frame)
        self._text = ""

    async def _on_frame(self, event) -> None:
        self.frame_value = event.target.value
        self.frame_md.content = f"Frame: **{self.frame_value}**"

    def settings(self) -> dict:
        """What the page scales its inputs by (sent with every reply to it)."""
        share = float(self.speed.value) / 100.0
        lin, ang, elb = self.full
        return {"scale": share, "frame": self.frame_value,
                "elbow": self.elbow.value if self.elbow is not None else None,
                "max_linear": share * lin, "max_angular": share * ang,
                "max_elbow": share * elb, "redundant": bool(self.arm.redundant)}

    def show(self, rate: dict | None, q: np.ndarray, qd: np.ndarray) -> None:
        """The commanded and actual tool speed (linear, angular) from the status."""
        if rate is None:
            text = "Stick idle."
        else:
            J = self.arm.jacobian(np.asarray(q, dtype=float))
            tw = J @ np.asarray(qd, dtype=float)
            v, w = float(np.linalg.norm(tw[:3])), float(np.linalg.norm(tw[3:]))
            cmd = rate.get("command") or {}
            if cmd.get("kind") == "twist":
                cv = float(np.linalg.norm(cmd["linear"]))
                cw = float(np.linalg.norm(cmd["angular"]))
                text = (f"commanded **{cv:.3f} m/s**, {cw:.3f} rad/s · actual **{v:.3f} m/s**, "
                        f"{w:.3f} rad/s")
            else:
                text = f"joint rates · actual tool {v:.3f} m/s, {w:.3f} rad/s"
            why = rate.get("limited_by")
            scale = rate.get("scale")
            if why and scale is not None:
                text += f" · {100 * scale:.0f} % ({why})"
            if rate.get("stopping"):
                text += f" · stopping: {rate['stopping']}"
        if text != self._text:
            self.speeds_md.content = self._text = text
