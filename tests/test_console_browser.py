"""The operator console in a real headless Chromium: pixels, sliders, jogs, e-stop, operators.

Every command is checked where it matters: in the setpoints a real Zenoh subscriber receives.
"""

from __future__ import annotations

import io
import time

import numpy as np
import pytest

from conftest import TOKEN, Stack

DEG = np.pi / 180




@pytest.fixture(scope="module")
def stack():
    s = Stack("hrm7", rate_hz=100.0, console=True, take_lease=False)
    yield s
    s.close()


def open_console(browser, stack, viewport=None):
    """A new browser context on the console page (opened with the printed URL: the token
    becomes the cookie), once the 3D view's GUI is up."""
    ctx = browser.new_context(viewport=viewport or {"width": 1400, "height": 900})
    pg = ctx.new_page()
    pg.goto(f"{stack.url}/?token={TOKEN}")
    frame = pg.frame_locator("#viewer")
    frame.get_by_role("button", name="Take control").wait_for(timeout=30_000)
    return ctx, pg, frame


@pytest.fixture
def page(browser, stack):
    ctx, pg, frame = open_console(browser, stack)
    yield pg, frame
    ctx.close()
    # leave the console as we found it: nobody in control, e-stop clear, arm home
    stack.wait(lambda: stack.console.operators.operator_tab is None, 10, "the operator to go")
    stack.reset(release=True)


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
    stack.wait(lambda: abs(stack.dashboard.target_joints()[0] - 12 * DEG) < 1e-6, 10,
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
    stack.wait(lambda: stack.state()["setpoint"]["at_target"], 20, "rest")
    q = stack.dashboard.target_joints()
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
    pg, frame = page
    pg.locator("#estop").click()
    stack.wait(lambda: stack.dashboard.estop_active, 5, "the e-stop to latch")
    time.sleep(0.3)
    stack.rec.clear()
    time.sleep(0.5)
    js = stack.rec.joints
    assert len(js) > 20 and all(m["mode"] == "estop" for m in js)
    assert all(m["position"] == js[0]["position"] for m in js)
    pg.get_by_text("E-STOP LATCHED").first.wait_for(timeout=15_000)
    # releasing needs the lease: the page's Reset is refused until this tab is the operator
    # (a software-WebGL page on a loaded machine can take seconds to show it)
    pg.locator("#reset").click()
    pg.get_by_text("Reset refused").wait_for(timeout=15_000)
    assert stack.dashboard.estop_active
    take_control(frame)
    pg.locator("#reset").click()
    stack.wait(lambda: not stack.dashboard.estop_active, 5, "the reset")


def test_a_second_client_cannot_command(page, browser, stack):
    """The watcher's slider is refused by the same authority as REST (the refusal reaches the
    server and is recorded, naming the holder), reverted, and the target does not change."""
    _pg, frame = page
    take_control(frame)
    ctx2, _pg2, frame2 = open_console(browser, stack)
    try:
        frame2.get_by_text("Watching.").wait_for(timeout=30_000)
        frame2.get_by_role("button", name="Take control").click()
        frame2.get_by_text("lease_held").or_(frame2.get_by_text("another client holds")) \
            .first.wait_for(timeout=10_000)
        before = stack.dashboard.target_joints()
        n_events = stack.dashboard.events.total
        z = round(float(stack.arm.elbow(before)) + 0.02, 3)
        set_slider(frame2, "Elbow z4 (m)", z)
        stack.wait(lambda: any(e["kind"] == "elbow" and not e["accepted"]
                               for e in stack.dashboard.events.recent(20)), 10,
                   "the watcher's elbow command to reach the authority and be refused")
        ev = next(e for e in stack.dashboard.events.recent(20) if e["kind"] == "elbow")
        assert ev["code"] == "no_lease" and ev["holder"].startswith("console tab")
        assert stack.dashboard.events.total > n_events
        time.sleep(0.5)
        assert np.array_equal(stack.dashboard.target_joints(), before)
        box = number_input(frame2, "Elbow z4 (m)")
        stack.wait(lambda: abs(float(box.input_value()) - z) > 1e-4, 5, "the slider reverted")
    finally:
        ctx2.close()


def test_operator_leaving_holds_the_arm(browser, stack):
    ctx, _, frame = open_console(browser, stack)
    take_control(frame)
    frame.get_by_role("button", name="Joints").click()
    set_slider(frame, "q1 shoulder_yaw", 40.0)
    stack.wait(lambda: stack.state()["setpoint"]["at_target"] and abs(
        stack.state()["setpoint"]["joints"]["position"][0] - 40 * DEG) < 1e-6, 30,
        "the first jog")
    set_slider(frame, "q1 shoulder_yaw", -40.0)  # 80 deg at 30 deg/s: a long move
    stack.wait(lambda: abs(stack.dashboard.target_joints()[0] + 40 * DEG) < 1e-6, 10, "jog")
    ctx.close()  # the operator's browser goes away mid-move
    stack.wait(lambda: stack.console.operators.operator_tab is None, 10,
               "the disconnect to be noticed")
    q_noticed = stack.state()["setpoint"]["joints"]["position"][0]
    stack.wait(lambda: stack.state()["setpoint"]["mode"] == "hold", 5, "hold")
    stack.wait(lambda: max(map(abs, stack.state()["setpoint"]["actuators"][
        "velocity"])) < 1e-9, 10, "a stop")
    q_stop = stack.state()["setpoint"]["joints"]["position"][0]
    # It stops within a braking distance of where it was when the tab's departure was noticed
    # (a loaded machine may notice late; the jog would otherwise go on to -40 deg).
    assert abs(q_stop - q_noticed) < 10 * DEG, (q_noticed, q_stop)
    if q_noticed > -30 * DEG:  # noticed mid-move: it stopped short of the jog's target
        assert q_stop > -40 * DEG + 0.05
    assert stack.state()["lease"]["holder"] is None  # the console gave the lease up
    stack.reset(release=True)


# -- the page: e-stop anywhere, failures loud, state pushed --------------------------------------
def test_space_bar_stops_the_arm_with_focus_inside_the_3d_view(page, stack):
    pg, _frame = page
    box = pg.locator("#viewer").bounding_box()
    pg.mouse.click(box["x"] + 200, box["y"] + box["height"] / 2)  # focus in the 3D canvas
    assert pg.evaluate("document.activeElement && document.activeElement.id") == "viewer"
    pg.keyboard.press("Space")
    stack.wait(lambda: stack.dashboard.estop_active, 5, "the e-stop from inside the view")
    # the audit trail reaches the front over Zenoh, a moment after the stream's status
    stack.wait(lambda: (stack.dashboard.events.recent(1, "estop") or [{}])[0].get("kind")
               == "estop", 5,
               "the e-stop's event")
    ev = stack.dashboard.events.recent(1, "estop")[0]
    assert ev["message"] == "console page" and ev["code"] == "ok"


def test_a_failed_estop_is_shown_loudly_and_retried(page, stack):
    pg, _frame = page
    pg.route("**/api/estop", lambda route: route.abort())
    pg.locator("#estop").click()
    alarm = pg.locator("#estop-failed")
    alarm.wait_for(state="visible", timeout=5_000)
    assert "E-STOP REQUEST FAILED" in alarm.text_content()
    time.sleep(0.6)
    assert not stack.dashboard.estop_active
    pg.unroute("**/api/estop")  # the network comes back: the retry gets through
    stack.wait(lambda: stack.dashboard.estop_active, 5, "the retried e-stop")
    alarm.wait_for(state="hidden", timeout=5_000)


def test_state_is_pushed_not_polled(page, stack):
    pg, _frame = page
    polls: list[str] = []
    pg.on("request", lambda r: polls.append(r.url) if "/api/state" in r.url and
          "/api/state/stream" not in r.url else None)
    pg.get_by_text("controller online").wait_for(timeout=30_000)
    # the page's banner is under test, not the 3D view: hidden, its software WebGL stops
    # taking the page's main thread for seconds at a time on a loaded machine
    pg.evaluate("() => { document.getElementById('viewer').style.display = 'none'; }")
    # the page notes (in its own clock) when the banner changes; Playwright's round trips to a
    # browser busy with software WebGL are too slow to time it from here
    pg.evaluate("""() => { window.__latchedAt = null;
        new MutationObserver(() => { if (!window.__latchedAt &&
            document.getElementById("banner").textContent.includes("from a script"))
            window.__latchedAt = Date.now(); })
        .observe(document.getElementById("banner"), {childList: true, subtree: true,
                                                     characterData: true}); }""")
    # another client stops the arm: the page shows it soon (a push, not the next poll)
    t0_ms = time.time() * 1000
    stack.http.post("/api/estop", json={"reason": "from a script"})
    pg.get_by_text("from a script").first.wait_for(timeout=10_000)
    assert pg.locator("#estop").text_content() == "E-STOP LATCHED"
    assert pg.evaluate("window.__latchedAt") - t0_ms < 2500  # software WebGL keeps it busy
    time.sleep(1.0)
    assert polls == []


def test_a_rest_client_and_the_console_contend_for_the_lease(page, stack):
    pg, frame = page
    take_control(frame)
    frame.get_by_role("button", name="Joints").click()
    holder = stack.http.get("/api/control").json()["holder"]
    assert holder.startswith("console tab")
    r = stack.http.post("/api/control", json={"holder": "script"})
    assert r.status_code == 409 and r.json()["holder"] == holder
    # the script takes over: the console says so and its jogs are refused
    r = stack.http.post("/api/control", json={"holder": "script", "force": True})
    assert r.status_code == 200
    frame.get_by_text("taken over by script").wait_for(timeout=15_000)
    pg.get_by_text("operator: script").wait_for(timeout=5_000)
    before = stack.dashboard.target_joints()
    set_slider(frame, "q1 shoulder_yaw", 20.0)
    stack.wait(lambda: any(e["kind"] == "jog" and not e["accepted"]
                           for e in stack.dashboard.events.recent(20)), 10, "a refused jog")
    assert np.array_equal(stack.dashboard.target_joints(), before)


def test_a_dragged_elbow_slider_holds_the_tool(page, stack):
    """A real mouse drag of the slider thumb: many updates while dragging, each continuing the
    elbow move; the tool stays within 1e-6 of its pose throughout."""
    pg, frame = page
    arm = stack.arm
    take_control(frame)
    stack.wait(stack.at_rest, 20, "rest")
    q = stack.dashboard.target_joints()
    T = arm.fk(q)
    lab = frame.locator("label", has_text="Elbow z4 (m)").first
    thumb = frame.locator(f'[id="{lab.get_attribute("for")}"]').locator('[role="slider"]')
    box = thumb.bounding_box()
    n0 = sum(1 for e in stack.dashboard.events.recent(1000) if e["kind"] == "elbow")
    stack.rec.clear()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    pg.mouse.move(x, y)
    pg.mouse.down()
    # the slider spans ~1.5 m in ~180 px: 0.3 px steps are ~2.5 mm of z4, 12 of them over
    # ~2.4 s stay inside home's feasible interval (0.04 m up)
    for k in range(1, 13):
        pg.mouse.move(x + 0.3 * k, y)
        time.sleep(0.2)
    pg.mouse.up()
    stack.wait(stack.at_rest, 30, "the elbow to settle")
    events = [e for e in stack.dashboard.events.recent(1000) if e["kind"] == "elbow"]
    accepted = [e for e in events[:len(events) - n0] if e["accepted"]]
    assert len(accepted) >= 3, f"{len(accepted)} elbow updates reached the stream"
    Q = np.array([m["position"] for m in stack.rec.joints])
    z = arm.elbow(Q)
    assert z.max() - z.min() > 0.005  # the elbow moved
    err = np.abs(arm.fk(Q) - T)
    assert err[:, :3, 3].max() < 1e-6 and err[:, :3, :3].max() < 1e-6  # the tool did not


def test_the_console_says_when_the_stream_is_down(browser):
    import os
    import signal

    stack = Stack("hydm6", rate_hz=50.0, console=True, take_lease=False)
    try:
        ctx, pg, frame = open_console(browser, stack)
        pg.get_by_text("controller online").wait_for(timeout=30_000)
        os.kill(stack.state()["stream"]["pid"], signal.SIGKILL)
        pg.get_by_text("STREAM DOWN").first.wait_for(timeout=10_000)
        pg.get_by_text("The setpoint stream is down").wait_for(timeout=5_000)
        frame.get_by_text("STREAM DOWN").first.wait_for(timeout=10_000)
        ctx.close()
    finally:
        stack.close()


def test_two_tabs_leave_a_clean_server_log(browser, stack, caplog, capfd):
    """Two consoles open, one operating: every scene and GUI change is handed to viser's event
    loop, so nothing races viser's message buffer (it raised 'deque mutated during iteration'
    when the frame loop wrote from its own thread)."""
    import logging

    caplog.set_level(logging.WARNING)
    small = {"width": 1000, "height": 700}  # two software-WebGL pages on two cores
    ctx1, _pg1, frame1 = open_console(browser, stack, small)
    ctx2, _pg2, frame2 = open_console(browser, stack, small)
    try:
        take_control(frame1)
        frame1.get_by_role("button", name="Joints").click()
        for value in (5.0, -5.0, 8.0):
            set_slider(frame1, "q1 shoulder_yaw", value)
            time.sleep(1.0)
        frame2.get_by_text("Watching.").wait_for(timeout=10_000)
        before = dict(stack.console.stats)
        time.sleep(3.0)
        after = stack.console.stats
        assert after["loop_ticks"] > before["loop_ticks"] + 30  # the frame loop kept running
        # ... and drew what came (the stream's status comes at >= 5 Hz at rest)
        assert after["frames"] > before["frames"] + 5
    finally:
        ctx1.close()
        ctx2.close()
        stack.wait(lambda: stack.console.operators.operator_tab is None, 10, "the operator")
        stack.reset(release=True)
    out, err = capfd.readouterr()
    bad = [r.getMessage() for r in caplog.records
           if r.name.startswith(("hydroarm.console", "viser", "asyncio")) and r.levelno >=
           logging.ERROR]
    assert not bad, bad
    assert "deque mutated" not in out + err and "Traceback" not in out + err, (out + err)[-3000:]
