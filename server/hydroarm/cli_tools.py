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


def add_commands(sub) -> None:
    p = sub.add_parser("router", help="a Zenoh router (TLS and access control from its config)")
    _zenoh_options(p, listen=True)
    p.set_defaults(func=cmd_router)
