"""How a daemon process stops: SIGTERM and SIGINT both end it the way Ctrl-C does, through its clean stop."""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from types import FrameType


@dataclass
class StopRequest:
    """Whether a stop signal arrived while inside :func:`stop_signals`.

    Python drops an exception raised inside a ``__del__`` or a weakref callback ("Exception
    ignored in ..."), so a ``KeyboardInterrupt`` can be lost; this flag is not: a daemon that then
    ends normally (its environment said stop) still knows it was interrupted.
    """

    seen: bool = False


@contextmanager
def stop_signals() -> Iterator[StopRequest]:
    """While inside, SIGTERM and SIGINT raise ``KeyboardInterrupt`` (SIGINT even where a shell started us ignoring it).

    So ``kill`` reaches the same clean stop as Ctrl-C: the daemon's ``finally`` writes its record
    and its session closes (a blocked ``recv`` is interrupted at once). The previous handlers come
    back on the way out. Signals reach only the main thread; elsewhere this does nothing. Yields
    the :class:`StopRequest` that records whether a signal came.
    """
    stop = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def interrupt(signum: int, frame: FrameType | None) -> None:
        stop.seen = True
        raise KeyboardInterrupt

    term = signal.signal(signal.SIGTERM, interrupt)
    intr = signal.signal(signal.SIGINT, interrupt)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGTERM, term if term is not None else signal.SIG_DFL)
        signal.signal(signal.SIGINT, intr if intr is not None else signal.SIG_DFL)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM while a child starts and is recorded, then act on them (no child lost in between)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    saved = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in saved.items():
            signal.signal(s, handler)
        for signum in caught:
            was = saved[signal.Signals(signum)]
            if callable(was):
                was(signum, None)
            elif was == signal.SIG_DFL:
                raise KeyboardInterrupt


PARENT_ENV = "BRNES_PARENT_PID"
"""Set by :class:`~brnes.experiments.launcher.LocalSwarm` to its own pid in every child's environment."""

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def die_with_parent() -> None:
    """End this process with SIGTERM, its clean stop, when the launcher that started it dies (Linux).

    A ``brnes swarm up`` (or a test, or a sweep's inference stage) stops its children itself on any
    signal it can catch; this covers the one it cannot, SIGKILL (or a crash): without it the
    children went on as orphans, an environment waiting for ever. Asked for by the launcher
    through :data:`PARENT_ENV`; a process started by hand is left alone. If the launcher is
    already gone by the time this runs, the process stops at once, the same way.
    """
    value = os.environ.pop(PARENT_ENV, None)  # for this process only: its own children have another parent
    if not value or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # no prctl here: the launcher's own stop is all there is
        return
    if str(os.getppid()) != value:
        os.kill(os.getpid(), signal.SIGTERM)  # died between our fork and the prctl: the same clean stop
