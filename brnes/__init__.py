"""BRNES: Byzantine Robust Neighbour Experience Sharing for decentralized Q-learning agents.

The pure core: configuration, the grid world, Q-learning, the sharing rules, LDP
mechanisms, Byzantine advice and the in-process simulator. No networking, terminal or
file I/O lives here (see ``brnes.cli``, ``brnes.daemons`` and ``brnes.records``).
"""

from __future__ import annotations

from brnes.config import AttackConfig, GridConfig, LearningConfig, RunConfig, SharingConfig, scale_grid
from brnes.errors import BrnesError, ConfigError
from brnes.simulator import Simulator

__version__ = "0.1.0"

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
