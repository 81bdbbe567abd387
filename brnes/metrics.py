"""Per-episode and per-run metrics (paper section V, DESIGN.md section 4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EPISODE_COLUMNS: tuple[str, ...] = (
    "episode",
    "agent",
    "role",
    "steps",
    "reward",
    "dq_mean",
    "dq_changed",
    "advice_asked",
    "advice_given",
    "advice_received",
    "advice_adopted",
    "deadline_misses",
    "episode_steps",
    "wall_s",
)
"""Columns of ``episodes.csv``: one row per episode and agent."""


@dataclass
class EpisodeMetrics:
    """What one episode measured, one entry per agent.

    ``steps`` is the agent's steps to goal (SG: actions it took until it reached the goal
    or the episode ended); ``dq_mean`` is the mean |dQ| over the Q-entries that changed;
    ``advice_asked`` counts requests sent (one per advisor asked), ``advice_given``
    answers given, ``advice_received`` answers received, ``advice_adopted`` steps at
    which received advice was merged into the agent's Q-row.
    """

    episode: int
    roles: list[str]
    steps: np.ndarray
    reward: np.ndarray
    dq_sum: np.ndarray
    dq_changed: np.ndarray
    advice_asked: np.ndarray
    advice_given: np.ndarray
    advice_received: np.ndarray
    advice_adopted: np.ndarray
    deadline_misses: np.ndarray
    episode_steps: int = 0
    wall_s: float = 0.0
    members: list[int] | None = None
    """Agents that took part (``None``: all of them; a swarm may run with some absent)."""

    @classmethod
    def empty(cls, episode: int, roles: list[str]) -> EpisodeMetrics:
        """All-zero metrics for ``len(roles)`` agents."""
        n = len(roles)

        def z() -> np.ndarray:
            return np.zeros(n, dtype=np.int64)

        return cls(
            episode=episode,
            roles=list(roles),
            steps=z(),
            reward=np.zeros(n),
            dq_sum=np.zeros(n),
            dq_changed=z(),
            advice_asked=z(),
            advice_given=z(),
            advice_received=z(),
            advice_adopted=z(),
            deadline_misses=z(),
        )

    @property
    def dq_mean(self) -> np.ndarray:
        """Mean |dQ| over changed entries (0 where nothing changed)."""
        return np.where(self.dq_changed > 0, self.dq_sum / np.maximum(self.dq_changed, 1), 0.0)

    def rows(self) -> list[dict[str, object]]:
        """One dict per agent, keyed by :data:`EPISODE_COLUMNS`."""
        dq = self.dq_mean
        agents = range(len(self.roles)) if self.members is None else self.members
        return [
            {
                "episode": self.episode,
                "agent": i,
                "role": self.roles[i],
                "steps": int(self.steps[i]),
                "reward": float(self.reward[i]),
                "dq_mean": float(dq[i]),
                "dq_changed": int(self.dq_changed[i]),
                "advice_asked": int(self.advice_asked[i]),
                "advice_given": int(self.advice_given[i]),
                "advice_received": int(self.advice_received[i]),
                "advice_adopted": int(self.advice_adopted[i]),
                "deadline_misses": int(self.deadline_misses[i]),
                "episode_steps": int(self.episode_steps),
                "wall_s": float(self.wall_s),
            }
            for i in agents
        ]

    def honest_mean(self, values: np.ndarray) -> float:
        """Mean of ``values`` over honest agents (over all when there are none)."""
        mask = np.array([r == "honest" for r in self.roles])
        sel = values[mask] if mask.any() else values
        return float(np.mean(sel))


@dataclass
class RunTotals:
    """Per-run figures: TG, total environment steps and agent-steps."""

    wall_s: float = 0.0
    """TG: total learning time in seconds."""
    env_steps: int = 0
    """Environment steps over all episodes (machine-independent TG)."""
    agent_steps: int = 0
    """Actions taken, summed over agents and episodes."""
    episodes: int = 0
    """Episodes completed."""

    def add(self, m: EpisodeMetrics) -> None:
        """Fold one episode in."""
        self.wall_s += m.wall_s
        self.env_steps += m.episode_steps
        self.agent_steps += int(m.steps.sum())
        self.episodes += 1
