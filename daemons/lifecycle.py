"""How a daemon process stops: SIGTERM and SIGINT both end it the way Ctrl-C does, through its clean stop."""

from __future__ import annotations

import signal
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
