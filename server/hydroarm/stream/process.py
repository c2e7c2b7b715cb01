"""The stream process's entry point: its CPU and scheduling, then everything else.

Started by the front with the ``spawn`` method (a process forked after a Zenoh session is
open hangs in ``zenoh.open``). The CPU and the timer slack are set first; the real-time
priority after the imports and the model load but before Zenoh opens its session, so every
thread Zenoh and the stream start inherits it while start-up itself runs at normal priority.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import sys

from .protocol import StreamSettings

log = logging.getLogger("hydroarm.stream")

PR_SET_TIMERSLACK = 29


def pin_and_tighten(settings: StreamSettings) -> list[str]:
    """Pin this process to its CPU and set a 1 ns timer slack (plain sleeps become precise).
    Done first: cheap, and everything after runs where it will run."""
    done = []
    if settings.cpu is not None:
        try:
            os.sched_setaffinity(0, {settings.cpu})
            done.append(f"cpu {settings.cpu}")
        except OSError as exc:
            done.append(f"cpu {settings.cpu} refused ({exc.strerror})")
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
            done.append("timer slack 1 ns")
    except (OSError, AttributeError):
        pass
    return done


def raise_priority(settings: StreamSettings) -> list[str]:
    """SCHED_FIFO if the kernel allows it (root or CAP_SYS_NICE), else nice -10 if allowed
    (``auto``); say what took.

    Called after the imports and the model load (a real-time start-up would take the CPU from
    every other stream on it for a second) and before Zenoh opens its session, so that Zenoh's
    threads, and the stream's own, inherit it. With SCHED_FIFO the stream sleeps plainly (a
    spinning RT thread trips the kernel's RT throttling).
    """
    done = []
    policy = settings.scheduling
    if policy in ("auto", "fifo"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.fifo_priority))
            done.append(f"SCHED_FIFO {settings.fifo_priority}")
            policy = "done"
        except (OSError, AttributeError) as exc:
            if settings.scheduling == "fifo":
                done.append(f"SCHED_FIFO refused ({exc})")
    if policy in ("auto", "nice"):
        try:
            os.setpriority(os.PRIO_PROCESS, 0, -10)
            done.append("nice -10")
        except OSError as exc:
            done.append(f"nice refused ({exc.strerror})")
    return done


def main(conn, settings: StreamSettings) -> None:
    """Run the stream until told to stop or the front goes away."""
    # A Ctrl-C at the terminal reaches the whole process group: the front decides when the
    # stream stops (after a hold), the stream does not die of it on its own.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    pinned = pin_and_tighten(settings)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: no BLAS threads
    logging.basicConfig(level=settings.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        from .node import StreamNode

        node = StreamNode(settings, conn, lambda: ", ".join(pinned + raise_priority(settings))
                          or "default scheduling")
    except Exception as exc:  # tell the front why, in words, then end
        log.exception("the stream could not start")
        with contextlib.suppress(OSError):
            conn.send(("fatal", f"{type(exc).__name__}: {exc}"))
        return
    node.run()
    logging.shutdown()
    # End here: the interpreter's teardown would only report the objects gc.freeze() kept.
    os._exit(0)
