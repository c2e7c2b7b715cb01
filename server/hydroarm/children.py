"""Helper processes of ``hydroarm serve`` (the simulator, the recorder, the Foxglove bridge):
spawned, started, waited for and stopped the same way.

Each runs ``target(*args)`` in a process of its own, started with ``spawn`` (a process forked
after a Zenoh session is open hangs in ``zenoh.open``); ``target`` returns an object with a
``stop()`` method (the session). The child ends when the parent says so or when the parent
goes away — it waits on a pipe, whose end the kernel closes when the parent dies, so a killed
dashboard leaves no orphaned recorder or simulator behind.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing
import os
import signal
from collections.abc import Callable

import zenoh


def dialing_config(config: zenoh.Config | str, connect: list[str] | None) -> str:
    """A Zenoh config (JSON) that only dials: listen endpoints dropped, ``connect`` (if given)
    replacing the connect endpoints — a recorder or a bridge beside a dashboard."""
    cfg = zenoh.Config.from_json5(config if isinstance(config, str) else str(config))
    cfg.insert_json5("listen/endpoints", "[]")
    if connect is not None:
        cfg.insert_json5("connect/endpoints", json.dumps(connect))
    return str(cfg)


def _child_main(conn, target: Callable, args: tuple, log_level: str) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent stops it, in its own order
    logging.basicConfig(level=log_level.upper(),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    obj = target(*args)
    conn.send("ready")
    with contextlib.suppress(EOFError, OSError):
        conn.recv()  # "stop", or EOF when the parent is gone
    obj.stop()
    logging.shutdown()
    os._exit(0)


class Child:
    """One helper process and the pipe to it."""

    def __init__(self, name: str, target: Callable, *args, log_level: str = "INFO"):
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_child_main, name=name, daemon=True,
                                   args=(child, target, args, log_level))
        self.process.start()
        child.close()
        self._ready = False

    def wait_ready(self, timeout: float = 30.0) -> bool:
        """True once the child's session is open and it runs."""
        if not self._ready and self._conn.poll(timeout):
            with contextlib.suppress(EOFError, OSError):
                self._ready = self._conn.recv() == "ready"
        return self._ready

    def stop(self, timeout: float = 15.0) -> int | None:
        """Ask it to finish (cleanly: a recorder closes its file) and end; its exit code."""
        with contextlib.suppress(OSError, ValueError):
            self._conn.send("stop")
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(2.0)
        self._conn.close()
        return self.process.exitcode

    def kill(self) -> None:
        """Die like a crashed process (SIGKILL): no goodbye."""
        self.process.kill()
        self.process.join(2.0)

    @property
    def pid(self) -> int | None:
        return self.process.pid
