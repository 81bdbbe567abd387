"""BRNES: Byzantine Robust Neighbour Experience Sharing for decentralized Q-learning agents.

The pure core: configuration, the grid world (with guests' bodies), Q-learning, the
sharing rules, LDP mechanisms, Byzantine strategies, the metric schema, the one-agent
``Learner`` a swarm agent runs and the in-process simulator. No networking, terminal or
file I/O lives here: ``brnes.records``, ``brnes.daemons``, ``brnes.experiments`` and
``brnes.cli`` build on it, in that order, and it imports none of them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from brnes.config import AttackConfig, GridConfig, LearningConfig, RunConfig, SharingConfig, scale_grid
from brnes.errors import BrnesError, ConfigError

if TYPE_CHECKING:
    from brnes.simulator import Simulator

__version__ = "0.1.0"


def __getattr__(name: str) -> object:
    # The simulator imports numba and its kernels (a second of CPU): only what runs them pays for it,
    # not every process that imports a module of the package (`brnes --help`, `creds`, `watch`, `report`).
    if name == "Simulator":
        from brnes.simulator import Simulator

        return Simulator
    raise AttributeError(f"module 'brnes' has no attribute {name!r}")


__all__ = [
    "AttackConfig",
    "BrnesError",
    "ConfigError",
    "GridConfig",
    "LearningConfig",
    "RunConfig",
    "SharingConfig",
    "Simulator",
    "__version__",
    "scale_grid",
]
