"""The one JIT decorator of the project.

The algorithm's kernels are compiled with numba (cached on disk), and the same kernels
serve the simulator's inner loop and the swarm daemons, so there is one implementation
of every rule. To debug them in plain Python, set numba's own ``NUMBA_DISABLE_JIT=1``
(BRNES has no switch of its own). Kernels take their many arrays and constants in
``NamedTuple`` bundles (numba compiles tuples of arrays and of tuples), so no two
arrays of one dtype can be swapped at a call unnoticed.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` in nopython mode, cached across processes."""
    return cast(F, numba.njit(cache=True, nogil=True)(fn))
