"""Per-episode and per-run metrics (paper section V, docs/design.md section 4): the one metric schema.

Every per-agent figure of an episode is declared once, in :data:`PER_AGENT_FIELDS`; the
rest derives from it: the columns of ``episodes.csv`` (:data:`EPISODE_COLUMNS`), what an
agent measures and reports (:data:`AGENT_FIELDS`, :class:`AgentFigures`, the wire's
integer and float fields :data:`AGENT_INT_FIELDS` / :data:`AGENT_FLOAT_FIELDS`, the
simulator's accumulator columns), what the environment measures itself, the live view's
table (:data:`LIVE_FIELDS`) and the arrays of :class:`EpisodeMetrics`. A new column is one
more :class:`MetricField` here (and the code that measures it).

What an agent saw of each peer over a run is :class:`PeerTally` (:data:`PEER_TALLY_FIELDS`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

AGENT = "agent"
"""Measured by the agent itself (the Learner, or the simulator's loop for it) and reported."""
ENVIRONMENT = "environment"
"""Measured by the environment (the daemon, or the simulator)."""


class MetricField(NamedTuple):
    """One per-agent figure of an episode."""

    name: str
    """Its name (attribute of :class:`EpisodeMetrics` and :class:`AgentFigures`, key on the wire)."""
    kind: type
    """``int`` or ``float``."""
    doc: str
    """What it counts."""
    measured_by: str
    """:data:`AGENT` or :data:`ENVIRONMENT`."""
    column: str
    """Its column in ``episodes.csv``."""
    label: str = ""
    """Heading in the live view's agents table (empty: not shown)."""
    mean_over: str = ""
    """Written to the csv as its mean over this other (count) field, 0 where that is 0."""

    def format(self, value: float) -> str:
        """``value`` as the live view shows it."""
        return f"{int(value)}" if self.kind is int else f"{value:.2f}"


PER_AGENT_FIELDS: tuple[MetricField, ...] = (
    MetricField("steps", int, "steps to goal (SG): actions until the goal or the episode's end", AGENT, "steps", "SG"),
    MetricField("reward", float, "reward collected", AGENT, "reward", "reward"),
    MetricField("dq_sum", float, "sum of |dQ| over the Q-entries that changed", AGENT, "dq_mean", "", "dq_changed"),
    MetricField("dq_changed", int, "Q-entries that changed (per learning step)", AGENT, "dq_changed"),
    MetricField("advice_asked", int, "requests sent (one per advisor asked)", AGENT, "advice_asked", "asked"),
    MetricField("advice_given", int, "answers given", AGENT, "advice_given", "given"),
    MetricField("advice_received", int, "answers received", AGENT, "advice_received", "received"),
    MetricField(
        "advice_adopted",
        int,
        "steps at which received advice was merged into the agent's Q-row",
        AGENT,
        "advice_adopted",
    ),
    MetricField(
        "deadline_misses",
        int,
        "steps at which its action missed the environment's deadline",
        ENVIRONMENT,
        "deadline_misses",
    ),
)
"""Every per-agent figure of an episode, in csv column order."""

AGENT_FIELDS = tuple(f for f in PER_AGENT_FIELDS if f.measured_by == AGENT)
"""The figures an agent measures and reports."""
AGENT_INT_FIELDS = tuple(f.name for f in AGENT_FIELDS if f.kind is int)
"""Names of the integer ones (the wire's integer fields, the simulator's integer accumulator columns)."""
AGENT_FLOAT_FIELDS = tuple(f.name for f in AGENT_FIELDS if f.kind is float)
"""Names of the float ones."""
LIVE_FIELDS = tuple(f for f in AGENT_FIELDS if f.label)
"""The figures the live view shows per agent."""

EPISODE_COLUMNS: tuple[str, ...] = (
    "episode",
    "agent",
    "role",
    *(f.column for f in PER_AGENT_FIELDS),
    "episode_steps",
    "wall_s",
)
"""Columns of ``episodes.csv``: one row per episode and agent."""

_FIELDS = {f.name: f for f in PER_AGENT_FIELDS}


@dataclass
class EpisodeMetrics:
    """What one episode measured: one array over agents per :data:`PER_AGENT_FIELDS` entry.

    The arrays are read as attributes (``m.steps``, ``m.advice_given``) and written in place.
    """

    episode: int
    roles: list[str]
    values: dict[str, np.ndarray]
    """Field name -> its array over agents (int64 or float64 by the field's kind)."""
    episode_steps: int = 0
    wall_s: float = 0.0
    members: list[int] | None = None
    """Agents that took part (``None``: all of them; a swarm may run with some absent)."""

    def __getattr__(self, name: str) -> np.ndarray:
        """The array of field ``name``."""
        values = self.__dict__.get("values")
        if values is None or name not in values:
            raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")
        array: np.ndarray = values[name]
        return array

    @classmethod
    def empty(cls, episode: int, roles: list[str]) -> EpisodeMetrics:
        """All-zero metrics for ``len(roles)`` agents."""
        n = len(roles)
        values = {f.name: np.zeros(n, dtype=np.int64 if f.kind is int else np.float64) for f in PER_AGENT_FIELDS}
        return cls(episode=episode, roles=list(roles), values=values)

    def _written(self, f: MetricField) -> np.ndarray:
        """Field ``f`` as its csv column holds it."""
        if not f.mean_over:
            return self.values[f.name]
        count = self.values[f.mean_over]
        mean: np.ndarray = np.where(count > 0, self.values[f.name] / np.maximum(count, 1), 0.0)
        return mean

    @property
    def dq_mean(self) -> np.ndarray:
        """Mean |dQ| over changed entries (0 where nothing changed)."""
        return self._written(_FIELDS["dq_sum"])

    def rows(self) -> list[dict[str, object]]:
        """One dict per agent, keyed by :data:`EPISODE_COLUMNS`."""
        columns = [(f.column, f.kind, self._written(f)) for f in PER_AGENT_FIELDS]
        agents = range(len(self.roles)) if self.members is None else self.members
        rows: list[dict[str, object]] = []
        for i in agents:
            row: dict[str, object] = {"episode": self.episode, "agent": i, "role": self.roles[i]}
            for column, kind, values in columns:
                row[column] = kind(values[i])
            row["episode_steps"] = int(self.episode_steps)
            row["wall_s"] = float(self.wall_s)
            rows.append(row)
        return rows

    def honest_mean(self, values: np.ndarray) -> float:
        """Mean of ``values`` over honest agents (over all when there are none)."""
        mask = np.array([r == "honest" for r in self.roles])
        sel = values[mask] if mask.any() else values
        return float(np.mean(sel))


class AgentFigures:
    """One agent's own figures of the current episode (:data:`AGENT_FIELDS`), as attributes: ``figures.steps += 1``."""

    __slots__ = ("_values",)

    def __init__(self) -> None:
        object.__setattr__(self, "_values", {f.name: f.kind(0) for f in AGENT_FIELDS})

    def __getattr__(self, name: str) -> Any:
        """The figure ``name`` so far."""
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(f"no agent figure {name!r}") from None

    def __setattr__(self, name: str, value: Any) -> None:
        """Set figure ``name`` (only the schema's names)."""
        if name not in self._values:
            raise AttributeError(f"no agent figure {name!r}")
        self._values[name] = value

    def as_dict(self) -> dict[str, Any]:
        """Plain dict, keyed by the field names (for the wire and for checkpoints)."""
        return dict(self._values)


@dataclass
class PeerTally:
    """What an agent saw of one peer over the run (reported to the environment, kept in ``summary.json``)."""

    asking_steps: int = 0
    """Steps at which this agent asked for advice while the peer was playing."""
    seen_in_zone: int = 0
    """... at which it counted the peer inside its zone (and so asked it)."""
    truly_in_zone: int = 0
    """... at which the peer's true cell (the environment's tick) lay inside the zone."""
    lies: int = 0
    """Positions the peer published that contradict the environment's tick for that step."""

    def as_list(self) -> list[int]:
        """Wire form, in :data:`PEER_TALLY_FIELDS` order."""
        return [getattr(self, name) for name in PEER_TALLY_FIELDS]


PEER_TALLY_FIELDS = tuple(f.name for f in dataclasses.fields(PeerTally))
"""The tallies of :class:`PeerTally`, in wire order."""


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
