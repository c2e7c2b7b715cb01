"""The console's rate inputs in a real headless Chromium: an injected gamepad (the test replaces
``navigator.getGamepads``) and the keyboard, hold-to-run. Checked where it matters: in the
setpoints a real Zenoh subscriber receives (the tool moves along the input while it is held,
and stops when the enable is released)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import TOKEN, Stack

#: A standard-mapping pad the test steers: window.__pad.axes / .buttons.
FAKE_PAD = """
(() => {
  const pad = {id: "test pad (STANDARD GAMEPAD)", index: 0, connected: true,
               mapping: "standard", timestamp: 0, axes: [0, 0, 0, 0],
               buttons: Array.from({length: 17}, () => ({pressed: false, touched: false,
                                                          value: 0}))};
  window.__pad = pad;
  navigator.getGamepads = () => [pad, null, null, null];
})();
"""


@pytest.fixture(scope="module")
def stack():
    s = Stack("hydm6", rate_hz=100.0, console=True, take_lease=False)
    yield s
    s.close()


@pytest.fixture
def page(browser, stack):
    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    ctx.add_init_script(FAKE_PAD)
    pg = ctx.new_page()
    pg.goto(f"{stack.url}/?token={TOKEN}")
    frame = pg.frame_locator("#viewer")
    frame.get_by_role("button", name="Take control").wait_for(timeout=30_000)
    frame.get_by_role("button", name="Take control").click()
    frame.get_by_text("You are the operator").wait_for(timeout=10_000)
    pg.locator("#bar").click()  # the focus back on the page (keys)
    # The 3D view rendered by software WebGL (SwiftShader, no GPU here) holds the page's main
    # thread for 0.5-2 s at a time, which would starve the page's 50 Hz input loop; the
    # inputs are under test, not the rendering: hide the view (it stops drawing).
    pg.evaluate("() => { document.getElementById('viewer').style.display = 'none'; }")
    wait_responsive(pg)
    stack.rec.clear()
    yield pg, frame
    ctx.close()
    stack.wait(lambda: stack.console.operators.operator_tab is None, 10, "the operator to go")
    stack.reset(release=True)


INTERVALS = """() => new Promise((done) => {
  const t = []; let last = performance.now();
  const h = setInterval(() => { const n = performance.now(); t.push(n - last); last = n;
                                if (t.length >= 10) { clearInterval(h); done(t); } }, 20);
})"""


def wait_responsive(pg, timeout: float = 90.0) -> None:
    """Until the page's 20 ms timers fire about on time (a loaded machine, the first WebGL
    frame: the main thread can be held for seconds)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if max(pg.evaluate(INTERVALS)) < 80:
            return
    raise AssertionError("the page's main thread stayed blocked")


def tool_positions(stack, since: int = 0) -> tuple[np.ndarray, np.ndarray, list]:
    js, _ = stack.rec.snapshot()
    rows = [m for m in js if m["seq"] > since]
    Q = np.array([m["position"] for m in rows]).reshape(-1, stack.arm.dof)
    return Q, stack.arm.fk(Q)[:, :3, 3] if len(Q) else np.zeros((0, 3)), rows


def moving(stack) -> bool:
    sp = stack.state()["setpoint"]
    return sp["mode"] == "rate" and max(map(abs, sp["joints"]["velocity"])) > 1e-4


def still(stack) -> bool:
    sp = stack.state()["setpoint"]
    return sp["mode"] != "rate" and max(map(abs, sp["joints"]["velocity"])) < 1e-9


def last_seq(stack) -> int:
    js, _ = stack.rec.snapshot()
    return js[-1]["seq"] if js else 0


def test_a_held_gamepad_stick_flies_the_tool_and_releasing_the_shoulder_stops_it(page, stack):
    pg, _frame = page
    stack.wait(lambda: stack.rec.snapshot()[0], 10, "setpoints")
    start = last_seq(stack)
    q0 = stack.dashboard.target_joints()
    p0 = stack.arm.fk(q0)[:3, 3]
    before = stack.state()["stream"]["rate_messages"]
    # left stick pushed up (forward: +x), right shoulder held
    pg.evaluate("() => { __pad.axes[1] = -1.0; __pad.buttons[5].pressed = true;"
                " __pad.buttons[5].value = 1; }")
    stack.wait(lambda: moving(stack), 20, "the arm to move with the stick")
    t_held = time.monotonic()
    time.sleep(1.5)
    # a held stick is a stream of messages (~50 a second), not one
    sent = stack.state()["stream"]["rate_messages"] - before
    assert sent > 0.25 * 50 * (time.monotonic() - t_held), sent
    assert pg.locator("#stick").inner_text() == "stick RUN"
    pg.evaluate("() => { __pad.buttons[5].pressed = false; __pad.buttons[5].value = 0; }")
    stack.wait(lambda: still(stack), 20, "the arm to stop when the shoulder is released")
    Q, P, rows = tool_positions(stack, start)
    assert {m["mode"] for m in rows} >= {"rate"}
    d = P[-1] - p0
    assert d[0] > 0.01, d  # forward along base x ...
    assert np.hypot(d[1], d[2]) < 0.05 * d[0]  # ... and only that way
    assert np.all(stack.arm.within_limits(Q))
    # released: stopped by the page's enable=false (not only by the dead-man)
    stack.wait(lambda: any(e["kind"] == "rate.stop" and "enable released" in e["message"]
                           for e in stack.dashboard.events.recent(50)), 10,
               "the page's release in the audit trail")
    # the stick alone (no shoulder button) moves nothing
    start = last_seq(stack)
    pg.evaluate("() => { __pad.axes[1] = -1.0; }")
    time.sleep(0.8)
    Q, _, _ = tool_positions(stack, start)
    assert len(Q) > 20 and np.abs(Q - Q[0]).max() == 0.0
    pg.evaluate("() => { __pad.axes[1] = 0.0; }")


def test_shift_and_letter_keys_fly_the_tool_and_releasing_shift_stops_it(page, stack):
    pg, _frame = page
    stack.wait(lambda: stack.rec.snapshot()[0], 10, "setpoints")
    start = last_seq(stack)
    p0 = stack.arm.fk(stack.dashboard.target_joints())[:3, 3]
    pg.keyboard.down("Shift")
    pg.keyboard.down("KeyR")  # up: +z
    stack.wait(lambda: moving(stack), 20, "the arm to move with the keys")
    time.sleep(1.0)
    pg.keyboard.up("Shift")
    stack.wait(lambda: still(stack), 20, "the arm to stop when Shift is released")
    pg.keyboard.up("KeyR")
    Q, P, _ = tool_positions(stack, start)
    d = P[-1] - p0
    assert d[2] > 0.005, d
    assert np.hypot(d[0], d[1]) < 0.05 * d[2]
    # a letter key without the hold-to-run key moves nothing
    start = last_seq(stack)
    pg.keyboard.down("KeyW")
    time.sleep(0.8)
    pg.keyboard.up("KeyW")
    Q, _, _ = tool_positions(stack, start)
    assert len(Q) > 20 and np.abs(Q - Q[0]).max() == 0.0


def test_a_watching_tab_cannot_fly_the_arm(browser, stack):
    """A tab that is not the operator sends the same messages; the authority refuses them."""
    stack.take_lease("someone else")
    ctx = browser.new_context()
    ctx.add_init_script(FAKE_PAD)
    pg = ctx.new_page()
    try:
        pg.goto(f"{stack.url}/?token={TOKEN}")
        pg.frame_locator("#viewer").get_by_role("button", name="Take control").wait_for(
            timeout=30_000)
        pg.evaluate("() => { document.getElementById('viewer').style.display = 'none'; }")
        wait_responsive(pg)  # (software WebGL: see the page fixture)
        stack.wait(lambda: stack.rec.snapshot()[0], 10, "setpoints")
        start = last_seq(stack)
        pg.evaluate("() => { __pad.axes[1] = -1.0; __pad.buttons[4].pressed = true; }")
        pg.get_by_text("stick refused").wait_for(timeout=30_000)
        time.sleep(0.5)
        Q, _, _ = tool_positions(stack, start)
        assert len(Q) > 20 and np.abs(Q - Q[0]).max() == 0.0
        assert any(e["kind"] == "rate.twist" and e["code"] == "no_lease"
                   for e in stack.dashboard.events.recent(50))
    finally:
        ctx.close()
        stack.reset(release=True)
