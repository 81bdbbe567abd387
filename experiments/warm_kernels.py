"""Imported once by the sweep workers' fork server (``LocalExecutor``): the simulator, every kernel loaded.

Its import is its work. Each worker then forks from that server with numba imported and the
kernels in memory, where a spawned worker spent about 1.4 s of CPU importing and loading them.
"""

from __future__ import annotations

from brnes.simulator import warm_up

warm_up()
