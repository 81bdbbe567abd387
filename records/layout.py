"""Where every file of a run folder lives: one place that names them all.

A run folder holds the simulator's record (``config.json``, ``episodes.csv``, ``qtables.npz``,
``heatmaps.npz``, ``summary.json``) and, for a swarm, what its processes add: ``events.jsonl``,
``env-state.npz`` (the environment's resume point), ``agents/agent-K.npz`` (checkpoints),
``logs/<process>.log``, ``creds/`` (a secured swarm's authority and certificates), and the
records of guests that joined (``guests/<label>/``). A guest's own folder (``brnes spy --out``,
``brnes rogue --out``) is a :class:`GuestLayout`. Code anywhere asks these classes for a path
instead of spelling a file name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class RunLayout:
    """The paths of one run folder rooted at ``root``."""

    root: Path

    @property
    def config(self) -> Path:
        """Resolved config, seed, command line, versions."""
        return self.root / "config.json"

    @property
    def episodes(self) -> Path:
        """One row per episode and agent."""
        return self.root / "episodes.csv"

    @property
    def summary(self) -> Path:
        """Status and totals; written last."""
        return self.root / "summary.json"

    @property
    def qtables(self) -> Path:
        """Final Q-tables, visits, budgets, roles."""
        return self.root / "qtables.npz"

    @property
    def heatmaps(self) -> Path:
        """Final visit counts as grids."""
        return self.root / "heatmaps.npz"

    @property
    def events(self) -> Path:
        """The environment's event log (one JSON object per line)."""
        return self.root / "events.jsonl"

    @property
    def env_state(self) -> Path:
        """What the environment needs to resume after a crash."""
        return self.root / "env-state.npz"

    @property
    def agents(self) -> Path:
        """Agent checkpoints."""
        return self.root / "agents"

    @property
    def logs(self) -> Path:
        """One log per process of a swarm started on this machine."""
        return self.root / "logs"

    @property
    def creds(self) -> Path:
        """A secured swarm's authority and certificates."""
        return self.root / "creds"

    @property
    def guests(self) -> Path:
        """Records of the adversaries that joined (rogues, spies), one folder each."""
        return self.root / "guests"

    def log(self, label: str) -> Path:
        """The log of process ``label`` (``env``, ``agent-3``, ``rogue-1``, ...)."""
        return self.logs / f"{label}.log"

    def checkpoint(self, agent: int) -> Path:
        """Agent ``agent``'s checkpoint."""
        return self.agents / f"agent-{agent}.npz"

    def guest(self, label: str) -> GuestLayout:
        """The record folder of the guest ``label`` (``spy-5``, ``rogue-6``, ...)."""
        return GuestLayout(self.guests / label)


@dataclass(frozen=True)
class GuestLayout:
    """The paths of one guest's record folder rooted at ``root``: a spy's or a rogue's.

    A spy writes ``config.json`` (what it attacked), ``spy.csv`` (per episode), ``rebuilt.npz``
    (its picture of the target's Q-table) and ``summary.json`` (status and totals, last); a
    rogue writes ``rogue.json`` (its tally of the attack).
    """

    root: Path

    @property
    def config(self) -> Path:
        """What the guest is and what it joined: kind, swarm, run, id, target, the swarm's config."""
        return self.root / "config.json"

    @property
    def summary(self) -> Path:
        """Status and totals; written last."""
        return self.root / "summary.json"

    @property
    def spy_csv(self) -> Path:
        """A spy's tally, one row per episode."""
        return self.root / "spy.csv"

    @property
    def rebuilt(self) -> Path:
        """A spy's picture of its target's Q-table, and how many answers each state got."""
        return self.root / "rebuilt.npz"

    @property
    def rogue(self) -> Path:
        """A rogue's tally of its attack."""
        return self.root / "rogue.json"
