"""What ``serve --ros2`` costs the setpoint stream at 1 kHz, next to the same stream without it.

Rounds alternate ``hydroarm serve --no-console --rate 1000`` without and with ``--ros2
--ros2-forward-topic /forward_position_controller/commands`` (built-in simulator, the arm
kept moving by a target every second, alternating between two configurations). Per round,
over ``--window`` seconds:

* from the stream's own status: ticks the stream published late (more than half a period
  after its deadline) and ticks it skipped, over the window; with ``--ros2`` the bridge's
  per-tick timings (``stream.ros2``: ``prepare`` = building the CDR before the deadline,
  ``publish`` = stamping and putting the three ROS samples after the JSON puts), medians of
  the per-second p50s and the largest p99/max;
* from a subscriber in this process: the JSON ``setpoint/joints`` stamps (taken by the stream
  at each deadline): interval jitter ``|interval - 1 ms|`` p50/p99/max and gaps in ``seq``;
  the fraction of ticks in motion; with ``--ros2`` how many ``joint_setpoints`` samples
  arrived and whether each equals the JSON of its tick;
* CPU use of the stream process (% of one core).

The peer in the same run is the round without ``--ros2``. Run from the repository root:
``python benchmarks/ros2_stream.py [--window 8] [--rounds 2]``.
"""

from __future__ import annotations

import argparse
import os
import struct
import tempfile
import time

import numpy as np
import zenoh

from _common import (
    CpuMeter,
    Server,
    fmt,
    http_client,
    loadavg,
    machine,
    print_machine,
    restore_sigint,
    stats,
)
from hydroarm import bus, load_robot
from hydroarm.bus import ros2

TOKEN = "bench-token-0123456789"
FORWARD = "/forward_position_controller/commands"


class Listener:
    """JSON setpoints and ROS joint_setpoints as they arrive: the callbacks only keep the
    bytes (decoded after the window), so this peer never holds up the stream's sends."""

    def __init__(self, endpoint: str, robot: str):
        self.session = zenoh.open(bus.session_config(listen=[], connect=[endpoint]))
        self._json: list[bytes] = []
        self._ros: list[bytes] = []
        self._subs = [
            self.session.declare_subscriber(bus.key(robot, "setpoint/joints"),
                                            lambda s: self._json.append(s.payload.to_bytes())),
            self.session.declare_subscriber(
                ros2.topic_key(0, f"/hydroarm/{robot}/joint_setpoints", ros2.JOINT_STATE),
                lambda s: self._ros.append(s.payload.to_bytes()))]

    def take(self) -> tuple[list, list]:
        """(seq, stamp, position, velocity) per JSON setpoint, (stamp, position) per ROS one."""
        raw_json, raw_ros = self._json, self._ros
        self._json, self._ros = [], []
        json_msgs = [(m["seq"], m["stamp_ns"], m["position"], m["velocity"])
                     for m in map(bus.decode, raw_json)]
        ros_msgs = []
        for payload in raw_ros:
            sec, nsec = struct.unpack_from("<iI", payload, 4)
            msg = ros2.decode_cdr(payload, ros2.JOINT_STATE)
            ros_msgs.append((sec * 1_000_000_000 + nsec, msg.position.tolist()))
        return json_msgs, ros_msgs

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


def one_round(with_ros2: bool, window: float) -> dict:
    arm = load_robot("hrm7")
    extra = ["--ros2", "--ros2-forward-topic", FORWARD] if with_ros2 else []
    server = Server(1000.0, extra=extra)
    with server:
        listener = Listener(server.endpoint, arm.id)
        http = http_client(server.url)
        http.headers["Authorization"] = f"Bearer {TOKEN}"
        lease = http.post("/api/control", json={"holder": "bench"}).json()["lease"]
        http.headers["X-Hydroarm-Lease"] = lease
        a, b = arm.home.copy(), arm.home.copy()
        b[0] += 0.4
        b[2] -= 0.3
        time.sleep(1.0)
        st0 = http.get("/api/state").json()
        cpu = CpuMeter(st0["stream"]["pid"])
        listener.take()
        summaries = []
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < window:
            http.post("/api/target", json={"joints": (b if k % 2 == 0 else a).tolist()})
            k += 1
            time.sleep(1.0)
            summary = http.get("/api/state").json()["stream"].get("ros2")
            if summary:
                summaries.append(summary)
        st1 = http.get("/api/state").json()
        cpu_pct = cpu.percent()
        json_msgs, ros_msgs = listener.take()
        listener.close()
        http.close()
    seqs = np.array([m[0] for m in json_msgs])
    stamps = np.array([m[1] for m in json_msgs], dtype=np.int64)
    jitter_us = np.abs(np.diff(stamps) / 1e3 - 1000.0)
    by_stamp = {m[1]: m[2] for m in json_msgs}
    equal = sum(1 for stamp, pos in ros_msgs if by_stamp.get(stamp) == pos)
    s0, s1 = st0["stream"], st1["stream"]
    out = {
        "ros2": with_ros2, "ticks": s1["ticks"] - s0["ticks"],
        "late": s1["late_ticks"] - s0["late_ticks"],
        "skipped": s1["skipped_ticks"] - s0["skipped_ticks"],
        "seq_gaps": int(np.sum(np.diff(seqs) - 1)) if seqs.size > 1 else None,
        "jitter_us": stats(jitter_us), "cpu_pct": cpu_pct,
        "moving": float(np.mean([any(v != 0 for v in m[3]) for m in json_msgs])),
        "json_received": len(json_msgs), "ros_received": len(ros_msgs), "ros_equal": equal,
    }
    if summaries:
        out["prepare_us"] = {"p50": float(np.median([s["prepare_us"]["p50"] for s in summaries])),
                             "p99": max(s["prepare_us"]["p99"] for s in summaries),
                             "max": max(s["prepare_us"]["max"] for s in summaries)}
        out["publish_us"] = {"p50": float(np.median([s["publish_us"]["p50"] for s in summaries])),
                             "p99": max(s["publish_us"]["p99"] for s in summaries),
                             "max": max(s["publish_us"]["max"] for s in summaries)}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--window", type=float, default=8.0, help="seconds measured per round")
    ap.add_argument("--rounds", type=int, default=2, help="pairs of rounds (without, with)")
    args = ap.parse_args()
    restore_sigint()
    os.environ["HYDROARM_TOKEN"] = TOKEN
    os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="hydroarm-bench-cache-")
    os.environ.pop("ROS_DOMAIN_ID", None)
    print_machine("serve --ros2 at 1 kHz: the stream's extra per-tick cost", machine())
    rows = []
    for _ in range(args.rounds):
        for with_ros2 in (False, True):
            rows.append(one_round(with_ros2, args.window))
            r = rows[-1]
            print(f"{'--ros2' if r['ros2'] else 'JSON only':>9}: ticks {r['ticks']}, late "
                  f"{r['late']}, skipped {r['skipped']}, seq gaps {r['seq_gaps']}, stamp "
                  f"jitter p50/p99/max {fmt(r['jitter_us']['p50'], '.1f')}/"
                  f"{fmt(r['jitter_us']['p99'], '.1f')}/{fmt(r['jitter_us']['max'], '.0f')} us,"
                  f" stream CPU {r['cpu_pct']:.0f} %, moving {100 * r['moving']:.0f} %",
                  flush=True)
            if r["ros2"]:
                p, q = r["prepare_us"], r["publish_us"]
                print(f"           before the deadline (CDR) p50/p99/max {p['p50']:.1f}/"
                      f"{p['p99']:.1f}/{p['max']:.0f} us; after it (3 puts) "
                      f"{q['p50']:.1f}/{q['p99']:.1f}/{q['max']:.0f} us; joint_setpoints "
                      f"received {r['ros_received']} of {r['json_received']} JSON ticks, "
                      f"{r['ros_equal']} equal to their tick's JSON", flush=True)
    print(f"load average at end: {loadavg()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
