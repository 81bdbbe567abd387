"""Terminal output of the CLI: Rich on a terminal, plain lines otherwise."""

from __future__ import annotations

import math
import sys
from collections import deque
from types import TracebackType

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from brnes.config import FRAMEWORK_RULES, N_ACTIONS, RunConfig
from brnes.metrics import EpisodeMetrics
from brnes.records.runstats import EpisodeFigures, ProgressLines

console = Console(stderr=True)
"""Progress and messages go to stderr, so stdout stays clean for piping."""
out = Console()


def error(message: str, *, label: str = "error") -> None:
    """One red line on stderr: ``<label>: <message>`` (the message is shown as is, never read as Rich markup)."""
    console.print(f"[bold red]{label}:[/] {escape(message)}", highlight=False, soft_wrap=True)


CHANCE = 1 / N_ACTIONS
"""A spy's success rate by guessing: one of the four actions at random."""
FEW_PREDICTIONS = 30
"""Below this many predictions a success rate is not told apart from chance or from another rate."""


def wilson_interval(hits: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95 % (``z`` = 1.96) Wilson score interval of a rate of ``hits`` in ``n`` trials; ``(0, 1)`` for none.

    Unlike the normal approximation it stays inside [0, 1] and is honest for small ``n``
    and rates near 0 or 1 (Wilson 1927; Brown, Cai & DasGupta 2001).
    """
    if n <= 0:
        return 0.0, 1.0
    p = hits / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def success_text(hits: int, n: int) -> str:
    """A spy's success rate for a reader: ``40.9% of 171 (95% CI 33.8-48.4%; chance 25%: above chance)``.

    With its 95 % interval and the chance level, and whether the interval clears chance, so a
    rate over a few predictions does not read as a finding.
    """
    if n == 0:
        return f"no predictions yet (chance {CHANCE:.0%})"
    low, high = wilson_interval(hits, n)
    if n < FEW_PREDICTIONS:
        verdict = f"too few predictions to tell from chance (under {FEW_PREDICTIONS})"
    elif low > CHANCE:
        verdict = "above chance"
    elif high < CHANCE:
        verdict = "below chance"
    else:
        verdict = "not told apart from chance"
    return f"{hits / n:.1%} of {n} (95% CI {100 * low:.1f}-{high:.1%}; chance {CHANCE:.0%}: {verdict})"


ADVICE = ("advice_asked", "advice_given", "advice_received", "advice_adopted")
"""The advice counters a summary totals."""


def learning_rows(sg: list[float], reward: list[float], advice: dict[str, int]) -> list[tuple[str, str]]:
    """The summary's learning rows, for ``sim`` and a swarm alike: honest SG first/last tenth, reward, advice totals."""
    k = max(1, len(sg) // 10)
    return [
        (f"honest SG, first {k}", f"{sum(sg[:k]) / k:.1f}"),
        (f"honest SG, last {k}", f"{sum(sg[-k:]) / k:.1f}"),
        (f"honest reward, last {k}", f"{sum(reward[-k:]) / k:.2f}"),
        ("advice asked / given", f"{advice['advice_asked']:,} / {advice['advice_given']:,}"),
        ("advice received / adopted", f"{advice['advice_received']:,} / {advice['advice_adopted']:,}"),
    ]


def warning(message: str) -> None:
    """One yellow line on stderr: ``warning: <message>``; the command goes on."""
    console.print(f"[bold yellow]warning:[/] {escape(message)}", highlight=False, soft_wrap=True)


class EpisodeProgress:
    """Live progress over episodes with the recent SG and reward of honest agents."""

    def __init__(self, total: int, title: str, window: int = 20) -> None:
        self.total = total
        self.title = title
        self._sg: deque[float] = deque(maxlen=window)
        self._reward: deque[float] = deque(maxlen=window)
        self._done = 0
        self._live = console.is_terminal
        self._lines = ProgressLines(title, total, window)  # off a terminal: the lines a swarm prints too
        self._progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("SG [cyan]{task.fields[sg]:>7.1f}"),
            TextColumn("reward [green]{task.fields[reward]:>6.2f}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            disable=not self._live,
        )
        self._task = self._progress.add_task(title, total=total, sg=float("nan"), reward=float("nan"))

    def __enter__(self) -> EpisodeProgress:
        self._progress.__enter__()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self._progress.__exit__(et, ev, tb)

    def update(self, m: EpisodeMetrics) -> None:
        """Fold in one finished episode."""
        self._sg.append(m.honest_mean(m.steps.astype(float)))
        self._reward.append(m.honest_mean(m.reward))
        self._done += 1
        if self._live:
            sg = sum(self._sg) / len(self._sg)
            reward = sum(self._reward) / len(self._reward)
            self._progress.update(self._task, advance=1, sg=sg, reward=reward)
            return
        figures = EpisodeFigures(m.episode, self._sg[-1], self._reward[-1], int(m.deadline_misses.sum()))
        line = self._lines.add(self._done, figures)
        if line is not None:
            print(line, file=sys.stderr, flush=True)


def sharing_rows(config: RunConfig) -> list[tuple[str, str]]:
    """What a run's advice went through: the LDP mechanism and its epsilon, the aggregator, the weight w.

    A setting the framework does not use says so instead of a value that would read as applied.
    """
    s = config.sharing
    rules = FRAMEWORK_RULES[s.framework]
    unused = f"- ({s.framework} shares no advice)" if not rules.shares else ""
    if rules.private:
        ldp = f"{s.ldp}, epsilon {s.epsilon:g} per answer" if s.ldp != "none" else "none (answers are not perturbed)"
    else:
        ldp = unused or f"- ({s.framework} answers are not perturbed)"
    aggregate = {
        "trimmed-mean": f"trimmed-mean, trim {s.trim:g}",
        "clipped-mean": f"clipped-mean, radius {s.clip_radius:g}",
    }
    weight = f"{s.weight:g}" if rules.weighted else unused or f"- ({s.framework} replaces the row by the advice)"
    rows = [
        ("LDP", ldp),
        ("aggregator", unused or aggregate.get(s.aggregate, s.aggregate)),
        ("weight w", weight),
    ]
    if rules.shares and s.ledger:
        cap = "no cap" if s.privacy_cap is None else f"cap {s.privacy_cap:g} per requester"
        rows.append(("privacy ledger", cap))
    return rows


def summary_table(title: str, rows: list[tuple[str, str]]) -> Table:
    """A two-column table of figures."""
    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("figure", style="bold")
    table.add_column("value", justify="right")
    for k, v in rows:
        table.add_row(k, v)
    return table
