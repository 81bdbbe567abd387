"""A sweep's own report, from its folder alone: a table over its grid and a figure per axis.

``sweep.json`` names the grids and their axes; each run folder's ``config.json`` names its
cell (``axes``, ``grid``) and its seed. Per run, the figures are the honest agents' mean steps
to goal (SG) and reward over all its episodes, TG (learning only) and environment steps, all
recomputed from ``episodes.csv``; per cell, their mean and 95 % interval over seeds (Student t).
A figure per axis of each grid: the metric against that axis' values, one line per value of the
next axis (the others averaged, seed by seed).
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from brnes.config import RunConfig
from brnes.records.figures import finish
from brnes.records.layout import RunLayout
from brnes.records.report import mean_ci
from brnes.records.runfolder import RunFolderError, read_run
from brnes.records.runstats import RunFigures
from brnes.runoptions import shown

if TYPE_CHECKING:
    from matplotlib.figure import Figure

METRICS = (
    ("honest_sg", "honest SG", "steps to goal (honest mean)"),
    ("honest_reward", "reward", "reward (honest mean)"),
    ("tg_s", "TG (s)", "TG, learning only (s)"),
    ("env_steps", "env steps", "environment steps"),
)
"""(field of :class:`SweepRun`, table heading, figure label) of every figure a sweep's table gives per cell."""
DRAWN = ("honest_sg", "honest_reward")
"""The metrics a figure per axis shows (one panel each)."""


@dataclass(frozen=True)
class SweepRun:
    """One complete run of a sweep, with its cell and its figures over all episodes."""

    name: str
    label: str
    axes: dict[str, Any]
    seed: int
    config: RunConfig
    honest_sg: float
    honest_reward: float
    tg_s: float
    env_steps: float


def read_manifest(root: Path) -> dict[str, Any]:
    """``root/sweep.json`` (``spec``: the grids, ``runs``: every run's name in the grid's order)."""
    try:
        data = json.loads((root / "sweep.json").read_text())
    except (OSError, ValueError) as e:
        raise RunFolderError(f"{root} is not a sweep folder (sweep.json: {e})") from e
    if not isinstance(data, dict) or not isinstance(data.get("spec"), dict):
        raise RunFolderError(f"{root}/sweep.json names no spec (a sweep of an older brnes)")
    return data


def is_sweep(root: Path) -> bool:
    """Whether ``root`` is a sweep folder with a spec (``brnes sweep``'s)."""
    try:
        read_manifest(root)
    except RunFolderError:
        return False
    return True


_READ: dict[Path, tuple[tuple[Any, ...], list[SweepRun]]] = {}
"""The runs :func:`sweep_runs` read, per sweep folder, with the stamp of the files they came from."""


def _stamp(root: Path, names: list[str]) -> tuple[Any, ...]:
    """What a sweep folder's runs hold, cheaply: each run's summary and episodes' size and time of change."""
    marks: list[Any] = []
    for name in names:
        layout = RunLayout(root / "runs" / name)
        for path in (layout.summary, layout.episodes):
            try:
                st = path.stat()
            except OSError:
                marks.append(None)
            else:
                marks.append((st.st_size, st.st_mtime_ns))
    return (tuple(names), tuple(marks))


def sweep_runs(root: Path) -> list[SweepRun]:
    """Every complete run of the sweep in ``root`` that has an episode, in the grid's order.

    Read once per process while the folder's runs are unchanged: the reports of one sweep (``sweep.md``
    and the paper's, defences' or sharing's) each ask, and a run of 1000 episodes is a 10,000-row CSV.
    """
    names = [str(n) for n in read_manifest(root).get("runs", [])]
    stamp = _stamp(root, names)
    held = _READ.get(root.resolve())
    if held is not None and held[0] == stamp:
        return list(held[1])
    runs = _read_sweep_runs(root, names)
    _READ[root.resolve()] = (stamp, runs)
    return list(runs)


def _read_sweep_runs(root: Path, names: list[str]) -> list[SweepRun]:
    order = {name: i for i, name in enumerate(names)}
    out = []
    for name in sorted(order, key=order.__getitem__):
        try:
            run = read_run(root / "runs" / name)
        except RunFolderError:
            continue
        if not run.complete:
            continue
        figures = RunFigures.of(run)
        if not figures.episodes:
            continue
        out.append(
            SweepRun(
                name=name,
                label=str(run.meta.get("grid", "")),
                axes=dict(run.meta.get("axes", {})),
                seed=figures.seed,
                config=run.config,
                honest_sg=_mean(figures.honest_sg),
                honest_reward=_mean(figures.honest_reward),
                tg_s=figures.tg_seconds,
                env_steps=float(figures.env_steps),
            )
        )
    return out


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else math.nan


@dataclass(frozen=True)
class CellRow:
    """One cell of the grid over its seeds: each metric's mean and 95 % half-width."""

    label: str
    axes: tuple[tuple[str, Any], ...]
    seeds: int
    stats: dict[str, tuple[float, float]]


def cell_rows(runs: list[SweepRun]) -> list[CellRow]:
    """The runs grouped by cell (grid label and axis values), in the grid's order."""
    groups: dict[tuple[str, tuple[tuple[str, str], ...]], list[SweepRun]] = defaultdict(list)
    for r in runs:
        groups[(r.label, tuple((k, shown(v)) for k, v in r.axes.items()))].append(r)
    rows = []
    for (label, _), rs in groups.items():
        stats = {field: mean_ci([float(getattr(r, field)) for r in rs]) for field, _, _ in METRICS}
        rows.append(CellRow(label, tuple(rs[0].axes.items()), len(rs), stats))
    return rows


def _cell_text(mean: float, ci: float, field: str) -> str:
    if field == "env_steps":
        return f"{mean:,.0f} ± {ci:,.0f}"
    if field == "tg_s":
        return f"{mean:.3g} ± {ci:.2g}"
    return f"{mean:.2f} ± {ci:.2f}"


def write_sweep_report(root: Path, out: Path) -> Path:
    """Write ``sweep.md``, ``sweep.csv`` and a figure per axis into ``out`` from the sweep in ``root``; sweep.md's path.

    Raises :class:`RunFolderError` when no run of the sweep is complete yet.
    """
    manifest = read_manifest(root)
    spec = manifest["spec"]
    if spec.get("name", "sweep") == "sweep":  # a sweep typed on the command line: called after its folder
        spec = {**spec, "name": root.resolve().name}
    runs = sweep_runs(root)
    if not runs:
        raise RunFolderError(f"no complete run with an episode in the sweep at {root}")
    rows = cell_rows(runs)
    axis_names = list(dict.fromkeys(k for grid in spec.get("grid", []) for k in axis_order(grid)))
    labelled = any(row.label for row in rows)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "sweep.csv").open("w", newline="") as f:
        w = csv.writer(f)
        head = [*(["grid"] if labelled else []), *axis_names, "seeds"]
        w.writerow(head + [f"{field}{tail}" for field, _, _ in METRICS for tail in ("", "_ci95")])
        for row in rows:
            axes = dict(row.axes)
            w.writerow(
                [*([row.label] if labelled else []), *(shown(axes[a]) if a in axes else "" for a in axis_names)]
                + [row.seeds]
                + [x for field, _, _ in METRICS for x in row.stats[field]]
            )
    total = len(manifest.get("runs", []))
    lines = [
        f"# Sweep {spec.get('name', '')}: {len(runs)} of {total} runs complete",
        "",
        *([spec["description"][0].upper() + spec["description"][1:] + ".", ""] if spec.get("description") else []),
        "Per run: the honest agents' mean steps to goal (SG) and reward over all its episodes, TG (learning only) "
        "and environment steps, from its episodes.csv. Per cell: mean ± half-width of the 95 % interval over its "
        "seeds (Student t; 0 for one seed). Lower SG is better.",
        "",
        "| " + " | ".join([*(["grid"] if labelled else []), *axis_names, "seeds", *(h for _, h, _ in METRICS)]) + " |",
        "|" + "---|" * ((1 if labelled else 0) + len(axis_names) + 1 + len(METRICS)),
    ]
    for row in rows:
        axes = dict(row.axes)
        cells = [*([row.label] if labelled else []), *(shown(axes[a]) if a in axes else "" for a in axis_names)]
        cells += [str(row.seeds), *(_cell_text(*row.stats[field], field) for field, _, _ in METRICS)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Figures", ""]
    try:
        figures = axis_figures(spec, runs, out)
    except ImportError:  # matplotlib is loaded by the first figure drawn
        figures = []
        lines.append("matplotlib is missing (a dependency: reinstall with `pip install -e .`): no figures drawn.")
    lines += [f"- ![{f.stem}]({f.name})" for f in figures]
    if not figures:
        lines.append("No axis to draw against (every grid of this sweep is a single cell).")
    path = out / "sweep.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def axis_order(grid: dict[str, Any]) -> list[str]:
    """A grid's axes in the spec's order (``sweep.json`` sorts its keys, so the order is kept in ``axis_order``)."""
    axes = list(grid.get("axes", {}))
    order = grid.get("axis_order")
    return list(order) if isinstance(order, list) and sorted(order) == sorted(axes) else axes


def axis_figures(spec: dict[str, Any], runs: list[SweepRun], out: Path) -> list[Path]:
    """A PNG per axis of every grid of ``spec`` (``sweep_<grid>_<axis>.png``), from ``runs``."""
    written = []
    grids = spec.get("grid", [])
    for grid in grids:
        label = str(grid.get("label", ""))
        axes = axis_order(grid)
        mine = [r for r in runs if r.label == label and set(r.axes) == set(axes)]
        if not axes or not mine:
            continue
        for i, axis in enumerate(axes):
            lines_by = axes[(i + 1) % len(axes)] if len(axes) > 1 else None
            fig = draw_axis(spec, label, axis, lines_by, [a for a in axes if a not in (axis, lines_by)], mine)
            path = out / f"sweep_{label + '_' if label else ''}{axis}.png"
            fig.savefig(path)
            written.append(path)
    return written


def _numeric(values: list[Any]) -> bool:
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)


def draw_axis(
    spec: dict[str, Any], label: str, axis: str, lines_by: str | None, averaged: list[str], runs: list[SweepRun]
) -> Figure:
    """The metrics of :data:`DRAWN` against ``axis``: a line per value of ``lines_by``, the ``averaged`` axes pooled.

    A point: per seed, the mean over the cells of that x and line (the averaged axes' values);
    then the mean over seeds, with its 95 % interval as an error bar.
    """
    from matplotlib.figure import Figure  # no pyplot: no global state, nothing to close, no display needed

    xs = list(dict.fromkeys(r.axes[axis] for r in runs))
    numeric = _numeric(xs)
    if numeric:
        xs = sorted(xs)
    line_values = list(dict.fromkeys(r.axes[lines_by] for r in runs)) if lines_by else [None]
    log = numeric and min(xs) > 0 and max(xs) / min(xs) >= 50
    fig = Figure(figsize=(6.4, 2.4 * len(DRAWN) + 0.9), dpi=100, layout="constrained")
    panels = fig.subplots(len(DRAWN), 1, sharex=True, squeeze=False)[:, 0]
    seeds_seen = 0
    for ax, field in zip(panels, DRAWN, strict=True):
        heading = next(lab for f, _, lab in METRICS if f == field)
        for k, line in enumerate(line_values):
            points, errors, at = [], [], []
            for j, x in enumerate(xs):
                per_seed: dict[int, list[float]] = defaultdict(list)
                for r in runs:
                    if r.axes[axis] == x and (lines_by is None or r.axes[lines_by] == line):
                        per_seed[r.seed].append(float(getattr(r, field)))
                if not per_seed:
                    continue
                seeds_seen = max(seeds_seen, len(per_seed))
                m, ci = mean_ci([sum(v) / len(v) for v in per_seed.values()])
                points.append(m)
                errors.append(ci)
                # categorical axes: lines side by side, a little apart, so their error bars do not hide each other
                at.append(x if numeric else j + (k - (len(line_values) - 1) / 2) * 0.08)
            name = f"{lines_by} = {shown(line)}" if lines_by else None
            # a line joins the points of a numeric axis; a categorical one's values have no order to draw
            style = "-" if numeric else "none"
            ax.errorbar(at, points, yerr=errors, marker="o", ms=4, lw=1.2, ls=style, capsize=3, label=name)
        ax.set_ylabel(heading)
        if field == "honest_sg":  # steps are never negative: a wide interval (two seeds) must not draw them so
            ax.set_ylim(bottom=max(0.0, ax.get_ylim()[0]))
        ax.grid(alpha=0.3)
        if log:
            ax.set_xscale("log")
        if lines_by and field == DRAWN[0]:
            ax.legend(fontsize=8, ncols=min(len(line_values), 3))
    bottom = panels[-1]
    if numeric:
        bottom.set_xticks(xs, [shown(x) for x in xs])
    else:
        bottom.set_xticks(range(len(xs)), [shown(x) for x in xs], rotation=20 if len(xs) > 4 else 0)
    bottom.set_xlabel(axis.replace("_", "-"), fontsize=9)
    grid_name = f" ({label})" if label else ""
    pooled = f"; averaged over {', '.join(a.replace('_', '-') for a in averaged)}" if averaged else ""
    note = (
        f"Point: mean over {seeds_seen} seed(s) of each run's honest-agent mean over all its episodes{pooled}; "
        "bar: 95 % interval over seeds."
    )
    return finish(fig, f"Sweep {spec.get('name', '')}{grid_name}: against {axis.replace('_', '-')}", note)
