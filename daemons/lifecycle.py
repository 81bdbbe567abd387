"""How a daemon process stops: SIGTERM and SIGINT both end it the way Ctrl-C does, through its clean stop."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


@contextmanager
def stop_signals() -> Iterator[None]:
    """While inside, SIGTERM and SIGINT raise ``KeyboardInterrupt`` (SIGINT even where a shell started us ignoring it).

    So ``kill`` reaches the same clean stop as Ctrl-C: the daemon's ``finally`` writes its record
    and its session closes (a blocked ``recv`` is interrupted at once). The previous handlers come
    back on the way out. Signals reach only the main thread; elsewhere this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    term = signal.signal(signal.SIGTERM, _interrupt)
    intr = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, term if term is not None else signal.SIG_DFL)
        signal.signal(signal.SIGINT, intr if intr is not None else signal.SIG_DFL)
