"""What the front process and the stream process say to each other (stdlib only).

The front spawns the stream with ``StreamSettings`` and talks to it over one duplex pipe:

* front -> stream: ``("call", id, op, kwargs)``; ops: ``take``, ``renew``, ``release``,
  ``target``, ``elbow``, ``rate``, ``hold``, ``estop``, ``reset_estop``, ``stop``, ``scene``
  (set the ground and keep-out zones; needs the lease), ``get_scene``;
* stream -> front: ``("ready", info)`` once, ``("reply", id, outcome, status)`` for each
  call (the status right after it),
  ``("status", dict)`` at ``status_hz``, ``("fatal", message)`` if it cannot run.

E-stops from anywhere else reach the stream over Zenoh, not through the front.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

SCHEDULING = ("auto", "fifo", "nice", "none")


@dataclass(frozen=True)
class StreamSettings:
    """Everything the stream process needs; picklable (it crosses a spawn)."""

    robot: str  # built-in id or model file path
    zenoh_config_json: str  # a complete Zenoh config (``str(zenoh.Config)``)
    rate_hz: float = 100.0
    lease_ttl_s: float = 5.0
    controller_timeout_s: float = 1.0
    rate_timeout_s: float = 0.1  # dead-man of rate commands (command/twist, joint_rates)
    name: str = "dashboard"
    status_hz: float = 50.0
    cpu: int | None = None  # pin the stream to this CPU; None: don't pin
    scheduling: str = "auto"  # auto: SCHED_FIFO if permitted, else nice -10, else as is
    fifo_priority: int = 50
    log_level: str = "INFO"
    # ROS 2 over rmw_zenoh (stream/ros2_bridge.py), ``serve --ros2``
    ros2: bool = False
    ros2_domain_id: int = 0
    ros2_forward_topic: str = ""  # Float64MultiArray of the commanded joints per tick; "": none
    ros2_cache_dir: str = ""  # where the URDF and meshes go; "": $XDG_CACHE_HOME/hydroarm
    envelope: bool = True  # check commands and guard the speed against a scene
    scene: dict | None = None  # the initial scene (``Scene.to_dict()``); None: the floor only
    envelope_margin: float = 0.05  # m, arm to ground and zones


def endpoint_with_port(endpoint: str, port: int) -> str | None:
    """``tcp/host:7447#opts`` -> ``tcp/host:<port>#opts``; None if it has no port."""
    proto, sep, rest = endpoint.partition("/")
    if not sep:
        return None
    cut = min((i for i in (rest.find("#"), rest.find("?")) if i >= 0), default=len(rest))
    addr, tail = rest[:cut], rest[cut:]
    host, colon, old = addr.rpartition(":")
    if not colon or not old.isdigit():
        return None
    return f"{proto}/{host}:{port}{tail}"


def loopback_form(endpoint: str) -> str:
    """A listen endpoint as a local peer connects to it (wildcard hosts -> loopback)."""
    return (endpoint.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:"))


def stream_zenoh_config(front_config_json: str) -> str:
    """The stream's Zenoh config from the front's: same everything (TLS, mode, access), but it
    listens on the same protocols and hosts at a free port and connects to the front, so that
    gossip meshes it with every peer the front knows (setpoints then go peer to peer)."""
    cfg = json.loads(front_config_json)
    listen = _endpoints(cfg, "listen")
    connect = _endpoints(cfg, "connect")
    own = [e for e in (endpoint_with_port(ep, 0) for ep in listen) if e is not None]
    to_front = [loopback_form(ep) for ep in listen if endpoint_with_port(ep, 0) is not None]
    cfg.setdefault("listen", {})["endpoints"] = own
    cfg.setdefault("connect", {})["endpoints"] = list(dict.fromkeys(to_front + connect))
    return json.dumps(cfg)


def _endpoints(cfg: dict, section: str) -> list[str]:
    eps = (cfg.get(section) or {}).get("endpoints") or []
    if isinstance(eps, dict):  # per mode: {"router": [...], "peer": [...], "client": [...]}
        eps = eps.get(cfg.get("mode") or "peer") or []
    return [str(e) for e in eps]
