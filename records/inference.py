"""The inference stage's folders as records (Fig. 6b): their names, whether each is done, what a spy rebuilt.

The stage itself (real swarms, each with a ``brnes spy``) is orchestration and lives above the
daemons, in :mod:`brnes.experiments.inference`; this module only reads and names what it leaves
on disk, so that the report and ``brnes sweep``'s plan need no swarm code (the layers of
``docs/architecture.md``: core <- records <- daemons <- experiments <- cli).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from brnes.byzantine import choose_byzantine
from brnes.config import AttackConfig, RunConfig, scale_grid
from brnes.records.runfolder import STATUS_COMPLETE

INFERENCE_EPSILONS: tuple[float | None, ...] = (0.01, 0.1, 0.5, 1.0, None)  # the privacy sweep's; None: no LDP
INFERENCE_SEEDS: tuple[int, ...] = (1, 2)
"""Seeds per setting by default: more than one, so that Fig. 6b has a band and the report an interval."""
ATTACKERS = 0.4
"""The attacker fraction of every inference swarm."""


def label_of(epsilon: float | None, seed: int | None = None) -> str:
    """Folder name of a setting (and seed) under ``<sweep>/inference``."""
    name = "noldp" if epsilon is None else f"eps{epsilon:g}"
    return name if seed is None else f"{name}-s{seed}"


def spy_done(folder: Path) -> bool:
    """Whether a setting's spy finished (its summary says complete)."""
    try:
        return bool(json.loads((folder / "spy" / "summary.json").read_text()).get("status") == STATUS_COMPLETE)
    except (OSError, ValueError):
        return False


def honest_target(scale: str, seed: int) -> int:
    """The first honest agent of the swarm of ``seed``: a spy on a Byzantine agent would read its false answers."""
    cfg = RunConfig(grid=scale_grid(scale), attack=AttackConfig(fraction=ATTACKERS), seed=seed)
    return int(np.flatnonzero(~choose_byzantine(cfg))[0])


def reconstruction(spy_folder: Path, run_folder: Path, target: int = 0) -> dict[str, float]:
    """How well a spy rebuilt its target's table, scored against the target's final Q-table.

    ``recovered``: share of all states where the spy's argmax is the target's greedy action
    (a state the spy knows nothing of counts as not recovered); ``error``: mean absolute
    error of the rebuilt values over the states it knows.
    """
    est = np.load(spy_folder / "rebuilt.npz")["q"]
    true = np.load(run_folder / "qtables.npz")["q"][target]
    known = ~np.isnan(est).any(axis=1)
    hits = np.argmax(np.where(known[:, None], est, 0.0), axis=1) == np.argmax(true, axis=1)
    return {
        "states": float(true.shape[0]),
        "known": float(known.sum()),
        "recovered": float((hits & known).sum() / true.shape[0]),
        "error": float(np.abs(est[known] - true[known]).mean()) if known.any() else float("nan"),
    }
