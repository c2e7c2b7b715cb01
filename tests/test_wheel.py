"""What `pip install` gives: the wheel built from this checkout, installed in a fresh virtual
environment outside it, serves the console page and the packaged meshes.

Slow (a virtualenv and its dependencies: about a minute with pip's cache): it is what a user
who installs hydroarm gets, and what the Docker image installs.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
import venv
from pathlib import Path

import httpx
import pytest

from conftest import TOKEN, free_port

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w",
                    str(tmp / "dist"), str(ROOT)], check=True, timeout=600)
    wheel = next((tmp / "dist").glob("hydroarm-*.whl"))
    env_dir = tmp / "venv"
    venv.create(env_dir, with_pip=True)
    py = env_dir / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", str(wheel)], check=True,
                   timeout=1200)
    return env_dir / "bin"


def test_the_installed_wheel_reports_its_version(installed):
    out = subprocess.run([str(installed / "hydroarm"), "--version"], capture_output=True,
                         text=True, check=True, cwd="/", timeout=60).stdout
    assert re.fullmatch(r"hydroarm \d+\.\d+\.\d+\n", out), out


def test_the_installed_wheel_serves_the_console_and_its_meshes(installed, tmp_path):
    http = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("HYDROARM_")}
    proc = subprocess.Popen(
        [str(installed / "hydroarm"), "serve", "--port", str(http), "--zenoh-listen",
         f"tcp/127.0.0.1:{free_port()}"], cwd=tmp_path, stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, env={**env, "HYDROARM_TOKEN": TOKEN,
                                                   "PYTHONUNBUFFERED": "1"})
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            if "console: http://" in line or proc.poll() is not None:
                break
        log = "".join(lines)
        assert "console: http://" in log, log
        with httpx.Client(trust_env=False) as c:
            page = c.get(f"http://127.0.0.1:{http}/?token={TOKEN}", follow_redirects=True)
            assert page.status_code == 200 and 'id="viewer"' in page.text, page.text[:500]
            assert c.get(f"http://127.0.0.1:{http}/web/console.js").status_code == 200
        # the meshes came with the package, not from a checkout (there is none in cwd)
        assert "meshes for hrm7 from" in log and "site-packages" in log, log
    finally:
        proc.send_signal(2)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
