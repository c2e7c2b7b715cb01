"""REST benchmark: IK throughput of ``hydroarm serve`` over HTTP on loopback.

Starts ``hydroarm serve --no-console`` (100 Hz stream and the built-in simulated controller,
as a user runs it) and loads it from this process with 1 and 4 concurrent clients (threads,
one keep-alive httpx connection each). Every case is bounded both in requests and in time.

Cases:

* ``GET /healthz``: the framework's own floor (FastAPI + uvicorn + httpx), the peer in the
  same run;
* ``POST /api/ik``: one pose per call (position + quaternion, ``elbow: null``);
* ``POST /api/ik/batch``: 1000 and 10000 poses per call (positions, quaternions, one elbow
  height per pose): calls/s and poses/s, with one client (the server solves one batch at a
  time and answers 429 to a concurrent one).

The in-process solver on the same poses (``arm.ik``, ``arm.ik_batch`` in this process) is
printed beside them, so that the HTTP + JSON share is visible. Request bodies are encoded
before timing; responses are read but not decoded while timed (one of each is decoded and
checked against ``arm.fk`` first). The stream's own late-tick counter is read before and after
every case: REST load shares the machine's cores with the 100 Hz stream (not its interpreter:
the stream runs in a process of its own). The server CPU column is the front process (REST),
which is where the requests are served.

Run from the repository root::

    python benchmarks/rest.py            # full run, under a minute
    python benchmarks/rest.py --quick    # a few seconds
    python benchmarks/rest.py --json     # also print one JSON object as the last line

Exit status 0 when every case ran, 1 if one failed (errors, wrong answers).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np

from _common import (
    CpuMeter,
    Server,
    describe_exit,
    fmt,
    http_client,
    loadavg,
    machine,
    print_machine,
    restore_sigint,
    stats,
)
from hydroarm import Robot, load_robot
from hydroarm.kinematics.rotations import matrix_to_quat

ROBOT = "hrm7"
RATE_HZ = 100.0
CLIENTS = (1, 4)
#: A returned solution must reproduce its pose to this (max-abs over the 4x4).
POSE_TOL = 1e-6


@dataclass(frozen=True)
class Limits:
    """Bounds of one case: stop at max_calls, or after seconds once min_calls are done."""

    seconds: float
    max_calls: int
    min_calls: int = 3


@dataclass
class Case:
    """One load case: a method, a path and the pre-encoded bodies it cycles through."""

    name: str
    method: str
    path: str
    bodies: list[bytes | None]
    poses_per_call: int
    limits: Limits
    clients: tuple[int, ...] = CLIENTS


@dataclass
class Poses:
    """Valid tool poses: from random joints inside every limit, through arm.fk."""

    Q: np.ndarray
    T: np.ndarray
    elbow: np.ndarray


def sample_poses(arm: Robot, n: int, rng: np.random.Generator) -> Poses:
    Q = arm.random_configurations(n, rng)
    T = np.array([arm.fk(q) for q in Q])
    return Poses(Q, T, np.asarray(arm.elbow(Q), dtype=float))


def pose_json(T: np.ndarray) -> dict[str, list[float]]:
    return {"position": T[:3, 3].tolist(), "quaternion": matrix_to_quat(T[:3, :3]).tolist()}


def batch_body(poses: Poses, sl: slice) -> bytes:
    T = poses.T[sl]
    return json.dumps({"positions": T[:, :3, 3].tolist(),
                       "quaternions": [matrix_to_quat(R).tolist() for R in T[:, :3, :3]],
                       "elbows": poses.elbow[sl].tolist()}).encode()


def check_answers(arm: Robot, client: httpx.Client, poses: Poses, batch: bytes, n_batch: int
                  ) -> tuple[dict[str, Any], list[str]]:
    """Decode one answer of each kind and check it against arm.fk; returns facts, problems."""
    problems: list[str] = []
    facts: dict[str, Any] = {}
    r = client.get("/healthz")
    if r.status_code != 200 or r.json().get("status") != "ok":
        problems.append(f"/healthz answered {r.status_code}: {r.text[:200]}")
    reach, worst = 0, 0.0
    k = min(50, len(poses.T))
    for T in poses.T[:k]:
        r = client.post("/api/ik", json={"pose": pose_json(T), "elbow": None})
        if r.status_code != 200:
            problems.append(f"/api/ik answered {r.status_code}: {r.text[:200]}")
            break
        sols = r.json()["solutions"]
        reach += bool(sols)
        for s in sols:
            worst = max(worst, float(np.abs(arm.fk(np.array(s["joints"])) - T).max()))
    facts["ik_reachable"] = f"{reach}/{k}"
    facts["ik_max_pose_error"] = worst
    if worst > POSE_TOL:
        problems.append(f"/api/ik: a solution is {worst:.2e} off its pose")
    r = client.post("/api/ik/batch", content=batch, headers={"content-type": "application/json"})
    if r.status_code != 200:
        problems.append(f"/api/ik/batch answered {r.status_code}: {r.text[:200]}")
        return facts, problems
    out = r.json()
    idx, Qs = np.asarray(out["pose_index"], dtype=int), np.asarray(out["joints"], dtype=float)
    facts["batch_reachable"] = f"{int(np.sum(out['reachable']))}/{out['count']}"
    facts["batch_solutions"] = len(idx)
    if out["count"] != n_batch:
        problems.append(f"/api/ik/batch counted {out['count']} poses, sent {n_batch}")
    if len(idx):
        pick = np.linspace(0, len(idx) - 1, min(200, len(idx))).astype(int)
        err = max(float(np.abs(arm.fk(Qs[i]) - poses.T[idx[i]]).max()) for i in pick)
        facts["batch_max_pose_error"] = err
        if err > POSE_TOL:
            problems.append(f"/api/ik/batch: a solution is {err:.2e} off its pose")
    return facts, problems


def run_case(url: str, token: str, case: Case, clients: int) -> dict[str, Any]:
    """``clients`` threads, one connection each, until the case's limits; per-call latencies."""
    lock = threading.Lock()
    issued = [0]
    lat_ns: list[int] = []
    errors: list[str] = []
    bytes_in = [0]
    t_start = [0.0]

    def go() -> None:  # run by one thread as the barrier opens, before any call is taken
        t_start[0] = time.perf_counter()

    start = threading.Barrier(clients + 1, action=go)
    headers = {"content-type": "application/json"}

    def take() -> int | None:
        with lock:
            n = issued[0]
            elapsed = time.perf_counter() - t_start[0]
            if n >= case.limits.max_calls or (elapsed >= case.limits.seconds
                                              and n >= case.limits.min_calls):
                return None
            issued[0] += 1
            return n

    def worker() -> None:
        with http_client(url, timeout=120.0, token=token) as client:
            client.get("/healthz")  # open the connection before the clock starts
            start.wait()
            while (n := take()) is not None:
                body = case.bodies[n % len(case.bodies)]
                t = time.perf_counter_ns()
                try:
                    if case.method == "GET":
                        r = client.get(case.path)
                    else:
                        r = client.post(case.path, content=body, headers=headers)
                    data = r.content
                except httpx.HTTPError as exc:
                    with lock:
                        errors.append(f"{type(exc).__name__}: {exc}")
                    continue
                dt = time.perf_counter_ns() - t
                with lock:
                    lat_ns.append(dt)
                    bytes_in[0] += len(data)
                    if r.status_code != 200:
                        errors.append(f"HTTP {r.status_code}: {data[:120]!r}")

    threads = [threading.Thread(target=worker, daemon=True) for _ in range(clients)]
    for t in threads:
        t.start()
    start.wait()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t_start[0]
    ok = len(lat_ns) - sum(e.startswith("HTTP") for e in errors)
    lat_ms = np.asarray(lat_ns, dtype=float) / 1e6
    body0 = case.bodies[0]
    return {
        "case": case.name, "clients": clients, "calls": len(lat_ns), "ok": ok,
        "errors": len(errors), "first_errors": errors[:3], "wall_s": wall,
        "calls_per_s": ok / wall if wall > 0 else None,
        "poses_per_s": ok * case.poses_per_call / wall if case.poses_per_call and wall else None,
        "latency_ms": stats(lat_ms),
        "request_bytes": len(body0) if body0 else 0,
        "response_bytes": bytes_in[0] / max(1, len(lat_ns)),
    }


def in_process(arm: Robot, poses: Poses, sizes: Sequence[int], singles: int, repeats: int
               ) -> dict[str, Any]:
    """The same solver in this process: arm.ik per pose and arm.ik_batch per size."""
    out: dict[str, Any] = {}
    k = min(singles, len(poses.T))
    t = []
    for T in poses.T[:k]:
        t0 = time.perf_counter_ns()
        arm.ik(T, None)
        t.append(time.perf_counter_ns() - t0)
    med = float(np.median(t)) / 1e9
    out["ik"] = {"calls_per_s": 1.0 / med, "poses_per_s": 1.0 / med,
                 "latency_ms": med * 1e3}
    # What POST /api/ik computes: every branch and its actuators (the benchmark's bodies do
    # not ask for the elbow range, which "elbow_range": true adds).
    for name, with_range in (("api/ik work", False), ("  + elbow_range", True)):
        t = []
        for T in poses.T[:k]:
            t0 = time.perf_counter_ns()
            sols, _ = arm.ik_branches(T, None)
            arm.actuators(sols) if len(sols) else None
            if with_range:
                arm.elbow_range(T)
            t.append(time.perf_counter_ns() - t0)
        med = float(np.median(t)) / 1e9
        out[name] = {"calls_per_s": 1.0 / med, "poses_per_s": 1.0 / med,
                     "latency_ms": med * 1e3}
    for n in sizes:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            arm.ik_batch(poses.T[:n], poses.elbow[:n])
            times.append(time.perf_counter() - t0)
        m = float(np.median(times))
        out[f"ik/batch {n}"] = {"calls_per_s": 1.0 / m, "poses_per_s": n / m,
                                "latency_ms": m * 1e3}
    return out


def stream_stats(client: httpx.Client) -> dict[str, Any]:
    s = client.get("/api/state").json()
    return {**s["stream"], "controller_online": s["controller_online"],
            "measured_rate_hz": s["measured_rate_hz"]}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="~1 s and a few hundred calls per case")
    p.add_argument("--seconds", type=float, default=None,
                   help="time bound per case (default 3, quick 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="one JSON object as the last line")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Start the server, run every case at 1 and 4 clients, print the report."""
    restore_sigint()
    args = parse_args(argv)
    seconds = args.seconds or (1.0 if args.quick else 3.0)
    small = Limits(seconds, 300 if args.quick else 2000)
    sizes = (1000, 10000)
    batch_limits = {1000: Limits(seconds, 30 if args.quick else 200),
                    10000: Limits(seconds, 6 if args.quick else 40, 2 if args.quick else 3)}
    info = machine()
    print_machine("hydroarm REST benchmark", info)
    print(f"server: hydroarm serve --robot {ROBOT} --no-console --rate {RATE_HZ:g} (stream "
          "process and built-in simulator running; HYDROARM_TOKEN set, the clients send it as "
          "Authorization: Bearer);\nclients: threads in this process, one keep-alive "
          f"httpx connection each; per case at most {seconds:g} s (once a minimum is done) "
          "and a fixed number of calls.\n")

    arm = load_robot(ROBOT)
    rng = np.random.default_rng(args.seed)
    poses = sample_poses(arm, max(sizes), rng)
    singles = [json.dumps({"pose": pose_json(T), "elbow": None}).encode() for T in poses.T[:512]]
    bodies = {n: [batch_body(poses, slice(0, n))] for n in sizes}
    cases = [Case("GET /healthz", "GET", "/healthz", [None], 0, small),
             Case("POST /api/ik", "POST", "/api/ik", list(singles), 1, small)]
    # The server solves one batch at a time (a concurrent one answers 429): one client.
    cases += [Case(f"POST /api/ik/batch {n}", "POST", "/api/ik/batch", bodies[n], n,
                   batch_limits[n], (1,)) for n in sizes]

    results: list[dict[str, Any]] = []
    problems: list[str] = []
    facts: dict[str, Any] = {}
    server = Server(RATE_HZ, ROBOT)
    try:
        server.start()
        with server.client(timeout=120.0) as client:
            facts, problems = check_answers(arm, client, poses, bodies[1000][0], 1000)
            for case in cases:
                for c in case.clients:
                    before = stream_stats(client)
                    cpu = CpuMeter(server.pid)
                    r = run_case(server.url, server.token, case, c)
                    r["server_cpu_pct"] = cpu.percent()
                    after = stream_stats(client)
                    r["stream_late_ticks"] = after["late_ticks"] - before["late_ticks"]
                    r["stream_ticks"] = after["ticks"] - before["ticks"]
                    r["controller_online"] = after["controller_online"]
                    results.append(r)
                    print(f"  {case.name:24} x{c}: {r['calls']} calls in {r['wall_s']:.2f} s",
                          flush=True)
                    if r["errors"]:
                        problems.append(f"{case.name} x{c}: {r['errors']} errors, first "
                                        f"{r['first_errors']}")
            final = stream_stats(client)
    except Exception as exc:
        problems.append(f"the benchmark failed: {exc}")
        final = None
    finally:
        server.stop()
    ref = in_process(arm, poses, sizes, 2000 if not args.quick else 200, 3)

    print("\nThroughput (ms are per call, as each client sees it; srv CPU: the front process, "
          "% of one core):")
    head = (f"{'case':24} {'clients':>7} {'calls':>6} {'err':>4} {'calls/s':>9} {'poses/s':>10} "
            f"{'p50 ms':>8} {'p90 ms':>8} {'p99 ms':>8} {'req kB':>7} {'resp kB':>8} "
            f"{'srv CPU':>7} {'late':>5}")
    print(head)
    print("-" * len(head))
    for r in results:
        lat = r["latency_ms"]
        print(f"{r['case']:24} {r['clients']:7d} {r['calls']:6d} {r['errors']:4d} "
              f"{fmt(r['calls_per_s'], '.1f'):>9} {fmt(r['poses_per_s'], '.0f'):>10} "
              f"{fmt(lat['p50'], '.2f'):>8} {fmt(lat['p90'], '.2f'):>8} "
              f"{fmt(lat['p99'], '.2f'):>8} {r['request_bytes'] / 1e3:7.1f} "
              f"{r['response_bytes'] / 1e3:8.1f} {r['server_cpu_pct']:7.1f} "
              f"{r['stream_late_ticks']:5d}")
    for name, v in ref.items():
        print(f"{'in-process ' + name:28} {1:3d} {'':>6} {'':>4} {v['calls_per_s']:9.1f} "
              f"{v['poses_per_s']:10.0f} {v['latency_ms']:8.2f}")
    print("  late: stream ticks published over half a period late during the case (of "
          f"{RATE_HZ:g} Hz);\n  in-process: the same solver on the same poses in this process, "
          "median per call, no HTTP;\n  api/ik work: ik_branches + actuators, what POST "
          "/api/ik computes for these bodies; + elbow_range: what \"elbow_range\": true adds.")

    def best(name: str, key: str) -> float | None:
        vals = [r[key] for r in results if r["case"] == name and r[key]]
        return max(vals) if vals else None

    ratios: dict[str, float] = {}
    hz, ik = best("GET /healthz", "calls_per_s"), best("POST /api/ik", "calls_per_s")
    if hz and ik:
        ratios["ik calls/s vs healthz calls/s"] = ik / hz
    if ik:
        ratios["REST ik calls/s vs in-process ik"] = ik / ref["ik"]["calls_per_s"]
        ratios["REST ik calls/s vs in-process api/ik work"] = (
            ik / ref["api/ik work"]["calls_per_s"])
    for n in sizes:
        b = best(f"POST /api/ik/batch {n}", "poses_per_s")
        if b:
            ratios[f"REST batch {n} poses/s vs in-process"] = b / ref[f"ik/batch {n}"][
                "poses_per_s"]
    print("\nRatios (best of 1 and 4 clients):")
    for k, v in ratios.items():
        print(f"  {k:56} {v:6.3f}")
    print(f"\nChecks before timing: {facts}")
    if final is not None:
        print(f"Stream over the whole run: {final['ticks']} ticks, {final['late_ticks']} late, "
              f"max late {1000 * final['max_late_s']:.2f} ms, controller online "
              f"{final['controller_online']}")
    findings = server.log_findings()
    print(f"Server: startup {fmt(server.startup_s, '.2f')} s, SIGINT -> exit "
          f"{describe_exit(server.returncode)} in {fmt(server.stop_s, '.2f')} s; log "
          f"{server.log_path}: {len(findings)} warning/error lines")
    for ln in findings[:5]:
        print(f"    {ln[:150]}")
    info["loadavg_end"] = loadavg()
    print(f"load average at the end (1/5/15 min): {info['loadavg_end']}")
    for p in problems:
        print(f"PROBLEM: {p}")
    if args.json:
        print(json.dumps({"machine": info, "seconds": seconds, "results": results,
                          "in_process": ref, "ratios": ratios, "checks": facts,
                          "stream": final, "server_exit": server.returncode,
                          "log_findings": findings, "problems": problems}, default=str))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
