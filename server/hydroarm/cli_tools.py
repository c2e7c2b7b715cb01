"""Deployment and session tools: ``hydroarm router | record | replay | foxglove``.

Registered from ``cli.py``; each command is a self-contained block (its own options, its own
Zenoh session), so the dashboard's wiring in ``app.py`` can change without touching these.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path

log = logging.getLogger("hydroarm")

DEFAULT_ZENOH = "tcp/127.0.0.1:7447"


def _zenoh_options(p: argparse.ArgumentParser, *, listen: bool = False) -> None:
    if listen:
        p.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                       help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_ZENOH} "
                        "without --zenoh-config)")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="a Zenoh JSON5 config file (e.g. deploy/observer.json5)")
    p.add_argument("--log-level", default="INFO")


def _logging(level: str) -> None:
    logging.basicConfig(level=level.upper(), stream=sys.stdout,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def _client_config(args: argparse.Namespace):
    """A session config for a tool that dials the dashboard or a router."""
    from . import bus

    if args.zenoh_config:
        return bus.session_config(config_file=args.zenoh_config, connect=args.zenoh_connect,
                                  listen=getattr(args, "zenoh_listen", None))
    return bus.session_config(listen=[], connect=args.zenoh_connect or [DEFAULT_ZENOH])


def _wait_for_signal(stop: threading.Event | None = None) -> None:
    """Block until SIGINT/SIGTERM (or ``stop`` is set)."""
    stop = stop or threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.wait(0.2):
        pass


# -- router ----------------------------------------------------------------------------------
def cmd_router(args: argparse.Namespace) -> int:
    """A Zenoh router (the Python session in router mode): TLS and access control come from
    its config file, e.g. ``deploy/router.json5``."""
    from . import bus

    _logging(args.log_level)
    if args.zenoh_config:
        cfg = bus.session_config(config_file=args.zenoh_config, listen=args.zenoh_listen,
                                 connect=args.zenoh_connect)
    else:
        cfg = bus.session_config(mode="router", listen=args.zenoh_listen or [DEFAULT_ZENOH],
                                 connect=args.zenoh_connect or [])
    cfg.insert_json5("mode", json.dumps("router"))
    try:
        session = bus.open_session(cfg)
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    listen = json.loads(cfg.get_json("listen/endpoints"))
    log.info("zenoh router %s listening on %s; Ctrl-C to stop", session.info.zid(), listen)
    try:
        _wait_for_signal()
    finally:
        session.close()
    return 0


# -- record ----------------------------------------------------------------------------------
def cmd_record(args: argparse.Namespace) -> int:
    """Record ``hydroarm/<robot>/**`` and the liveliness tokens to MCAP until Ctrl-C."""
    from .record import SessionRecorder

    _logging(args.log_level)
    try:
        rec = SessionRecorder(args.robot, _client_config(args), args.out).start()
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    print(f"recording {args.robot} to {args.out}; Ctrl-C to stop", flush=True)
    try:
        _wait_for_signal()
    finally:
        counts = rec.stop()
    print(json.dumps({"file": args.out, "messages": counts}, indent=1), flush=True)
    return 0


# -- replay ----------------------------------------------------------------------------------
#: Replaying onto a real network goes through a running dashboard (``--to-dashboard URL``): the
#: replay takes its control lease and sends the recorded joints as targets, so the dashboard's
#: stream stays the one publisher and its limits, e-stop and audit trail apply. Publishing the
#: recorded setpoints straight onto a network (``--to-network``) bypasses all of that: refused
#: unless this flag says the operator means it (and no dashboard drives that robot).
I_KNOW = "--i-know-this-moves-the-arm"
#: Targets per second when replaying through a dashboard (its generator smooths between them).
REPLAY_TARGET_HZ = 20.0


def replay_through_dashboard(path: str, url: str, token: str, speed: float = 1.0,
                             progress=None) -> dict:
    """Fly a recording's commanded joints on the arm a dashboard drives: take the lease, send
    the recorded joint setpoints as targets at REPLAY_TARGET_HZ of recorded time, hold and
    release at the end. Every target goes through the dashboard's authority and limits; an
    e-stop or a take-over ends the replay (its refusal is returned)."""
    import httpx

    from .record import read_recording

    rec = read_recording(path)
    robot = rec.robot
    joints = [m for m in rec.messages if m[0].topic.endswith("/setpoint/joints")]
    if not joints:
        raise ValueError(f"{path}: no setpoint/joints messages to replay")
    msgs = [json.loads(m.data) for _, m in joints]
    with httpx.Client(base_url=url, timeout=10, trust_env=False,
                      headers={"Authorization": f"Bearer {token}"}) as api:
        info = api.get("/api/robot")
        info.raise_for_status()
        if robot is not None and info.json()["id"] != robot:
            raise ValueError(f"the recording is of {robot}; the dashboard drives "
                             f"{info.json()['id']}")
        r = api.post("/api/control", json={"holder": f"replay {Path(path).name}"})
        if r.status_code != 200:
            raise RuntimeError(f"no control lease: {r.json().get('reason', r.text)}")
        lease = {"X-Hydroarm-Lease": r.json()["lease"]}
        t0_rec, t0 = msgs[0]["stamp_ns"] * 1e-9, time.monotonic()
        period, next_t, sent, refused = 1.0 / REPLAY_TARGET_HZ, 0.0, 0, None
        try:
            for m in msgs:
                t_rec = m["stamp_ns"] * 1e-9 - t0_rec
                if t_rec < next_t and m is not msgs[-1]:
                    continue
                next_t = t_rec + period
                delay = t0 + t_rec / speed - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                r = api.post("/api/target", headers=lease, json={"joints": m["position"]})
                if r.status_code != 200:
                    refused = r.json()
                    break
                sent += 1
                if progress is not None:
                    progress(t_rec, msgs[-1]["stamp_ns"] * 1e-9 - t0_rec, sent)
        finally:
            api.delete("/api/control", headers=lease)
    return {"targets_sent": sent, "setpoints_in_file": len(msgs), "refused": refused}


def cmd_replay(args: argparse.Namespace) -> int:
    """Play a recording's setpoints back: into a private simulator, or (explicitly) a network."""
    from .record import Replayer

    _logging(args.log_level)
    config = None
    if args.to_dashboard:
        token = args.token or os.environ.get("HYDROARM_TOKEN")
        if not token:
            print("--to-dashboard needs the dashboard's token (--token or HYDROARM_TOKEN)",
                  file=sys.stderr)
            return 2
        try:
            out = replay_through_dashboard(
                args.file, args.to_dashboard, token, args.speed,
                lambda t, d, n: print(f"  {t:7.2f} / {d:.2f} s  {n} targets", flush=True))
        except (OSError, ValueError, RuntimeError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        print(json.dumps(out), flush=True)
        return 0 if out["refused"] is None else 1
    if args.to_network:
        if not args.i_know:
            print("refused: --to-network would publish the recorded setpoints to whatever "
                  "controller listens there, past every dashboard's lease, limits and e-stop. "
                  "Use --to-dashboard URL (the replay takes the control lease and the "
                  f"dashboard flies it), or add {I_KNOW} if you really mean it.",
                  file=sys.stderr)
            return 2
        if not (args.zenoh_connect or args.zenoh_config):
            print("--to-network needs --zenoh-connect or --zenoh-config", file=sys.stderr)
            return 2
        config = _client_config(args)
    try:
        replayer = Replayer(args.file, speed=args.speed, config=config, robot=args.robot)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    where = ("a private simulator on " + replayer.endpoint) if replayer.private else \
        "the network (no simulator started)"
    print(f"replaying {len(replayer.items)} messages of {replayer.arm.id} from {args.file} at "
          f"{args.speed:g}x into {where}", flush=True)

    def progress(t: float, duration: float, sent: int) -> None:
        print(f"  {t:7.2f} / {duration:.2f} s  {sent} sent", flush=True)

    try:
        replayer.start()
        sent = replayer.play(progress)
        time.sleep(0.3)  # let the simulator settle on the last setpoint
        summary = {"sent": sent, "setpoints": len(replayer.setpoints)}
        if replayer.private and replayer.states and replayer.setpoints:
            last_cmd = replayer.setpoints[-1]["position"]
            q = replayer.states[-1]["joints"]["position"]
            summary["sim_final_error_rad"] = max(abs(a - b) for a, b in zip(q, last_cmd,
                                                                            strict=True))
            summary["sim_mode"] = replayer.states[-1]["mode"]
        print(json.dumps(summary), flush=True)
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    finally:
        replayer.stop()
    return 0


# -- foxglove --------------------------------------------------------------------------------
def cmd_foxglove(args: argparse.Namespace) -> int:
    """A Foxglove WebSocket server showing the robot's Zenoh traffic and frames, until Ctrl-C."""
    from .foxglove import FoxgloveBridge

    _logging(args.log_level)
    try:
        bridge = FoxgloveBridge(args.robot, _client_config(args), host=args.host,
                                port=args.port).start()
    except RuntimeError as exc:
        log.error("%s", exc)
        return 1
    print(f"Foxglove: open ws://{args.host}:{bridge.port} in Foxglove "
          "(Open connection > Foxglove WebSocket); Ctrl-C to stop", flush=True)
    try:
        _wait_for_signal()
    finally:
        bridge.stop()
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("router", help="a Zenoh router (TLS and access control from its config)")
    _zenoh_options(p, listen=True)
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("record", help="record a robot's Zenoh traffic to an MCAP file")
    p.add_argument("--robot", default="hrm7", help="hrm7, hydm6, or a model file path")
    p.add_argument("--out", required=True, metavar="FILE.mcap")
    _zenoh_options(p)
    p.set_defaults(func=cmd_record)

    p = sub.add_parser("replay", help="play a recording back into a private simulator")
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--speed", type=float, default=1.0, help="1 = recorded pace, 2 = twice ...")
    p.add_argument("--robot", default=None, help="default: the robot named in the recording")
    p.add_argument("--to-dashboard", metavar="URL", default=None,
                   help="fly the recording on the arm a running dashboard drives (e.g. "
                        "http://127.0.0.1:8000): takes its control lease, sends the recorded "
                        "joints as targets; needs --token or HYDROARM_TOKEN")
    p.add_argument("--token", default=None, help="the dashboard's token (for --to-dashboard)")
    p.add_argument("--to-network", action="store_true",
                   help="publish the recorded setpoints straight to --zenoh-connect/"
                        f"--zenoh-config (bypasses every dashboard: refused without {I_KNOW})")
    p.add_argument(I_KNOW, dest="i_know", action="store_true", help=argparse.SUPPRESS)
    _zenoh_options(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("foxglove", help="live view: a Foxglove WebSocket server")
    p.add_argument("--robot", default="hrm7", help="hrm7, hydm6, or a model file path")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    _zenoh_options(p)
    p.set_defaults(func=cmd_foxglove)
