"""Shared helpers for the service benchmarks: ports, the machine, a ``hydroarm serve`` child.

Everything here stays on 127.0.0.1. The server is a real ``hydroarm serve`` subprocess (REST,
stream and the built-in simulated controller), its stderr captured to a file, stopped with
SIGINT (then killed after a timeout) whatever happens.
"""

from __future__ import annotations

import os
import platform
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import httpx
import numpy as np

LOCALHOST = "127.0.0.1"
#: The hydroarm CLI next to this interpreter (the benchmarks run from the project's venv).
HYDROARM = str(Path(sys.executable).with_name("hydroarm"))
NOISE_NOTE = ("note: shared, noisy machine ({nproc} cores, benchmark and server on the same "
              "cores);\n      quote medians and percentiles, not means; rerun before "
              "believing a small difference.")


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind((LOCALHOST, 0))
        return int(s.getsockname()[1])


def restore_sigint() -> None:
    """Make SIGINT reach children even when this process was started with it ignored.

    A shell's background job starts with SIGINT ignored, and an ignored signal stays ignored
    across exec: ``hydroarm serve`` would then not stop on SIGINT. Call before any thread.
    """
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def machine(packages: tuple[str, ...] = ("hydroarm", "eclipse-zenoh", "fastapi", "uvicorn",
                                         "httpx", "psutil")) -> dict[str, Any]:
    """CPU model, usable cores and versions of what the benchmarks exercise."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")),
                       cpu)
    except OSError:
        pass
    info: dict[str, Any] = {"cpu": cpu, "nproc": len(os.sched_getaffinity(0)),
                            "python": platform.python_version(), "numpy": np.__version__,
                            "loadavg_start": loadavg()}
    for pkg in packages:
        try:
            info[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            info[pkg] = None
    return info


def loadavg() -> list[float]:
    """The 1, 5 and 15 minute load averages (other work on the machine skews every number)."""
    return [round(x, 2) for x in os.getloadavg()]


def print_machine(title: str, info: dict[str, Any]) -> None:
    """The report header: what ran where, and the noise caveat."""
    print(title)
    print(f"machine: {info['cpu']}, nproc {info['nproc']}, python {info['python']}, "
          f"numpy {info['numpy']}, zenoh {info['eclipse-zenoh']}, fastapi {info['fastapi']}, "
          f"uvicorn {info['uvicorn']}, httpx {info['httpx']}")
    print(NOISE_NOTE.format(nproc=info["nproc"]))
    print(f"load average at start (1/5/15 min): {info['loadavg_start']}")


def pct(values: Sequence[float] | np.ndarray, q: float) -> float | None:
    """The q-th percentile (0..100), or None for no values."""
    a = np.asarray(values, dtype=float)
    return float(np.percentile(a, q)) if a.size else None


def stats(values: Sequence[float] | np.ndarray) -> dict[str, float | int | None]:
    """n, p50, p90, p99 and max of some values (None where there are none)."""
    a = np.asarray(values, dtype=float)
    return {"n": int(a.size), "p50": pct(a, 50), "p90": pct(a, 90), "p99": pct(a, 99),
            "max": float(a.max()) if a.size else None}


def fmt(x: float | None, spec: str = ".3f") -> str:
    """A number for a table cell; '-' for a missing one."""
    return "-" if x is None else format(x, spec)


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds a process has used (psutil if installed, else /proc)."""
    try:
        import psutil
    except ImportError:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        # After the ')' of comm: fields[0] is state (field 3), so utime (14) is [11].
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    t = psutil.Process(pid).cpu_times()
    return float(t.user + t.system)


class CpuMeter:
    """CPU use of one process over a window, as a percentage of one core."""

    def __init__(self, pid: int):
        self.pid = pid
        self._cpu0 = cpu_seconds(pid)
        self._t0 = time.perf_counter()

    def percent(self) -> float:
        return 100.0 * (cpu_seconds(self.pid) - self._cpu0) / (time.perf_counter() - self._t0)


def http_client(base_url: str, timeout: float = 30.0) -> httpx.Client:
    """An httpx client for the local server: keep-alive, and no proxy from the environment."""
    return httpx.Client(base_url=base_url, timeout=timeout, trust_env=False)


_FINDING = re.compile(r"WARNING|ERROR|CRITICAL|Traceback|Exception|Error:")


class Server:
    """``hydroarm serve --no-console`` as a child process on free loopback ports."""

    def __init__(self, rate_hz: float, robot: str = "hrm7", log_dir: Path | None = None,
                 extra: Sequence[str] = ()):
        self.rate_hz = rate_hz
        self.robot = robot
        self.http_port = free_port()
        self.zenoh_port = free_port()
        self.url = f"http://{LOCALHOST}:{self.http_port}"
        self.endpoint = f"tcp/{LOCALHOST}:{self.zenoh_port}"
        log_dir = log_dir or Path(tempfile.mkdtemp(prefix="hydroarm-bench-"))
        self.log_path = log_dir / f"serve-{robot}-{rate_hz:g}hz.log"
        self.args = [HYDROARM, "serve", "--robot", robot, "--no-console",
                     "--port", str(self.http_port), "--zenoh-listen", self.endpoint,
                     "--rate", f"{rate_hz:g}", *extra]
        self.proc: subprocess.Popen | None = None
        self.returncode: int | None = None
        self.stop_s: float | None = None
        self.startup_s: float | None = None

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def start(self, timeout: float = 30.0) -> Server:
        """Spawn and wait until /healthz answers 200 with the controller online."""
        t0 = time.monotonic()
        with open(self.log_path, "wb") as log:
            # Own process group: a Ctrl-C at the terminal reaches only the benchmark, which
            # then stops the server once, with one SIGINT (a second one forces uvicorn out).
            self.proc = subprocess.Popen(self.args, stdin=subprocess.DEVNULL, stdout=log,
                                         stderr=subprocess.STDOUT, process_group=0,
                                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
        with http_client(self.url, timeout=1.0) as client:
            while time.monotonic() - t0 < timeout:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"hydroarm serve exited with {self.proc.returncode}:\n"
                                       + self.log_tail())
                try:
                    r = client.get("/healthz")
                    if r.status_code == 200 and r.json().get("controller_online") is True:
                        self.startup_s = time.monotonic() - t0
                        return self
                except (httpx.HTTPError, ValueError):
                    pass
                time.sleep(0.05)
        raise RuntimeError(f"hydroarm serve not online within {timeout} s:\n" + self.log_tail())

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT, wait up to ``timeout`` s, then SIGKILL. Returns the exit code."""
        if self.proc is None or self.returncode is not None:
            return self.returncode
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        self.stop_s = time.monotonic() - t0
        self.returncode = self.proc.returncode
        return self.returncode

    def __enter__(self) -> Server:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def log_tail(self, lines: int = 30) -> str:
        return "\n".join(self.log_text().splitlines()[-lines:])

    def log_findings(self) -> list[str]:
        """Lines of the server log that are warnings, errors or tracebacks."""
        return [ln for ln in self.log_text().splitlines() if _FINDING.search(ln)]


def describe_exit(rc: int | None) -> str:
    """An exit code in words: 0, a number, or the signal that ended the process."""
    if rc is None:
        return "still running"
    if rc < 0:
        try:
            return f"{rc} (killed by {signal.Signals(-rc).name})"
        except ValueError:
            return f"{rc} (killed by signal {-rc})"
    return str(rc)
