"""Shared helpers for the service benchmarks: ports, the machine, a ``hydroarm serve`` child.

Everything here stays on 127.0.0.1. The server is a real ``hydroarm serve`` subprocess (front,
stream process and the built-in simulated controller, the 3D console if asked), its output
captured to a file, stopped with SIGINT (then killed after a timeout) whatever happens. It
gets a token made for the run in ``HYDROARM_TOKEN``; ``Server.client()`` sends it as
``Authorization: Bearer``, and ``take_lease`` takes the control lease that moving needs.
"""

from __future__ import annotations

import os
import platform
import re
import secrets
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


def time_each(fn, n: int) -> np.ndarray:
    """Call fn() n times; the wall time of each call (s), perf_counter around it only."""
    out = np.empty(n)
    clock = time.perf_counter
    for i in range(n):
        t = clock()
        fn()
        out[i] = clock() - t
    return out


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


def http_client(base_url: str, timeout: float = 30.0, token: str | None = None
                ) -> httpx.Client:
    """An httpx client for the local server: keep-alive, no proxy from the environment, and
    the token as ``Authorization: Bearer`` if given."""
    headers = {"Authorization": f"Bearer {token}"} if token else None
    return httpx.Client(base_url=base_url, timeout=timeout, trust_env=False, headers=headers)


LEASE_HEADER = "X-Hydroarm-Lease"


def take_lease(client: httpx.Client, holder: str = "benchmark") -> str:
    """Take the control lease (``POST /api/control``, forced); returns it. Moving needs it in
    the ``X-Hydroarm-Lease`` header; any command renews it."""
    r = client.post("/api/control", json={"holder": holder, "force": True})
    if r.status_code != 200:
        raise RuntimeError(f"POST /api/control answered {r.status_code}: {r.text[:200]}")
    return str(r.json()["lease"])


# -- processes and their CPU ------------------------------------------------------------------
def proc_ticks(pid: int) -> int | None:
    """utime + stime of a process, all its threads (clock ticks); None if it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return int(fields[11]) + int(fields[12])


def children(pid: int) -> list[int]:
    """The direct children of a process (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, IndexError, ValueError):
                pass
    return sorted(out)


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (children, their children, ...)."""
    out, frontier = [], [pid]
    while frontier:
        kids = children(frontier.pop())
        out += kids
        frontier += kids
    return out


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace").strip()
    except OSError:
        return ""


class CpuMeters:
    """CPU use of named groups of processes over one window, as % of one core each.

    ``CpuMeters({"front": [pid], "load": [p1, p2]})``; ``percent()`` -> {name: %}. A process
    that ended inside the window counts what it had used at the start only (so stop the
    window first, then the processes).
    """

    def __init__(self, groups: dict[str, list[int]]):
        self.groups = {k: list(v) for k, v in groups.items() if v}
        self._t0 = time.perf_counter()
        self._ticks0 = {p: proc_ticks(p) or 0 for pids in self.groups.values() for p in pids}

    def percent(self) -> dict[str, float]:
        wall = time.perf_counter() - self._t0
        hz = os.sysconf("SC_CLK_TCK")
        out = {}
        for name, pids in self.groups.items():
            used = sum(max(0, (proc_ticks(p) or self._ticks0[p]) - self._ticks0[p])
                       for p in pids)
            out[name] = 100.0 * used / hz / wall
        return out


def _stat_fields(pid: int) -> list[str] | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None


def realtime_processes() -> dict[int, dict[str, Any]]:
    """User-space processes with a real-time policy (SCHED_FIFO/RR) right now, and their CPU.

    Kernel threads (children of kthreadd) are left out. Per process (its main thread's
    policy; hydroarm's stream sets it there first, so its threads inherit it).
    """
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        f = _stat_fields(int(d))
        # After ')': [0] state, [1] ppid, ... [36] processor, [37] rt_priority, [38] policy
        if f is None or len(f) < 39 or f[1] in ("0", "2") or d == "2":
            continue
        if int(f[38]) in (1, 2):  # SCHED_FIFO, SCHED_RR
            out[int(d)] = {"cpu": int(f[36]), "rtprio": int(f[37]),
                           "cmd": cmdline(int(d))[:120]}
    return out


class RealtimeWatch:
    """Samples, twice a second in a thread, the real-time processes that are not ours.

    On this shared machine other people's ``hydroarm serve`` (tests) pin their stream to the
    same last CPU at the same SCHED_FIFO priority as the one measured: this says when they did.
    """

    def __init__(self, period_s: float = 0.5):
        import threading

        self.period_s = period_s
        self.seen: dict[int, dict[str, Any]] = {}
        self.samples = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="rt-watch", daemon=True)

    def _run(self) -> None:
        me = os.getpid()
        while not self._stop.wait(self.period_s):
            ours = set(descendants(me)) | {me}
            for pid, info in realtime_processes().items():
                if pid not in ours:
                    self.seen.setdefault(pid, {**info, "samples": 0})["samples"] += 1
            self.samples += 1

    def __enter__(self) -> RealtimeWatch:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def summary(self) -> str:
        if not self.seen:
            return "none"
        parts = [f"pid {p} (cpu {i['cpu']}, prio {i['rtprio']}, in {i['samples']} of "
                 f"{self.samples} samples): {i['cmd'][:60]}" for p, i in self.seen.items()]
        return f"{len(self.seen)}: " + "; ".join(parts)


# -- the console: a real browser, or viser's websocket through the page's proxy ----------------
CHROMIUM = "/usr/bin/chromium"
#: Debian's chromium under Playwright: no sandbox (root in a container), nothing phoning home.
CHROMIUM_ARGS = ["--no-sandbox", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


def viser_subprotocol() -> str:
    """The websocket subprotocol viser's server wants from its client: ``viser-v<version>``."""
    return f"viser-v{metadata.version('viser')}"


def new_tab_id() -> str:
    """A console tab id, as the page makes one (the proxy's path: /viser/tab/<id>)."""
    return secrets.token_hex(8)


def console_clients(client: httpx.Client) -> int:
    """How many 3D-view clients the console counts (``GET /api/console``)."""
    return int(client.get("/api/console").json()["clients"])


def wait_for(cond, timeout: float, what: str, poll: float = 0.05) -> None:
    """Poll ``cond()`` until true; RuntimeError naming ``what`` after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(poll)
    raise RuntimeError(f"timed out after {timeout:g} s waiting for {what}")


_FINDING = re.compile(r"WARNING|ERROR|CRITICAL|Traceback|Exception|Error:")


class Server:
    """``hydroarm serve`` as a child process on free loopback ports, with a token.

    ``console=False`` adds ``--no-console``. ``extra`` are more CLI arguments
    (e.g. ``--stream-cpu 0``). The token: ``token``, a ``--token`` in ``extra``, else
    ``$HYDROARM_TOKEN``, else a random one; it reaches serve as ``HYDROARM_TOKEN``.
    """

    def __init__(self, rate_hz: float, robot: str = "hrm7", log_dir: Path | None = None,
                 extra: Sequence[str] = (), console: bool = False, name: str = "",
                 token: str | None = None):
        self.rate_hz = rate_hz
        self.robot = robot
        self.console = console
        given = list(extra)
        if "--token" in given[:-1]:  # a caller's own --token wins, as it does in serve
            token = given[given.index("--token") + 1]
        #: As serve takes it: --token, else $HYDROARM_TOKEN, else one made for this run.
        self.token = token or os.environ.get("HYDROARM_TOKEN") or secrets.token_urlsafe(24)
        self.http_port = free_port()
        self.zenoh_port = free_port()
        self.url = f"http://{LOCALHOST}:{self.http_port}"
        self.endpoint = f"tcp/{LOCALHOST}:{self.zenoh_port}"
        log_dir = log_dir or Path(tempfile.mkdtemp(prefix="hydroarm-bench-"))
        self.log_path = log_dir / f"serve-{robot}-{rate_hz:g}hz{'-' + name if name else ''}.log"
        self.args = [HYDROARM, "serve", "--robot", robot,
                     "--port", str(self.http_port), "--zenoh-listen", self.endpoint,
                     "--rate", f"{rate_hz:g}", *([] if console else ["--no-console"]), *extra]
        self.proc: subprocess.Popen | None = None
        self.returncode: int | None = None
        self.stop_s: float | None = None
        self.startup_s: float | None = None

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def start(self, timeout: float = 30.0, controller: bool = True) -> Server:
        """Spawn and wait until /healthz answers 200 (with the controller online, unless
        ``controller=False``: a serve with ``--no-sim`` and no controller)."""
        t0 = time.monotonic()
        with open(self.log_path, "wb") as log:
            # Own process group: a Ctrl-C at the terminal reaches only the benchmark, which
            # then stops the server once, with one SIGINT (a second one forces uvicorn out).
            self.proc = subprocess.Popen(self.args, stdin=subprocess.DEVNULL, stdout=log,
                                         stderr=subprocess.STDOUT, process_group=0,
                                         env={**os.environ, "PYTHONUNBUFFERED": "1",
                                              "HYDROARM_TOKEN": self.token})
        with http_client(self.url, timeout=1.0) as client:
            while time.monotonic() - t0 < timeout:
                if self.proc.poll() is not None:
                    raise RuntimeError(f"hydroarm serve exited with {self.proc.returncode}:\n"
                                       + self.log_tail())
                try:
                    r = client.get("/healthz")
                    if r.status_code == 200 and (r.json().get("controller_online") is True
                                                 or not controller):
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

    def client(self, timeout: float = 30.0) -> httpx.Client:
        """A keep-alive client of this server that carries its token."""
        return http_client(self.url, timeout, self.token)

    def processes(self) -> dict[str, int]:
        """{"front": pid, "stream": pid, "sim": pid}: the stream's pid as ``GET /api/state``
        reports it (``stream.pid``), the simulator the other child spawned by serve."""
        out = {"front": self.pid}
        with self.client(5.0) as c:
            stream = int(c.get("/api/state").json()["stream"]["pid"])
        out["stream"] = stream
        sims = [p for p in children(self.pid)
                if p != stream and "spawn_main" in cmdline(p)]
        if sims:
            out["sim"] = sims[0]
        return out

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
