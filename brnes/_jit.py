"""The one JIT decorator of the project.

The algorithm's kernels are compiled with numba (cached on disk), and the same kernels
serve the simulator's inner loop and the swarm daemons, so there is one implementation
of every rule. ``BRNES_NO_JIT=1`` would be the usual way to debug them in plain Python;
numba reads ``NUMBA_DISABLE_JIT=1`` for exactly that.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` in nopython mode, cached across processes."""
    return cast(F, numba.njit(cache=True, nogil=True)(fn))
