"""The one JIT decorator of the project.

The algorithm's kernels are compiled with numba (cached on disk), and the same kernels
serve the simulator's inner loop and the swarm daemons, so there is one implementation
of every rule. To debug them in plain Python, set numba's own ``NUMBA_DISABLE_JIT=1``
(BRNES has no switch of its own). Kernels take their many arrays and constants in
``NamedTuple`` bundles (numba compiles tuples of arrays and of tuples), so no two
arrays of one dtype can be swapped at a call unnoticed.

Numba keys a cached kernel on its own source file only, and a kernel inlines the kernels it
calls: edit ``aggregate`` in ``sharing.py`` and ``run_steps`` (in ``simulator.py``) would go on
running the old ``aggregate`` from its cache, silently. So every kernel of the core is stamped
with one digest of all the core's kernel files (:func:`kernels_stamp`): any edit to any of them
recompiles them all, once.
"""

from __future__ import annotations

import functools
import hashlib
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar, cast

import numba
from numba.core import caching as numba_caching
from numba.core import event as numba_event

F = TypeVar("F", bound=Callable[..., Any])

CORE = Path(__file__).resolve().parent
"""The folder of the core's kernel files (``brnes/``, not its subpackages, which hold no kernels)."""


@functools.cache
def kernels_stamp(folder: Path = CORE) -> str:
    """One digest of every ``.py`` file directly in ``folder`` that defines a kernel, and of this one.

    Read once per process (a few milliseconds): kernel files change between runs, not during one.
    """
    digest = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        text = path.read_bytes()
        if b"@kernel" in text or path.name == "_jit.py":
            digest.update(path.name.encode() + b"\0" + text + b"\0")
    return digest.hexdigest()


class _CoreStamp:
    """A numba cache locator mixin: for a file of the core, the stamp of all the core's kernels, not of that file."""

    def get_source_stamp(self) -> str:
        return kernels_stamp()

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> Any:
        if Path(py_file).resolve().parent != CORE:
            return None  # someone else's kernel: numba's own locators
        return super().from_function(py_func, py_file)  # type: ignore[misc]


def _stamped_locators() -> list[type]:
    """Numba's file-backed locators (their names differ across numba versions), each with the core's stamp."""
    out = []
    for names in (
        ("UserProvidedCacheLocator", "_UserProvidedCacheLocator"),
        ("InTreeCacheLocator", "_InTreeCacheLocator"),
        ("UserWideCacheLocator", "_UserWideCacheLocator"),
    ):
        base = next((getattr(numba_caching, n) for n in names if hasattr(numba_caching, n)), None)
        if base is not None:
            out.append(type(f"Core{names[0]}", (_CoreStamp, base), {}))
    return out


# Tried first, in numba's own order; a function outside the core falls through to numba's.
_CACHE_IMPL: Any = getattr(numba_caching, "CacheImpl", None) or getattr(numba_caching, "_CacheImpl")  # noqa: B009
_CACHE_IMPL._locator_classes[:0] = _stamped_locators()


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
