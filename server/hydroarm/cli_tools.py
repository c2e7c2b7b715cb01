"""Deployment and session tools: ``hydroarm router | record | replay | foxglove``.

Registered from ``cli.py``; each command is a self-contained block (its own options, its own
Zenoh session), so the dashboard's wiring in ``app.py`` can change without touching these.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time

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
#: TODO(lease): replaying onto a real network must take the control lease first (and give it
#: back), like every other command source. Until that is wired, --to-network is refused unless
#: this flag says the operator knows the recording will move whatever controller listens.
I_KNOW = "--i-know-this-moves-the-arm"


def cmd_replay(args: argparse.Namespace) -> int:
    """Play a recording's setpoints back: into a private simulator, or (explicitly) a network."""
    from .record import Replayer

    _logging(args.log_level)
    config = None
    if args.to_network:
        if not args.i_know:
            print("refused: --to-network would send the recorded setpoints to whatever "
                  "controller listens there. It will need the control lease (not wired yet); "
                  f"until then add {I_KNOW} to do it anyway.", file=sys.stderr)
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
    p.add_argument("--to-network", action="store_true",
                   help="publish to --zenoh-connect/--zenoh-config instead of a private "
                        f"simulator (refused without {I_KNOW}; will need the control lease)")
    p.add_argument(I_KNOW, dest="i_know", action="store_true", help=argparse.SUPPRESS)
    _zenoh_options(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("foxglove", help="live view: a Foxglove WebSocket server")
    p.add_argument("--robot", default="hrm7", help="hrm7, hydm6, or a model file path")
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765)")
    _zenoh_options(p)
    p.set_defaults(func=cmd_foxglove)
