"""Screenshots of the operator console for the README: both arms, in headless Chromium.

    python scripts/screenshots.py --out docs/img

Starts `hydroarm serve` for each arm on free loopback ports, opens the console page, takes
control, moves the arm a little so the commanded arm and the measured ghost differ, and saves
one PNG per arm. ``--rate``: instead, flies the tool with the keyboard (Shift held, R then W:
rate control) and saves ``console_rate_<robot>.png`` mid-flight, the rate panel showing the
commanded and the actual tool speed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
from playwright.sync_api import sync_playwright

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update",
        "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def fly(page, frame) -> None:
    """Rate control from the keyboard: take control in the 3D view, then Shift + R (up) and W
    (forward) held, through the page (its 50 Hz loop sends command/twist)."""
    frame.get_by_role("button", name="Take control").click()
    frame.get_by_text("You are the operator").wait_for(timeout=10_000)
    frame.get_by_text("Rate control (stick)").scroll_into_view_if_needed()
    page.locator("#bar").click()
    page.keyboard.down("Shift")
    page.keyboard.down("KeyR")
    time.sleep(1.5)
    page.keyboard.down("KeyW")
    time.sleep(2.0)


def shoot(robot: str, out: Path, rate: bool = False) -> Path:
    http = free_port()
    exe = str(Path(sys.executable).with_name("hydroarm"))
    token = "screenshots-" + os.urandom(8).hex()
    proc = subprocess.Popen([exe, "serve", "--robot", robot, "--port", str(http),
                             "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--token", token]
                            # software WebGL holds the page's thread for up to ~1 s at a time
                            # here: the page's 50 Hz stick would stutter against 100 ms
                            + (["--rate-timeout", "1.5"] if rate else []),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{http}"
    api = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"},
                       trust_env=False)
    try:
        for _ in range(200):
            try:
                if httpx.get(f"{url}/healthz", timeout=0.5).json()["controller_online"]:
                    break
            except (httpx.HTTPError, ValueError):
                pass
            time.sleep(0.05)
        home = api.get("/api/robot").json()["home"]
        lease = {"X-Hydroarm-Lease": api.post("/api/control", json={
            "holder": "screenshot script"}).json()["lease"]}
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 900})
            page.goto(f"{url}/?token={token}")
            frame = page.frame_locator("#viewer")
            frame.get_by_role("button", name="Take control").wait_for(timeout=30_000)
            # a move in progress: the solid commanded arm leads the translucent measured ghost
            time.sleep(6.0)  # first frames through SwiftShader are slow
            close = frame.locator(".mantine-Notification-closeButton")
            if close.count():
                close.first.click()
            if rate:
                fly(page, frame)
                path = out / f"console_rate_{robot}.png"
                page.screenshot(path=str(path))
                page.keyboard.up("Shift")
                browser.close()
                return path
            q = list(home)
            q[0] += 0.35
            q[1] += 0.15
            for target in (q, home):
                r = api.post("/api/target", json={"joints": target}, headers=lease)
                r.raise_for_status()
                time.sleep(3.0)
            q[0] -= 0.7
            api.post("/api/target", json={"joints": q}, headers=lease).raise_for_status()
            time.sleep(0.6)
            path = out / f"console_{robot}.png"
            page.screenshot(path=str(path))
            browser.close()
        return path
    finally:
        api.close()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img")
    ap.add_argument("--robots", nargs="+", default=["hrm7", "hydm6"])
    ap.add_argument("--rate", action="store_true", help="the rate-control shot instead")
    args = ap.parse_args()
    if not os.path.exists(CHROMIUM):
        print("chromium not found: `make system-deps` installs Debian's", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for robot in args.robots:
        print(shoot(robot, out, rate=args.rate))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
