"""The operator console in a real headless Chromium: pixels, sliders, jogs, e-stop, operators.

Every command is checked where it matters: in the setpoints a real Zenoh subscriber receives.
"""

from __future__ import annotations

import io
import time

import numpy as np
import pytest

from conftest import Stack

DEG = np.pi / 180




@pytest.fixture(scope="module")
def stack():
    s = Stack("hrm7", rate_hz=100.0, console=True)
    yield s
    s.close()


def open_console(browser, stack):
    """A new browser context on the console page, once the 3D view's GUI is up."""
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    pg = ctx.new_page()
    pg.goto(stack.url + "/")
    frame = pg.frame_locator("#viewer")
    frame.get_by_role("button", name="Take control").wait_for(timeout=30_000)
    return ctx, pg, frame


@pytest.fixture
def page(browser, stack):
    ctx, pg, frame = open_console(browser, stack)
    yield pg, frame
    ctx.close()
    # leave the console as we found it: nobody in control, e-stop clear, arm home
    stack.wait(lambda: stack.console.operator is None, 5, "the operator to go")
    stack.service.reset_estop()
    stack.wait(lambda: stack.service.controller_online, 5, "controller online")
    stack.service.set_target_joints(stack.arm.home)


def number_input(frame, label: str):
    """The number box of a viser slider: <label for=ID> -> div#ID, the input beside it."""
    lab = frame.locator("label", has_text=label).first
    fid = lab.get_attribute("for")
    return frame.locator(f'[id="{fid}"]').locator("xpath=..").locator(
        "input.mantine-NumberInput-input")


def set_slider(frame, label: str, value: float) -> None:
    box = number_input(frame, label)
    box.fill(f"{value:g}")
    box.press("Enter")


def take_control(frame) -> None:
    frame.get_by_role("button", name="Take control").click()
    frame.get_by_text("You are the operator").wait_for(timeout=10_000)


def arm_pixels(png: bytes) -> int:
    """How many pixels look like the arm's yellow links."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(np.sum((r > 120) & (g > 90) & (b < 100) & (r - b > 60)))


def test_page_loads_and_renders_the_arm(page, stack):
    pg, _frame = page
    pg.get_by_text("controller online").wait_for(timeout=30_000)
    assert pg.locator("#estop").is_visible()
    deadline = time.monotonic() + 40
    count = 0
    while time.monotonic() < deadline:
        count = arm_pixels(pg.locator("#viewer").screenshot())
        if count > 1500:
            break
        time.sleep(1.0)
    assert count > 1500, f"only {count} arm-coloured pixels in the 3D view"


def test_jog_changes_the_setpoints(page, stack):
    _pg, frame = page
    take_control(frame)
    frame.get_by_role("button", name="Joints").click()
    stack.rec.clear()
    set_slider(frame, "q1 shoulder_yaw", 12.0)
    stack.wait(lambda: abs(stack.service.target_joints()[0] - 12 * DEG) < 1e-6, 10,
               "the jog to reach the service")
    stack.wait(lambda: stack.rec.joints and abs(stack.rec.joints[-1]["position"][0]
                                                - 12 * DEG) < 1e-6, 20,
               "the setpoints to arrive at the jog value")
    q0 = [m["position"][0] for m in stack.rec.joints]
    assert q0[0] < q0[-1] and np.all(np.diff(q0) >= -1e-12)  # moved monotonically up to it
    # the other joints stayed put
    first, last = stack.rec.joints[0]["position"], stack.rec.joints[-1]["position"]
    assert np.allclose(first[1:], last[1:], atol=1e-9)


def test_elbow_slider_moves_the_elbow_not_the_tool(page, stack):
    _pg, frame = page
    arm = stack.arm
    take_control(frame)
    stack.wait(lambda: stack.service.snapshot()["setpoint"]["at_target"], 20, "rest")
    q = stack.service.target_joints()
    T = arm.fk(q)
    z0 = arm.elbow(q)
    _lo, hi = next(iv for iv in arm.elbow_range(T, include=(z0,)) if iv[0] <= z0 <= iv[1])
    z_target = round(z0 + 0.6 * (hi - z0), 3)
    stack.rec.clear()
    set_slider(frame, "Elbow z4 (m)", z_target)
    stack.wait(lambda: stack.rec.joints and abs(arm.elbow(np.array(
        stack.rec.joints[-1]["position"])) - z_target) < 1e-6, 30, "the elbow to arrive")
    Q = np.array([m["position"] for m in stack.rec.joints])
    z = arm.elbow(Q)
    assert z.max() - z.min() > 0.5 * abs(z_target - z0)  # the elbow really moved
    assert np.abs(arm.fk(Q)[:, :3, 3] - T[:3, 3]).max() < 1e-6  # the tool did not
    assert np.abs(arm.fk(Q)[:, :3, :3] - T[:3, :3]).max() < 1e-6


def test_estop_from_the_page_latches_the_stream(page, stack):
    pg, _frame = page
    pg.locator("#estop").click()
    stack.wait(lambda: stack.service.estop_active, 5, "the e-stop to latch")
    time.sleep(0.3)
    stack.rec.clear()
    time.sleep(0.5)
    js = stack.rec.joints
    assert len(js) > 20 and all(m["mode"] == "estop" for m in js)
    assert all(m["position"] == js[0]["position"] for m in js)
    pg.get_by_text("E-STOP LATCHED").first.wait_for(timeout=5_000)
    # the 3D console's own reset is for the operator only; the page's reset button releases
    pg.locator("#reset").click()
    stack.wait(lambda: not stack.service.estop_active, 5, "the reset")


def test_a_second_client_cannot_command(page, browser, stack):
    _pg, frame = page
    take_control(frame)
    ctx2 = browser.new_context(viewport={"width": 1400, "height": 900})
    try:
        pg2 = ctx2.new_page()
        pg2.goto(stack.url + "/")
        frame2 = pg2.frame_locator("#viewer")
        frame2.get_by_text("Watching.").wait_for(timeout=30_000)
        frame2.get_by_role("button", name="Take control").click()
        frame2.get_by_text("has control.").first.wait_for(timeout=10_000)
        before = stack.service.target_joints()
        n_before = stack.service.snapshot()["stream"]["refused_targets"]
        # the watcher's elbow slider is reverted and the target does not change
        set_slider(frame2, "Elbow z4 (m)", round(float(stack.arm.elbow(before)) + 0.02, 3))
        time.sleep(1.0)
        assert np.array_equal(stack.service.target_joints(), before)
        assert stack.service.snapshot()["stream"]["refused_targets"] == n_before
    finally:
        ctx2.close()


def test_operator_leaving_holds_the_arm(browser, stack):
    ctx, _, frame = open_console(browser, stack)
    take_control(frame)
    frame.get_by_role("button", name="Joints").click()
    set_slider(frame, "q1 shoulder_yaw", 40.0)
    stack.wait(lambda: stack.service.snapshot()["setpoint"]["at_target"] and abs(
        stack.service.snapshot()["setpoint"]["joints"]["position"][0] - 40 * DEG) < 1e-6, 30,
        "the first jog")
    set_slider(frame, "q1 shoulder_yaw", -40.0)  # 80 deg at 30 deg/s: a long move
    stack.wait(lambda: abs(stack.service.target_joints()[0] + 40 * DEG) < 1e-6, 10, "jog")
    ctx.close()  # the operator's browser goes away mid-move
    stack.wait(lambda: stack.console.operator is None, 10, "the disconnect to be noticed")
    stack.wait(lambda: stack.service.snapshot()["setpoint"]["mode"] == "hold", 5, "hold")
    stack.wait(lambda: max(map(abs, stack.service.snapshot()["setpoint"]["actuators"][
        "velocity"])) < 1e-9, 10, "a stop")
    q_stop = stack.service.snapshot()["setpoint"]["joints"]["position"][0]
    assert q_stop > -40 * DEG + 0.05  # stopped short of the jog target
    stack.service.set_target_joints(stack.arm.home)
