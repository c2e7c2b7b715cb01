"""The command line and the benchmark scripts run and say something sensible."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from hydroarm import load_robot
from hydroarm.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_plot_writes_pngs(tmp_path):
    assert main(["plot", "--out", str(tmp_path), "--samples", "20000"]) == 0
    for name in ("hrm7_wrist_yaw_limits.png", "hrm7_workspace.png", "hydm6_workspace.png"):
        data = (tmp_path / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_ik_command_round_trips(capsys):
    arm = load_robot("hydm6")
    assert main(["ik", "--robot", "hydm6", "--joints", *map(str, arm.home)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["reachable"]
    assert np.allclose(out["solutions"][0]["joints"], arm.home, atol=1e-9)


def test_ik_command_refuses_bad_quaternion(capsys):
    assert main(["ik", "--position", "1", "0", "1", "--quaternion", "0", "0", "0", "0"]) == 2
    assert "unit length" in capsys.readouterr().err


def test_ik_benchmark_quick_runs():
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "ik.py"), "--quick",
                          "--json"], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout.strip().splitlines()[-1])
    assert report["problems"] == []
