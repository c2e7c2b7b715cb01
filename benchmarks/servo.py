"""Servo (rate control) benchmark: the per-tick cost of following a tool twist at 1 kHz, with
the per-tick cost of ordinary position tracking as the peer, in the same run.

One question: what does a tick of the stream's motion core cost when the operator flies the
tool with a stick (``Tracker.step`` in rate mode: the servo's look-ahead, the exact IK of the
integrated pose, the jerk-limited rate profile, then the generator following it), against a
tick of tracking a joint target (``Tracker.step`` toward a far target: ruckig in actuator
space)? Both run in this process, interleaved block by block (``--block`` ticks each) so the
machine's noise falls on both alike; each block starts again from home, the twist re-sent
every 20 ticks (a 50 Hz stick), a direction per block from a fixed set. The numbers are wall
times of ``step()`` alone: medians, p90 and p99 in microseconds, and the ratio of the medians.

Also reported, because they decide whether 1 kHz fits: the share of servo ticks over 1 ms.
And what the singularity thresholds (``motion.servo.SINGULARITY``) mean on these arms: the
share of random in-limit configurations whose watched Jacobian's condition number is past
``slow`` and past ``stop``, with MoveIt Servo's defaults (17, 30) as the peer.

Run from the repository root::

    python benchmarks/servo.py            # ~30 s
    python benchmarks/servo.py --quick    # a few seconds
    python benchmarks/servo.py --json     # also one JSON object as the last line
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from _common import fmt, loadavg, machine, print_machine, stats, time_each
from hydroarm import load_robot
from hydroarm.motion import RateCommand, Tracker
from hydroarm.motion.servo import DEFAULT_SINGULARITY, SINGULARITY, elbow_gradient

RATE_HZ = 1000.0
RESEND_TICKS = 20  # a 50 Hz stick at 1 kHz
#: Twists per block (m/s, base frame): short enough that a block stays clear of the limits.
TWISTS = [(0.03, -0.02, 0.025), (-0.02, 0.03, 0.0), (0.0, 0.0, -0.03), (0.02, 0.02, 0.02)]


def servo_block(arm, n: int, k: int) -> np.ndarray:
    tr = Tracker(arm, RATE_HZ, arm.home)
    tr.step()
    cmd = RateCommand(linear=TWISTS[k % len(TWISTS)])
    count = [0]

    def tick():
        if count[0] % RESEND_TICKS == 0:
            tr.rate(cmd)
        count[0] += 1
        tr.step()
    return time_each(tick, n)


def tracking_block(arm, n: int, k: int) -> np.ndarray:
    tr = Tracker(arm, RATE_HZ, arm.home)
    tr.step()
    q = arm.home.copy()
    q[0] += 0.6 if k % 2 == 0 else -0.6  # a long move: still going at the end of the block
    q[1] += 0.1
    assert arm.within_limits(q)
    tr.track(q)
    return time_each(tr.step, n)


def run(arm_id: str, seconds: float, block: int) -> dict:
    arm = load_robot(arm_id)
    servo_block(arm, 50, 0), tracking_block(arm, 50, 0)  # warm-up (imports, caches)
    servo, track = [], []
    blocks = max(2, int(seconds * RATE_HZ / (2 * block)))
    for k in range(blocks):
        servo.append(servo_block(arm, block, k))
        track.append(tracking_block(arm, block, k))
    s, t = np.concatenate(servo) * 1e6, np.concatenate(track) * 1e6
    return {"arm": arm_id, "blocks": blocks, "block_ticks": block,
            "servo_us": stats(s), "tracking_us": stats(t),
            "ratio_p50": float(np.median(s) / np.median(t)),
            "servo_over_1ms": float(np.mean(s > 1000.0)),
            "tracking_over_1ms": float(np.mean(t > 1000.0))}


def conditioning(arm_id: str, n: int) -> list[dict]:
    """Share of the workspace past each threshold, per watched Jacobian."""
    arm = load_robot(arm_id)
    Q = arm.random_configurations(n, 1)  # uniform in the joint box, inside every stroke
    J = arm.jacobian(Q)
    rows = [("J", np.linalg.cond(J))]
    if arm.redundant:  # the held elbow: J with the z4 row
        Jz = np.concatenate([J, np.stack([elbow_gradient(arm, q) for q in Q])[:, None]], axis=1)
        rows.append(("J+z4", np.linalg.cond(Jz)))
    out = []
    for name, c in rows:
        th = SINGULARITY.get((arm_id, name), DEFAULT_SINGULARITY)
        out.append({"arm": arm_id, "jacobian": name, "n": n, "slow": th.slow, "stop": th.stop,
                    "p50": float(np.median(c)), "p90": float(np.percentile(c, 90)),
                    "past_slow": float(np.mean(c > th.slow)),
                    "past_stop": float(np.mean(c > th.stop)),
                    "past_moveit_slow": float(np.mean(c > DEFAULT_SINGULARITY.slow)),
                    "past_moveit_stop": float(np.mean(c > DEFAULT_SINGULARITY.stop))})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a few seconds")
    ap.add_argument("--seconds", type=float, default=12.0, help="ticks per arm, in stream s")
    ap.add_argument("--block", type=int, default=600, help="ticks per interleaved block")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    seconds = 2.0 if args.quick else args.seconds
    info = machine()
    print_machine("servo benchmark: per-tick cost of rate control vs position tracking, 1 kHz",
                  info)
    results = [run(a, seconds, args.block) for a in ("hydm6", "hrm7")]
    print(f"\n{'arm':6} {'mode':22} {'ticks':>7} {'p50 us':>8} {'p90 us':>8} {'p99 us':>8} "
          f"{'>1 ms':>6}")
    for r in results:
        for label, key, over in (("servo (twist, 50 Hz)", "servo_us", "servo_over_1ms"),
                                 ("tracking (joint move)", "tracking_us", "tracking_over_1ms")):
            st = r[key]
            print(f"{r['arm']:6} {label:22} {st['n']:7d} {fmt(st['p50'], '.0f'):>8} "
                  f"{fmt(st['p90'], '.0f'):>8} {fmt(st['p99'], '.0f'):>8} "
                  f"{100 * r[over]:5.1f}%")
        print(f"{r['arm']:6} servo / tracking median: {r['ratio_p50']:.2f}x")
    cond = [r for a in ("hydm6", "hrm7") for r in conditioning(a, 500 if args.quick else 3000)]
    print("\nsingularity thresholds: share of random in-limit configurations past them "
          f"(MoveIt Servo's {DEFAULT_SINGULARITY.slow:g}/{DEFAULT_SINGULARITY.stop:g} as the peer)")
    print(f"{'arm':6} {'jacobian':8} {'cond p50':>8} {'p90':>7} {'slow':>5} {'stop':>5} "
          f"{'>slow':>6} {'>stop':>6} {'>17':>6} {'>30':>6}")
    for r in cond:
        print(f"{r['arm']:6} {r['jacobian']:8} {r['p50']:8.1f} {r['p90']:7.1f} {r['slow']:5.0f} "
              f"{r['stop']:5.0f} {100 * r['past_slow']:5.1f}% {100 * r['past_stop']:5.1f}% "
              f"{100 * r['past_moveit_slow']:5.1f}% {100 * r['past_moveit_stop']:5.1f}%")
    print(f"\nload average at end (1/5/15 min): {loadavg()}")
    if args.json:
        print(json.dumps({"machine": info, "results": results, "conditioning": cond}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
