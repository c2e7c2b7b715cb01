"""The README's picture of the safety envelope in the console: zones and clearance colours.

    python scripts/envelope_screenshot.py --out docs/img

Writes a scene file with four zones placed around hrm7's home configuration (a truck bed just
under the wrist, inside the margin: those links red; a pallet under the upper arm a few
centimetres further than the margin: amber; a lamp; an operator standing aside), starts ``hydroarm
serve --scene`` with it on free loopback ports, opens the console in headless Chromium, takes
control, sends a target into the truck (refused: the panel explains it) and saves the PNG.
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from playwright.sync_api import sync_playwright

from hydroarm import load_robot
from hydroarm.envelope import Envelope, Scene

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-background-networking", "--disable-component-update",
        "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tuned(env: Envelope, q: np.ndarray, make, lo: float, hi: float, clearance: float) -> dict:
    """The zone ``make(t)`` for the t in [lo, hi] at which the arm's clearance to it is
    ``clearance`` (bisection; the clearance grows with t)."""
    for _ in range(40):
        t = 0.5 * (lo + hi)
        zone = make(t)
        e = env.with_scene(Scene.from_dict({"zones": [zone]}))
        d = e.distances(q[None], influence=np.inf)[0][e.pair_is_environment]
        d = d[np.array([b.startswith("zone") for _, b in np.array(e.pair_names)[
            e.pair_is_environment]])]
        lo, hi = (lo, t) if d.min() > clearance else (t, hi)
    return make(0.5 * (lo + hi))


def scene_around_home() -> Scene:
    """hrm7 at home: a truck bed just under the wrist, 2.5 cm from it (inside the 5 cm
    margin: red), a pallet under the upper arm 11 cm from it (amber), a lamp above the tool,
    an operator standing behind the base."""
    arm = load_robot("hrm7")
    env = Envelope(arm)
    q = arm.home
    tool = arm.fk(q)[:3, 3]
    d = np.array([tool[0], tool[1], 0.0]) / np.hypot(tool[0], tool[1])
    side = np.array([d[1], -d[0], 0.0])  # where the console's camera looks from
    wrist = arm.frames(q)[5][:3, 3]

    def truck(top: float) -> dict:
        h = 0.6
        return {"name": "truck", "box": {"center": [float(wrist[0]), float(wrist[1]),
                                                    top - h / 2], "size": [0.8, 0.6, h]}}

    upper = 0.5 * (arm.frames(q)[2][:3, 3] + arm.frames(q)[3][:3, 3])  # shoulder to elbow

    def pallet(top: float) -> dict:
        h = 0.4
        return {"name": "pallet", "box": {"center": [float(upper[0]), float(upper[1]),
                                                     top - h / 2], "size": [0.35, 0.35, h]}}

    zones = [_tuned(env, q, lambda t: truck(wrist[2] - t), -0.3, 1.0, 0.025),
             _tuned(env, q, lambda t: pallet(upper[2] - t), 0.0, 1.0, 0.11),
             {"name": "lamp", "sphere": {"center": (tool + np.array([0.0, 0.0, 0.6])).tolist(),
                                         "radius": 0.15}},
             {"name": "operator", "cylinder": {"center": [*(-0.9 * d - 0.5 * side)[:2], 0.9],
                                               "radius": 0.3, "height": 1.8}}]
    return Scene.from_dict({"ground_z": 0.0, "zones": zones})


def into_the_truck(scene: Scene) -> np.ndarray:
    """A joint target near home whose motion the envelope refuses for the truck."""
    from hydroarm.envelope import sample_segment

    arm = load_robot("hrm7")
    env = Envelope(arm, scene)
    for j, step in ((1, 0.25), (1, -0.25), (3, 0.3), (3, -0.3), (4, 0.4), (4, -0.4)):
        q = arm.home.copy()
        q[j] += step
        hit = env.check_path(sample_segment(arm, arm.home, q, 0.01))
        if arm.within_limits(q) and hit is not None and hit.body_b == "zone 'truck'":
            return q
    raise RuntimeError("no target into the truck near home")


def shoot(out: Path) -> Path:
    http = free_port()
    token = secrets.token_urlsafe(16)
    exe = str(Path(sys.executable).with_name("hydroarm"))
    with tempfile.TemporaryDirectory() as tmp:
        scene_file = Path(tmp) / "site.toml"
        scene = scene_around_home()
        scene_file.write_text(scene.to_toml())
        proc = subprocess.Popen([exe, "serve", "--robot", "hrm7", "--port", str(http),
                                 "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
                                 "--scene", str(scene_file)],
                                env={**os.environ, "HYDROARM_TOKEN": token},
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        url = f"http://127.0.0.1:{http}"
        auth = {"Authorization": f"Bearer {token}"}
        try:
            for _ in range(1200):
                try:
                    if httpx.get(f"{url}/healthz", timeout=0.5).json()["controller_online"]:
                        break
                except (httpx.HTTPError, ValueError):
                    pass
                time.sleep(0.05)
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                page = browser.new_page(viewport={"width": 1500, "height": 950})
                # a target into the truck, from a script: refused, explained in the panel
                q = into_the_truck(scene)
                lease = httpx.post(f"{url}/api/control", json={"holder": "script"},
                                   headers=auth).json()["lease"]
                r = httpx.post(f"{url}/api/target", json={"joints": q.tolist()},
                               headers={**auth, "X-Hydroarm-Lease": lease})
                print(r.status_code, r.json().get("reason"))
                httpx.delete(f"{url}/api/control", headers={**auth, "X-Hydroarm-Lease": lease})
                page.goto(f"{url}/?token={token}")
                frame = page.frame_locator("#viewer")
                frame.get_by_role("button", name="Take control").click(timeout=60_000)
                frame.get_by_text("You are the operator").wait_for(timeout=10_000)
                time.sleep(6.0)  # first frames through SwiftShader are slow
                close = frame.locator(".mantine-Notification-closeButton")
                if close.count():
                    close.first.click()
                for folder in ("Elbow height z4 (m)", "Joints (deg)", "Actuators", "Charts"):
                    frame.get_by_text(folder, exact=True).first.click()
                frame.get_by_text("would reach").first.wait_for(timeout=10_000)
                time.sleep(3.0)
                path = out / "envelope_console_hrm7.png"
                page.screenshot(path=str(path))
                browser.close()
            return path
        finally:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs/img")
    args = ap.parse_args()
    if not os.path.exists(CHROMIUM):
        print("chromium not found: `make system-deps` installs Debian's", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(shoot(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
