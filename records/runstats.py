"""What the paper's tables and figures need of each run, recomputed from its run folder.

Shared by :mod:`brnes.records.report` (the tables, which also lays the figures out) and
:mod:`brnes.records.figures` (the plots), so neither imports the other's internals: report
imports figures, and both import this.
"""

from __future__ import annotations

from collections import defaultdict, deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from brnes.config import SCALE_GRIDS, RunConfig
from brnes.records.runfolder import RunRecord

# The privacy setting of each framework as the paper ran it (Table III uses epsilon = 1).
CANONICAL = {"adhoctd": "none", "independent": "none", "darl": "eps=1", "brnes": "eps=1"}
FRAMEWORK_ORDER = ("adhoctd", "darl", "brnes", "independent")


def is_canonical(framework: str, privacy: str) -> bool:
    """Whether ``privacy`` is ``framework``'s setting as the paper ran it (not a privacy-sweep variant)."""
    return CANONICAL.get(framework) == privacy


def scale_of(cfg: RunConfig) -> str:
    """``small``/``medium``/``large`` when the grid is a paper preset, else ``HxW-Nagents``."""
    g = cfg.grid
    for name, preset in SCALE_GRIDS.items():
        if [g.height, g.width, g.agents, g.obstacles] == [
            preset[k] for k in ("height", "width", "agents", "obstacles")
        ]:
            return name
    return f"{g.height}x{g.width}-{g.agents}agents"


@dataclass(frozen=True)
class RunFigures:
    """What the tables need of one run, recomputed from its ``episodes.csv``."""

    path: Path
    scale: str
    fraction: float
    framework: str
    privacy: str
    seed: int
    tg_seconds: float
    env_steps: int
    episodes: int
    honest_sg: list[float]
    honest_reward: list[float]
    honest_dq: list[float]
    byzantine_answers: int = 0
    """Requests the run's Byzantine agents answered (their ``advice_given``); 0 means they changed nothing."""

    @classmethod
    def of(cls, run: RunRecord) -> RunFigures:
        """Figures of a run folder."""
        cfg = run.config
        wall: dict[int, float] = {}
        length: dict[int, int] = {}
        sg: dict[int, list[float]] = defaultdict(list)
        reward: dict[int, list[float]] = defaultdict(list)
        dq: dict[int, list[float]] = defaultdict(list)
        byzantine_answers = 0
        for r in run.episodes:
            e = int(r["episode"])
            wall[e], length[e] = float(r["wall_s"]), int(r["episode_steps"])
            if r["role"] == "honest":
                sg[e].append(float(r["steps"]))
                reward[e].append(float(r["reward"]))
                dq[e].append(float(r["dq_mean"]))
            elif r["role"].startswith("byzantine"):
                byzantine_answers += int(r["advice_given"])
        s = cfg.sharing
        privacy = "none" if s.framework in ("adhoctd", "independent") or s.ldp == "none" else f"eps={s.epsilon:g}"
        order = sorted(wall)
        return cls(
            path=run.path,
            scale=scale_of(cfg),
            fraction=cfg.attack.fraction,
            framework=s.framework,
            privacy=privacy,
            seed=cfg.seed,
            tg_seconds=sum(wall.values()),
            env_steps=sum(length.values()),
            episodes=len(order),
            honest_sg=[_mean(sg[e]) for e in order],
            honest_reward=[_mean(reward[e]) for e in order],
            honest_dq=[_mean(dq[e]) for e in order],
            byzantine_answers=byzantine_answers,
        )


def _mean(values: list[float]) -> float:
    return sum(values) / max(len(values), 1)


@dataclass(frozen=True)
class Table3Row:
    """One row of the Table III analogue: a case's TG and environment steps over its seeds (a row of ``table3.csv``)."""

    scale: str
    attackers: float
    framework: str
    privacy: str
    seeds: int
    episodes: int
    tg_s: float
    tg_ci95: float
    env_steps: float
    env_steps_ci95: float
    paper_tg_s: float | None
    """The paper's TG for this case (its Table III), where it ran it."""
    attacker_answers: float = 0.0
    """Requests the Byzantine agents answered, mean over seeds (0: the attackers changed nothing)."""

    @property
    def canonical(self) -> bool:
        """Whether the row is its framework as the paper ran it (not a privacy-sweep variant)."""
        return is_canonical(self.framework, self.privacy)


@dataclass(frozen=True)
class EpisodeFigures:
    """One episode's honest mean SG and reward, and its deadline misses, from the rows of those who played it."""

    episode: int
    sg: float
    reward: float
    misses: int


def episode_figures(rows: Iterable[Mapping[str, Any]]) -> list[EpisodeFigures]:
    """Per episode of ``episodes.csv`` rows, in episode order: honest means (over all rows when none is honest)."""
    by_episode: dict[int, list[Mapping[str, Any]]] = defaultdict(list)
    for r in rows:
        by_episode[int(r["episode"])].append(r)
    out = []
    for e in sorted(by_episode):
        played = by_episode[e]
        honest = [r for r in played if r["role"] == "honest"] or played
        out.append(
            EpisodeFigures(
                episode=e,
                sg=_mean([float(r["steps"]) for r in honest]),
                reward=_mean([float(r["reward"]) for r in honest]),
                misses=sum(int(r["deadline_misses"]) for r in played),
            )
        )
    return out


class ProgressLines:
    """One line per tenth of a run (as ``brnes sim`` prints without a terminal): recent honest SG and reward.

    Feed it every finished episode with :meth:`add`; it returns the line when one is due, else ``None``.
    """

    def __init__(self, title: str, total: int, window: int = 20) -> None:
        self.title = title
        self.total = total
        self.every = max(1, total // 10)
        self._sg: deque[float] = deque(maxlen=window)
        self._reward: deque[float] = deque(maxlen=window)
        self.misses = 0

    def add(self, done: int, figures: EpisodeFigures) -> str | None:
        """Fold in the episode that made ``done`` episodes finished; the line to print, if this is a tenth."""
        self._sg.append(figures.sg)
        self._reward.append(figures.reward)
        self.misses += figures.misses
        if done % self.every and done != self.total:
            return None
        sg, reward = _mean(list(self._sg)), _mean(list(self._reward))
        recent = f"mean of the last {len(self._sg)} episodes" if len(self._sg) > 1 else "this episode"
        line = f"{self.title}: episode {done}/{self.total}  SG {sg:.1f}  reward {reward:.2f} ({recent})"
        return line + (f"  deadline misses so far {self.misses:,}" if self.misses else "")
