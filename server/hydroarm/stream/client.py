"""The front's handle on the stream process: spawn it, call it, read its status.

Calls are answered in order over the pipe (``call`` blocks the calling thread only, with a
timeout); the newest status is kept and listeners are told of it. If the stream process ends
— killed, crashed, or stopped — every pending and later call answers ``stream_down``.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import multiprocessing.connection
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout

from ..command import Code, Outcome
from . import process
from .protocol import StreamSettings

log = logging.getLogger("hydroarm.stream")


class StreamError(RuntimeError):
    """The stream process could not start."""


class StreamClient:
    """One stream process and the pipe to it."""

    def __init__(self, settings: StreamSettings):
        self.settings = settings
        self._ids = itertools.count(1)
        self._pending: dict[int, Future] = {}
        self._lock = threading.Lock()
        self._status: dict | None = None
        self._status_t = 0.0
        self.status_count = 0
        self.listeners: list[Callable[[dict], None]] = []
        self.down_listeners: list[Callable[[str], None]] = []
        #: told of the events a command recorded, with the command's answer (before the same
        #: events arrive over Zenoh): the front's audit trail has them when the call returns
        self.event_listeners: list[Callable[[dict], None]] = []
        self.down_reason: str | None = "not started"
        self.info: dict = {}
        self._proc = None
        self._conn = None
        self._reader: threading.Thread | None = None
        self._stopping = False

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self, timeout: float = 120.0) -> StreamClient:
        """Spawn the stream and wait until it is ready (its envelope kernels compiled: loaded
        from numba's cache in well under a second, compiled in 5-25 s the first time)."""
        ctx = multiprocessing.get_context("spawn")  # never fork a process with Zenoh open
        parent, child = ctx.Pipe(duplex=True)
        self._proc = ctx.Process(target=process.main, args=(child, self.settings),
                                 name=f"hydroarm-stream-{self.settings.robot}", daemon=True)
        self._proc.start()
        child.close()
        self._conn = parent
        if not parent.poll(timeout):
            self._proc.kill()
            raise StreamError(f"the stream process did not start within {timeout:g} s")
        try:
            kind, info = parent.recv()
        except (EOFError, OSError) as exc:
            raise StreamError(f"the stream process ended at start "
                              f"(exit code {self._proc.exitcode})") from exc
        if kind != "ready":
            self._proc.join(5)
            raise StreamError(f"the stream process could not start: {info}")
        self.info = info
        self.down_reason = None
        self._reader = threading.Thread(target=self._read, name="hydroarm-stream-client",
                                        daemon=True)
        self._reader.start()
        return self

    def stop(self, timeout: float = 5.0) -> int | None:
        """Ask the stream to end with a hold; wait; kill it if it does not. Exit code."""
        if self._proc is None:
            return None
        self._stopping = True
        if self.alive:
            self.call("stop", source="front", timeout=2.0)
        self._proc.join(timeout)
        if self._proc.is_alive():
            log.error("the stream process did not stop in %g s: killing it", timeout)
            self._proc.kill()
            self._proc.join(2.0)
        if self._conn is not None:
            self._conn.close()
        return self._proc.exitcode

    @property
    def alive(self) -> bool:
        return self.down_reason is None and self._proc is not None and self._proc.is_alive()

    @property
    def down(self) -> str | None:
        """Why the stream is not running, None while it is. Said at once: the reader thread
        sets ``down_reason`` only after it has waited for the exit code."""
        if self.alive:
            return None
        if self.down_reason is not None:
            return self.down_reason
        code = self._proc.exitcode if self._proc is not None else None
        return (f"the stream process ended (exit code {code})" if code is not None
                else "the stream process stopped answering")

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    # -- calls -------------------------------------------------------------------------------
    def call(self, op: str, timeout: float = 2.0, **kwargs):
        """Send one call and wait for its answer (an ``Outcome``)."""
        if not self.alive:
            return Outcome.refused(Code.STREAM_DOWN, self.down_reason or "")
        fut: Future = Future()
        call_id = next(self._ids)
        with self._lock:
            self._pending[call_id] = fut
            try:
                self._conn.send(("call", call_id, op, kwargs))
            except (OSError, ValueError) as exc:
                self._pending.pop(call_id, None)
                return Outcome.refused(Code.STREAM_DOWN, str(exc))
        try:
            return fut.result(timeout)
        except FutureTimeout:
            with self._lock:
                self._pending.pop(call_id, None)
            return Outcome.refused(Code.STREAM_DOWN, f"no answer within {timeout:g} s")

    # -- status ------------------------------------------------------------------------------
    @property
    def status(self) -> dict | None:
        return self._status

    @property
    def status_age_s(self) -> float:
        return time.monotonic() - self._status_t if self._status is not None else float("inf")

    def _new_status(self, status: dict) -> None:
        made = status.get("status_seq")
        if made is not None and self._status is not None and \
                made < self._status.get("status_seq", 0):
            return  # made before a command's answer already applied: older news
        if status.get("partial"):  # a command's answer: what it changed, over the last full one
            if self._status is None:
                return
            status = {**self._status, **{k: v for k, v in status.items() if k != "partial"},
                      "target": {**self._status["target"], **status["target"]}}
        self._status = status
        self._status_t = time.monotonic()
        self.status_count += 1
        for fn in list(self.listeners):
            try:
                fn(status)
            except Exception:  # a listener must never stop the reader
                log.exception("status listener failed")

    def _read(self) -> None:
        while True:
            try:
                msg = self._conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "reply":
                if msg[3] is not None:
                    for event in msg[3].pop("events", ()):
                        for fn in list(self.event_listeners):
                            try:
                                fn(event)
                            except Exception:  # a listener must never stop the reader
                                log.exception("event listener failed")
                    self._new_status(msg[3])
                with self._lock:
                    fut = self._pending.pop(msg[1], None)
                if fut is not None:
                    fut.set_result(msg[2])
            elif kind == "status":
                self._new_status(msg[1])
        code = None
        if self._proc is not None:
            # Wait on the sentinel, not join(): two threads reaping one child race, and the
            # loser would see no exit code (stop() joins from the caller's thread).
            multiprocessing.connection.wait([self._proc.sentinel],
                                            3.0 if self._stopping else 0.5)
            # The loser of that race sees no exit code (its waitpid fails) and, for the same
            # reason, is_alive() True: wait a little for the winner's code either way.
            for _ in range(50):
                code = self._proc.exitcode
                if code is not None:
                    break
                time.sleep(0.01)
        self.down_reason = (f"the stream process ended (exit code {code})" if code is not None
                            else "the stream process stopped answering")
        with self._lock:
            pending, self._pending = self._pending, {}
        for fut in pending.values():
            fut.set_result(Outcome.refused(Code.STREAM_DOWN, self.down_reason))
        log.log(logging.INFO if self._stopping and code == 0 else logging.ERROR, "%s",
                self.down_reason)
        for fn in list(self.down_listeners):
            try:
                fn(self.down_reason)
            except Exception:
                log.exception("stream-down listener failed")
