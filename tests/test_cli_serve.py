"""`hydroarm serve` and `hydroarm sim` as a user runs them: separate processes, real ports."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from conftest import TOKEN, Recorder, free_port

EXE = str(Path(sys.executable).with_name("hydroarm"))
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def spawn(*args: str, token: str | None = TOKEN) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "HYDROARM_TOKEN"}
    if token is not None:
        env["HYDROARM_TOKEN"] = token
    return subprocess.Popen([EXE, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env={**env, "PYTHONUNBUFFERED": "1"})


def take_lease(url: str) -> dict:
    r = httpx.post(f"{url}/api/control", headers=AUTH, json={"holder": "cli test"})
    assert r.status_code == 200, r.text
    return {**AUTH, "X-Hydroarm-Lease": r.json()["lease"]}


def wait_online(url: str, timeout: float) -> float:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        try:
            if httpx.get(f"{url}/healthz", timeout=0.5).json()["controller_online"]:
                return time.monotonic() - t0
        except (httpx.HTTPError, ValueError):
            pass
        time.sleep(0.02)
    raise AssertionError("service did not come up")


def stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        raise AssertionError("did not stop on SIGINT:\n" + out) from None
    assert proc.returncode == 0, out
    return out


@pytest.mark.parametrize("console", [False, True])
def test_serve_starts_fast_and_stops_with_a_hold(console):
    http, zport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    args = ["serve", "--port", str(http), "--zenoh-listen", endpoint, "--rate", "100"]
    if not console:
        args.append("--no-console")
    t0 = time.monotonic()
    proc = spawn(*args)
    rec = None
    try:
        wait_online(f"http://127.0.0.1:{http}", 30)
        startup = time.monotonic() - t0
        rec = Recorder("hrm7", endpoint)
        time.sleep(0.5)
        url = f"http://127.0.0.1:{http}"
        q = np.array(httpx.get(f"{url}/api/robot", headers=AUTH).json()["home"])
        q[0] += 0.2
        r = httpx.post(f"{url}/api/target", json={"joints": q.tolist()},
                       headers=take_lease(url))
        assert r.status_code == 200
        time.sleep(0.3)  # stop while moving
        out = stop(proc)
        time.sleep(0.3)
    finally:
        if proc.poll() is None:
            proc.kill()
        if rec is not None:
            rec.close()
    print(f"serve (console={console}) online after {startup:.2f} s")  # shown with -s
    assert f"console: http://127.0.0.1:{http}/?token={TOKEN}" in out and endpoint in out
    last = rec.joints[-1]
    assert last["mode"] == "hold" and max(map(abs, last["velocity"])) < 1e-9
    assert any(k.startswith("hydroarm/hrm7/alive/dashboard/") and kind == "SampleKind.DELETE"
               for k, kind in rec.alive)
    assert "stream stopped with a hold" in out


def test_serve_no_sim_with_a_separate_sim_process():
    http, zport = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    serve = spawn("serve", "--robot", "hydm6", "--no-sim", "--no-console", "--port", str(http),
                  "--zenoh-listen", endpoint)
    sim = None
    try:
        time.sleep(1.0)
        url = f"http://127.0.0.1:{http}"
        deadline = time.monotonic() + 20
        while True:
            try:
                h = httpx.get(f"{url}/healthz", timeout=5).json()
                break
            except httpx.HTTPError:
                assert time.monotonic() < deadline, "serve did not come up"
                time.sleep(0.1)
        assert h["controller_online"] is False
        headers = take_lease(url)
        r = httpx.post(f"{url}/api/target", json={"joints": [0] * 6}, headers=headers)
        assert r.status_code == 409 and r.json()["code"] == "controller_offline"
        sim = spawn("sim", "--robot", "hydm6", "--zenoh-connect", endpoint)
        wait_online(f"http://127.0.0.1:{http}", 10)
        home = httpx.get(f"{url}/api/robot", headers=AUTH).json()["home"]
        q = list(home)
        q[0] += 0.1
        r = httpx.post(f"{url}/api/target", json={"joints": q}, headers=headers)
        assert r.status_code == 200, r.text
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            fb = httpx.get(f"{url}/api/state", headers=AUTH).json()["feedback"]
            if abs(fb["joints"]["position"][0] - q[0]) < 1e-3:
                break
            time.sleep(0.05)
        else:
            raise AssertionError("the separate sim did not follow")
        stop(sim)
        sim = None
        deadline = time.monotonic() + 5
        while httpx.get(f"http://127.0.0.1:{http}/healthz").json()["controller_online"]:
            assert time.monotonic() < deadline, "controller loss not noticed"
            time.sleep(0.05)
    finally:
        for p in (sim, serve):
            if p is not None and p.poll() is None:
                stop(p)


def test_serve_refuses_a_busy_zenoh_port():
    zport = free_port()
    first = spawn("serve", "--no-console", "--port", str(free_port()), "--zenoh-listen",
                  f"tcp/127.0.0.1:{zport}")
    try:
        time.sleep(1.5)
        second = subprocess.run([EXE, "serve", "--no-console", "--port", str(free_port()),
                                 "--zenoh-listen", f"tcp/127.0.0.1:{zport}"],
                                capture_output=True, text=True, timeout=20)
        assert second.returncode == 1
        assert "Zenoh" in second.stdout + second.stderr
    finally:
        stop(first)


def test_the_printed_url_opens_the_console_as_it_is():
    """No --token, no HYDROARM_TOKEN: a random token, printed in the console URL; that URL
    opens the page (the cookie), and without it the API answers 401."""
    http = free_port()
    proc = spawn("serve", "--port", str(http), "--zenoh-listen",
                 f"tcp/127.0.0.1:{free_port()}", token=None)
    lines: list[str] = []
    try:
        url = None
        deadline = time.monotonic() + 30
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if "console: http://" in line:
                url = line.split("console: ", 1)[1].split()[0]
        assert url is not None, "".join(lines)
        token = url.split("?token=", 1)[1]
        assert len(token) >= 24 and token != TOKEN
        with httpx.Client(trust_env=False) as c:
            assert c.get(f"http://127.0.0.1:{http}/api/state").status_code == 401
            page = c.get(url, follow_redirects=True)
            assert page.status_code == 200 and 'id="viewer"' in page.text
            assert c.get(f"http://127.0.0.1:{http}/api/state").status_code == 200
    finally:
        stop(proc)
