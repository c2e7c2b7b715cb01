"""Zenoh sessions and publishers: loopback-only defaults, clear errors, no dropped setpoints."""

from __future__ import annotations

import json

import zenoh


def session_config(*, listen: list[str] | None = None, connect: list[str] | None = None,
                   mode: str = "peer", config_file: str | None = None) -> zenoh.Config:
    """A Zenoh config. Default: peer, multicast scouting off, listening on loopback only.

    A ``config_file`` (Zenoh's JSON5 format) replaces the defaults; ``listen``/``connect``
    still apply on top of it.
    """
    cfg = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
    if not config_file:
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("listen/endpoints", json.dumps(listen or ["tcp/127.0.0.1:0"]))
        cfg.insert_json5("connect/endpoints", json.dumps(connect or []))
    else:
        if listen is not None:
            cfg.insert_json5("listen/endpoints", json.dumps(listen))
        if connect is not None:
            cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return cfg


def open_session(cfg: zenoh.Config) -> zenoh.Session:
    """Open a session; say clearly which endpoint failed if it cannot."""
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise RuntimeError(f"cannot open the Zenoh session: {exc}") from exc


def publisher(session: zenoh.Session, key_expr: str) -> zenoh.Publisher:
    """A JSON publisher that blocks rather than drops under congestion (no lost setpoints)."""
    return session.declare_publisher(
        key_expr, encoding=zenoh.Encoding.APPLICATION_JSON,
        congestion_control=zenoh.CongestionControl.BLOCK, priority=zenoh.Priority.REAL_TIME,
        express=True)
