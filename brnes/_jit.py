"""The one JIT decorator of the project.

The algorithm's kernels are compiled with numba (cached on disk), and the same kernels
serve the simulator's inner loop and the swarm daemons, so there is one implementation
of every rule. To debug them in plain Python, set numba's own ``NUMBA_DISABLE_JIT=1``
(BRNES has no switch of its own). Kernels take their many arrays and constants in
``NamedTuple`` bundles (numba compiles tuples of arrays and of tuples), so no two
arrays of one dtype can be swapped at a call unnoticed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar, cast

import numba
from numba.core import event as numba_event

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` in nopython mode, cached across processes."""
    return cast(F, numba.njit(cache=True, nogil=True)(fn))


@dataclass
class CompileLog:
    """What numba compiled while a :func:`watch_compiles` block ran (loading from its cache is not compiling)."""

    kernels: int = 0
    """Compilations started (a kernel and each of its callees count once per signature)."""
    seconds: float = 0.0
    """Wall time spent compiling, outermost compilations only."""


class _Listener(numba_event.Listener):
    """Counts and times numba's ``numba:compile`` events (they nest: a kernel compiles its callees inside)."""

    def __init__(self, log: CompileLog, on_first: Callable[[], None] | None) -> None:
        self.log = log
        self.on_first = on_first
        self._depth = 0
        self._t0 = 0.0

    def on_start(self, event: Any) -> None:
        if self.log.kernels == 0 and self.on_first is not None:
            self.on_first()
        self.log.kernels += 1
        if self._depth == 0:
            self._t0 = time.perf_counter()
        self._depth += 1

    def on_end(self, event: Any) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.log.seconds += time.perf_counter() - self._t0


@contextmanager
def watch_compiles(on_first: Callable[[], None] | None = None) -> Iterator[CompileLog]:
    """Inside, count and time what numba compiles; ``on_first()`` runs as the first compilation starts.

    Numba's cache answers first: a kernel found there is loaded, which raises no event, so
    ``on_first`` runs only when something really compiles (a fresh clone, a changed kernel,
    an empty ``NUMBA_CACHE_DIR``).
    """
    log = CompileLog()
    listener = _Listener(log, on_first)
    events: Any = numba_event  # numba ships no type hints
    events.register("numba:compile", listener)
    try:
        yield log
    finally:
        events.unregister("numba:compile", listener)
