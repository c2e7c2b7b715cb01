"""Setpoint stream under load: hydroarm's stream process against a bare Python publisher.

The question (issue 7, part A): at 1 kHz, with four clients loading ``/api/ik`` and
``/api/target`` and a console client connected, is the p99 inter-arrival jitter below 0.5 ms
and within 1.5x of a bare Python publisher measured under the same load in the same run, with
no skipped tick over 60 s; and at 100 Hz under that load, is no tick more than half a period
late? And what does the idle dashboard cost?

Per rate (default 100 and 1000 Hz) three measurements, one after the other in one run:

1. **hydroarm**: ``hydroarm serve --rate R`` (console on, built-in simulator; its stream
   process takes the last CPU and SCHED_FIFO 50 if permitted, as it does by default), a
   console client on the 3D view, the four load clients, and the subscriber on
   ``hydroarm/hrm7/setpoint/{joints,actuators}``. Before the load starts, the same serve is
   measured at rest without load (``--rest-seconds``, default 20 s): what the load changes.
2. **bare publisher, stream's treatment**: a second ``hydroarm serve`` under the same console
   client and load, but ``--rate 100 --stream-cpu 0 --stream-scheduling none``: its own stream
   (it must run: it answers /api/target) slowed and moved off the last CPU without real-time
   priority, so that the bare publisher has that CPU as hydroarm's stream had it. The
   publisher (``_roles.publisher``: hydroarm's two payloads copied from that serve, its QoS,
   its tick schedule, no motion computed) runs with the stream's scheduling code
   (``hydroarm.stream.process`` ``pin_and_tighten`` and ``raise_priority``: the last CPU,
   SCHED_FIFO 50, 1 ns timer slack, plain sleeps) on ``hydroarm-bench/baseline/...``.
3. **bare publisher, default scheduling**: the same, right after, on the same serve and load.

The publishers are not run concurrently: two SCHED_FIFO publishers on one CPU delay each
other by whole ticks (hydroarm's tick computes ~0.4 ms), which would measure the sharing, not
either publisher.

Measured at the subscriber, a separate process standing in for the controller (SCHED_FIFO 50
and 1 ns timer slack if permitted, pinned to the first CPU: a real controller is another
machine, and an unpinned real-time subscriber would hold the publisher's CPU with equal
priority; arrivals by ``time.perf_counter_ns``): the
delivered rate; the inter-arrival jitter ``|inter-arrival - 1/rate|`` p50/p99/max; the same for
the publisher's own ``stamp_ns`` (its scheduling, before transport); late ticks (an arrival
more than half a period after its tick's time: ``arrival - seq/rate``, against the best of the
window); skipped ticks (gaps in ``seq``, which counts scheduled ticks). And per process CPU.

The load: four client processes on loopback, each one keep-alive httpx connection: two post
``/api/ik`` (one pose) back to back; two post ``/api/target`` with the lease, alternating
between two nearby joint targets, one every 20 ms each (so the arm keeps moving).

The idle dashboard: ``serve`` at 100 Hz with the simulator and the console client connected,
nothing commanded, per process (front, stream, sim), before the 100 Hz load starts.

Run from the repository root::

    python benchmarks/stream.py               # 100 Hz and 1 kHz, 60 s per measurement (~9 min)
    python benchmarks/stream.py --quick       # 5 s per measurement (~2 min)
    python benchmarks/stream.py --rates 1000 --seconds 20
    python benchmarks/stream.py --browser     # the console client is headless Chromium
    python benchmarks/stream.py --json        # also one JSON object as the last line

Exit status 0 when every measurement ran (targets met or not), 1 if one could not run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from _common import (
    CHROMIUM,
    CHROMIUM_ARGS,
    CpuMeters,
    RealtimeWatch,
    Server,
    cmdline,
    console_clients,
    descendants,
    fmt,
    loadavg,
    machine,
    new_tab_id,
    print_machine,
    restore_sigint,
    stats,
    take_lease,
    viser_subprotocol,
    wait_for,
)
from _roles import Child
from hydroarm import bus, load_robot
from hydroarm.kinematics.rotations import matrix_to_quat

ROBOT = "hrm7"
TARGET_RATE_HZ = 1000.0
TARGET_JITTER_P99_MS = 0.5
TARGET_RATIO = 1.5
TARGET_SECONDS = 60.0
LATE_RATE_HZ = 100.0
BASELINE_PREFIX = "hydroarm-bench/baseline"
TARGET_PERIOD_S = 0.02  # each /api/target client: one target every 20 ms
TARGET_STEP_RAD = 0.03  # the second target: home + this on every joint (clipped to limits)
WARMUP_S = 2.0
#: The serve that hosts the bare publisher's runs: its own stream slow and off the last CPU.
BASELINE_SERVE = ("--stream-cpu", "0", "--stream-scheduling", "none")
BASELINE_SERVE_RATE = 100.0


# -- the rig: serve, console client, load ----------------------------------------------------
class Rig:
    """One ``hydroarm serve`` with a console client and (when started) the four load clients."""

    def __init__(self, rate: float, work: Path, name: str, browser: Any = None,
                 extra: Sequence[str] = ()):
        self.work = work
        self.name = name
        self.server = Server(rate, ROBOT, work, extra=extra, console=True, name=name)
        self.browser = browser
        self.console: Child | None = None
        self.page = None
        self.load: list[Child] = []
        self.others: list[Child] = []
        self.lease: str | None = None
        self.result: dict[str, Any] = {}

    def child(self, role: str, tag: str, **args: Any) -> Child:
        """A role process that ``stop()`` ends if the caller did not."""
        ch = Child(role, self.work / f"{tag}.json", self.work / f"{tag}.log", **args)
        self.others.append(ch)
        return ch

    def stop_load(self) -> None:
        """Ask the load clients to stop (they write what they did); ``stop()`` collects it."""
        for ch in self.load:
            if ch.proc.poll() is None:
                ch.proc.send_signal(signal.SIGINT)

    def start(self) -> Rig:
        self.server.start(timeout=60)
        self.procs = self.server.processes()
        self._attach_console()
        return self

    def _attach_console(self) -> None:
        s = self.server
        with s.client() as c:
            if self.browser is None:
                self.console = Child("console", self.work / f"{self.name}-console.json",
                                     self.work / f"{self.name}-console.log", port=s.http_port,
                                     tab=new_tab_id(), token=s.token,
                                     subprotocol=viser_subprotocol())
                self.console.wait_ready(60)
            else:
                self.page = self.browser.new_context(viewport={"width": 1100, "height": 760}
                                                     ).new_page()
                self.page.goto(f"{s.url}/?token={s.token}")
            wait_for(lambda: console_clients(c) >= 1, 60, "the console client to connect")

    def console_pids(self) -> list[int]:
        """The console client's processes: the websocket client, or (``--browser``) this
        process's descendants that are neither the server's nor role processes (Chromium and
        Playwright's driver)."""
        if self.console is not None:
            return [self.console.pid]
        server = {self.server.pid, *descendants(self.server.pid)}
        return [p for p in descendants(os.getpid())
                if p not in server and "_roles.py" not in cmdline(p)]

    def start_load(self) -> None:
        arm = load_robot(ROBOT)
        s = self.server
        with s.client() as c:
            self.lease = take_lease(c, "stream benchmark load")
        home = np.asarray(arm.home, dtype=float)
        lo, hi = arm.joint_limits.T
        other = np.clip(home + TARGET_STEP_RAD, lo, hi)
        T = arm.fk(home)
        pose = {"pose": {"position": T[:3, 3].tolist(),
                         "quaternion": matrix_to_quat(T[:3, :3]).tolist()}, "elbow": None}
        targets = [{"joints": home.tolist()}, {"joints": other.tolist()}]
        for i in range(2):
            self.load.append(Child("load", self.work / f"{self.name}-ik{i}.json",
                                   self.work / f"{self.name}-ik{i}.log", url=s.url,
                                   token=s.token, path="/api/ik", bodies=[pose]))
        for i in range(2):
            self.load.append(Child("load", self.work / f"{self.name}-target{i}.json",
                                   self.work / f"{self.name}-target{i}.log", url=s.url,
                                   token=s.token, lease=self.lease, path="/api/target",
                                   bodies=targets[i:] + targets[:i], period_s=TARGET_PERIOD_S))
        for ch in self.load:
            ch.wait_ready(60)

    def stop(self) -> dict[str, Any]:
        """Stop everything; what the load clients and the console client reported."""
        for ch in self.others:
            ch.stop()
        out: dict[str, Any] = {"load": [ch.stop() for ch in self.load]}
        if self.console is not None:
            out["console"] = self.console.stop()
        if self.page is not None:
            with contextlib.suppress(Exception):
                self.page.context.close()
        self.server.stop()
        out["exit_code"] = self.server.returncode
        out["log_findings"] = self.server.log_findings()
        out["log"] = str(self.server.log_path)
        return out

    def stream_state(self) -> dict[str, Any]:
        with self.server.client() as c:
            return c.get("/api/state").json()["stream"]


@contextlib.contextmanager
def rig(rate: float, work: Path, name: str, browser: Any, extra: Sequence[str] = ()
        ) -> Iterator[Rig]:
    r = Rig(rate, work, name, browser, extra)
    try:
        yield r.start()
    finally:
        r.result = r.stop()


# -- one measurement window ----------------------------------------------------------------
def keys_of(prefix: str) -> dict[str, str]:
    """The two setpoint keys under a prefix (hydroarm's: ``hydroarm/<robot>``)."""
    return {"joints": f"{prefix}/setpoint/joints", "actuators": f"{prefix}/setpoint/actuators"}


HYDROARM_PREFIX = bus.key(ROBOT, "setpoint/joints").rsplit("/setpoint/", 1)[0]


def window_cpu_groups(r: Rig, publisher: int | None, subscriber: int) -> dict[str, list[int]]:
    g = {"front": [r.procs["front"]], "stream": [r.procs["stream"]],
         "sim": [r.procs.get("sim", 0)] if "sim" in r.procs else [],
         "subscriber": [subscriber], "load clients (4)": [ch.pid for ch in r.load],
         "console client": r.console_pids(), "benchmark": [os.getpid()]}
    if publisher is not None:
        g["bare publisher"] = [publisher]
    return g


def measure(r: Rig, sub: Child, seconds: float, publisher: int | None) -> dict[str, Any]:
    """Wait for the warm-up, then one window: CPU, times, the stream's own counters."""
    time.sleep(WARMUP_S)
    before = r.stream_state()
    meters = CpuMeters(window_cpu_groups(r, publisher, sub.pid))
    with RealtimeWatch() as watch:
        t0 = time.perf_counter_ns()
        time.sleep(seconds)
        t1 = time.perf_counter_ns()
    cpu = meters.percent()
    after = r.stream_state()
    delta = {k: after[k] - before[k] for k in ("ticks", "late_ticks", "skipped_ticks")}
    return {"t0": t0, "t1": t1, "cpu_pct": cpu, "stream_counters": delta,
            "foreign_realtime": watch.summary(), "loadavg": loadavg(),
            "stream_max_late_ms_since_start": 1000.0 * after["max_late_s"],
            "stream_scheduling": after["scheduling"]}


def analyse(rx: dict, t0: int, t1: int, rate: float) -> dict[str, Any]:
    """Rate, jitter, lateness and seq gaps of the messages that arrived in [t0, t1]."""
    dt_ns = 1e9 / rate
    dt_ms = 1e3 / rate
    out: dict[str, Any] = {"window_s": (t1 - t0) / 1e9}
    per_key = {}
    for name, d in rx["keys"].items():
        arr = np.asarray(d["arrival_ns"], dtype=np.int64)
        sel = (arr >= t0) & (arr <= t1)
        per_key[name] = (arr[sel], np.asarray(d["seq"], dtype=np.int64)[sel],
                         np.asarray(d["stamp_ns"], dtype=np.int64)[sel])
        out[f"unparsed_{name}"] = d["unparsed"]
    arr, seq, stamp = per_key["joints"]
    if arr.size < 3:
        return {**out, "error": f"{arr.size} messages in the window"}
    inter = np.diff(arr) / 1e6
    jitter = np.abs(inter - dt_ms)
    pub_jitter = np.abs(np.diff(stamp) / 1e6 - dt_ms)
    # Lateness against the tick's own time: arrival - seq * T, relative to the best of the
    # window (no tick arrives before its time; the best one is on time).
    lag = (arr - seq * dt_ns).astype(float)
    late = (lag - lag.min()) / 1e6
    stamp_lag = (stamp - seq * dt_ns).astype(float)
    stamp_late = (stamp_lag - stamp_lag.min()) / 1e6
    gaps = {}
    for name, (_, s, _) in per_key.items():
        d = np.diff(s)
        gaps[name] = int(np.sum(d[d > 1] - 1)) if d.size else 0
        gaps[f"{name}_disorder"] = int(np.sum(d <= 0)) if d.size else 0
    out.update({
        "messages": int(arr.size), "delivered_hz": arr.size / ((t1 - t0) / 1e9),
        "jitter_ms": stats(jitter), "publish_jitter_ms": stats(pub_jitter),
        "late_ticks": int(np.sum(late > 0.5 * dt_ms)), "max_late_ms": float(late.max()),
        "late_at_publish": int(np.sum(stamp_late > 0.5 * dt_ms)),
        "skipped_ticks": gaps["joints"], "seq_gaps": gaps,
    })
    return out


def load_rates(load: list[dict | None], t0: int, t1: int) -> dict[str, Any]:
    """Calls per second of the /api/ik and /api/target clients inside [t0, t1], and errors."""
    out = {"ik_per_s": 0.0, "target_per_s": 0.0, "status": {}}
    for i, d in enumerate(load):
        if d is None:
            continue
        t = np.asarray(d["done_ns"], dtype=np.int64)
        n = int(np.sum((t >= t0) & (t <= t1)))
        out["ik_per_s" if i < 2 else "target_per_s"] += n / ((t1 - t0) / 1e9)
        for k, v in d["status"].items():
            out["status"][k] = out["status"].get(k, 0) + v
    return out


def console_rate(c: dict | None) -> dict[str, Any] | None:
    """Scene messages the console client read, per second over its whole connection."""
    if not c or not c.get("first_ns"):
        return None
    span = (c["end_ns"] - c["first_ns"]) / 1e9
    return {"frames_per_s": c["frames"] / span, "kB_per_s": c["bytes"] / 1e3 / span}


# -- the runs ------------------------------------------------------------------------------
def run_hydroarm(rate: float, seconds: float, rest_s: float, idle_s: float, work: Path,
                 browser: Any) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """hydroarm's stream at ``rate``: the idle dashboard's CPU (if asked), the stream at rest
    without load (if asked), then under load."""
    name = f"hydroarm-{rate:g}"
    idle = None
    windows = []
    with rig(rate, work, name, browser) as r:
        if idle_s > 0:
            idle = measure_idle(r, idle_s)
        sub = r.child("subscriber", f"{name}-sub",
                      connect=[r.server.endpoint], fifo=True, keys=keys_of(HYDROARM_PREFIX))
        sub.wait_ready(60)
        if rest_s > 0:
            windows.append(({"name": f"hydroarm {rate:g} Hz at rest, no load",
                             "kind": "hydroarm-rest"}, measure(r, sub, rest_s, None)))
        r.start_load()
        windows.append(({"name": f"hydroarm {rate:g} Hz", "kind": "hydroarm"},
                        measure(r, sub, seconds, None)))
        r.stop_load()
        rx = sub.stop()
    runs = []
    for res, m in windows:
        res.update(rate_hz=rate, publisher_scheduling=m["stream_scheduling"], **m)
        finish(res, r, rx, rate)
        runs.append(res)
    return runs, idle


def run_bare(rate: float, seconds: float, work: Path, browser: Any) -> list[dict[str, Any]]:
    """The bare publisher at ``rate``, stream's treatment then default scheduling, on a serve
    whose own stream runs at 100 Hz off the last CPU, under the same load."""
    name = f"bare-{rate:g}"
    runs = []
    with rig(BASELINE_SERVE_RATE, work, name, browser, BASELINE_SERVE) as r:
        r.start_load()
        for sched in ("stream", "default"):
            tag = f"{name}-{sched}"
            sub = r.child("subscriber", f"{tag}-sub",
                        connect=[r.server.endpoint], fifo=True, keys=keys_of(BASELINE_PREFIX))
            pub = r.child("publisher", f"{tag}-pub",
                        connect=[r.server.endpoint], sched=sched, rate_hz=rate,
                        copy_from=HYDROARM_PREFIX, prefix=BASELINE_PREFIX)
            pub.wait_ready(60)
            sub.wait_ready(60)
            m = measure(r, sub, seconds, pub.pid)
            own = pub.stop()
            rx = sub.stop()
            label = "stream's scheduling" if sched == "stream" else "default scheduling"
            res = {"name": f"bare {rate:g} Hz, {label}", "kind": f"bare-{sched}",
                   "rate_hz": rate, **m, "publisher_own": own,
                   "publisher_scheduling": (own or {}).get("scheduling", "?")}
            runs.append((res, rx))
        r.stop_load()
    for res, rx in runs:
        finish(res, r, rx, rate)
    return [res for res, _ in runs]


def finish(res: dict[str, Any], r: Rig, rx: dict | None, rate: float) -> None:
    info = r.result
    res["load"] = load_rates(info["load"], res["t0"], res["t1"])
    res["console"] = console_rate(info.get("console"))
    res["serve_exit"] = info["exit_code"]
    res["log"] = info["log"]
    res["log_findings"] = info["log_findings"]
    if rx is None:
        res["error"] = "the subscriber wrote nothing"
        return
    res["subscriber_scheduling"] = rx["scheduling"]
    res["subscriber_peers"] = rx["peers"]
    res.update(analyse(rx, res["t0"], res["t1"], rate))


def measure_idle(r: Rig, seconds: float) -> dict[str, Any]:
    """CPU of front, stream and sim with only the console client there, nothing commanded."""
    time.sleep(1.0)
    before = r.stream_state()
    groups = {k: [v] for k, v in r.procs.items()}
    groups["console client"] = r.console_pids()
    meters = CpuMeters(groups)
    time.sleep(seconds)
    cpu = meters.percent()
    after = r.stream_state()
    return {"seconds": seconds, "rate_hz": r.server.rate_hz, "cpu_pct": cpu,
            "late_ticks": after["late_ticks"] - before["late_ticks"],
            "skipped_ticks": after["skipped_ticks"] - before["skipped_ticks"],
            "scheduling": after["scheduling"]}


def run_idle_only(seconds: float, work: Path, browser: Any) -> dict[str, Any]:
    with rig(100.0, work, "idle", browser) as r:
        return measure_idle(r, seconds)


# -- the report ----------------------------------------------------------------------------
CPU_ROWS = ("front", "stream", "bare publisher", "sim", "subscriber", "load clients (4)",
            "console client", "benchmark")


def print_table(runs: list[dict[str, Any]]) -> None:
    cols = list(runs)
    w = 13
    heads = {"hydroarm-rest": ("hydroarm", "no load"), "hydroarm": ("hydroarm", "loaded"),
             "bare-stream": ("bare", "stream sch."), "bare-default": ("bare", "default sch.")}
    for line in range(2):
        print(("\n" if line == 0 else "") + f"{'':32}"
              + "".join(f"{heads[r['kind']][line]:>{w}}" for r in cols))
    rates = [f"{r['rate_hz']:g} Hz" for r in cols]
    print(f"{'':32}" + "".join(f"{x:>{w}}" for x in rates))
    print("-" * (32 + w * len(cols)))

    def row(label: str, vals: list[Any]) -> None:
        print(f"{label:32}" + "".join(f"{v:>{w}}" for v in vals))

    def get(r: dict, *path: str, spec: str = ".3f") -> str:
        v: Any = r
        for p in path:
            if not isinstance(v, dict) or p not in v:
                return "-"
            v = v[p]
        return fmt(v, spec) if isinstance(v, float) else str(v)

    row("window (s)", [get(r, "window_s", spec=".1f") for r in cols])
    row("delivered (setpoints/s)", [get(r, "delivered_hz", spec=".1f") for r in cols])
    for q in ("p50", "p99", "max"):
        row(f"jitter at subscriber {q} (ms)", [get(r, "jitter_ms", q) for r in cols])
    for q in ("p50", "p99"):
        row(f"publisher-stamp jitter {q} (ms)", [get(r, "publish_jitter_ms", q) for r in cols])
    row("late ticks (> T/2) at subscriber", [get(r, "late_ticks") for r in cols])
    row("  worst lateness (ms)", [get(r, "max_late_ms", spec=".2f") for r in cols])
    row("late ticks at publish (stamp)", [get(r, "late_at_publish") for r in cols])
    row("skipped ticks (seq gaps)", [get(r, "skipped_ticks") for r in cols])
    row("  publisher's own count", [
        get(r, "stream_counters", "skipped_ticks") if r["kind"].startswith("hydroarm")
        else get(r, "publisher_own", "skipped_ticks") for r in cols])
    print("CPU, % of one core:")
    for name in CPU_ROWS:
        label = name
        if name == "stream":
            label = "stream (hydroarm's)"
        row(f"  {label}", [fmt(r.get("cpu_pct", {}).get(name), ".1f") for r in cols])
    row("load: /api/ik calls/s (2)", [get(r, "load", "ik_per_s", spec=".0f")
                                              for r in cols])
    row("load: /api/target calls/s (2)", [get(r, "load", "target_per_s", spec=".0f")
                                          for r in cols])
    row("console client: scene kB/s read", [get(r, "console", "kB_per_s", spec=".1f")
                                            for r in cols])
    print("  (columns 'bare': the serve hosting them runs its own stream at "
          f"{BASELINE_SERVE_RATE:g} Hz on CPU 0, default scheduling: the 'stream' CPU row)")
    print("\nScheduling: " + "; ".join(
        f"{r['name']}: publisher {r.get('publisher_scheduling', '?')}" for r in cols))
    subs = {r.get("subscriber_scheduling") for r in cols}
    peers = {r.get("subscriber_peers") for r in cols}
    print(f"subscriber (separate process): {', '.join(map(str, subs))}; Zenoh peers it is "
          f"connected to: {', '.join(map(str, peers))} (direct links to each, no routing)")
    print("other real-time processes on the machine during the windows (not ours; they compete "
          "for the same CPUs at the same priority):")
    for r in cols:
        print(f"  {r['name']}: {r.get('foreign_realtime', '?')}; load average "
              f"{r.get('loadavg', '?')}")
    statuses: dict[str, int] = {}
    for r in cols:
        for k, v in r.get("load", {}).get("status", {}).items():
            statuses[k] = statuses.get(k, 0) + v
    print(f"load answers over all runs (status: count): {statuses}")


def print_targets(runs: list[dict[str, Any]], seconds: float) -> dict[str, Any]:
    def find(kind: str, rate: float) -> dict | None:
        return next((r for r in runs if r["kind"] == kind and r["rate_hz"] == rate
                     and "jitter_ms" in r), None)

    verdict: dict[str, Any] = {}

    def say(key: str, ok: bool | None, text: str) -> None:
        verdict[key] = ok
        word = "n/a" if ok is None else ("MET" if ok else "NOT MET")
        print(f"  {word:8} {text}")

    print("\nTargets:")
    h, b = find("hydroarm", TARGET_RATE_HZ), find("bare-stream", TARGET_RATE_HZ)
    if h is not None:
        p99 = h["jitter_ms"]["p99"]
        say("jitter_p99", p99 < TARGET_JITTER_P99_MS,
            f"1 kHz p99 jitter {p99:.3f} ms < {TARGET_JITTER_P99_MS} ms")
        if b is not None:
            ratio = p99 / b["jitter_ms"]["p99"]
            verdict["ratio"] = ratio
            say("jitter_ratio", ratio <= TARGET_RATIO,
                f"1 kHz p99 {p99:.3f} ms within {TARGET_RATIO}x of the bare publisher's "
                f"{b['jitter_ms']['p99']:.3f} ms (stream's scheduling): {ratio:.2f}x")
        skipped = h["skipped_ticks"] + h["stream_counters"]["skipped_ticks"]
        full = h["window_s"] >= TARGET_SECONDS - 0.5
        text = (f"1 kHz no skipped tick over {h['window_s']:.0f} s: {h['skipped_ticks']} seq "
                f"gaps at the subscriber, {h['stream_counters']['skipped_ticks']} by the "
                "stream's count")
        if not full:
            text += f" (the target asks {TARGET_SECONDS:.0f} s: not conclusive)"
        say("no_skipped", skipped == 0 if (full or skipped) else None, text)
    else:
        print(f"  (no {TARGET_RATE_HZ:g} Hz hydroarm run)")
    h = find("hydroarm", LATE_RATE_HZ)
    if h is not None:
        late = h["late_ticks"]
        own = h["stream_counters"]["late_ticks"]
        say("no_late_100hz", late == 0 and own == 0,
            f"100 Hz no tick more than half a period late: {late} at the subscriber "
            f"(worst {h['max_late_ms']:.2f} ms), {own} by the stream's count")
    return verdict


def print_idle(idle: dict[str, Any] | None) -> None:
    if idle is None:
        return
    c = idle["cpu_pct"]
    total = sum(c.get(k, 0.0) for k in ("front", "stream", "sim"))
    print(f"\nIdle dashboard (serve at {idle['rate_hz']:g} Hz, built-in simulator, one console "
          f"client, nothing commanded; {idle['seconds']:g} s), % of one core:")
    print(f"  front {c.get('front', 0):.1f}, stream {c.get('stream', 0):.1f}, sim "
          f"{c.get('sim', 0):.1f}: total {total:.1f}; console client "
          f"{fmt(c.get('console client'), '.1f')}; late ticks {idle['late_ticks']}, skipped "
          f"{idle['skipped_ticks']} ({idle['scheduling']})")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rates", default="100,1000", help="comma-separated Hz (default 100,1000)")
    p.add_argument("--seconds", type=float, default=TARGET_SECONDS,
                   help="window per measurement (default 60)")
    p.add_argument("--idle-seconds", type=float, default=20.0,
                   help="the idle dashboard's CPU window (default 20; 0 skips it)")
    p.add_argument("--rest-seconds", type=float, default=20.0,
                   help="hydroarm at rest without load, before the load starts (default 20, "
                        "at most --seconds; 0 skips it)")
    p.add_argument("--quick", action="store_true", help="5 s windows (idle 5 s)")
    p.add_argument("--browser", action="store_true",
                   help="the console client is headless Chromium (software WebGL: it takes "
                        "most of a core itself)")
    p.add_argument("--json", action="store_true", help="one JSON object as the last line")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    restore_sigint()
    args = parse_args(argv)
    rates = [float(x) for x in args.rates.split(",") if x.strip()]
    seconds = 5.0 if args.quick else args.seconds
    idle_s = min(5.0, args.idle_seconds) if args.quick else args.idle_seconds
    rest_s = min(seconds, args.rest_seconds)
    info = machine()
    info["viser"] = viser_subprotocol()
    work = Path(os.environ.get("HYDROARM_BENCH_LOGS")
                or tempfile.mkdtemp(prefix="hydroarm-bench-stream-"))
    work.mkdir(parents=True, exist_ok=True)
    print_machine("hydroarm setpoint stream under load, against a bare Python publisher", info)
    client = "headless Chromium (--browser)" if args.browser else (
        "a websocket client of the 3D view through the console page's proxy (reads, does "
        "not render)")
    print(f"window {seconds:g} s per measurement after {WARMUP_S:g} s warm-up; rates "
          f"{', '.join(f'{r:g}' for r in rates)} Hz; robot {ROBOT}; logs in {work}\n"
          f"console client: {client}\nload: 4 client processes (2 x /api/ik back to back, "
          f"2 x /api/target every {1000 * TARGET_PERIOD_S:g} ms with the lease)\n"
          "order per rate: hydroarm serve + load, then a second serve + the same load for the "
          "bare publisher (stream's scheduling, then default)\n")
    runs: list[dict[str, Any]] = []
    errors: list[str] = []
    idle = None
    with contextlib.ExitStack() as stack:
        browser = None
        if args.browser:
            from playwright.sync_api import sync_playwright

            pw = stack.enter_context(sync_playwright())
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            stack.callback(browser.close)
        for rate in rates:
            want_idle = idle_s > 0 and rate == 100.0 and idle is None
            print(f"hydroarm at {rate:g} Hz{' (idle first)' if want_idle else ''} ...",
                  flush=True)
            try:
                res, got_idle = run_hydroarm(rate, seconds, rest_s, idle_s if want_idle else 0.0,
                                             work, browser)
                runs.extend(res)
                idle = idle or got_idle
            except Exception as exc:
                errors.append(f"hydroarm {rate:g} Hz: {type(exc).__name__}: {exc}")
                print(f"  FAILED: {errors[-1]}")
            print(f"bare publisher at {rate:g} Hz (stream's scheduling, then default) ...",
                  flush=True)
            try:
                runs.extend(run_bare(rate, seconds, work, browser))
            except Exception as exc:
                errors.append(f"bare {rate:g} Hz: {type(exc).__name__}: {exc}")
                print(f"  FAILED: {errors[-1]}")
        if idle is None and idle_s > 0:
            print("idle dashboard ...", flush=True)
            try:
                idle = run_idle_only(idle_s, work, browser)
            except Exception as exc:
                errors.append(f"idle: {type(exc).__name__}: {exc}")
    for r in runs:
        if "error" in r:
            errors.append(f"{r['name']}: {r['error']}")
    print_table([r for r in runs if "error" not in r])
    verdict = print_targets(runs, seconds)
    print_idle(idle)
    logs = {r["log"]: r["name"] for r in runs if "log" in r}
    findings = []
    for log, name in logs.items():
        r = next(x for x in runs if x.get("log") == log)
        findings += [(name, ln) for ln in r.get("log_findings", [])]
    if findings:
        print(f"\nserver log warnings/errors: {len(findings)}, first:")
        for name, ln in findings[:5]:
            print(f"  [{name}] {ln[:160]}")
    info["loadavg_end"] = loadavg()
    print(f"\nload average at the end (1/5/15 min): {info['loadavg_end']}")
    for e in errors:
        print(f"PROBLEM: {e}")
    if args.json:
        print(json.dumps({"machine": info, "seconds": seconds, "runs": runs, "idle": idle,
                          "targets": verdict, "errors": errors}, default=str))
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
