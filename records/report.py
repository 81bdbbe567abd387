"""Tables of the paper, rebuilt from run folders alone (``brnes report``, and the end of ``brnes bench paper``).

Everything is recomputed from ``episodes.csv`` (TG is the sum of the episodes' wall times,
the environment steps the sum of their lengths), so a report can be rebuilt at any time
from any set of run folders, sweep or swarm.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from dataclasses import asdict, fields
from pathlib import Path

from brnes.config import SCALE_GRIDS
from brnes.records.figures import all_figures
from brnes.records.layout import RunLayout
from brnes.records.runfolder import RunFolderError, read_run
from brnes.records.runstats import FRAMEWORK_ORDER, RunFigures, Table3Row, is_canonical

# Table III of the paper: TG in seconds on the authors' laptop, 1000 episodes.
PAPER_TG = {
    ("small", 0.0): {"adhoctd": 91.3, "darl": 699.7, "brnes": 552.4},
    ("small", 0.2): {"adhoctd": 3125.1, "darl": 776.5, "brnes": 584.9},
    ("small", 0.4): {"adhoctd": 4170.2, "darl": 970.1, "brnes": 754.2},
    ("medium", 0.0): {"adhoctd": 750.2, "darl": 1032.7, "brnes": 1188.9},
    ("medium", 0.3): {"adhoctd": 14845.5, "darl": 2470.1, "brnes": 1598.2},
    ("medium", 0.4): {"adhoctd": 15640.1, "darl": 2660.2, "brnes": 1877.8},
    ("large", 0.0): {"adhoctd": 45487.5, "darl": 71479.4, "brnes": 61693.8},
    ("large", 0.3): {"adhoctd": 164852.8, "darl": 95172.9, "brnes": 73740.8},
    ("large", 0.4): {"adhoctd": 245425.7, "darl": 146295.7, "brnes": 103787.3},
}
PAPER_RATIOS = {"adhoctd": 8.32, "darl": 1.41}  # X / BRNES by TG, medium scale, 40 % attackers
# Two-sided 95 % Student t quantiles by degrees of freedom (beyond 30, the normal's 1.96).
_T975 = [
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
]


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % interval (Student t; 0 for a single value)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, 0.0
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    t = _T975[n - 2] if n - 1 <= len(_T975) else 1.96
    return mean, t * sd / math.sqrt(n)


def collect(paths: list[Path], *, empty: list[Path] | None = None) -> list[RunFigures]:
    """Every complete run folder at or below ``paths`` with at least one episode.

    A complete run of no episodes (``--episodes 0``) has nothing to tabulate or draw: it is left
    out, and its path added to ``empty`` when given.
    """
    out = []
    for root in paths:
        if (root / "sweep.json").exists():
            root = root / "runs"  # a sweep folder: its tables come from its runs (the inference swarms are for Fig. 6b)
        candidates = (
            [root]
            if RunLayout(root).config.exists()
            else sorted(p.parent for p in root.rglob(RunLayout(root).config.name))
        )
        for path in candidates:
            try:
                run = read_run(path)
            except RunFolderError:
                continue
            if not (run.complete and "config" in run.meta):
                continue
            figures = RunFigures.of(run)
            if figures.episodes:
                out.append(figures)
            elif empty is not None:
                empty.append(path)
    return out


def collect_spies(paths: list[Path]) -> list[Path]:
    """Spy run folders (``brnes spy --out``) at or below ``paths``."""
    found = []
    for root in paths:
        if (root / "sweep.json").exists():
            root = root / "inference"
        if not root.exists():
            continue
        for spy_csv in [root / "spy.csv"] if (root / "spy.csv").exists() else sorted(root.rglob("spy.csv")):
            if _is_spy_record(spy_csv.parent):
                found.append(spy_csv.parent)
    return found


def _is_spy_record(folder: Path) -> bool:
    """Whether ``folder`` holds a spy's record: a ``config.json`` naming the swarm it attacked (what Fig. 6b reads)."""
    try:
        meta = json.loads(RunLayout(folder).config.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return isinstance(meta, dict) and isinstance(meta.get("swarm_config"), dict)


def table3_rows(runs: list[RunFigures]) -> list[Table3Row]:
    """Table III analogue: TG (s) and environment steps, mean and 95 % interval over seeds, with the paper's TG."""
    groups: dict[tuple[str, float, str, str], list[RunFigures]] = defaultdict(list)
    for r in runs:
        groups[(r.scale, r.fraction, r.framework, r.privacy)].append(r)
    rows = []
    for (scale, fraction, framework, privacy), rs in sorted(groups.items(), key=lambda kv: _order(kv[0])):
        tg, tg_ci = mean_ci([r.tg_seconds for r in rs])
        steps, steps_ci = mean_ci([float(r.env_steps) for r in rs])
        paper = (
            PAPER_TG.get((scale, round(fraction, 2)), {}).get(framework) if is_canonical(framework, privacy) else None
        )
        row = Table3Row(
            scale=scale,
            attackers=fraction,
            framework=framework,
            privacy=privacy,
            seeds=len(rs),
            episodes=rs[0].episodes,
            tg_s=tg,
            tg_ci95=tg_ci,
            env_steps=steps,
            env_steps_ci95=steps_ci,
            paper_tg_s=paper,
        )
        rows.append(row)
    return rows


def _order(key: tuple[str, float, str, str]) -> tuple[int, str, float, int, str]:
    scale, fraction, framework, privacy = key
    rank = list(SCALE_GRIDS).index(scale) if scale in SCALE_GRIDS else 9
    fw = FRAMEWORK_ORDER.index(framework) if framework in FRAMEWORK_ORDER else 9
    return rank, scale, fraction, fw, privacy


def headline(rows: list[Table3Row]) -> dict[str, dict[str, float]]:
    """AdhocTD/BRNES and DA-RL/BRNES by TG and by steps at the medium scale with 40 % attackers."""
    at = {r.framework: r for r in rows if r.scale == "medium" and r.attackers == 0.4 and r.canonical}
    out: dict[str, dict[str, float]] = {}
    base = at.get("brnes")
    for fw in ("adhoctd", "darl"):
        r = at.get(fw)
        if r is None or base is None:
            continue
        out[fw] = {"by_tg": r.tg_s / base.tg_s, "by_steps": r.env_steps / base.env_steps, "paper": PAPER_RATIOS[fw]}
    return out


def claims(rows: list[Table3Row]) -> list[tuple[str, bool | None, str]]:
    """The paper's claims about TG, each with whether our runs support it and the figures that say so."""
    steps = {(r.scale, r.attackers, r.framework): r.env_steps for r in rows if r.canonical}
    out: list[tuple[str, bool | None, str]] = []
    attacked = sorted({(s, f) for s, f, _ in steps if f > 0}, key=str)
    for rival, label in (("adhoctd", "AdhocTD"), ("darl", "DA-RL")):
        claim = f"BRNES reaches the goal faster than {label} under attackers"
        cases = [
            (s, f, steps[(s, f, "brnes")], steps[(s, f, rival)])
            for s, f in attacked
            if {(s, f, "brnes"), (s, f, rival)} <= steps.keys()
        ]
        if not cases:
            out.append((claim, None, "no runs to judge by"))
            continue
        wins = [c for c in cases if c[2] < c[3]]
        detail = "; ".join(f"{s} {f:.0%}: {b:,.0f} vs {r:,.0f} steps" for s, f, b, r in cases)
        out.append((claim, len(wins) == len(cases), detail))
    clean: list[tuple[str, float, float, float]] = []
    for s in SCALE_GRIDS:
        if all((s, 0.0, fw) in steps for fw in ("adhoctd", "brnes", "darl")):
            clean.append((s, steps[(s, 0.0, "adhoctd")], steps[(s, 0.0, "brnes")], steps[(s, 0.0, "darl")]))
    if clean:
        ok = all(a <= min(b, d) for _, a, b, d in clean)
        detail = "; ".join(f"{s}: AdhocTD {a:,.0f}, BRNES {b:,.0f}, DA-RL {d:,.0f} steps" for s, a, b, d in clean)
        out.append(("With no attackers AdhocTD (no LDP noise) is fastest", ok, detail))
    return out


def write_report(paths: list[Path], out: Path) -> Path:
    """Write ``report.md`` and ``table3.csv`` into ``out`` from the runs at or below ``paths``; return report.md's path.

    Nothing is written when no run can be reported on (a :class:`RunFolderError` says why).
    """
    empty: list[Path] = []
    runs = collect(paths, empty=empty)
    where = ", ".join(map(str, paths))
    if not runs:
        why = f"; {len(empty)} complete run(s) there have no episodes, e.g. {empty[0]}" if empty else ""
        raise RunFolderError(f"no complete run folder with an episode at or below {where}{why}")
    out.mkdir(parents=True, exist_ok=True)
    rows = table3_rows(runs)
    with (out / "table3.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=[c.name for c in fields(Table3Row)])
        w.writeheader()
        w.writerows(asdict(r) for r in rows)
    lines = [
        "# BRNES: the paper's tables, from our runs",
        "",
        f"{len(runs)} complete runs from {where}. TG is wall time on this machine; environment steps are",
        "machine-independent. Intervals are 95 % (Student t over seeds). "
        "The paper's TG is from its Table III (1000 episodes).",
        "",
        "## Table III analogue",
        "",
        "| scale | attackers | framework | privacy | seeds | episodes | TG (s) | env steps | paper TG (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        paper = "" if r.paper_tg_s is None else f"{r.paper_tg_s:,.1f}"
        case = f"{r.scale} | {r.attackers:.0%} | {r.framework} | {r.privacy} | {r.seeds} | {r.episodes}"
        measured = f"{r.tg_s:.2f} ± {r.tg_ci95:.2f} | {r.env_steps:,.0f} ± {r.env_steps_ci95:,.0f}"
        lines.append(f"| {case} | {measured} | {paper} |")
    if empty:
        lines += ["", f"Left out: {len(empty)} complete run(s) with no episodes ({', '.join(map(str, empty))})."]
    lines += ["", "## Headline ratios (medium scale, 40 % attackers)", ""]
    ratios = headline(rows)
    if not ratios:
        lines.append("Not enough runs (needs medium scale, 40 % attackers, with brnes and the baselines).")
    for fw, ratio in ratios.items():
        by = f"{ratio['by_tg']:.2f}x by TG, {ratio['by_steps']:.2f}x by environment steps"
        lines.append(f"- {fw} / brnes: {by} (paper: {ratio['paper']}x by TG)")
    lines += ["", "## The paper's claims, checked", ""]
    for claim, ok, detail in claims(rows):
        verdict = "not judged" if ok is None else ("supported" if ok else "NOT supported")
        lines.append(f"- **{claim}**: {verdict} by our runs ({detail}).")
    lines += ["", "## Figures", ""]
    spies = collect_spies(paths)
    try:
        figures = all_figures(runs, rows, spies, out)
    except ImportError:  # matplotlib is loaded by the first figure drawn
        figures = []
        lines.append("matplotlib is not installed (`pip install -e '.[figures]'`): no figures drawn.")
    lines += [f"- ![{f.stem}]({f.name})" for f in figures]
    if not spies:
        lines.append(
            "- Fig. 6b (inference success) needs spy runs: `brnes spy --target K --out DIR` "
            "against swarms at several epsilons."
        )
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
