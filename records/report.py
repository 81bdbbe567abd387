"""Tables of the paper, rebuilt from run folders alone (``brnes report``, and the end of ``brnes bench paper``).

Everything is recomputed from ``episodes.csv`` (TG is the sum of the episodes' wall times,
the environment steps the sum of their lengths), so a report can be rebuilt at any time
from any set of run folders, sweep or swarm.
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from brnes.config import SCALE_GRIDS, RunConfig
from brnes.records.runfolder import RunFolderError, RunRecord, read_run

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
# The privacy setting of each framework as the paper ran it (Table III uses epsilon = 1).
CANONICAL = {"adhoctd": "none", "independent": "none", "darl": "eps=1", "brnes": "eps=1"}


def canonical(row: dict[str, object]) -> bool:
    """Whether a table row is its framework as the paper ran it (not a privacy-sweep variant)."""
    return CANONICAL.get(str(row["framework"])) == row["privacy"]


FRAMEWORK_ORDER = ("adhoctd", "darl", "brnes", "independent")

# Two-sided 95 % Student t quantiles by degrees of freedom (beyond 30, the normal's 1.96).
_T975 = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042]  # fmt: skip


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % interval (Student t; 0 for a single value)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, 0.0
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    t = _T975[n - 2] if n - 1 <= len(_T975) else 1.96
    return mean, t * sd / math.sqrt(n)


def scale_of(cfg: RunConfig) -> str:
    """``small``/``medium``/``large`` when the grid is a paper preset, else ``HxW-Nagents``."""
    g = cfg.grid
    for name, preset in SCALE_GRIDS.items():
        if (g.height, g.width, g.agents, g.obstacles) == (preset["height"], preset["width"], preset["agents"], preset["obstacles"]):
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

    @classmethod
    def of(cls, run: RunRecord) -> RunFigures:
        """Figures of a run folder."""
        cfg = run.config
        wall: dict[int, float] = {}
        length: dict[int, int] = {}
        sg: dict[int, list[float]] = defaultdict(list)
        reward: dict[int, list[float]] = defaultdict(list)
        dq: dict[int, list[float]] = defaultdict(list)
        for r in run.episodes:
            e = int(r["episode"])
            wall[e], length[e] = float(r["wall_s"]), int(r["episode_steps"])
            if r["role"] == "honest":
                sg[e].append(float(r["steps"]))
                reward[e].append(float(r["reward"]))
                dq[e].append(float(r["dq_mean"]))
        s = cfg.sharing
        privacy = "none" if s.framework in ("adhoctd", "independent") or s.ldp == "none" else f"eps={s.epsilon:g}"
        order = sorted(wall)
        return cls(
            path=run.path, scale=scale_of(cfg), fraction=cfg.attack.fraction, framework=s.framework, privacy=privacy, seed=cfg.seed,
            tg_seconds=sum(wall.values()), env_steps=sum(length.values()), episodes=len(order),
            honest_sg=[sum(sg[e]) / max(len(sg[e]), 1) for e in order], honest_reward=[sum(reward[e]) / max(len(reward[e]), 1) for e in order],
            honest_dq=[sum(dq[e]) / max(len(dq[e]), 1) for e in order],
        )  # fmt: skip


def collect(paths: list[Path]) -> list[RunFigures]:
    """Every complete run folder at or below ``paths``."""
    out = []
    for root in paths:
        if (root / "sweep.json").exists():
            root = root / "runs"  # a sweep folder: its tables come from its runs (the inference swarms are for Fig. 6b)
        candidates = [root] if (root / "config.json").exists() else sorted(p.parent for p in root.rglob("config.json"))
        for path in candidates:
            try:
                run = read_run(path)
            except RunFolderError:
                continue
            if run.complete and "config" in run.meta:
                out.append(RunFigures.of(run))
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
            if (spy_csv.parent / "config.json").exists():
                found.append(spy_csv.parent)
    return found


def table3_rows(runs: list[RunFigures]) -> list[dict[str, object]]:
    """Table III analogue: TG (s) and environment steps, mean and 95 % interval over seeds, with the paper's TG."""
    groups: dict[tuple[str, float, str, str], list[RunFigures]] = defaultdict(list)
    for r in runs:
        groups[(r.scale, r.fraction, r.framework, r.privacy)].append(r)
    rows = []
    for (scale, fraction, framework, privacy), rs in sorted(groups.items(), key=lambda kv: _order(kv[0])):
        tg, tg_ci = mean_ci([r.tg_seconds for r in rs])
        steps, steps_ci = mean_ci([float(r.env_steps) for r in rs])
        paper = PAPER_TG.get((scale, round(fraction, 2)), {}).get(framework) if CANONICAL.get(framework) == privacy else None
        rows.append({
            "scale": scale, "attackers": fraction, "framework": framework, "privacy": privacy, "seeds": len(rs),
            "episodes": rs[0].episodes, "tg_s": tg, "tg_ci95": tg_ci, "env_steps": steps, "env_steps_ci95": steps_ci,
            "paper_tg_s": paper,
        })  # fmt: skip
    return rows


def _order(key: tuple[str, float, str, str]) -> tuple[int, str, float, int, str]:
    scale, fraction, framework, privacy = key
    rank = list(SCALE_GRIDS).index(scale) if scale in SCALE_GRIDS else 9
    fw = FRAMEWORK_ORDER.index(framework) if framework in FRAMEWORK_ORDER else 9
    return rank, scale, fraction, fw, privacy


def headline(rows: list[dict[str, object]]) -> dict[str, dict[str, float | None]]:
    """AdhocTD/BRNES and DA-RL/BRNES by TG and by steps at the medium scale with 40 % attackers."""
    at = {r["framework"]: r for r in rows if r["scale"] == "medium" and r["attackers"] == 0.4 and canonical(r)}
    out: dict[str, dict[str, float | None]] = {}
    base = at.get("brnes")
    for fw in ("adhoctd", "darl"):
        r = at.get(fw)
        if r is None or base is None:
            continue
        out[fw] = {
            "by_tg": float(r["tg_s"]) / float(base["tg_s"]),  # type: ignore[arg-type]
            "by_steps": float(r["env_steps"]) / float(base["env_steps"]),  # type: ignore[arg-type]
            "paper": PAPER_RATIOS[fw],
        }
    return out


def claims(rows: list[dict[str, object]]) -> list[tuple[str, bool | None, str]]:
    """The paper's claims about TG, each with whether our runs support it and the figures that say so."""
    by = {(r["scale"], r["attackers"], r["framework"]): r for r in rows if canonical(r)}
    out: list[tuple[str, bool | None, str]] = []

    def steps(scale: object, frac: object, fw: str) -> float | None:
        r = by.get((scale, frac, fw))
        return None if r is None else float(r["env_steps"])  # type: ignore[arg-type]

    attacked = sorted({(s, f) for s, f, _ in by if f > 0}, key=str)  # type: ignore[operator]
    for rival, label in (("adhoctd", "AdhocTD"), ("darl", "DA-RL")):
        cases = [(s, f, steps(s, f, "brnes"), steps(s, f, rival)) for s, f in attacked]
        cases = [c for c in cases if c[2] is not None and c[3] is not None]
        if not cases:
            out.append((f"BRNES reaches the goal faster than {label} under attackers", None, "no runs to judge by"))
            continue
        wins = [c for c in cases if c[2] < c[3]]  # type: ignore[operator]
        detail = "; ".join(f"{s} {f:.0%}: {b:,.0f} vs {r:,.0f} steps" for s, f, b, r in cases)  # type: ignore[str-format]
        out.append((f"BRNES reaches the goal faster than {label} under attackers", len(wins) == len(cases), detail))
    clean = [(s, steps(s, 0.0, "adhoctd"), steps(s, 0.0, "brnes"), steps(s, 0.0, "darl")) for s in SCALE_GRIDS]
    clean = [c for c in clean if None not in c]
    if clean:
        ok = all(a <= min(b, d) for _, a, b, d in clean)  # type: ignore[operator,type-var]
        detail = "; ".join(f"{s}: AdhocTD {a:,.0f}, BRNES {b:,.0f}, DA-RL {d:,.0f} steps" for s, a, b, d in clean)  # type: ignore[str-format]
        out.append(("With no attackers AdhocTD (no LDP noise) is fastest", ok, detail))
    return out


def write_report(paths: list[Path], out: Path) -> Path:
    """Write ``report.md`` and ``table3.csv`` into ``out`` from the runs at or below ``paths``; return the report's path."""
    runs = collect(paths)
    if not runs:
        raise RunFolderError(f"no complete run folder at or below {', '.join(map(str, paths))}")
    out.mkdir(parents=True, exist_ok=True)
    rows = table3_rows(runs)
    with (out / "table3.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = ["# BRNES: the paper's tables, from our runs", "",
             f"{len(runs)} complete runs from {', '.join(map(str, paths))}. TG is wall time on this machine; environment steps are",
             "machine-independent. Intervals are 95 % (Student t over seeds). The paper's TG is from its Table III (1000 episodes).", "",
             "## Table III analogue", "",
             "| scale | attackers | framework | privacy | seeds | episodes | TG (s) | env steps | paper TG (s) |",
             "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        paper = "" if r["paper_tg_s"] is None else f"{r['paper_tg_s']:,.1f}"
        lines.append(f"| {r['scale']} | {r['attackers']:.0%} | {r['framework']} | {r['privacy']} | {r['seeds']} | {r['episodes']} | "
                     f"{r['tg_s']:.2f} ± {r['tg_ci95']:.2f} | {r['env_steps']:,.0f} ± {r['env_steps_ci95']:,.0f} | {paper} |")  # fmt: skip
    lines += ["", "## Headline ratios (medium scale, 40 % attackers)", ""]
    ratios = headline(rows)
    if not ratios:
        lines.append("Not enough runs (needs medium scale, 40 % attackers, with brnes and the baselines).")
    for fw, r in ratios.items():
        lines.append(f"- {fw} / brnes: {r['by_tg']:.2f}x by TG, {r['by_steps']:.2f}x by environment steps (paper: {r['paper']}x by TG)")
    lines += ["", "## The paper's claims, checked", ""]
    for claim, ok, detail in claims(rows):
        verdict = "not judged" if ok is None else ("supported" if ok else "NOT supported")
        lines.append(f"- **{claim}**: {verdict} by our runs ({detail}).")
    lines += ["", "## Figures", ""]
    try:
        from brnes.records.figures import all_figures

        figures = all_figures(runs, rows, collect_spies(paths), out)
    except ImportError:
        figures = []
        lines.append("matplotlib is not installed (`pip install -e '.[figures]'`): no figures drawn.")
    lines += [f"- ![{f.stem}]({f.name})" for f in figures]
    if not collect_spies(paths):
        lines.append("- Fig. 6b (inference success) needs spy runs: `brnes spy --target K --out DIR` against swarms at several epsilons.")
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
