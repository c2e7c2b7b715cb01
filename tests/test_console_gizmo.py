"""The 3D console's gizmo: a real mouse drag in headless Chromium, and its rules on the server.

The browser test projects a point of the gizmo's translate arrows through the operator's own
camera (as the server reads it from the client), drags it with Playwright's mouse, and checks
the result where it matters: in the setpoints a real Zenoh subscriber receives.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from conftest import TOKEN, Stack
from hydroarm.kinematics.rotations import quat_to_matrix

GIZMO_SCALE = 0.3  # Console._build_scene: add_transform_controls(..., scale=0.3)
RED, GREEN = (220, 40, 40), (60, 200, 90)
DRAG_M = 0.05  # how far along the arrow each drag goes (m)
#: Small enough to keep software WebGL light; the canvas left of viser's panel still ~600 px.
VIEWPORT = {"width": 1100, "height": 760}


@pytest.fixture(scope="module")
def stack() -> Iterator[Stack]:
    s = Stack("hrm7", rate_hz=100.0, console=True, take_lease=False)
    yield s
    s.close()




# -- helpers -----------------------------------------------------------------------------------
def go_home(stack: Stack) -> None:
    """Target home and wait until the arm rests there (and the gizmo with it); nobody holds
    the lease afterwards (for the console to take)."""
    stack.reset(release=True)
    stack.wait(lambda: gizmo_error(stack) < 1e-6, 5, "the gizmo to sit at the target")


def gizmo_pose(stack: Stack) -> np.ndarray:
    """The gizmo's pose on the server, as a 4x4."""
    g = stack.console.scene.gizmo
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.asarray(g.wxyz, dtype=float))
    T[:3, 3] = g.position
    return T


def gizmo_error(stack: Stack) -> float:
    """Max-abs difference between the gizmo's pose and FK of the service's target."""
    return float(np.abs(gizmo_pose(stack) - stack.arm.fk(stack.dashboard.target_joints())).max())


def translated(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    """T moved by d (m, base frame), orientation kept."""
    out = T.copy()
    out[:3, 3] += d
    return out


def reachable(stack: Stack, T: np.ndarray) -> bool:
    return stack.arm.solve_near(T, stack.dashboard.target_joints()).ok


@dataclass(frozen=True)
class View:
    """A client's camera as the server knows it, and where its canvas is on the page."""

    R: np.ndarray  # camera to world; OpenCV convention: +z looks ahead, +y is down the image
    position: np.ndarray
    fov: float  # vertical, rad
    width: int  # canvas, device pixels
    height: int
    box: dict[str, float]  # the iframe's bounding box on the page, CSS pixels

    def project(self, p: np.ndarray) -> np.ndarray | None:
        """Page coordinates (CSS px) of world point p; None if behind the camera."""
        c = self.R.T @ (np.asarray(p, dtype=float) - self.position)
        if c[2] <= 1e-3:
            return None
        f = 0.5 * self.height / np.tan(0.5 * self.fov)
        u = 0.5 * self.width + f * c[0] / c[2]
        v = 0.5 * self.height + f * c[1] / c[2]
        s = self.box["width"] / self.width
        return np.array([self.box["x"] + s * u, self.box["y"] + s * v])

    def inside(self, xy: np.ndarray, margin: float = 20.0, right: float = 460.0) -> bool:
        """On the canvas and clear of viser's control panel (floating on the right)."""
        b = self.box
        return bool(b["x"] + margin < xy[0] < b["x"] + b["width"] - right
                    and b["y"] + margin < xy[1] < b["y"] + b["height"] - margin)


def aim_camera(stack: Stack, client_id: int, target: np.ndarray, axes: np.ndarray,
               distance: float = 1.0, pan: float = 0.25) -> None:
    """Look at target from a direction at equal angles to the gizmo's three axes (from above),
    panned so that it shows left of the middle, away from viser's panel on the right."""
    cam = stack.console.server.get_clients()[client_id].camera
    signs = [np.array([a, b, c]) for a in (1, -1) for b in (1, -1) for c in (1, -1)]
    d = max((axes @ s / np.sqrt(3) for s in signs), key=lambda v: v[2])  # the most from above
    right = np.cross(-d, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    cam.up_direction = (0.0, 0.0, 1.0)
    cam.position = target + distance * d + pan * right
    cam.look_at = target + pan * right


def read_view(stack: Stack, client_id: int, box: dict[str, float],
              timeout: float = 10.0) -> View:
    """The client's camera once it has stopped changing (the client echoes every move)."""
    cam = stack.console.server.get_clients()[client_id].camera
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        time.sleep(0.25)
        now = (tuple(np.round(cam.position, 6)), tuple(np.round(cam.wxyz, 6)),
               cam.image_width, cam.image_height)
        if now == last and cam.image_width > 0:
            break
        last = now
    return View(quat_to_matrix(np.asarray(cam.wxyz, dtype=float)),
                np.asarray(cam.position, dtype=float), float(cam.fov),
                int(cam.image_width), int(cam.image_height), box)


def mouse_drag(page: Any, p0: np.ndarray, p1: np.ndarray, steps: int = 12) -> None:
    """Press at p0, move to p1 in small steps (slower than viser's 50 ms throttle), release."""
    page.mouse.move(float(p0[0]), float(p0[1]))
    time.sleep(0.15)  # let the gizmo see the hover
    page.mouse.down()
    for k in range(1, steps + 1):
        p = p0 + (p1 - p0) * k / steps
        page.mouse.move(float(p[0]), float(p[1]))
        time.sleep(0.04)
    time.sleep(0.1)
    page.mouse.up()


# -- server side: the rules, no browser -------------------------------------------------------
def test_gizmo_rules_on_the_server(stack):
    """The same path as a drag (``Console.gizmo_target``), without a browser: client 777 of a
    tab that took control, client 778 of another tab, client None (no tab)."""
    console, dashboard, arm = stack.console, stack.dashboard, stack.arm
    go_home(stack)
    console.operators.connected(777, "tab-test-777")
    console.operators.connected(778, "tab-test-778")
    assert console.operators.take("tab-test-777", 777).accepted
    try:
        T0 = arm.fk(dashboard.target_joints())
        T1, T2 = translated(T0, [0.0, 0.0, 0.02]), translated(T0, [0.0, 0.0, 0.04])
        assert reachable(stack, T1) and reachable(stack, T2)
        n0 = dict(console.stats)

        assert console.gizmo_target(777, T0, "start")
        assert console.gizmo_target(777, T1, "update")
        assert np.abs(arm.fk(dashboard.target_joints()) - T1).max() < 1e-6
        stack.rec.clear()
        assert console.gizmo_target(777, T2, "update")
        q_good = dashboard.target_joints()
        assert np.abs(arm.fk(q_good) - T2).max() < 1e-6
        assert console.scene.marker.color == GREEN

        # out of reach: refused, the target stays, the marker turns red
        far = translated(T2, [5.0, 0.0, 0.0])
        assert not console.gizmo_target(777, far, "update")
        assert np.array_equal(dashboard.target_joints(), q_good)
        assert console.scene.marker.color == RED
        assert console.stats["gizmo_refused"] == n0["gizmo_refused"] + 1
        # the drag ends out of reach: the gizmo snaps back to the last accepted pose
        assert not console.gizmo_target(777, far, "end")
        assert np.array_equal(dashboard.target_joints(), q_good)
        assert np.abs(gizmo_pose(stack) - T2).max() < 1e-6
        assert console.scene.marker.color == GREEN
        assert np.allclose(console.scene.marker.position, T2[:3, 3], atol=1e-6)
        assert console.stats["gizmo_updates"] >= n0["gizmo_updates"] + 3  # (+1 if "end" counts)

        # the arm follows to the last accepted pose, in the setpoints a subscriber sees
        stack.wait(lambda: stack.rec.joints and np.abs(arm.fk(np.array(
            stack.rec.joints[-1]["position"])) - T2).max() < 1e-6, 20, "the arm to arrive")
        Q = np.array([m["position"] for m in stack.rec.joints])
        z = arm.fk(Q)[:, 2, 3]
        assert z[-1] - z[0] > 0.015 and all(m["mode"] == "track" for m in stack.rec.joints)

        # another client's gizmo events change nothing: the authority refuses them (and
        # records each refusal, naming the holder)
        n1 = dict(console.stats)
        n_refused = sum(1 for e in dashboard.events.recent(1000)
                        if e["kind"] == "gizmo" and e["code"] == "no_lease")
        assert console.gizmo_target(778, T0, "start")  # a drag start commands nothing
        assert not console.gizmo_target(778, T0, "update")
        assert not console.gizmo_target(None, T0, "update")
        assert np.array_equal(dashboard.target_joints(), q_good)
        assert console.stats["gizmo_refused"] == n1["gizmo_refused"] + 2
        stack.wait(lambda: sum(1 for e in dashboard.events.recent(1000) if e["kind"] == "gizmo"
                               and e["code"] == "no_lease") == n_refused + 2, 5,
                   "both refusals in the audit trail")
        assert np.abs(gizmo_pose(stack) - T2).max() < 1e-6  # snapped back, not moved

        # an accepted drag end leaves the gizmo at the new target (the UI loop re-places it)
        assert console.gizmo_target(777, T1, "start")
        assert console.gizmo_target(777, T1, "update")
        assert console.gizmo_target(777, T1, "end")
        stack.wait(lambda: gizmo_error(stack) < 1e-6, 5, "the gizmo at the new target")
    finally:
        console.operators.release("tab-test-777")
        console.operators.disconnected(777)
        console.operators.disconnected(778)
        go_home(stack)


# -- in the browser: a real drag --------------------------------------------------------------
def test_mouse_drag_on_the_gizmo_moves_the_arm(browser, stack):
    console, dashboard, arm = stack.console, stack.dashboard, stack.arm
    go_home(stack)
    ctx = browser.new_context(viewport=VIEWPORT)
    attempts: list[str] = []
    try:
        pg = ctx.new_page()
        pg.goto(f"{stack.url}/?token={TOKEN}")
        frame = pg.frame_locator("#viewer")
        take = frame.get_by_role("button", name="Take control")
        take.wait_for(timeout=60_000)
        take.click(timeout=60_000)
        frame.get_by_text("You are the operator").wait_for(timeout=30_000)
        tab = console.operators.operator_tab
        client_id = next(c for c, t in console.operators.clients().items() if t == tab)
        box = pg.locator("#viewer").bounding_box()
        assert box is not None

        T_start = gizmo_pose(stack)
        origin = T_start[:3, 3]

        def look() -> View:  # (again: a drag that misses the gizmo orbits the camera)
            aim_camera(stack, client_id, origin, T_start[:3, :3])
            return read_view(stack, client_id, box)

        view = look()
        assert abs(view.width * box["height"] - view.height * box["width"]) < 2 * box["width"]
        # the drag's direction along each arrow: out, unless the pose there is out of reach
        signs = [1.0 if reachable(stack, translated(T_start, DRAG_M * T_start[:3, i])) else -1.0
                 for i in range(3)]

        def ends(v: View, axis: int, frac: float) -> tuple[np.ndarray, np.ndarray] | None:
            """Where a drag of the arrow at frac of its length starts and ends on the page."""
            start = origin + frac * GIZMO_SCALE * T_start[:3, axis]
            p0 = v.project(start)
            p1 = v.project(start + signs[axis] * DRAG_M * T_start[:3, axis])
            if p0 is None or p1 is None or not (v.inside(p0) and v.inside(p1)):
                return None
            return p0, p1

        def on_screen(axis: int) -> float:
            e = ends(view, axis, 0.85)
            return 0.0 if e is None else float(np.linalg.norm(e[1] - e[0]))

        # candidates: points on each translate arrow, the longest arrow on screen first
        axes = sorted((i for i in range(3) if on_screen(i) >= 8), key=on_screen, reverse=True)
        assert axes, "no gizmo arrow is on the canvas"
        done = None
        for axis, frac in ((i, f) for i in axes for f in (0.85, 0.7, 0.95)):
            view = look()
            e = ends(view, axis, frac)
            if e is None:
                continue
            a, sign = T_start[:3, axis], signs[axis]
            n0, q0 = console.stats["gizmo_updates"], dashboard.target_joints()
            stack.rec.clear()
            mouse_drag(pg, *e)
            time.sleep(0.5)
            n = console.stats["gizmo_updates"] - n0
            d = arm.fk(dashboard.target_joints())[:3, 3] - origin
            along = float(d @ a) * sign
            attempts.append(f"axis {axis} at {frac:g}: {n} updates, moved {d.round(4)} "
                            f"({along:.4f} m along the drag)")
            if n > 0 and along > 0.5 * DRAG_M and np.linalg.norm(d - along * sign * a) \
                    < 0.2 * along:
                done = (axis, sign, n0, q0)
                break
            if n > 0:  # grabbed something else (a plane or a ring): start again from home
                lease = console.operators.lease_of(tab)
                assert dashboard.set_target_joints(arm.home, lease, "test").accepted
                stack.wait(lambda: stack.at_rest(1e-6), 20, "the arm to rest at home")
                stack.wait(lambda: gizmo_error(stack) < 1e-6, 5, "the gizmo back home")
        assert done is not None, "no drag moved the gizmo along its arrow:\n" + \
            "\n".join(attempts)
        print("gizmo drag attempts:", *attempts, sep="\n  ")  # shown by pytest -s
        axis, sign, n0, q0 = done
        a = T_start[:3, axis]

        # it reached the server and changed the target
        assert console.stats["gizmo_updates"] > n0
        q1 = dashboard.target_joints()
        assert not np.allclose(q1, q0)
        T1 = arm.fk(q1)
        assert np.abs(T1[:3, :3] - T_start[:3, :3]).max() < 1e-4  # a translation only

        # the setpoints went there, along the dragged axis in the dragged direction
        stack.wait(lambda: stack.rec.joints and np.abs(np.array(
            stack.rec.joints[-1]["position"]) - q1).max() < 1e-6, 20, "the setpoints to arrive")
        js = stack.rec.joints
        modes = [m["mode"] for m in js]  # holding (nobody had commanded) until the drag
        assert set(modes) <= {"hold", "track"} and "hold" not in modes[modes.index("track"):]
        p_first = arm.fk(np.array(js[0]["position"]))[:3, 3]
        p_last = arm.fk(np.array(js[-1]["position"]))[:3, 3]
        moved = p_last - p_first
        along = float(moved @ a) * sign
        assert along > 0.5 * DRAG_M, (moved, a, sign)
        assert np.linalg.norm(moved - along * sign * a) < 0.2 * along

        # after the drag the gizmo sits at the new target
        stack.wait(lambda: gizmo_error(stack) < 1e-6, 5, "the gizmo at the new target")
        assert np.allclose(console.scene.marker.position, T1[:3, 3], atol=1e-3)
        assert console.scene.marker.color == GREEN
    finally:
        ctx.close()
        stack.wait(lambda: console.operators.operator_tab is None, 10, "the operator to go")
        go_home(stack)
