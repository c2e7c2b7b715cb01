"""The benchmarks' own processes: bare publisher, subscriber, REST load, console client.

Each runs as ``python benchmarks/_roles.py <role> '<json args>'`` (see ``spawn``), prints
``ready`` on stdout once it is doing its job, runs until SIGINT or SIGTERM, then writes what it
saw to ``args["out"]`` (JSON) and exits. Times are ``time.perf_counter_ns()``: CLOCK_MONOTONIC,
the same clock in every process of the machine, so the parent can cut windows out of them.

Roles:

* ``publisher``: a bare Python Zenoh publisher of hydroarm's two setpoint payloads per tick
  (copied from the serve it runs beside, made into templates; the same QoS and tick schedule
  as ``hydroarm.stream.node``; no motion computed).
  ``sched: "stream"`` gives it the stream process's treatment (``hydroarm.stream.process``
  ``pin_and_tighten`` and ``raise_priority``: the last CPU, SCHED_FIFO 50 if permitted, 1 ns
  timer slack; plus the node's switch interval and ``gc.freeze``); ``"default"``
  gives it none of it.
* ``subscriber``: the controller's stand-in; with ``fifo`` the same treatment on the *first*
  CPU (away from the publisher's: a real controller is another machine); records the arrival,
  ``seq``, ``stamp_ns`` and ``mode`` of every message.
* ``load``: one keep-alive HTTP client posting a cycle of bodies, back to back or one every
  ``period_s``; records each completion and its status.
* ``console``: a console client: the 3D view's websocket through the console page's proxy
  (token, Origin, viser's subprotocol), one camera message as a browser sends on connect,
  then it reads every scene message until stopped (it does not render).
"""

from __future__ import annotations

import gc
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

_STOP = False
#: As ``hydroarm.stream.node``: a stall longer than this skips ticks instead of bursting.
MAX_CATCH_UP_S = 0.05


def _on_signal(*_: object) -> None:
    global _STOP
    _STOP = True


def _ready() -> None:
    print("ready", flush=True)


def _write(out: str, data: dict) -> None:
    Path(out).write_text(json.dumps(data))


def last_cpu() -> int | None:
    """The CPU hydroarm gives its stream by default: the last one, with two or more."""
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[-1] if len(cpus) >= 2 else None


def first_cpu() -> int | None:
    """The other end: the first CPU, with two or more (the subscriber's, off the stream's)."""
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[0] if len(cpus) >= 2 else None


def stream_treatment(cpu: int | None):
    """hydroarm's own scheduling code for the stream process, applied to this one in its two
    steps as the stream does: the CPU and timer slack now (before the imports), and the
    returned ``raise_priority()`` just before Zenoh opens; it says what took."""
    # stdlib only: numpy is not loaded yet
    from hydroarm.stream.process import pin_and_tighten, raise_priority
    from hydroarm.stream.protocol import StreamSettings

    settings = StreamSettings(robot="-", zenoh_config_json="{}", cpu=cpu, scheduling="auto")
    pinned = pin_and_tighten(settings)
    return lambda: ", ".join(pinned + raise_priority(settings))


def _sleep_until(t: float) -> None:
    remaining = t - time.perf_counter()
    while remaining > 0:
        time.sleep(remaining)
        remaining = t - time.perf_counter()


def _zenoh_config(connect: list[str], listen: list[str]):
    from hydroarm import bus

    return bus.session_config(listen=listen, connect=connect)


# -- publisher ---------------------------------------------------------------------------------
def publisher(a: dict) -> None:
    treated = a["sched"] == "stream"
    prioritize = stream_treatment(last_cpu()) if treated else (lambda: "default scheduling")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import re
    import threading

    import zenoh

    from hydroarm import bus

    scheduling = prioritize()
    session = zenoh.open(_zenoh_config(a["connect"], ["tcp/127.0.0.1:0"]))
    # hydroarm's own two messages, as its stream sends them now, made into templates: the same
    # bytes each tick with seq and stamp_ns put in (what the stream does at its deadline).
    got: dict[str, bytes] = {}
    have = threading.Event()

    def take(name: str):
        def cb(sample) -> None:
            got.setdefault(name, sample.payload.to_bytes())
            if len(got) == 2:
                have.set()
        return cb

    subs = [session.declare_subscriber(f"{a['copy_from']}/setpoint/{name}", take(name))
            for name in ("joints", "actuators")]
    if not have.wait(30.0):
        raise RuntimeError(f"no hydroarm setpoint on {a['copy_from']} to copy")
    for sub in subs:
        sub.undeclare()
    texts = []
    for name in ("joints", "actuators"):
        t = got[name].decode().replace("%", "%%")
        t = re.sub(r'"seq":\d+', '"seq":%d', t, count=1)
        texts.append(re.sub(r'"stamp_ns":\d+', '"stamp_ns":%d', t, count=1))
    prefix = a["prefix"]
    pubs = (bus.publisher(session, f"{prefix}/setpoint/joints"),
            bus.publisher(session, f"{prefix}/setpoint/actuators"))
    if treated:  # what StreamNode.run does besides the scheduling
        sys.setswitchinterval(0.0005)
        gc.collect()
        gc.freeze()
    dt = 1.0 / float(a["rate_hz"])
    stats = {"ticks": 0, "late_ticks": 0, "skipped_ticks": 0, "max_late_s": 0.0,
             "scheduling": scheduling, "pid": os.getpid()}
    _ready()
    t0 = time.perf_counter() + dt
    tick = 0
    try:
        while not _STOP:
            deadline = t0 + tick * dt
            _sleep_until(deadline)
            stamp = time.time_ns()
            seq = tick + 1
            pubs[0].put(texts[0] % (seq, stamp))
            pubs[1].put(texts[1] % (seq, stamp))
            late = time.perf_counter() - deadline
            stats["ticks"] += 1
            stats["late_ticks"] += late > 0.5 * dt
            stats["max_late_s"] = max(stats["max_late_s"], late)
            tick += 1
            behind = int((time.perf_counter() - t0) / dt) - tick
            if behind * dt > MAX_CATCH_UP_S:
                tick += behind
                stats["skipped_ticks"] += behind
    finally:
        session.close()
        _write(a["out"], stats)


# -- subscriber --------------------------------------------------------------------------------
def subscriber(a: dict) -> None:
    prioritize = stream_treatment(first_cpu()) if a["fifo"] else (lambda: "default scheduling")
    import re

    import zenoh

    scheduling = prioritize()
    session = zenoh.open(_zenoh_config(a["connect"], []))
    rows: dict[str, list] = {name: [] for name in a["keys"]}
    clock = time.perf_counter_ns
    subs = []
    for name, key in a["keys"].items():
        sink = rows[name].append

        def cb(sample, sink=sink) -> None:  # as little as possible before the next arrival
            sink((clock(), sample.payload.to_bytes()[:160]))

        subs.append(session.declare_subscriber(key, cb))
    while not _STOP and not all(rows.values()):
        time.sleep(0.005)
    peers = len(list(session.info.peers_zid()))
    _ready()
    while not _STOP:
        time.sleep(0.05)
    for s in subs:
        s.undeclare()
    session.close()
    seq_re, stamp_re = re.compile(rb'"seq":(\d+)'), re.compile(rb'"stamp_ns":(\d+)')
    mode_re = re.compile(rb'"mode":"(\w+)"')
    out: dict = {"scheduling": scheduling, "pid": os.getpid(), "peers": peers, "keys": {}}
    for name, got in rows.items():
        t, seq, stamp, modes, unparsed = [], [], [], {}, 0
        for arrival, head in got:
            ms, mt, mm = seq_re.search(head), stamp_re.search(head), mode_re.search(head)
            if ms is None or mt is None:
                unparsed += 1
                continue
            t.append(arrival)
            seq.append(int(ms.group(1)))
            stamp.append(int(mt.group(1)))
            if mm is not None:
                m = mm.group(1).decode()
                modes[m] = modes.get(m, 0) + 1
        out["keys"][name] = {"arrival_ns": t, "seq": seq, "stamp_ns": stamp, "modes": modes,
                             "unparsed": unparsed}
    _write(a["out"], out)


# -- REST load ---------------------------------------------------------------------------------
def load(a: dict) -> None:
    import httpx

    headers = {"Authorization": f"Bearer {a['token']}", "content-type": "application/json"}
    if a.get("lease"):
        headers["X-Hydroarm-Lease"] = a["lease"]
    bodies = [json.dumps(b).encode() for b in a["bodies"]]
    period = float(a.get("period_s") or 0.0)
    done, status = [], {}
    with httpx.Client(base_url=a["url"], headers=headers, timeout=30.0,
                      trust_env=False) as client:
        client.get("/healthz")
        _ready()
        k = 0
        t_next = time.perf_counter()
        while not _STOP:
            try:
                r = client.post(a["path"], content=bodies[k % len(bodies)])
                code = str(r.status_code)
            except httpx.HTTPError as exc:
                code = type(exc).__name__
            done.append(time.perf_counter_ns())
            status[code] = status.get(code, 0) + 1
            k += 1
            if period:
                t_next += period
                now = time.perf_counter()
                if t_next < now - period:  # fell behind: start again from now, no burst
                    t_next = now
                _sleep_until(t_next)
    _write(a["out"], {"done_ns": done, "status": status, "pid": os.getpid()})


# -- console client ----------------------------------------------------------------------------
#: What a browser's viser client sends first (the server counts a client from its first camera).
CAMERA = {"type": "ViewerCameraMessage", "wxyz": [0.354, 0.146, 0.354, 0.854],
          "position": [3.0, -3.0, 2.0], "fov": 0.87, "near": 0.01, "far": 1000.0,
          "image_height": 760, "image_width": 1100, "look_at": [0.0, 0.0, 0.5],
          "up_direction": [0.0, 0.0, 1.0]}


def console(a: dict) -> None:
    import msgspec  # viser's own wire format (a dependency of viser)
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    port = a["port"]
    url = f"ws://127.0.0.1:{port}/viser/tab/{a['tab']}"
    frames, nbytes, first = 0, 0, None
    with connect(url, origin=f"http://127.0.0.1:{port}", subprotocols=[a["subprotocol"]],
                 additional_headers={"Authorization": f"Bearer {a['token']}"},
                 max_size=None, open_timeout=30) as ws:
        ws.send(msgspec.msgpack.encode(CAMERA))
        while not _STOP:
            try:
                data = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except ConnectionClosed:
                break
            now = time.perf_counter_ns()
            if first is None:
                first = now
                _ready()
            frames += 1
            nbytes += len(data)
    _write(a["out"], {"frames": frames, "bytes": nbytes, "first_ns": first, "pid": os.getpid(),
                      "end_ns": time.perf_counter_ns()})


ROLES = {"publisher": publisher, "subscriber": subscriber, "load": load, "console": console}


# -- the parent's side -------------------------------------------------------------------------
class Child:
    """One role process: started, waited for (``ready``), stopped, its output read."""

    def __init__(self, role: str, out: Path, log: Path, **args):
        self.role = role
        self.out = out
        self.log = log
        args["out"] = str(out)
        with open(log, "wb") as err:  # the child keeps its own copy of the descriptor
            self.proc = subprocess.Popen(
                [sys.executable, str(Path(__file__)), role, json.dumps(args)],
                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=err,
                process_group=0, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready(self, timeout: float = 30.0) -> None:
        import selectors

        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if sel.select(timeout=0.1):
                line = self.proc.stdout.readline()
                if line.strip() == b"ready":
                    return
                if not line and self.proc.poll() is not None:
                    break
        raise RuntimeError(f"{self.role} process not ready within {timeout:g} s "
                           f"(exit {self.proc.poll()}): {self.log_tail()}")

    def stop(self, timeout: float = 30.0) -> dict | None:
        """SIGINT, wait, read the output (None if there is none)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        try:
            return json.loads(self.out.read_text())
        except (OSError, ValueError):
            return None

    def log_tail(self, n: int = 8) -> str:
        try:
            return " | ".join(self.log.read_text(errors="replace").splitlines()[-n:])
        except OSError:
            return ""


def _watch_parent() -> None:
    """Stop when the benchmark that started us is gone (it died without stopping us)."""
    parent = os.getppid()
    while not _STOP:
        time.sleep(0.5)
        if os.getppid() != parent:
            _on_signal()


def main() -> None:
    import threading

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _on_signal)
    threading.Thread(target=_watch_parent, name="watch-parent", daemon=True).start()
    ROLES[sys.argv[1]](json.loads(sys.argv[2]))


if __name__ == "__main__":
    main()
