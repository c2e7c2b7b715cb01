"""Wiring: `hydroarm serve` (dashboard, REST, stream, built-in simulator) and `hydroarm sim`.

The program's entry points own the process-wide settings: the stream process sets its own
scheduling (``hydroarm.stream.process``); nothing here changes the interpreter of the front.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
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
    p.add_argument("--viser-port", type=int, default=0,
                   help="loopback port of the 3D view's own server (default: any free one); "
                        "browsers reach it only through the console page")
    p.add_argument("--token", default=None,
                   help="access token (default: $HYDROARM_TOKEN, else a random one, printed)")
    p.add_argument("--allowed-host", action="append", default=[], metavar="NAME",
                   help="a Host name browsers may use besides the bound address and "
                        "localhost (repeatable)")
    p.add_argument("--lease-ttl", type=float, default=5.0,
                   help="the control lease lapses after this many s without a command or "
                        "renewal (default 5)")
    p.add_argument("--controller-timeout", type=float, default=1.0,
                   help="hold when the controller's state is older than this, s (default 1)")
    p.add_argument("--rate-timeout", type=float, default=0.1,
                   help="dead-man of rate commands (command/twist, command/joint_rates, the "
                        "console's stick): stop, jerk-limited, after this many s without "
                        "one (default 0.1)")
    p.add_argument("--stream-cpu", default="auto",
                   help="CPU for the stream process: auto (the last one, with 2 or more), "
                        "none, or a number")
    p.add_argument("--stream-scheduling", default="auto", choices=("auto", "fifo", "nice", "none"),
                   help="stream priority: auto = SCHED_FIFO if permitted, else nice -10")
    p.add_argument("--record", metavar="FILE.mcap", default=None,
                   help="record every message of the robot to an MCAP file (its own process)")
    p.add_argument("--foxglove", metavar="PORT", type=int, nargs="?", const=8765, default=None,
                   help="serve a Foxglove WebSocket live view on 127.0.0.1:PORT (default 8765)")
    p.add_argument("--ros2", action="store_true",
                   help="also a ROS 2 node over rmw_zenoh (domain $ROS_DOMAIN_ID, default 0): "
                        "setpoint topics, /robot_description, /joint_states in, e-stop both ways")
    p.add_argument("--ros2-forward-topic", default="", metavar="TOPIC",
                   help="with --ros2: the commanded joints (URDF order) as Float64MultiArray "
                        "every tick, e.g. /forward_position_controller/commands")
    p.add_argument("--scene", metavar="FILE.toml", default=None,
                   help="ground height and keep-out zones (boxes, spheres, vertical cylinders) "
                        "every target and tick is checked against (default: the floor only; "
                        "change it later with PUT /api/scene)")
    p.add_argument("--envelope-margin", type=float, default=0.05, metavar="M",
                   help="clearance kept between the arm and the ground or a zone, m "
                        "(default 0.05): the speed falls to 0 at it, targets inside it are "
                        "refused")
    p.add_argument("--no-envelope", action="store_true",
                   help="no collision checking at all (a bare test bench only)")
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


def _stream_cpu(value: str) -> int | str | None:
    if value == "auto":
        return "auto"
    if value == "none":
        return None
    try:
        return int(value)
    except ValueError:
        raise SystemExit(f"--stream-cpu must be auto, none or a CPU number, got {value!r}") \
            from None


def _ros2_options(args: argparse.Namespace) -> dict:
    """The stream's ROS 2 settings from ``--ros2*`` and ``ROS_DOMAIN_ID`` (checked here)."""
    if not args.ros2:
        if args.ros2_forward_topic:
            raise SystemExit("--ros2-forward-topic needs --ros2")
        return {}
    from .bus import ros2

    try:
        forward = ros2.resolve_topic(args.ros2_forward_topic) if args.ros2_forward_topic else ""
        return dict(ros2=True, ros2_domain_id=ros2.domain_id_from_env(),
                    ros2_forward_topic=forward)
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def cmd_serve(args: argparse.Namespace) -> int:
    t0 = time.monotonic()
    import uvicorn

    from . import bus, load_robot
    from .api import create_app
    from .api.auth import AccessPolicy, new_token
    from .dashboard import Dashboard
    from .envelope import Scene, SceneError
    from .sim import SimProcess
    from .stream.client import StreamError
    from .stream.protocol import loopback_form, stream_zenoh_config

    _logging(args.log_level)
    arm = load_robot(args.robot)
    try:
        scene = Scene.from_toml(args.scene) if args.scene else Scene()
    except SceneError as exc:
        log.error("--scene %s: %s", args.scene, exc)
        return 2
    if not args.envelope_margin >= 0:
        log.error("--envelope-margin must be >= 0 m, got %s", args.envelope_margin)
        return 2
    listen = args.zenoh_listen or ([] if args.zenoh_config else [DEFAULT_ZENOH])
    cfg = bus.session_config(listen=listen, connect=args.zenoh_connect,
                             config_file=args.zenoh_config)
    token = args.token or os.environ.get("HYDROARM_TOKEN") or new_token()
    stream_options = _ros2_options(args)
    if not args.rate_timeout > 0:
        raise SystemExit("--rate-timeout must be positive")
    stream_options["rate_timeout_s"] = args.rate_timeout
    dashboard = Dashboard(arm, cfg, rate_hz=args.rate, lease_ttl_s=args.lease_ttl,
                          controller_timeout_s=args.controller_timeout,
                          stream_cpu=_stream_cpu(args.stream_cpu),
                          scheduling=args.stream_scheduling, log_level=args.log_level,
                          stream_options=stream_options,
                          scene=scene, envelope_margin=args.envelope_margin,
                          envelope=not args.no_envelope)
    try:
        dashboard.start()
    except (RuntimeError, StreamError) as exc:
        log.error("%s (is another hydroarm or Zenoh peer using %s?)", exc, listen)
        return 1
    sim = console = None
    extras = []  # recorder and Foxglove bridge: processes of their own
    try:
        loopback = [loopback_form(ep) for ep in listen] or None
        if args.record:
            from .record import start_recorder_process

            extras.append(start_recorder_process(args.robot, cfg, args.record,
                                                 connect=loopback))
            log.info("recording to %s", args.record)
        if args.foxglove is not None:
            from .foxglove import start_foxglove_process

            extras.append(start_foxglove_process(args.robot, cfg, port=args.foxglove,
                                                 connect=loopback))
            log.info("Foxglove live view on ws://127.0.0.1:%d", args.foxglove)
        for proc in extras:
            if not proc.wait_ready(30):
                log.error("a helper process (%s) did not start", type(proc).__name__)
        if not args.no_sim:
            if not listen:
                log.error("the built-in simulator needs a --zenoh-listen endpoint to join")
                return 1
            sim = SimProcess(str(arm.model.path), stream_zenoh_config(str(cfg)),
                             log_level=args.log_level).start()
        if not args.no_console:
            from .console import Console
            console = Console(dashboard, port=args.viser_port).start()
        policy = AccessPolicy(token, args.port, args.host, tuple(args.allowed_host))
        app = create_app(dashboard, console, policy=policy)
        server = uvicorn.Server(uvicorn.Config(app, host=args.host, port=args.port,
                                               log_level="warning"))
        log.info("robot %s; Zenoh listening on %s; simulator %s", arm.id, listen or "(config)",
                 "built in" if sim else "external (--no-sim)")
        shown = "127.0.0.1" if args.host in ("0.0.0.0", "::") else args.host
        url = f"http://{shown}:{args.port}/"

        def announce() -> None:  # once the port really listens: the URL works when printed
            while not server.started and not server.should_exit:
                time.sleep(0.02)
            if server.started:
                log.info("console: %s?token=%s   REST docs: %sdocs   (ready in %.1f s)", url,
                         token, url, time.monotonic() - t0)

        threading.Thread(target=announce, name="hydroarm-announce", daemon=True).start()
        with contextlib.suppress(KeyboardInterrupt):  # uvicorn re-raises SIGINT after shutdown
            server.run()
    finally:
        if console is not None:
            console.stop()
        dashboard.stop()
        if sim is not None:
            sim.stop()
        for proc in extras:  # after the stream's last (hold) setpoint: it is in the file
            proc.stop()
    return 0
