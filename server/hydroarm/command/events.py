"""The audit trail: every accepted and refused command, lease change, e-stop and reset.

An ``Event`` says what happened, who asked (the source: a REST client address, a console
client, a Zenoh peer) and the outcome code. The stream process and the front both publish
events on ``hydroarm/<robot>/events`` (so recorders and other tools see them); the front keeps
the most recent ones in an ``EventLog`` for ``GET /api/events``.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field

from .reasons import Code

SCHEMA_VERSION = 1
#: Event kinds that report a change of state rather than answer a command.
NOTICES = frozenset({"controller", "stream", "lease.lapse", "standby"})


@dataclass(frozen=True)
class Event:
    """One entry of the audit trail."""

    kind: str  # e.g. "target", "elbow", "lease.take", "lease.lapse", "estop", "estop.reset"
    source: str  # who: "rest 127.0.0.1:51234 (script)", "console#3", "zenoh", "stream"
    code: Code = Code.OK
    message: str = ""
    holder: str | None = None  # the lease holder at the time, if relevant
    detail: dict = field(default_factory=dict)
    stamp_ns: int = field(default_factory=time.time_ns)

    @property
    def accepted(self) -> bool:
        return self.code is Code.OK

    def to_dict(self, robot: str) -> dict:
        d = asdict(self)
        d["code"] = self.code.value
        return {"schema": SCHEMA_VERSION, "robot": robot, "accepted": self.accepted, **d}

    def encode(self, robot: str) -> bytes:
        return json.dumps(self.to_dict(robot), separators=(",", ":")).encode()

    def log_line(self) -> str:
        text = f": {self.message}" if self.message else ""
        if self.kind in NOTICES:  # a change of state, not a command: nothing was refused
            return f"{self.kind}{text}"
        verdict = "accepted" if self.accepted else f"REFUSED ({self.code.value})"
        return f"{self.kind} from {self.source} {verdict}{text}"


class EventLog:
    """The most recent events, newest first, bounded; thread-safe."""

    def __init__(self, capacity: int = 1000):
        self._items: deque[dict] = deque(maxlen=capacity)
        self._keys: set[tuple] = set()
        self._lock = threading.Lock()
        self.total = 0

    @staticmethod
    def _key(event: dict) -> tuple:
        return (event.get("stamp_ns"), event.get("kind"), event.get("source"),
                event.get("code"))

    def add(self, event: dict) -> None:
        """Keep one event; one already kept is not kept twice (the stream's events reach the
        front both in its answer to the command and over Zenoh)."""
        key = self._key(event)
        with self._lock:
            if key in self._keys:
                return
            if len(self._items) == self._items.maxlen:
                self._keys.discard(self._key(self._items[-1]))
            self._items.appendleft(event)
            self._keys.add(key)
            self.total += 1

    def recent(self, limit: int = 100, kind: str | None = None) -> list[dict]:
        with self._lock:
            items = sorted(self._items, key=lambda e: e.get("stamp_ns", 0), reverse=True)
        if kind is not None:
            items = [e for e in items if str(e.get("kind", "")).startswith(kind)]
        return items[:limit]
