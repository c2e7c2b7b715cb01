"""Wiring: `hydroarm serve` (dashboard, REST, stream, built-in simulator) and `hydroarm sim`."""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import threading
import time

log = logging.getLogger("hydroarm")

DEFAULT_ZENOH = "tcp/127.0.0.1:7447"


def add_commands(sub) -> None:
    p = sub.add_parser("serve", help="dashboard, REST API, setpoint stream, simulated controller")
    _common(p)
    p.add_argument("--host", default="127.0.0.1", help="REST/console bind address")
    p.add_argument("--port", type=int, default=8000, help="REST/console port (default 8000)")
    p.add_argument("--rate", type=float, default=100.0, help="setpoint rate, Hz (1..1000+)")
    p.add_argument("--no-sim", action="store_true",
                   help="don't start the built-in simulated controller")
    p.add_argument("--no-console", action="store_true", help="REST and stream only, no 3D view")
    p.add_argument("--viser-port", type=int, default=8080, help="3D view websocket port")
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("sim", help="the simulated hydraulic controller alone")
    _common(p)
    p.add_argument("--state-rate", type=float, default=100.0, help="state rate, Hz")
    p.add_argument("--watchdog", type=float, default=0.25, help="hold after this many s "
                                                                "without setpoints")
    p.set_defaults(func=cmd_sim)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="hrm7", help="hrm7, hydm6, or a model file path")
    p.add_argument("--zenoh-listen", action="append", metavar="ENDPOINT",
                   help=f"Zenoh endpoint to listen on (repeatable; serve default {DEFAULT_ZENOH})")
    p.add_argument("--zenoh-connect", action="append", metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to (repeatable), e.g. a router")
    p.add_argument("--zenoh-config", metavar="FILE", help="a Zenoh JSON5 config file")
    p.add_argument("--log-level", default="INFO")


def _logging(level: str) -> None:
    logging.basicConfig(level=level.upper(), format="%(asctime)s %(levelname)s %(name)s: "
                                                    "%(message)s")


def _wait_for_signal() -> None:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.wait(0.5):
        pass


def cmd_sim(args: argparse.Namespace) -> int:
    from . import bus, load_robot
    from .sim import SimSettings, SimulatedController

    _logging(args.log_level)
    arm = load_robot(args.robot)
    connect = args.zenoh_connect if args.zenoh_connect or args.zenoh_config else [DEFAULT_ZENOH]
    cfg = bus.session_config(listen=args.zenoh_listen or [], connect=connect,
                             config_file=args.zenoh_config)
    sim = SimulatedController(arm, cfg, SimSettings(rate_hz=args.state_rate,
                                                    watchdog_s=args.watchdog))
    sim.start()
    log.info("sim for %s connected to %s; Ctrl-C to stop", arm.id, connect)
    try:
        _wait_for_signal()
    finally:
        sim.stop()
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    t0 = time.monotonic()
    import uvicorn

    from . import bus, load_robot
    from .api import create_app
    from .service import ControlService
    from .sim import SimulatedController

    _logging(args.log_level)
    arm = load_robot(args.robot)
    listen = args.zenoh_listen or ([] if args.zenoh_config else [DEFAULT_ZENOH])
    cfg = bus.session_config(listen=listen, connect=args.zenoh_connect,
                             config_file=args.zenoh_config)
    service = ControlService(arm, cfg, rate_hz=args.rate)
    sim = None
    try:
        service.start()
    except RuntimeError as exc:
        log.error("%s (is another hydroarm or Zenoh peer using %s?)", exc, listen)
        return 1
    console = None
    try:
        if not args.no_sim:
            if not listen:
                log.error("the built-in simulator needs a --zenoh-listen endpoint to join")
                return 1
            sim_cfg = bus.session_config(listen=[], connect=[listen[0]])
            sim = SimulatedController(arm, sim_cfg).start()
        if not args.no_console:
            from .console import Console
            console = Console(service, host=args.host, port=args.viser_port).start()
        app = create_app(service, console)
        server = uvicorn.Server(uvicorn.Config(app, host=args.host, port=args.port,
                                               log_level="warning"))
        log.info("robot %s; Zenoh listening on %s; simulator %s", arm.id, listen or "(config)",
                 "built in" if sim else "external (--no-sim)")
        url = f"http://{args.host}:{args.port}/"
        log.info("console: %s   REST docs: %sdocs   (ready in %.1f s)", url, url,
                 time.monotonic() - t0)
        with contextlib.suppress(KeyboardInterrupt):  # uvicorn re-raises SIGINT after shutdown
            server.run()
    finally:
        if console is not None:
            console.stop()
        service.stop()
        if sim is not None:
            sim.stop()
    return 0
