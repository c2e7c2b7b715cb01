"""What the TLS router adds to setpoint latency: direct versus through the router, same run.

Runs the deployment of ``deploy/`` on loopback with certificates made for the run
(``deploy/make-certs.sh``): ``hydroarm router`` (mutual TLS + access control),
``hydroarm serve --no-sim --no-console`` (the dashboard) and ``hydroarm sim`` (the controller).
Two subscribers in this process see the same ``setpoint/joints`` messages:

* direct: a client on the dashboard's own TLS listener (with the dashboard's certificate,
  like its stream process) - one TLS hop;
* routed: a client of the router (observer certificate) - dashboard -> router -> here, two TLS
  hops plus the router's access-control check.

Latency = arrival wall clock - the setpoint's ``stamp_ns`` (the same clock: one machine).
The difference of the two, per message, is what the router adds.

    python benchmarks/router.py [--seconds 10] [--rate 200]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from _common import HYDROARM, NOISE_NOTE, free_port, machine, print_machine, restore_sigint

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
ROBOT = "hrm7"


def client_config(certs: Path, cert: str, endpoint: str) -> zenoh.Config:
    cfg = zenoh.Config.from_file(str(DEPLOY / "observer.json5"))
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(certs / "ca.pem")))
    cfg.insert_json5("transport/link/tls/connect_certificate",
                     json.dumps(str(certs / f"{cert}.pem")))
    cfg.insert_json5("transport/link/tls/connect_private_key",
                     json.dumps(str(certs / f"{cert}.key")))
    return cfg


def open_when_up(cfg: zenoh.Config, timeout: float = 20.0) -> zenoh.Session:
    deadline = time.monotonic() + timeout
    while True:
        try:
            return zenoh.open(cfg)
        except zenoh.ZError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


class Arrivals:
    def __init__(self, session: zenoh.Session):
        self.session = session
        self.lock = threading.Lock()
        self.by_seq: dict[int, int] = {}

        def cb(sample):
            now = time.time_ns()
            msg = json.loads(sample.payload.to_bytes())
            with self.lock:
                self.by_seq[msg["seq"]] = now - msg["stamp_ns"]

        self.sub = session.declare_subscriber(f"hydroarm/{ROBOT}/setpoint/joints", cb)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=200.0, help="setpoint rate, Hz")
    ap.add_argument("--json", action="store_true", help="print a JSON line at the end")
    args = ap.parse_args()
    restore_sigint()
    info = machine()
    print_machine("router latency: direct vs through the TLS router", info)

    work = Path(tempfile.mkdtemp(prefix="hydroarm-router-"))
    certs = work / "certs"
    subprocess.run(["bash", str(DEPLOY / "make-certs.sh"), "-d", str(certs), "router",
                    "dashboard", "controller", "observer"], check=True, capture_output=True)
    router = f"tls/127.0.0.1:{free_port()}"
    dashboard = f"tls/127.0.0.1:{free_port()}"
    commands = {
        "router": ["router", "--zenoh-config", str(DEPLOY / "router.json5"),
                   "--zenoh-listen", router],
        "dashboard": ["serve", "--robot", ROBOT, "--no-sim", "--no-console",
                      "--port", str(free_port()), "--viser-port", str(free_port()),
                      "--rate", str(args.rate), "--zenoh-config", str(DEPLOY / "dashboard.json5"),
                      "--zenoh-listen", dashboard, "--zenoh-connect", router],
        "controller": ["sim", "--robot", ROBOT, "--zenoh-config",
                       str(DEPLOY / "controller.json5"), "--zenoh-connect", router],
    }
    procs: dict[str, subprocess.Popen] = {}
    direct = routed = None
    try:
        for name, cmd in commands.items():
            with open(work / f"{name}.log", "w") as out:
                procs[name] = subprocess.Popen([HYDROARM, *cmd], cwd=work, stdout=out,
                                               stderr=subprocess.STDOUT,
                                               env={**os.environ, "PYTHONUNBUFFERED": "1"})
            if name == "router":
                time.sleep(0.5)
        routed = Arrivals(open_when_up(client_config(certs, "observer", router)))
        direct = Arrivals(open_when_up(client_config(certs, "dashboard", dashboard)))
        time.sleep(2.0)  # warm up: links, routes, the stream settled
        with direct.lock, routed.lock:
            direct.by_seq.clear()
            routed.by_seq.clear()
        time.sleep(args.seconds)
        with direct.lock, routed.lock:
            d, r = dict(direct.by_seq), dict(routed.by_seq)
    finally:
        for s in (direct, routed):
            if s is not None:
                s.close()
        for name in ("controller", "dashboard", "router"):
            p = procs.get(name)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
    both = sorted(set(d) & set(r))
    if not both:
        print("no setpoint reached both subscribers; logs in", work, file=sys.stderr)
        return 1
    direct_ms = np.array([d[s] for s in both]) / 1e6
    routed_ms = np.array([r[s] for s in both]) / 1e6
    added_ms = routed_ms - direct_ms
    expected = args.seconds * args.rate
    print(f"\n{len(both)} setpoints seen by both ({len(d)} direct, {len(r)} routed, "
          f"~{expected:.0f} published) at {args.rate:g} Hz over {args.seconds:g} s")
    print(f"{'path':<34} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8}")
    for name, v in (("direct (dashboard listener, TLS)", direct_ms),
                    ("routed (TLS router + ACL)", routed_ms),
                    ("added by the router, per message", added_ms)):
        print(f"{name:<34} {np.percentile(v, 50):8.3f} {np.percentile(v, 99):8.3f} "
              f"{v.max():8.3f}")
    print(NOISE_NOTE.format(nproc=info["nproc"]))
    if args.json:
        print(json.dumps({"n": len(both), "rate_hz": args.rate,
                          "direct_p50_ms": float(np.percentile(direct_ms, 50)),
                          "direct_p99_ms": float(np.percentile(direct_ms, 99)),
                          "routed_p50_ms": float(np.percentile(routed_ms, 50)),
                          "routed_p99_ms": float(np.percentile(routed_ms, 99)),
                          "added_p50_ms": float(np.percentile(added_ms, 50)),
                          "added_p99_ms": float(np.percentile(added_ms, 99))}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
