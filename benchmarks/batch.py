"""Batch IK over REST: time and server memory per 10k / 100k poses, and what the stream did.

For each arm and each batch size, with and without elbows (hrm7; hydm6 has none), one
``POST /api/ik/batch`` to a real ``hydroarm serve`` (100 Hz stream, built-in simulator) while
the arm is at rest. Measured: the call's wall time (JSON both ways included), the server
front process's resident memory before and at its peak during the call (sampled every 5 ms
from /proc), and the stream's skipped and late ticks during the call (from GET /api/state,
``stream`` counters) — the stream runs in its own process, so a long batch must not touch it.
The peer in the same run: the same poses through ``arm.ik_batch`` in this process (the solve
alone, no HTTP, no JSON).

    python benchmarks/batch.py            # 10k and 100k poses, both arms
    python benchmarks/batch.py --quick    # 10k only
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from _common import Server, fmt, http_client, machine, print_machine, restore_sigint
from hydroarm import load_robot

TOKEN = "bench-token-batch"


def rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


class PeakRss:
    """The largest RSS of a process while the block runs, sampled every 5 ms."""

    def __init__(self, pid: int):
        self.pid = pid
        self.peak = 0.0
        self._stop = threading.Event()

    def __enter__(self) -> PeakRss:
        self.before = rss_mb(self.pid)
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, rss_mb(self.pid))
            time.sleep(0.005)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._t.join()


def poses(arm, n: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    q = arm.random_configurations(n, seed)
    return q, arm.fk(q)


def run_one(server: Server, arm, n: int, with_elbows: bool) -> dict:
    q, T = poses(arm, n)
    body = {"matrices": T.round(12).tolist()}
    if with_elbows:
        body["elbows"] = arm.elbow(q).tolist()
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with http_client(server.url, timeout=600) as c:
        before = c.get("/api/state", headers=auth).json()["stream"]
        with PeakRss(server.pid) as mem:
            t0 = time.perf_counter()
            r = c.post("/api/ik/batch", json=body, headers=auth)
            wall = time.perf_counter() - t0
        after = c.get("/api/state", headers=auth).json()["stream"]
    t0 = time.perf_counter()
    arm.ik_batch(T, arm.elbow(q) if with_elbows else None)
    solve = time.perf_counter() - t0
    return {"status": r.status_code, "wall_s": wall, "solve_s": solve,
            "answered": sum(r.json()["reachable"]) if r.status_code == 200 else None,
            "detail": r.json().get("detail") if r.status_code != 200 else None,
            "rss_before_mb": mem.before, "rss_peak_mb": mem.peak,
            "skipped": after["skipped_ticks"] - before["skipped_ticks"],
            "late": after["late_ticks"] - before["late_ticks"]}


def main() -> int:
    restore_sigint()
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="10k poses only")
    args = ap.parse_args()
    sizes = (10_000,) if args.quick else (10_000, 100_000)
    print_machine("Batch IK over REST: POST /api/ik/batch to hydroarm serve", machine())
    rows = []
    for robot in ("hrm7", "hydm6"):
        arm = load_robot(robot)
        with Server(100.0, robot, extra=("--token", TOKEN)) as server:
            for n in sizes:
                for with_elbows in ((False, True) if arm.redundant else (False,)):
                    rows.append((robot, n, with_elbows, run_one(server, arm, n, with_elbows)))
    print()
    print("| arm | poses | elbows | HTTP | wall s | in-process solve s (peer) | front RSS "
          "before / peak MB | MB per 100k | stream skipped / late ticks |")
    print("|---|---|---|---|---|---|---|---|---|")
    for robot, n, elbows, r in rows:
        grow = (r["rss_peak_mb"] - r["rss_before_mb"]) * 100_000 / n
        status = str(r["status"]) + ("" if r["status"] == 200 else f" ({r['detail']})")
        print(f"| {robot} | {n:,} | {'yes' if elbows else 'no'} | {status} | "
              f"{fmt(r['wall_s'], '.2f')} | {fmt(r['solve_s'], '.2f')} | "
              f"{r['rss_before_mb']:.0f} / {r['rss_peak_mb']:.0f} | {grow:.0f} | "
              f"{r['skipped']} / {r['late']} |")
    ok = all(r["skipped"] == 0 for *_, r in rows)
    print(f"\nstream untouched by the batches (no skipped tick): {'MET' if ok else 'NOT MET'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
