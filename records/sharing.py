"""The sharing report (``sharing.md`` and its figures) over sweeps of the ``sharing`` preset, from run folders alone.

Rows: the control (``independent``: no sharing), the paper's three frameworks with the
paper's rules, and the ask rules beyond the paper's (``novice``, ``adhoc``), each with and
without the learned trust, without LDP and with each sound mechanism at each epsilon; one
table per scale. Columns: no attackers, and each attacker fraction x strategy present. A
cell: the honest agents' mean steps to goal per episode over all episodes, mean and 95 %
interval over seeds (lower is better), with its verdict against the control in the same
column: ``better`` / ``worse`` when the two intervals are apart, ``tie`` otherwise. Then the
issue's targets, measured; a privacy-utility figure and the best configuration's learning curve.
"""

from __future__ import annotations

import textwrap
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from brnes.config import LDP_MECHANISMS, RunConfig, SharingConfig
from brnes.records.defences import column_key, compare, verdict_lines
from brnes.records.report import mean_ci
from brnes.records.runfolder import read_run
from brnes.records.runstats import RunFigures
from brnes.records.sweepreport import SweepRun, sweep_runs
from brnes.runoptions import shown

CONTROL = "independent"
ZERO = "0 %"


def row_of(config: RunConfig) -> str:
    """The row of a run: ``independent``, ``brnes (paper)``, or its rules, mechanism, epsilon and trust.

    ``novice none``, ``novice laplace e=4 trust``, ``adhoc+adhoc-visit piecewise e=1`` ...; a
    ``--novice-visits`` or ``--ask-param`` other than the default follows the rule (``novice100``,
    ``adhoc0.15``), ``--ask-all`` adds
    ``-all``, and a ``--trust-scale`` other than the default follows ``trust`` (``trust/2.5``).
    """
    s = config.sharing
    if s.framework == CONTROL:
        return CONTROL
    if s.ask_rule == "paper" and s.give_rule == "paper" and not s.trust:
        return f"{s.framework} (paper)"
    defaults = SharingConfig()
    ask: str = s.ask_rule
    if ask == "novice" and s.novice_visits != defaults.novice_visits:
        ask += str(s.novice_visits)
    if ask == "adhoc" and s.ask_param != defaults.ask_param:
        ask += shown(s.ask_param)
    if s.ask_all and s.framework == "brnes":  # the other frameworks ask everyone anyway
        ask += "-all"
    rules = ask if s.give_rule == "paper" else f"{ask}+{s.give_rule}"
    private = s.framework != "adhoctd" and s.ldp != "none"
    privacy = f"{s.ldp} e={shown(s.epsilon)}" if private else "none"
    head = rules if s.framework == "brnes" else f"{s.framework} {rules}"
    trust = ""
    if s.trust:
        trust = " trust" if s.trust_scale == defaults.trust_scale else f" trust/{shown(s.trust_scale)}"
    return f"{head} {privacy}{trust}"


def column_of(config: RunConfig) -> str:
    """The column of a run: ``0 %``, or ``40 % liar`` (its attacker fraction and strategy)."""
    a = config.attack
    return ZERO if a.fraction == 0 else f"{a.fraction * 100:g} % {a.strategy}"


def scale_label(config: RunConfig) -> str:
    """``10x10, 10 agents``."""
    g = config.grid
    return f"{g.height}x{g.width}, {g.agents} agents"


def _epsilon(label: str) -> float:
    """The epsilon a row label names (``e=4``), 0 for none."""
    return float(label.split("e=")[1].split(" ")[0]) if "e=" in label else 0.0


def _row_key(label: str) -> tuple[int, str, int, float, int]:
    if label == CONTROL:
        return (0, "", 0, 0.0, 0)
    if label.endswith("(paper)"):
        return (1, label, 0, 0.0, 0)
    words = label.split(" ")
    mechanism = next((w for w in words if w in LDP_MECHANISMS), "none")
    return (2, words[0], LDP_MECHANISMS.index(mechanism), _epsilon(label), int(words[-1].startswith("trust")))


def verdict(cell: tuple[float, float], control: tuple[float, float]) -> str:
    """``better`` / ``worse`` than the control when the 95 % intervals are apart, else ``tie``."""
    return {-1: "better", 1: "worse", 0: "tie"}[compare(cell, control)]


@dataclass(frozen=True)
class Table:
    """One scale's cells: ``stats[(row, column)] = (mean, half-width)``, and the runs behind each."""

    scale: str
    rows: list[str]
    columns: list[str]
    stats: dict[tuple[str, str], tuple[float, float]]
    runs: dict[tuple[str, str], list[SweepRun]]

    @property
    def has_control(self) -> bool:
        """Whether the control ran in any column: verdicts, targets and best rows are all against it."""
        return any((CONTROL, c) in self.stats for c in self.columns)

    def reduction(self, row: str, column: str) -> float:
        """How much lower than the control's the row's mean is in ``column`` (0.2: 20 % fewer steps)."""
        return 1.0 - self.stats[(row, column)][0] / self.stats[(CONTROL, column)][0]

    def beats(self, row: str, column: str, by: float = 0.0) -> bool:
        """Better than the control, intervals apart, and at least ``by`` lower."""
        key, control = (row, column), (CONTROL, column)
        if key not in self.stats or control not in self.stats:
            return False
        return verdict(self.stats[key], self.stats[control]) == "better" and self.reduction(row, column) >= by


def tables(runs: list[SweepRun]) -> list[Table]:
    """The runs' tables, one per scale, smallest grid first."""
    by_scale: dict[str, list[SweepRun]] = defaultdict(list)
    for r in runs:
        by_scale[scale_label(r.config)].append(r)
    out = []
    for scale, rs in sorted(by_scale.items(), key=lambda kv: kv[1][0].config.grid.cells):
        cells: dict[tuple[str, str], list[SweepRun]] = defaultdict(list)
        for r in rs:
            cells[(row_of(r.config), column_of(r.config))].append(r)
        stats = {key: mean_ci([r.honest_sg for r in v]) for key, v in cells.items()}
        rows = sorted({k[0] for k in cells}, key=_row_key)
        columns = sorted({k[1] for k in cells}, key=column_key)
        out.append(Table(scale, rows, columns, stats, dict(cells)))
    return out


def table_lines(t: Table) -> list[str]:
    """``t`` as Markdown lines, with each cell's verdict against the control and the row's count of wins."""
    return verdict_lines(t.rows, t.columns, t.stats, verdict, won="better", header="better in")


def best_rows(t: Table, count: int = 3) -> list[str]:
    """The ``count`` configurations of ``t`` (not the control) with the lowest mean over every column they ran in.

    Ranked by the worst of their reductions against the control across the columns (so a
    configuration that fails under one attack ranks below one that holds under all), then by mean.
    None without the control: "best" means best against it (an exploration sweep of a few rows has none).
    """
    if not t.has_control:
        return []
    candidates = [r for r in t.rows if r != CONTROL and all((r, c) in t.stats for c in t.columns)]

    def key(row: str) -> tuple[float, float]:
        worst = min(t.reduction(row, c) for c in t.columns if (CONTROL, c) in t.stats)
        return (-worst, float(np.mean([t.stats[(row, c)][0] for c in t.columns])))

    return sorted(candidates, key=key)[:count]


def best_without_ldp(t: Table) -> str | None:
    """The row without LDP with the lowest mean without attackers: the one the first target names.

    Rows without LDP are those without an epsilon (the paper's GRR rows, ``brnes (paper)`` and ``darl (paper)``,
    have LDP); ``None`` when ``t`` has none run without attackers.
    """
    plain = [r for r in t.rows if r not in (CONTROL, "brnes (paper)", "darl (paper)") and "e=" not in r]
    plain = [r for r in plain if (r, ZERO) in t.stats]
    return min(plain, key=lambda r: t.stats[(r, ZERO)][0]) if plain else None


def with_first_target(t: Table, rows: list[str]) -> list[str]:
    """``rows``, then the first target's row (:func:`best_without_ldp`) when it is not among them."""
    plain = best_without_ldp(t)
    return [*rows, plain] if plain is not None and plain not in rows else list(rows)


def _pct(x: float) -> str:
    return f"{x * 100:.1f} %"


def target_lines(ts: list[Table]) -> list[str]:
    """The issue's four targets, each measured: met, or the best found and by how much it falls short."""
    lines = ["## Targets", ""]
    for t in ts:
        if ZERO not in t.columns or (CONTROL, ZERO) not in t.stats:
            continue
        best = best_without_ldp(t)
        if best is not None:
            ok = t.beats(best, ZERO, 0.2)
            m, h = t.stats[(best, ZERO)]
            c, hc = t.stats[(CONTROL, ZERO)]
            lines.append(
                f"- **{t.scale}, no attackers, no LDP, 20 % below `independent`:** {'met' if ok else 'not met'}: "
                f"`{best}` {m:.1f} +- {h:.1f} against {c:.1f} +- {hc:.1f}, {_pct(t.reduction(best, ZERO))} fewer "
                f"steps, verdict {verdict((m, h), (c, hc))}."
            )
        attacks = [c for c in t.columns if c != ZERO]
        if attacks:
            rows = [r for r in t.rows if r != CONTROL and all((r, c) in t.stats for c in attacks)]
            if rows:
                best = max(rows, key=lambda r: min(t.reduction(r, c) for c in attacks))
                ok = all(t.beats(best, c, 0.1) for c in attacks)
                per = "; ".join(
                    f"{c}: {t.stats[(best, c)][0]:.1f} +- {t.stats[(best, c)][1]:.1f} "
                    f"({_pct(t.reduction(best, c))}, {verdict(t.stats[(best, c)], t.stats[(CONTROL, c)])})"
                    for c in attacks
                )
                lines.append(
                    f"- **{t.scale}, 40 % attackers of each strategy, 10 % below `independent`:** "
                    f"{'met' if ok else 'not met'}: the best single configuration `{best}`: {per}."
                )
                for column in attacks:
                    col_best = min(rows, key=lambda r, column=column: t.stats[(r, column)][0])  # type: ignore[misc]
                    if col_best != best:
                        m, h = t.stats[(col_best, column)]
                        lines.append(
                            f"  - best under {column} alone: `{col_best}` {m:.1f} +- {h:.1f} "
                            f"({_pct(t.reduction(col_best, column))})."
                        )
        private = [r for r in t.rows if "e=" in r and (r, ZERO) in t.stats and t.beats(r, ZERO)]
        if any("e=" in r for r in t.rows):
            if private:
                eps = min(_epsilon(r) for r in private)
                at = [r for r in private if _epsilon(r) == eps]
                lines.append(
                    f"- **{t.scale}, sound LDP, the smallest epsilon per answer that still beats `independent` "
                    f"without attackers:** epsilon = {eps:g}, by "
                    + ", ".join(f"`{r}` ({_pct(t.reduction(r, ZERO))})" for r in at)
                    + "."
                )
            else:
                lines.append(
                    f"- **{t.scale}, sound LDP:** no mechanism at any epsilon measured beats `independent` without "
                    "attackers (intervals apart)."
                )
    return [*lines, ""]


def draw_privacy_utility(t: Table, path: Path) -> Path | None:
    """SG against epsilon per sound mechanism and rule (no attackers), with the control's line and band."""
    points: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
    for row in t.rows:
        if "e=" not in row or (row, ZERO) not in t.stats:
            continue
        eps = _epsilon(row)
        series = row.replace(f" e={row.split('e=')[1].split(' ')[0]}", "")
        m, h = t.stats[(row, ZERO)]
        points[series].append((eps, m, h))
    if not points or (CONTROL, ZERO) not in t.stats:
        return None
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    c, hc = t.stats[(CONTROL, ZERO)]
    ax.axhline(c, color="tab:red", lw=2, label="independent (no sharing)")
    ax.axhspan(c - hc, c + hc, color="tab:red", alpha=0.15)
    from matplotlib import colormaps

    tab20 = colormaps["tab20"].colors  # type: ignore[attr-defined]
    others = [c for k, c in enumerate(tab20) if k not in (6, 7)]  # red is the control's
    markers: dict[str, str] = {}  # one marker per rule, one colour per series: 15 series stay apart
    for k, (series, pts) in enumerate(sorted(points.items())):
        pts.sort()
        ax.errorbar(
            [p[0] for p in pts],
            [p[1] for p in pts],
            yerr=[p[2] for p in pts],
            marker=markers.setdefault(series.split(" ")[0], "osD^v"[len(markers) % 5]),
            capsize=3,
            label=series,
            color=others[k % len(others)],
            linestyle="--" if "trust" in series else "-",
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("epsilon per answer")
    ax.set_ylabel("steps to goal (honest mean over all episodes)")
    ax.set_title(f"Privacy and utility, {t.scale}, no attackers (95 % intervals over seeds)")
    ax.legend(fontsize=7, ncol=2)
    fig.savefig(path)
    return path


def _curve(runs: list[SweepRun], roots: dict[str, Path]) -> np.ndarray:
    curves = [RunFigures.of(read_run(roots[r.name] / "runs" / r.name)).honest_sg for r in runs]
    n = min(len(c) for c in curves)
    return np.asarray(np.mean(np.array([c[:n] for c in curves]), axis=0), dtype=float)


def _smooth(x: np.ndarray, window: int) -> np.ndarray:
    c = np.cumsum(np.insert(x, 0, 0.0))
    return np.array([(c[i + 1] - c[max(0, i - window + 1)]) / (i + 1 - max(0, i - window + 1)) for i in range(x.size)])


def draw_learning_curve(t: Table, rows: list[str], roots: dict[str, Path], path: Path) -> Path | None:
    """Honest SG per episode (moving average, mean over seeds) of each of ``rows`` against ``independent``, per column.

    ``roots`` names the sweep folder of every run (the runs of one table may come from several sweeps).
    """
    columns = [c for c in t.columns if (rows[0], c) in t.runs and (CONTROL, c) in t.runs]
    if not columns:
        return None
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4 * len(columns), 4), dpi=100, layout="constrained")
    axes = fig.subplots(1, len(columns), squeeze=False)[0]
    colours = ("tab:green", "tab:blue", "tab:purple")
    for ax, column in zip(axes, columns, strict=True):
        for label, colour in ((CONTROL, "tab:red"), *zip(rows, colours, strict=False)):
            if (label, column) not in t.runs:
                continue
            y = _curve(t.runs[(label, column)], roots)
            ax.plot(np.arange(1, y.size + 1), _smooth(y, max(1, y.size // 50)), color=colour, label=label)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(column, fontsize=9)
        ax.set_xlabel("episode")
    axes[0].set_ylabel("steps to goal (honest mean)")
    axes[0].legend(fontsize=7)
    title = f"Learning curves, {t.scale}: the best configurations against independent (moving average, mean over seeds)"
    narrow = len(columns) <= 2  # one or two panels: the title wrapped and smaller, or it is cut at both ends
    fig.suptitle(textwrap.fill(title, 50 * len(columns)) if narrow else title, fontsize=9 if narrow else 12)
    fig.savefig(path)
    return path


def write_sharing_report(root: Path, out: Path, extra: list[Path] | None = None) -> Path:
    """Write ``sharing.md`` (and its figures) into ``out`` from the sweep in ``root`` (and sweeps ``extra``)."""
    roots = [root, *(extra or [])]
    runs_of: dict[str, Path] = {}
    runs: list[SweepRun] = []
    for r in roots:
        for run in sweep_runs(r):
            runs.append(run)
            runs_of[run.name] = r
    ts = tables(runs)
    episodes = sorted({r.config.episodes for r in runs})
    seeds = sorted({r.seed for r in runs})
    out.mkdir(parents=True, exist_ok=True)
    lines = [
        "Honest agents' mean steps to goal per episode over all episodes (lower is better), mean +- 95 % interval "
        f"over {len(seeds)} seeds, {', '.join(map(str, episodes))} episodes. Verdict against `independent` "
        "(no sharing) in the same column: better / worse when the intervals are apart, tie otherwise. "
        "Rows name the ask rule (+ the give rule when not the paper's), the LDP mechanism and its epsilon per "
        "answer, and `trust` when advisees weigh advisors by the reputation they learn (docs/sharing.md).",
        "",
    ]
    for t in ts:
        lines += [f"## {t.scale}", "", *table_lines(t), ""]
        if not t.has_control:
            lines += [f"No `{CONTROL}` runs at {t.scale}: no verdicts, targets or best rows (each is against it).", ""]
    lines += target_lines(ts)
    for t in ts:
        slug = t.scale.split(",")[0]
        picked = best_rows(t)
        if picked:
            lines.append(
                f"Best configurations at {t.scale} (by their worst reduction across columns): "
                + ", ".join(f"`{r}`" for r in picked)
                + "."
            )
            lines.append("")
        figure = draw_privacy_utility(t, out / f"sharing-privacy-{slug}.png")
        if figure is not None:
            lines += [f"![privacy and utility, {t.scale}]({figure.name})", ""]
        if picked:
            # The two best by their worst column, and the first target's row (the best without LDP and attackers).
            curve = draw_learning_curve(t, with_first_target(t, picked[:2]), runs_of, out / f"sharing-curve-{slug}.png")
            if curve is not None:
                lines += [f"![learning curves, {t.scale}]({curve.name})", ""]
    path = out / "sharing.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def best_configurations(root: Path, count: int = 3, also: tuple[str, ...] = ()) -> list[RunConfig]:
    """The ``count`` best configurations of the sweep in ``root`` (its largest table), as one config each (seed 0).

    Then, when it is not among them, the best row without LDP and without attackers (:func:`best_without_ldp`),
    so that the large scale measures the first target's configuration too; then each row named in ``also``
    that the table has and the rest left out (rows designed for another scale than the table's).
    """
    runs = sweep_runs(root)
    ts = tables(runs)
    if not ts:
        return []
    t = max(ts, key=lambda x: len(x.rows))
    picked = with_first_target(t, best_rows(t, count))
    picked += [row for row in also if row in t.rows and row not in picked]
    return [t.runs[(row, ZERO if (row, ZERO) in t.runs else t.columns[0])][0].config for row in picked]
