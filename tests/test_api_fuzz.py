"""Schema fuzzing of the REST API: schemathesis runs against the live OpenAPI spec, with
positive and negative generated inputs, and fails on any 5xx."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import Stack


@pytest.fixture(scope="module")
def fuzz_stack():
    s = Stack("hrm7", rate_hz=100.0)
    yield s
    s.close()


def test_no_server_errors(fuzz_stack, tmp_path):
    exe = shutil.which("schemathesis") or str(Path(sys.executable).with_name("schemathesis"))
    res = subprocess.run(
        [exe, "run", f"{fuzz_stack.url}/openapi.json", "--checks", "not_a_server_error",
         "--header", f"Authorization: Bearer {fuzz_stack.token}",
         "--header", f"X-Hydroarm-Lease: {fuzz_stack.lease}",
         "--max-examples", "60", "--mode", "all", "--generation-deterministic",
         "--phases", "examples,coverage,fuzzing", "--workers", "1"],
        capture_output=True, text=True, timeout=600, cwd=tmp_path)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-4000:]
    m = re.search(r"(\d+) generated, (\d+) passed", out)
    assert m and m.group(1) == m.group(2) and int(m.group(1)) >= 300, out[-2000:]
    # whatever the fuzzer sent, the stream stayed valid
    sp = fuzz_stack.state()["setpoint"]
    assert sp is not None and fuzz_stack.arm.within_limits(np.array(sp["joints"]["position"]))
