"""The stream in a process of its own: nothing in the front stalls it, the front going away
makes it hold, its going away is seen by the controller and the front.

Real processes: ``hydroarm serve`` and ``hydroarm sim`` as a user starts them, or the test
process as the front; kill -9 where the issue says "goes away".
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from conftest import TOKEN, Recorder, Stack, free_port

EXE = str(Path(sys.executable).with_name("hydroarm"))
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([EXE, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1",
                                            "HYDROARM_TOKEN": TOKEN})


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (our child, not yet reaped) is gone for every purpose here
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def wait(cond, timeout: float, what: str) -> None:
    Stack.wait(cond, timeout, what)


def test_the_stream_runs_in_its_own_process(tmp_path):
    stack = Stack("hydm6", rate_hz=100.0)
    try:
        st = stack.state()["stream"]
        assert st["pid"] != os.getpid() and alive(st["pid"])
        assert st["scheduling"]  # what it got is reported (e.g. "cpu 1, SCHED_FIFO 50")
    finally:
        stack.close()
    assert not alive(st["pid"])


def test_the_front_going_away_makes_the_stream_hold_and_end():
    http, zport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    url = f"http://127.0.0.1:{http}"
    front = spawn("serve", "--no-sim", "--no-console", "--port", str(http),
                  "--zenoh-listen", endpoint)
    sim = spawn("sim", "--zenoh-connect", endpoint)
    rec = None
    try:
        wait(lambda: _online(url), 20, "serve + sim online")
        rec = Recorder("hrm7", endpoint)
        stream_pid = httpx.get(f"{url}/api/state", headers=AUTH).json()["stream"]["pid"]
        lease = httpx.post(f"{url}/api/control", headers=AUTH, json={}).json()["lease"]
        q = np.array(httpx.get(f"{url}/api/robot", headers=AUTH).json()["home"])
        q[0] += 0.6
        r = httpx.post(f"{url}/api/target", json={"joints": q.tolist()},
                       headers={**AUTH, "X-Hydroarm-Lease": lease})
        assert r.status_code == 200, r.text
        time.sleep(0.5)  # moving at speed
        front.send_signal(signal.SIGKILL)
        front.wait(5)
        wait(lambda: not alive(stream_pid), 10, "the orphaned stream to hold, then end")
        time.sleep(0.3)
        joints, _ = rec.snapshot()
        tail = [m for m in joints if m["mode"] == "hold"]
        assert tail, "no hold after the front went away"
        assert max(map(abs, joints[-1]["velocity"])) < 1e-9
        assert abs(joints[-1]["position"][0] - q[0]) > 0.05  # it stopped, it did not finish
        v = np.array([m["velocity"][0] for m in joints])
        assert np.max(np.abs(np.diff(v))) < 1.05 * np.radians(90) * 0.01  # jerk-limited stop
        assert any(k.startswith("hydroarm/hrm7/alive/dashboard/") and kind == "SampleKind.DELETE"
               for k, kind in rec.alive)
    finally:
        for p in (front, sim):
            if p.poll() is None:
                p.kill()
        if rec is not None:
            rec.close()


def test_the_stream_going_away_is_seen_by_the_controller_and_the_front():
    stack = Stack("hrm7", rate_hz=100.0)
    try:
        pid = stack.state()["stream"]["pid"]
        os.kill(pid, signal.SIGKILL)
        wait(lambda: not stack.dashboard.stream_alive, 5, "the front to notice")
        snap = stack.http.get("/api/state").json()
        assert snap["stream_alive"] is False and "ended" in snap["stream_down"]
        assert snap["controller_online"] is False
        assert stack.http.get("/healthz").json()["status"] == "stream down"
        r = stack.post("/api/target", json={"joints": stack.arm.home.tolist()})
        assert r.status_code == 409 and r.json()["code"] == "stream_down"
        r = stack.http.post("/api/estop")  # still published on Zenoh for the controller
        assert r.status_code == 200 and r.json()["stream_latched"] is False
        wait(lambda: any(
            k.startswith("hydroarm/hrm7/alive/dashboard/") and kind == "SampleKind.DELETE"
            for k, kind in stack.rec.alive),
             5, "the controller's view: the dashboard's token gone")
        wait(lambda: stack.rec.states and stack.rec.states[-1]["mode"] in ("holding", "estop"),
             5, "the simulated controller to hold")
        ev = stack.http.get("/api/events", params={"kind": "stream"}).json()["events"]
        assert ev and ev[0]["code"] == "stream_down"
    finally:
        stack.close()


def test_rest_load_in_the_front_does_not_stall_the_stream():
    """Four clients hammer the front (IK with the elbow range, targets) for 4 s: the stream,
    in its own process, misses no tick and publishes almost none more than half a period late
    (with the stream in the front, a quarter of the ticks were, the worst 60 ms late; a few
    outliers are allowed here because the CI machine is shared and may not grant real-time
    scheduling: benchmarks/stream.py measures it properly)."""
    stack = Stack("hrm7", rate_hz=100.0)
    stop = threading.Event()
    calls = [0]

    def hammer(i: int) -> None:
        T = stack.arm.fk(stack.arm.home)
        body = {"pose": {"matrix": T.tolist()}, "elbow_range": True}
        with httpx.Client(base_url=stack.url, headers=AUTH, trust_env=False) as c:
            while not stop.is_set():
                if i == 0:
                    q = stack.arm.home.copy()
                    q[6] += 0.05 * (calls[0] % 2)
                    c.post("/api/target", json={"joints": q.tolist()},
                           headers={"X-Hydroarm-Lease": stack.lease})
                else:
                    c.post("/api/ik", json=body)
                calls[0] += 1

    try:
        before = stack.state()["stream"]
        stack.rec.clear()
        threads = [threading.Thread(target=hammer, args=(i,)) for i in range(4)]
        for t in threads:
            t.start()
        time.sleep(4.0)
        stop.set()
        for t in threads:
            t.join()
        after = stack.state()["stream"]
        ticks = after["ticks"] - before["ticks"]
        assert calls[0] > 100
        assert after["skipped_ticks"] == before["skipped_ticks"]
        assert after["late_ticks"] - before["late_ticks"] <= max(2, 0.02 * ticks), (after, ticks)
        joints, _ = stack.rec.snapshot()
        seqs = np.array([m["seq"] for m in joints])
        assert len(seqs) > 350 and np.all(np.diff(seqs) == 1)
    finally:
        stop.set()
        stack.close()


def _online(url: str) -> bool:
    try:
        return httpx.get(f"{url}/healthz", timeout=0.5).json()["controller_online"] is True
    except (httpx.HTTPError, ValueError):
        return False


@pytest.mark.parametrize("robot", ["hrm7"])
def test_a_dragged_elbow_slider_keeps_the_tool_still(robot):
    """Sixty elbow updates at 20 Hz, 2 mm apart (what a dragged slider sends: thirty one way,
    thirty back), through the explicit elbow command: every setpoint of the drag holds the
    tool within 1e-6 m / rad, and the elbow follows as one continuous move."""
    stack = Stack(robot, rate_hz=100.0)
    try:
        arm = stack.arm
        # a pose whose elbow has 0.095 m of room on one side, 0.012 m on the other (home: 0.04)
        start = [-0.345, 0.273, 0.257, 1.959, -0.169, -0.036, -0.245]
        assert stack.post("/api/target", json={"joints": start}).status_code == 200
        stack.wait(stack.at_rest, 20, "at rest at the start")
        q0 = np.array(stack.state()["target"]["joints"])
        T = arm.fk(q0)
        z0 = float(arm.elbow(q0))
        lo, hi = next(iv for iv in arm.elbow_range(T, include=(z0,)) if iv[0] <= z0 <= iv[1])
        direction = 1.0 if hi - z0 > z0 - lo else -1.0
        step = 0.002 * direction
        assert abs((hi if direction > 0 else lo) - z0) > 31 * 0.002, "room for the drag"
        heights = [z0 + step * (k if k <= 30 else 60 - k) for k in range(1, 61)]
        stack.rec.clear()
        t0 = time.monotonic()
        for k, z in enumerate(heights, start=1):
            r = stack.post("/api/elbow", json={"elbow": z})
            assert r.status_code == 200, (k, r.text)
            time.sleep(max(0.0, t0 + k * 0.05 - time.monotonic()))
        stack.wait(stack.at_rest, 20, "the end of the drag")
        joints, _ = stack.rec.snapshot()
        Q = np.array([m["position"] for m in joints])
        err = np.abs(arm.fk(Q) - T)
        assert err[:, :3, 3].max() < 1e-6 and err[:, :3, :3].max() < 1e-6
        assert abs(arm.elbow(Q[-1]) - heights[-1]) < 1e-6
        z = arm.elbow(Q)
        assert direction * (z.max() - z.min()) > 0.04  # it went out ~60 mm and back
        # one continuous move, out and back: the direction of z4 turns once, not per update
        dz = np.diff(z)
        signs = np.sign(dz[np.abs(dz) > 1e-7])
        assert np.count_nonzero(np.diff(signs)) == 1
    finally:
        stack.close()
