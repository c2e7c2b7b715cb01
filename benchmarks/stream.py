"""Setpoint-stream benchmark: rate, jitter, loss and target latency of ``hydroarm serve``.

For each rate (default 100 Hz and 1000 Hz) it starts ``hydroarm serve --no-console`` as a
subprocess and subscribes to ``setpoint/joints`` and ``setpoint/actuators`` from this process
(another Zenoh peer, over TCP on 127.0.0.1). Over the window it measures:

* the delivered rate and the inter-arrival jitter ``|inter-arrival - 1/rate|`` (p50/p99/max),
  and the same for the publisher's own ``stamp_ns`` (its scheduling, before transport);
* loss: gaps in ``seq`` on each key, and seqs present on one key but not the other;
* schedule slips: ticks the server did not publish because it fell behind;
* target-to-first-setpoint latency: every 0.5 s a POST /api/target alternating between home
  and home + 0.05 rad on the wrist roll (the arm is at rest before each one); the time from
  just before the HTTP call to the arrival of the first setpoint that moves toward the new
  target; and the HTTP round trip of /api/target on its own;
* the server process's CPU use.

The peer in the same run: a bare Python Zenoh publisher (a few lines spawned with
``sys.executable -c``) publishing the same JSON, two messages per tick, at 1 kHz with
``time.sleep`` scheduling, once with plain sleep and once with the sleep-then-spin that
hydroarm uses. It shows how much of the jitter is Python + Zenoh on this machine, and how much
is hydroarm.

Run from the repository root::

    python benchmarks/stream.py            # 100 Hz and 1 kHz, 60 s each, plus the baselines
    python benchmarks/stream.py --quick    # ~5 s each
    python benchmarks/stream.py --json     # also print one JSON object as the last line

Exit status 0 when every measurement ran (targets met or not), 1 if one could not run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import zenoh

from _common import (
    CpuMeter,
    Server,
    describe_exit,
    fmt,
    free_port,
    http_client,
    loadavg,
    machine,
    print_machine,
    restore_sigint,
    stats,
)
from hydroarm import bus, load_robot

ROBOT = "hrm7"
#: Target: at 1 kHz, p99 inter-arrival jitter below this (ms) and no loss over 60 s.
TARGET_RATE_HZ = 1000.0
TARGET_JITTER_P99_MS = 0.5
TARGET_SECONDS = 60.0
#: Wrist roll: the fastest joint, and a rotary actuator of its own (nothing else moves).
STEP_JOINT = 6
STEP_RAD = 0.05
COMMAND_PERIOD_S = 0.5
WARMUP_S = 1.0
BASELINE_PREFIX = "hydroarm-bench/baseline"

#: The peer: a bare Zenoh publisher, same QoS and payloads as hydroarm's stream, nothing else.
BASELINE_SRC = r"""
import json, sys, time, zenoh
endpoint, rate, spin, limit_s = sys.argv[1], float(sys.argv[2]), sys.argv[3] == "spin", float(
    sys.argv[4])
templates = json.loads(sys.argv[5])
cfg = zenoh.Config()
cfg.insert_json5("mode", '"peer"')
cfg.insert_json5("scouting/multicast/enabled", "false")
cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
s = zenoh.open(cfg)
qos = dict(encoding=zenoh.Encoding.APPLICATION_JSON, priority=zenoh.Priority.REAL_TIME,
           congestion_control=zenoh.CongestionControl.BLOCK, express=True)
pubs = [(s.declare_publisher(k, **qos), m) for k, m in templates.items()]
dt, seq = 1.0 / rate, 0
t = time.perf_counter()
end = t + limit_s
try:
    while t < end:
        t += dt
        if spin:
            while True:
                r = t - time.perf_counter()
                if r <= 0:
                    break
                time.sleep(r - 0.0004 if r > 0.0006 else 0)
        else:
            r = t - time.perf_counter()
            if r > 0:
                time.sleep(r)
        seq += 1
        stamp = time.time_ns()
        for pub, m in pubs:
            m["seq"], m["stamp_ns"] = seq, stamp
            pub.put(json.dumps(m, separators=(",", ":")).encode())
except KeyboardInterrupt:
    pass
finally:
    s.close()
"""


@dataclass
class Recorder:
    """Arrivals on a set of keys: (perf_counter_ns, time_ns, payload), appended in callbacks."""

    keys: dict[str, str]  # short name -> key expression
    rx: dict[str, list[tuple[int, int, bytes]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.rx = {name: [] for name in self.keys}

    def subscribe(self, session: zenoh.Session) -> list[zenoh.Subscriber]:
        subs = []
        for name, key_expr in self.keys.items():
            sink = self.rx[name]

            def cb(sample: zenoh.Sample, sink: list = sink) -> None:
                sink.append((time.perf_counter_ns(), time.time_ns(), sample.payload.to_bytes()))

            subs.append(session.declare_subscriber(key_expr, cb))
        return subs

    def wait_first(self, timeout: float) -> bool:
        """True once every key has delivered a message."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(self.rx.values()):
                return True
            time.sleep(0.01)
        return False

    def last(self, name: str) -> dict:
        return json.loads(self.rx[name][-1][2])


@dataclass
class Command:
    """One POST /api/target and what came of it."""

    target: list[float]
    t_before_ns: int
    t_after_ns: int
    status: int
    at_rest: bool
    seq_at_return: int
    direction: float = 0.0
    latency_ms: float | None = None
    ticks_after_reply: int | None = None


def subscriber_session(endpoint: str) -> zenoh.Session:
    """A Zenoh peer in this process, connected to ``endpoint`` only (loopback)."""
    return zenoh.open(bus.session_config(listen=[], connect=[endpoint]))


def window(rows: list[tuple[int, int, bytes]], t0: int, t1: int) -> list[tuple[int, int, bytes]]:
    return [r for r in rows if t0 <= r[0] <= t1]


def seq_gaps(seqs: np.ndarray) -> tuple[int, int]:
    """(missing seqs, out-of-order or duplicated arrivals) in arrival order."""
    if seqs.size < 2:
        return 0, 0
    d = np.diff(seqs)
    return int(np.sum(d[d > 1] - 1)), int(np.sum(d <= 0))


def analyse_stream(rec: Recorder, t0: int, t1: int, rate: float, joints: str, actuators: str
                   ) -> dict[str, Any]:
    """Rate, jitter, loss and one-way latency of the messages that arrived in [t0, t1]."""
    dt_ms = 1000.0 / rate
    jw = window(rec.rx[joints], t0, t1)
    aw = window(rec.rx[actuators], t0, t1)
    if len(jw) < 3:
        return {"messages": len(jw), "error": "fewer than 3 messages in the window"}
    arr = np.array([r[0] for r in jw], dtype=np.int64)
    wall = np.array([r[1] for r in jw], dtype=np.int64)
    msgs = [json.loads(r[2]) for r in jw]
    seq = np.array([m["seq"] for m in msgs], dtype=np.int64)
    stamp = np.array([m["stamp_ns"] for m in msgs], dtype=np.int64)
    amsgs = [json.loads(r[2]) for r in aw]
    aseq = np.array([m["seq"] for m in amsgs], dtype=np.int64)
    astamp = {m["seq"]: m["stamp_ns"] for m in amsgs}

    inter = np.diff(arr) / 1e6
    jitter = np.abs(inter - dt_ms)
    pub_jitter = np.abs(np.diff(stamp) / 1e6 - dt_ms)
    one_way = (wall - stamp) / 1e6
    missing_j, disorder_j = seq_gaps(seq)
    missing_a, disorder_a = seq_gaps(aseq)
    # Seqs on one key and not the other, inside the range both cover.
    lo, hi = (max(seq.min(), aseq.min()), min(seq.max(), aseq.max())) if aseq.size else (0, -1)
    sj = {int(s) for s in seq if lo <= s <= hi}
    sa = {int(s) for s in aseq if lo <= s <= hi}
    stamp_mismatch = sum(1 for m in msgs if m["seq"] in astamp
                         and astamp[m["seq"]] != m["stamp_ns"])
    span_ticks = (stamp[-1] - stamp[0]) / (1e9 / rate)
    slips = max(0, round(span_ticks) - int(seq[-1] - seq[0]))
    modes: dict[str, int] = {}
    for m in msgs:
        modes[m["mode"]] = modes.get(m["mode"], 0) + 1
    return {
        "window_s": (t1 - t0) / 1e9,
        "messages": len(jw), "actuator_messages": len(aw),
        "delivered_hz": (len(arr) - 1) / ((arr[-1] - arr[0]) / 1e9),
        "delivered_fraction": len(jw) / ((t1 - t0) / 1e9 * rate),
        "jitter_ms": stats(jitter), "publish_jitter_ms": stats(pub_jitter),
        "inter_arrival_ms": stats(inter),
        "late_arrivals": int(np.sum(inter > 1.5 * dt_ms)),
        "arrival_gaps_over_2T": int(np.sum(inter > 2 * dt_ms)),
        "one_way_ms": stats(one_way),
        "missing_joints": missing_j, "missing_actuators": missing_a,
        "disorder_joints": disorder_j, "disorder_actuators": disorder_a,
        "only_joints": len(sj - sa), "only_actuators": len(sa - sj),
        "stamp_mismatch": stamp_mismatch, "schedule_slips": slips, "modes": modes,
    }


def measure_latency(rec: Recorder, commands: list[Command], joint: int) -> None:
    """Fill each command's latency: first setpoint after the call moving toward its target."""
    rows = rec.rx["joints"]
    arr = np.array([r[0] for r in rows], dtype=np.int64)
    cache: dict[int, dict] = {}

    def msg(i: int) -> dict:
        if i not in cache:
            cache[i] = json.loads(rows[i][2])
        return cache[i]

    for c in commands:
        if c.status != 200 or not c.at_rest:
            continue
        i = int(np.searchsorted(arr, c.t_before_ns, side="right"))
        if i == 0 or i >= len(rows):
            continue
        c.direction = float(np.sign(c.target[joint] - msg(i - 1)["position"][joint]))
        limit = c.t_before_ns + 2_000_000_000
        while i < len(rows) and arr[i] <= limit:
            m, prev = msg(i), msg(i - 1)
            step = (m["position"][joint] - prev["position"][joint]) * c.direction
            if m["mode"] == "track" and step > 0:
                c.latency_ms = (arr[i] - c.t_before_ns) / 1e6
                c.ticks_after_reply = int(m["seq"] - c.seq_at_return)
                break
            i += 1


def drive_targets(rec: Recorder, client: httpx.Client, home: np.ndarray, until_ns: int,
                  rate: float, rng: np.random.Generator) -> list[Command]:
    """About every COMMAND_PERIOD_S, once the arm is at rest, POST the other of the two targets.

    Each call is shifted by a random fraction of two ticks, so that the calls sample every
    phase of the server's tick (a fixed period would hit the same phase every time).
    """
    targets = [home.copy(), home.copy()]
    targets[1][STEP_JOINT] += STEP_RAD
    commands: list[Command] = []
    k = 1
    next_ns = time.perf_counter_ns() + int(0.1e9)
    while True:
        now = time.perf_counter_ns()
        if now < next_ns:
            time.sleep(min((next_ns - now) / 1e9, 0.05))
            continue
        if next_ns > until_ns:
            break
        rest_deadline = time.monotonic() + 1.5
        at_rest = False
        while time.monotonic() < rest_deadline:
            last = rec.last("joints")
            if max(abs(v) for v in last["velocity"]) < 1e-12:
                at_rest = True
                break
            time.sleep(0.002)
        time.sleep(rng.uniform(0.0, 2.0 / rate))
        q = targets[k % 2]
        t_before = time.perf_counter_ns()
        r = client.post("/api/target", json={"joints": q.tolist()})
        t_after = time.perf_counter_ns()
        commands.append(Command(q.tolist(), t_before, t_after, r.status_code, at_rest,
                                int(rec.last("joints")["seq"])))
        k += 1
        next_ns += int(COMMAND_PERIOD_S * 1e9)
        next_ns = max(next_ns, time.perf_counter_ns())
    return commands


def latency_summary(commands: list[Command]) -> dict[str, Any]:
    lat = [c.latency_ms for c in commands if c.latency_ms is not None]
    rtt = [(c.t_after_ns - c.t_before_ns) / 1e6 for c in commands]
    ticks = [c.ticks_after_reply for c in commands if c.ticks_after_reply is not None]
    return {
        "commands": len(commands), "accepted": sum(c.status == 200 for c in commands),
        "refused": [c.status for c in commands if c.status != 200],
        "not_at_rest": sum(not c.at_rest for c in commands),
        "measured": len(lat), "latency_ms": stats(lat), "http_rtt_ms": stats(rtt),
        "ticks_after_reply": stats(ticks),
    }


def run_hydroarm(rate: float, seconds: float, log_dir: Path, seed: int = 0) -> dict[str, Any]:
    """One ``hydroarm serve`` at ``rate``: stream, latency, CPU, its own stats, its exit."""
    arm = load_robot(ROBOT)
    home = np.asarray(arm.home, dtype=float)
    rec = Recorder({"joints": bus.key(ROBOT, "setpoint/joints"),
                    "actuators": bus.key(ROBOT, "setpoint/actuators")})
    server = Server(rate, ROBOT, log_dir)
    session = None
    out: dict[str, Any] = {"name": f"hydroarm {rate:g} Hz", "kind": "hydroarm", "rate_hz": rate}
    try:
        server.start()
        out["startup_s"] = server.startup_s
        session = subscriber_session(server.endpoint)
        subs = rec.subscribe(session)
        if not rec.wait_first(10.0):
            raise RuntimeError("no setpoint arrived within 10 s of subscribing")
        with http_client(server.url) as client:
            home = np.asarray(client.get("/api/robot").json()["home"], dtype=float)
            time.sleep(WARMUP_S)
            state0 = client.get("/api/state").json()
            cpu = CpuMeter(server.pid)
            own = CpuMeter(os.getpid())
            t0 = time.perf_counter_ns()
            t1_planned = t0 + int(seconds * 1e9)
            commands = drive_targets(rec, client, home, t1_planned - int(0.3e9), rate,
                                     np.random.default_rng(seed))
            while time.perf_counter_ns() < t1_planned:
                time.sleep(0.01)
            t1 = time.perf_counter_ns()
            out["server_cpu_pct"] = cpu.percent()
            out["bench_cpu_pct"] = own.percent()
            state1 = client.get("/api/state").json()
            out["_samples"] = (rec.last("joints"), rec.last("actuators"))
        out.update(analyse_stream(rec, t0, t1, rate, "joints", "actuators"))
        measure_latency(rec, commands, STEP_JOINT)
        out["target"] = latency_summary(commands)
        s0, s1 = state0["stream"], state1["stream"]
        out["server_stats"] = {
            "ticks": s1["ticks"] - s0["ticks"], "late_ticks": s1["late_ticks"] - s0["late_ticks"],
            "max_late_ms_since_start": 1000.0 * s1["max_late_s"],
            "clamps": s1["clamps"] - s0["clamps"],
            "refused_targets": s1["refused_targets"] - s0["refused_targets"],
            "measured_rate_hz": state1["measured_rate_hz"],
            "controller_online": state1["controller_online"]}
        n_before_stop = len(rec.rx["joints"])
        server.stop()
        time.sleep(0.3)
        tail = [json.loads(r[2]) for r in rec.rx["joints"][n_before_stop:]]
        last = tail[-1] if tail else rec.last("joints")
        out["ends_with_hold"] = bool(last["mode"] == "hold"
                                     and max(abs(v) for v in last["velocity"]) < 1e-9)
        out["last_mode"] = last["mode"]
        for s in subs:
            s.undeclare()
    finally:
        server.stop()
        if session is not None:
            session.close()
    out["exit_code"] = server.returncode
    out["stop_s"] = server.stop_s
    out["log"] = str(server.log_path)
    out["log_findings"] = server.log_findings()
    return out


def payload_templates(sample_joints: dict, sample_actuators: dict) -> dict[str, dict]:
    """Real hydroarm messages (same fields, same size) for the baseline to publish."""
    return {f"{BASELINE_PREFIX}/joints": sample_joints,
            f"{BASELINE_PREFIX}/actuators": sample_actuators}


def run_baseline(rate: float, seconds: float, spin: bool, templates: dict[str, dict],
                 log_dir: Path) -> dict[str, Any]:
    """The bare publisher at ``rate``, measured exactly like hydroarm's stream."""
    import signal
    import subprocess

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    kind = "spin" if spin else "sleep"
    rec = Recorder({"joints": f"{BASELINE_PREFIX}/joints",
                    "actuators": f"{BASELINE_PREFIX}/actuators"})
    log_path = log_dir / f"baseline-{kind}-{rate:g}hz.log"
    out: dict[str, Any] = {"name": f"baseline {kind} {rate:g} Hz", "kind": f"baseline-{kind}",
                           "rate_hz": rate}
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-c", BASELINE_SRC, endpoint, str(rate), kind,
             str(seconds + 30.0), json.dumps(templates)],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, process_group=0)
    session = None
    try:
        time.sleep(0.5)
        session = subscriber_session(endpoint)
        subs = rec.subscribe(session)
        if not rec.wait_first(10.0):
            raise RuntimeError("the baseline publisher delivered nothing within 10 s")
        time.sleep(WARMUP_S)
        cpu = CpuMeter(proc.pid)
        t0 = time.perf_counter_ns()
        time.sleep(seconds)
        t1 = time.perf_counter_ns()
        out["server_cpu_pct"] = cpu.percent()
        for s in subs:
            s.undeclare()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        if session is not None:
            session.close()
    out.update(analyse_stream(rec, t0, t1, rate, "joints", "actuators"))
    out["payload_bytes"] = {k.rsplit("/", 1)[1]: len(json.dumps(m, separators=(",", ":")))
                            for k, m in templates.items()}
    out["exit_code"] = proc.returncode
    out["log"] = str(log_path)
    return out


def print_report(runs: list[dict[str, Any]], seconds: float) -> dict[str, Any]:
    """The tables, the targets; returns the targets."""
    print("\nStream, as received by a subscriber in another process (ms; jitter = "
          "|inter-arrival - 1/rate|):")
    head = (f"{'run':24} {'msgs':>7} {'rx/s':>8} {'jit p50':>8} {'jit p99':>8} {'jit max':>8} "
            f"{'pub p99':>8} {'pub max':>8} {'>1.5T':>6} {'lost j/a':>9} {'j!=a':>5} {'slips':>6} "
            f"{'1way p50':>8} {'1way p99':>8} {'CPU %':>6}")
    print(head)
    print("-" * len(head))
    for r in runs:
        if "jitter_ms" not in r:
            print(f"{r['name']:24} {r.get('error', 'no data')}")
            continue
        j, p, w = r["jitter_ms"], r["publish_jitter_ms"], r["one_way_ms"]
        print(f"{r['name']:24} {r['messages']:7d} {r['delivered_hz']:8.1f} {fmt(j['p50']):>8} "
              f"{fmt(j['p99']):>8} {fmt(j['max']):>8} {fmt(p['p99']):>8} {fmt(p['max']):>8} "
              f"{r['late_arrivals']:6d} {r['missing_joints']:>4d}/{r['missing_actuators']:<4d} "
              f"{r['only_joints'] + r['only_actuators'] + r['stamp_mismatch']:5d} "
              f"{r['schedule_slips']:6d} {fmt(w['p50']):>8} {fmt(w['p99']):>8} "
              f"{fmt(r.get('server_cpu_pct'), '.1f'):>6}")
    print("  rx/s: delivered setpoint/joints per second; pub p99/max: jitter of the publisher's "
          "own stamp_ns;\n  >1.5T: inter-arrivals over 1.5 periods; lost j/a: seq gaps on "
          "joints/actuators; j!=a: seqs on\n  one key only or with different stamps; slips: "
          "ticks the publisher skipped (fell behind);\n  1way: stamp_ns to arrival "
          "(time.time_ns, same machine); CPU %: publisher process, of one core.")

    hyd = [r for r in runs if r["kind"] == "hydroarm" and "target" in r]
    if hyd:
        print("\nTarget to first setpoint moving toward it (POST /api/target every "
              f"{COMMAND_PERIOD_S} s, from rest, joint {STEP_JOINT} +-{STEP_RAD} rad):")
        head = (f"{'run':24} {'cmds':>5} {'ok':>4} {'meas':>5} {'lat p50':>8} {'lat p99':>8} "
                f"{'lat max':>8} {'ticks p50':>9} {'http p50':>8} {'http p99':>8}")
        print(head)
        print("-" * len(head))
        for r in hyd:
            t = r["target"]
            lat, rtt, tk = t["latency_ms"], t["http_rtt_ms"], t["ticks_after_reply"]
            print(f"{r['name']:24} {t['commands']:5d} {t['accepted']:4d} {t['measured']:5d} "
                  f"{fmt(lat['p50']):>8} {fmt(lat['p99']):>8} {fmt(lat['max']):>8} "
                  f"{fmt(tk['p50'], '.1f'):>9} {fmt(rtt['p50']):>8} {fmt(rtt['p99']):>8}")
        print("  lat: from just before the HTTP call to the arrival of that setpoint; ticks: "
              "its seq minus the\n  last seq received when the call returned; http: round "
              "trip of POST /api/target (keep-alive).")
        print("\nServer side, over the window (GET /api/state) and at the stop:")
        for r in hyd:
            s = r["server_stats"]
            print(f"  {r['name']:18} ticks {s['ticks']}, late ticks (>T/2) {s['late_ticks']}, "
                  f"max late since start {s['max_late_ms_since_start']:.2f} ms, clamps "
                  f"{s['clamps']}, refused {s['refused_targets']}, controller online "
                  f"{s['controller_online']}")
            print(f"  {'':18} startup {fmt(r.get('startup_s'), '.2f')} s; SIGINT -> exit "
                  f"{describe_exit(r['exit_code'])} in {fmt(r.get('stop_s'), '.2f')} s; "
                  f"last setpoint {r['last_mode']}"
                  f"{' at rest' if r['ends_with_hold'] else ' NOT at rest/hold'}; "
                  f"benchmark process CPU {fmt(r.get('bench_cpu_pct'), '.1f')} %")
            if r["log_findings"]:
                print(f"    server log {r['log']}: {len(r['log_findings'])} warning/error "
                      "lines, first:")
                for ln in r["log_findings"][:4]:
                    print(f"      {ln[:150]}")

    base = {r["kind"]: r for r in runs if r["kind"].startswith("baseline") and "jitter_ms" in r}
    kilo = next((r for r in hyd if r["rate_hz"] == TARGET_RATE_HZ and "jitter_ms" in r), None)
    ratios: dict[str, float] = {}
    if kilo is not None and base:
        print("\n1 kHz jitter against the bare publisher (same payloads, same QoS, same run):")
        for kind, b in base.items():
            for q in ("p50", "p99"):
                hb, bb = kilo["jitter_ms"][q], b["jitter_ms"][q]
                if hb is not None and bb:
                    ratios[f"{kind} {q}"] = hb / bb
                    print(f"  {q} hydroarm {hb:.3f} ms vs {b['name']} {bb:.3f} ms -> "
                          f"{hb / bb:.2f}x")
    targets: dict[str, Any] = {}
    if kilo is not None:
        lost = (kilo["missing_joints"] + kilo["missing_actuators"] + kilo["only_joints"]
                + kilo["only_actuators"] + kilo["stamp_mismatch"])
        p99 = kilo["jitter_ms"]["p99"]
        full = seconds >= TARGET_SECONDS
        targets = {"jitter_p99_ms": p99, "target_jitter_p99_ms": TARGET_JITTER_P99_MS,
                   "lost": lost, "window_s": kilo["window_s"], "full_length": full,
                   "jitter_met": p99 is not None and p99 < TARGET_JITTER_P99_MS,
                   "no_loss_met": lost == 0}
        note = "" if full else f" (this run {kilo['window_s']:.0f} s, the target is over 60 s)"
        print(f"\nTargets at 1 kHz{note}:")
        print(f"  p99 jitter < {TARGET_JITTER_P99_MS} ms: {p99:.3f} ms  "
              f"{'met' if targets['jitter_met'] else 'NOT MET'}")
        slips = kilo["schedule_slips"]
        print(f"  no loss over {TARGET_SECONDS:.0f} s: {lost} lost/mismatched  "
              f"{'met' if targets['no_loss_met'] else 'NOT MET'}"
              + (f" (but {slips} ticks skipped by the publisher)" if slips else ""))
    targets["ratios_vs_baseline"] = ratios
    return targets


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0],
                   help="setpoint rates to run, Hz (default 100 1000)")
    p.add_argument("--seconds", type=float, default=60.0, help="window per run (default 60)")
    p.add_argument("--quick", action="store_true", help="~5 s per run")
    p.add_argument("--baselines", default="sleep,spin",
                   help="baseline publishers at 1 kHz: sleep, spin, both (default) or none")
    p.add_argument("--seed", type=int, default=0, help="random phase of the target calls")
    p.add_argument("--json", action="store_true", help="one JSON object as the last line")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run every rate and the baselines; print the report."""
    restore_sigint()
    args = parse_args(argv)
    seconds = 5.0 if args.quick else args.seconds
    info = machine()
    log_dir = Path(os.environ.get("HYDROARM_BENCH_LOGS")
                   or tempfile.mkdtemp(prefix="hydroarm-bench-stream-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    print_machine("hydroarm setpoint-stream benchmark", info)
    print(f"window {seconds:g} s per run after {WARMUP_S:g} s warm-up; rates "
          f"{', '.join(f'{r:g}' for r in args.rates)} Hz; logs in {log_dir}\n")

    runs: list[dict[str, Any]] = []
    errors: list[str] = []
    for rate in args.rates:
        print(f"running hydroarm serve at {rate:g} Hz ...", flush=True)
        try:
            runs.append(run_hydroarm(rate, seconds, log_dir, args.seed))
        except Exception as exc:  # report and go on with the next run
            errors.append(f"hydroarm {rate:g} Hz: {exc}")
            print(f"  FAILED: {exc}")
    kinds = {"both": ["sleep", "spin"], "none": []}.get(args.baselines,
                                                         args.baselines.split(","))
    samples = next((r["_samples"] for r in runs if "_samples" in r), None)
    for r in runs:
        r.pop("_samples", None)
    if kinds:
        templates = payload_templates(*sample_payloads(load_robot(ROBOT), samples))
        for kind in kinds:
            print(f"running the bare {kind} publisher at {TARGET_RATE_HZ:g} Hz ...", flush=True)
            try:
                runs.append(run_baseline(TARGET_RATE_HZ, seconds, kind == "spin", templates,
                                         log_dir))
            except Exception as exc:
                errors.append(f"baseline {kind}: {exc}")
                print(f"  FAILED: {exc}")
    targets = print_report(runs, seconds)
    info["loadavg_end"] = loadavg()
    print(f"\nload average at the end (1/5/15 min): {info['loadavg_end']}")
    for e in errors:
        print(f"PROBLEM: {e}")
    if args.json:
        print(json.dumps({"machine": info, "seconds": seconds, "runs": runs,
                          "targets": targets, "errors": errors}, default=str))
    return 1 if errors else 0


def sample_payloads(arm: Any, samples: tuple[dict, dict] | None) -> tuple[dict, dict]:
    """A joints and an actuators message: real ones received from hydroarm if there are, else
    made with hydroarm's own encoder."""
    if samples is not None:
        return samples
    q = np.asarray(arm.home, dtype=float) + 0.0123456789
    v = np.full(arm.dof, 0.0123456789)
    units, _ = bus.actuator_units(arm.actuator_kinds)
    j = bus.encode_setpoint(robot=arm.id, seq=1, stamp_ns=time.time_ns(), kind="joints",
                            mode="track", names=arm.joint_names, position=q, velocity=v,
                            units=["rad"] * arm.dof)
    a = bus.encode_setpoint(robot=arm.id, seq=1, stamp_ns=time.time_ns(), kind="actuators",
                            mode="track", names=arm.actuator_names,
                            position=arm.actuators(q), velocity=v, units=units,
                            actuator_kinds=arm.actuator_kinds)
    return json.loads(j), json.loads(a)


if __name__ == "__main__":
    sys.exit(main())
