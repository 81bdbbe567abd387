"""The defences table (``defences.md``), a report over a sweep of the defences preset, from its run folders alone.

Rows: the control (``independent``: no sharing), the paper's baselines, and BRNES per LDP
mechanism x aggregator; columns: no attackers, and each attacker fraction x strategy present.
A cell: the honest agents' mean steps to goal per episode over all episodes, mean and 95 %
interval over seeds (lower is better), marked ``BEATS`` when below the control in the same
column with the two intervals apart, ``worse`` when above with the intervals apart, ``~`` otherwise.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

from brnes.config import AGGREGATORS, ATTACK_STRATEGIES, LDP_MECHANISMS, RunConfig
from brnes.records.report import mean_ci
from brnes.records.sweepreport import SweepRun, sweep_runs

CONTROL = "independent"


def row_of(config: RunConfig) -> str:
    """The table row of a run: ``independent``, ``adhoctd (paper)``, ``darl (paper)``, ``brnes <ldp> <aggregate>``."""
    s = config.sharing
    if s.framework == CONTROL:
        return CONTROL
    if s.framework != "brnes":
        return f"{s.framework} (paper)"
    return f"brnes {s.ldp} {s.aggregate}"


def column_of(config: RunConfig) -> str:
    """The table column of a run: ``0 %``, or ``40 % liar`` (its attacker fraction and strategy)."""
    a = config.attack
    return "0 %" if a.fraction == 0 else f"{a.fraction * 100:g} % {a.strategy}"


def _row_key(label: str) -> tuple[int, int, int]:
    if label == CONTROL:
        return (0, 0, 0)
    if not label.startswith("brnes "):
        return (1, ("adhoctd (paper)", "darl (paper)").index(label) if label.endswith("(paper)") else 9, 0)
    _, ldp, aggregate = label.split(" ")
    return (2, LDP_MECHANISMS.index(ldp), AGGREGATORS.index(aggregate))


def column_key(label: str) -> tuple[float, int]:
    """Sort key of an attack column (``0 %``, ``40 % liar``, ...): by fraction, then by strategy."""
    if label == "0 %":
        return (0.0, 0)
    fraction, _, strategy = label.partition(" % ")
    return (float(fraction), ATTACK_STRATEGIES.index(strategy) if strategy in ATTACK_STRATEGIES else 9)


def compare(cell: tuple[float, float], control: tuple[float, float]) -> int:
    """-1 (fewer steps), 1 (more) or 0 (a tie) against the control, by non-overlapping 95 % intervals."""
    (m, h), (c, hc) = cell, control
    if m + h < c - hc:
        return -1
    if m - h > c + hc:
        return 1
    return 0


def verdict(cell: tuple[float, float], control: tuple[float, float]) -> str:
    """``BEATS``/``worse``/``~`` against the control (:func:`compare`)."""
    return {-1: "BEATS", 1: "worse", 0: "~"}[compare(cell, control)]


def defences_table(runs: list[SweepRun]) -> list[str]:
    """The table of ``runs`` as Markdown lines."""
    values: dict[tuple[str, str], list[float]] = defaultdict(list)
    for r in runs:
        values[(row_of(r.config), column_of(r.config))].append(r.honest_sg)
    rows = sorted({k[0] for k in values}, key=_row_key)
    columns = sorted({k[1] for k in values}, key=column_key)
    stats = {key: mean_ci(v) for key, v in values.items()}
    return verdict_lines(rows, columns, stats, verdict, won="BEATS", header="beats the control in")


def verdict_lines(
    rows: list[str],
    columns: list[str],
    stats: dict[tuple[str, str], tuple[float, float]],
    verdict: Callable[[tuple[float, float], tuple[float, float]], str],
    *,
    won: str,
    header: str,
) -> list[str]:
    """``stats`` (mean, half-interval) as a Markdown table by row and column, with verdicts against the control.

    Each cell is marked by ``verdict`` against the :data:`CONTROL` row's cell of its column; the
    last column (``header``) counts the row's cells marked ``won``.
    """
    lines = [f"| row | {' | '.join(columns)} | {header} |", "|---|" + "---|" * (len(columns) + 1)]
    for label in rows:
        cells, wins = [], 0
        for column in columns:
            if (label, column) not in stats:
                cells.append("-")
                continue
            m, h = stats[(label, column)]
            control = stats.get((CONTROL, column))
            mark = "" if label == CONTROL or control is None else verdict((m, h), control)
            wins += mark == won
            cells.append(f"{m:.1f} +- {h:.1f} {mark}".rstrip())
        tail = "(control)" if label == CONTROL else f"{wins} of {len(columns)}"
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {tail} |")
    return lines


def write_defences_report(root: Path, out: Path) -> Path:
    """Write ``defences.md`` into ``out`` from the sweep in ``root``; its path."""
    runs = sweep_runs(root)
    episodes = sorted({r.config.episodes for r in runs})
    seeds = sorted({r.seed for r in runs})
    scales = sorted({f"{r.config.grid.height}x{r.config.grid.width}, {r.config.grid.agents} agents" for r in runs})
    header = [
        "Honest agents' mean steps to goal per episode (lower is better), "
        f"{'; '.join(scales)}, {', '.join(map(str, episodes))} episodes, mean +- 95 % interval over "
        f"{len(seeds)} seeds. BEATS: below the `independent` control (no sharing) with the intervals apart; "
        "worse: above it, apart; ~: within noise.",
        "",
    ]
    path = out / "defences.md"
    out.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(header + defences_table(runs)) + "\n")
    return path
