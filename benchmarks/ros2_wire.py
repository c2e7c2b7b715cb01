"""What one ROS 2 JointState costs the stream per tick, next to the JSON setpoint it mirrors.

Per tick the stream would publish ``/hydroarm/<robot>/joint_setpoints`` and
``actuator_setpoints`` beside its two JSON keys. This measures, for hrm7 (7 joints, 7
actuators), in one process on one Zenoh session with a subscriber peer on loopback:

* ``ros2 build+cdr``: ``joint_state(...)`` and its CDR (rosbags);
* ``ros2 put``: ``Ros2Publisher.put`` of a ready message (CDR + attachment + Zenoh put);
* ``ros2 tick``: both JointStates built and put, what a tick would add; ``ros2 tick BLOCK``
  the same with congestion control BLOCK instead of rmw_zenoh's DROP;
* the peer, same run: ``json tick``: both ``encode_setpoint`` + two plain Zenoh puts, what a
  tick costs today.

Medians and p99 over ``--n`` repetitions (default 20000), interleaved in rounds so machine noise
hits all alike, back to back (far faster than any tick rate): the samples a subscriber peer
received show what congestion control DROP loses in such bursts.
Run from the repository root: ``python benchmarks/ros2_wire.py [--n N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import time

import numpy as np
import zenoh

from hydroarm import bus, load_robot
from hydroarm.bus import ros2


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=20000)
    args = ap.parse_args()
    arm = load_robot("hrm7")
    endpoint = f"tcp/127.0.0.1:{_port()}"
    session = zenoh.open(ros2.ros2_session_config(bus.session_config(listen=[endpoint])))
    peer = zenoh.open(bus.session_config(listen=[], connect=[endpoint]))
    received = {"ros2": 0, "ros2 BLOCK": 0, "json": 0}

    def count(sample) -> None:
        key = str(sample.key_expr)
        received["json" if key.startswith(bus.PREFIX) else
                 "ros2 BLOCK" if key.startswith("0/block/") else "ros2"] += 1

    subs = [peer.declare_subscriber("**", count)]
    node = ros2.Ros2Node(session, 0, "hydroarm")
    pj = node.publisher(f"/hydroarm/{arm.id}/joint_setpoints", ros2.JOINT_STATE)
    pa = node.publisher(f"/hydroarm/{arm.id}/actuator_setpoints", ros2.JOINT_STATE)
    block = zenoh.CongestionControl.BLOCK
    bj = node.publisher("/block/joint_setpoints", ros2.JOINT_STATE, congestion_control=block)
    ba = node.publisher("/block/actuator_setpoints", ros2.JOINT_STATE, congestion_control=block)
    kj = bus.publisher(session, bus.key(arm.id, "setpoint/joints"))
    ka = bus.publisher(session, bus.key(arm.id, "setpoint/actuators"))
    time.sleep(0.5)
    q = arm.home.copy()
    x = arm.actuators(q)
    z7 = np.zeros(arm.dof)
    ready = ros2.joint_state(arm.joint_names, q, z7)

    def ros2_build() -> None:
        ros2.encode_cdr(ros2.joint_state(arm.joint_names, q, z7, stamp_ns=1), ros2.JOINT_STATE)

    def ros2_put() -> None:
        pj.put(ready)

    def ros2_tick() -> None:
        stamp = time.time_ns()
        pj.put(ros2.joint_state(arm.joint_names, q, z7, stamp_ns=stamp), stamp_ns=stamp)
        pa.put(ros2.joint_state(arm.actuator_names, x, z7, stamp_ns=stamp), stamp_ns=stamp)

    def ros2_tick_block() -> None:
        stamp = time.time_ns()
        bj.put(ros2.joint_state(arm.joint_names, q, z7, stamp_ns=stamp), stamp_ns=stamp)
        ba.put(ros2.joint_state(arm.actuator_names, x, z7, stamp_ns=stamp), stamp_ns=stamp)

    seq = [0]

    def json_tick() -> None:
        seq[0] += 1
        stamp = time.time_ns()
        kj.put(bus.encode_setpoint(robot=arm.id, seq=seq[0], stamp_ns=stamp, kind="joints",
                                   mode="hold", names=arm.joint_names, position=q, velocity=z7,
                                   units=["rad"] * arm.dof))
        ka.put(bus.encode_setpoint(robot=arm.id, seq=seq[0], stamp_ns=stamp, kind="actuators",
                                   mode="hold", names=arm.actuator_names, position=x,
                                   velocity=z7, units=["m"] * len(x)))

    cases = {"ros2 build+cdr": ros2_build, "ros2 put": ros2_put, "ros2 tick": ros2_tick,
             "ros2 tick BLOCK": ros2_tick_block, "json tick (peer)": json_tick}
    times: dict[str, list[float]] = {k: [] for k in cases}
    rounds = 20
    per = max(1, args.n // rounds)
    for _ in range(rounds):
        for name, fn in cases.items():
            for _ in range(per):
                t0 = time.perf_counter_ns()
                fn()
                times[name].append(time.perf_counter_ns() - t0)
    time.sleep(0.3)
    print(f"hrm7, {per * rounds} calls each, {os.cpu_count()} cores, shared noisy machine: "
          "medians and p99, not means")
    out = {}
    for name, ts in times.items():
        a = np.asarray(ts) / 1000.0
        out[name] = {"p50_us": float(np.median(a)), "p99_us": float(np.percentile(a, 99))}
        print(f"  {name:18s} p50 {out[name]['p50_us']:7.1f} us   p99 {out[name]['p99_us']:7.1f} us")
    ratio = out["ros2 tick"]["p50_us"] / out["json tick (peer)"]["p50_us"]
    print(f"  ros2 tick / json tick (p50): {ratio:.2f}")
    sent = {"ros2": 3 * per * rounds, "ros2 BLOCK": 2 * per * rounds, "json": 2 * per * rounds}
    print("  samples the peer received: " + ", ".join(
        f"{k} {received[k]} of {sent[k]}" for k in sent)
        + "\n  (ros2: rmw_zenoh's congestion control, DROP; ros2 BLOCK and json: BLOCK)")
    print(json.dumps({**out, "received": received, "sent": sent}))
    node.close()
    for s in subs:
        s.undeclare()
    peer.close()
    session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
