"""Tables of the paper, rebuilt from run folders alone (``brnes report``, and the end of ``brnes bench paper``).

Everything is recomputed from ``episodes.csv`` (TG is the sum of the episodes' wall times,
the environment steps the sum of their lengths), so a report can be rebuilt at any time
from any set of run folders, sweep or swarm.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from collections import defaultdict
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from brnes.config import SCALE_GRIDS
from brnes.errors import BrnesError
from brnes.records.figures import SpyRecord, all_figures, caption, privacy_order, read_spy
from brnes.records.layout import RunLayout
from brnes.records.runfolder import RunFolderError, read_run
from brnes.records.runstats import CANONICAL, FRAMEWORK_ORDER, RunFigures, Table3Row, is_canonical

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
            attacker_answers=sum(r.byzantine_answers for r in rs) / len(rs),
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


SUPPORTED, CONTRADICTED, INCONCLUSIVE = "supported", "contradicted", "inconclusive"
VERDICT_RULE = (
    "Each claim is checked case by case on pairs of runs with the same seed (runs of one seed share their "
    "random streams, so pairing takes some of the luck of the draw out). Per seed we take the claim's margin "
    "(how much better the side the paper favours did; positive agrees with the paper), then the mean margin and "
    "its 95 % interval over seeds (Student t). **supported**: the whole interval is above 0; **contradicted**: "
    "the whole interval is below 0; **inconclusive**: the interval holds 0, or fewer than two seeds are paired "
    "(no interval)."
)


def verdict(margins: list[float]) -> tuple[str, float, float]:
    """:data:`VERDICT_RULE` on per-seed margins (positive agrees with the claim): the verdict, mean and half-width."""
    if not margins:
        return INCONCLUSIVE, math.nan, math.nan
    mean, ci = mean_ci(margins)
    if len(margins) < 2:
        return INCONCLUSIVE, mean, math.nan
    if mean - ci > 0:
        return SUPPORTED, mean, ci
    if mean + ci < 0:
        return CONTRADICTED, mean, ci
    return INCONCLUSIVE, mean, ci


@dataclass(frozen=True)
class Case:
    """One case of a claim: the side the paper favours against the other, over paired seeds."""

    name: str
    favoured: str
    other: str
    favoured_mean: float
    other_mean: float
    margin: float
    margin_ci95: float
    seeds: int
    verdict: str
    also: str = ""
    """A second verdict by another measure (TG in seconds, for the TG claims), or empty."""
    note: str = ""


def compare(
    name: str,
    favoured: tuple[str, dict[int, float]],
    other: tuple[str, dict[int, float]],
    *,
    lower_is_better: bool,
    also: tuple[dict[int, float], dict[int, float]] | None = None,
) -> Case:
    """A :class:`Case`: ``favoured`` beats ``other`` (per-seed values), judged on the seeds both have."""
    (fav_label, fav), (oth_label, oth) = favoured, other
    seeds = sorted(fav.keys() & oth.keys())
    sign = 1.0 if lower_is_better else -1.0
    margins = [sign * (oth[s] - fav[s]) for s in seeds]
    v, m, ci = verdict(margins)
    second = ""
    if also is not None:
        a_fav, a_oth = also
        both = sorted(a_fav.keys() & a_oth.keys())
        second = verdict([sign * (a_oth[s] - a_fav[s]) for s in both])[0]
    note = "identical in every seed" if len(seeds) > 1 and all(x == 0 for x in margins) else ""
    return Case(
        name=name,
        favoured=fav_label,
        other=oth_label,
        favoured_mean=_mean_of([fav[s] for s in seeds]),
        other_mean=_mean_of([oth[s] for s in seeds]),
        margin=m,
        margin_ci95=ci,
        seeds=len(seeds),
        verdict=v,
        also=second,
        note=note,
    )


def _mean_of(values: list[float]) -> float:
    return sum(values) / len(values) if values else math.nan


@dataclass(frozen=True)
class Claim:
    """A claim of the paper, where it makes it, what measures it, and its cases."""

    text: str
    source: str
    measure: str
    unit: str
    cases: list[Case]
    also: str = ""
    """Header of :attr:`Case.also` (empty: no second measure)."""
    missing: str = ""
    """What runs the claim needs, when there are none to judge by."""


LABEL = {"adhoctd": "AdhocTD", "darl": "DA-RL", "brnes": "BRNES", "independent": "independent"}
PAPER_PRIVACY = ("eps=0.01", "eps=0.1", "eps=0.5")  # compared with eps=1, the paper's Table III setting


def _per_seed(runs: list[RunFigures]) -> dict[tuple[str, float, str, str], dict[int, RunFigures]]:
    out: dict[tuple[str, float, str, str], dict[int, RunFigures]] = defaultdict(dict)
    for r in runs:
        out[(r.scale, r.fraction, r.framework, r.privacy)][r.seed] = r
    return out


def late_dq(r: RunFigures) -> float:
    """Mean |dQ| of the honest agents over the second half of the run: the lower, the nearer convergence."""
    half = r.honest_dq[len(r.honest_dq) // 2 :]
    return sum(half) / len(half)


def _values(group: dict[int, RunFigures], measure: str) -> dict[int, float]:
    get = {
        "steps": lambda r: float(r.env_steps),
        "tg": lambda r: r.tg_seconds,
        "sg": lambda r: sum(r.honest_sg) / len(r.honest_sg),
        "reward": lambda r: sum(r.honest_reward) / len(r.honest_reward),
        "dq": late_dq,
    }[measure]
    return {s: get(r) for s, r in group.items()}


def _scale_key(case: tuple[str, float]) -> tuple[int, str, float]:
    scale, fraction = case
    return (list(SCALE_GRIDS).index(scale) if scale in SCALE_GRIDS else 9, scale, fraction)


def _tg_case(name: str, favoured: tuple[str, dict[int, RunFigures]], other: tuple[str, dict[int, RunFigures]]) -> Case:
    """A TG case: judged by environment steps, with the verdict by TG in seconds beside."""
    (fav_label, fav), (oth_label, oth) = favoured, other
    return compare(
        name,
        (fav_label, _values(fav, "steps")),
        (oth_label, _values(oth, "steps")),
        lower_is_better=True,
        also=(_values(fav, "tg"), _values(oth, "tg")),
    )


def claims(runs: list[RunFigures], spies: list[SpyRecord] | None = None) -> list[Claim]:
    """Every claim of the paper's results, each case judged by :func:`verdict` (:data:`VERDICT_RULE`)."""
    g = _per_seed(runs)

    def canon(scale: str, fraction: float, fw: str) -> dict[int, RunFigures]:
        return g.get((scale, fraction, fw, CANONICAL[fw]), {})

    cases_at = sorted({(k[0], k[1]) for k in g if is_canonical(k[2], k[3])}, key=_scale_key)
    out: list[Claim] = []
    for rival in ("adhoctd", "darl"):
        cases = []
        for scale, fraction in cases_at:
            b, r = canon(scale, fraction, "brnes"), canon(scale, fraction, rival)
            if fraction > 0 and b and r:
                cases.append(_tg_case(f"{scale}, {fraction:.0%} attackers", ("BRNES", b), (LABEL[rival], r)))
        out.append(
            Claim(
                f"Under attackers BRNES reaches the goal faster than {LABEL[rival]}",
                "Table III, Fig. 6a, conclusion",
                "environment steps of the whole run (TG, machine-independent; fewer is better)",
                "steps",
                cases,
                also="verdict by TG (s)",
                missing=f"needs brnes and {rival} runs with attackers",
            )
        )
    cases = []
    for scale, fraction in cases_at:
        a = canon(scale, fraction, "adhoctd")
        if fraction > 0 or not a:
            continue
        for rival in ("brnes", "darl"):
            r = canon(scale, fraction, rival)
            if r:
                cases.append(_tg_case(f"{scale}, no attackers, vs {LABEL[rival]}", ("AdhocTD", a), (LABEL[rival], r)))
    out.append(
        Claim(
            "With no attackers AdhocTD (no LDP noise) is the fastest",
            "Table III, section V (TG analysis)",
            "environment steps of the whole run (fewer is better)",
            "steps",
            cases,
            also="verdict by TG (s)",
            missing="needs adhoctd, brnes and darl runs with no attackers",
        )
    )
    cases = [
        compare(
            f"{scale}, no attackers",
            ("BRNES", _values(canon(scale, fraction, "brnes"), "sg")),
            ("DA-RL", _values(canon(scale, fraction, "darl"), "sg")),
            lower_is_better=True,
        )
        for scale, fraction in cases_at
        if fraction == 0 and canon(scale, fraction, "brnes") and canon(scale, fraction, "darl")
    ]
    out.append(
        Claim(
            "With no attackers BRNES outperforms DA-RL",
            "Fig. 4a, section V (SG and reward)",
            "steps to goal of the honest agents, mean over the run's episodes (fewer is better)",
            "steps",
            cases,
            missing="needs brnes and darl runs with no attackers",
        )
    )
    privacy = {k[3]: v for k, v in g.items() if k[:3] == ("medium", 0.3, "brnes")}
    cases = []
    if "eps=1" in privacy:
        for low in PAPER_PRIVACY:
            if low in privacy:
                for measure, name, lower in (("sg", "steps to goal", True), ("reward", "reward", False)):
                    cases.append(
                        compare(
                            f"eps=1 vs {low}: {name}",
                            ("eps=1", _values(privacy["eps=1"], measure)),
                            (low, _values(privacy[low], measure)),
                            lower_is_better=lower,
                        )
                    )
    out.append(
        Claim(
            "BRNES does better with a larger epsilon (less privacy, more utility)",
            "Fig. 4e, section V (impact of privacy budget)",
            "honest agents' steps to goal (fewer is better) and reward (more is better), mean over the run's "
            "episodes; medium scale, 30 % attackers",
            "",
            cases,
            missing="needs the privacy sweep (brnes, medium scale, 30 % attackers, several epsilons)",
        )
    )
    dq_cases = []
    if "eps=1" in privacy and "eps=0.01" in privacy:
        dq_cases.append(
            compare(
                "eps=1 vs eps=0.01",
                ("eps=1", _values(privacy["eps=1"], "dq")),
                ("eps=0.01", _values(privacy["eps=0.01"], "dq")),
                lower_is_better=True,
            )
        )
    out.append(
        Claim(
            "Convergence is faster with a larger epsilon",
            "Fig. 5a",
            "honest agents' mean |dQ| over the second half of the run (nearer 0 is more converged); medium scale, "
            "30 % attackers",
            "",
            dq_cases,
            missing="needs brnes runs at eps=1 and eps=0.01 (medium scale, 30 % attackers)",
        )
    )
    cases = []
    b = canon("medium", 0.3, "brnes")
    for rival in ("adhoctd", "darl"):
        r = canon("medium", 0.3, rival)
        if b and r:
            cases.append(
                compare(
                    f"medium, 30 % attackers, vs {LABEL[rival]}",
                    ("BRNES", _values(b, "dq")),
                    (LABEL[rival], _values(r, "dq")),
                    lower_is_better=True,
                )
            )
    out.append(
        Claim(
            "BRNES converges faster than AdhocTD and DA-RL",
            "Fig. 5b, section V (convergence)",
            "honest agents' mean |dQ| over the second half of the run (nearer 0 is more converged); medium scale, "
            "30 % attackers",
            "",
            cases,
            missing="needs brnes, adhoctd and darl runs at the medium scale with 30 % attackers",
        )
    )
    out += _inference_claims(spies or [])
    return out


def _inference_claims(spies: list[SpyRecord]) -> list[Claim]:
    by: dict[float | None, dict[int, float]] = defaultdict(dict)
    for s in spies:
        if not math.isnan(s.success_percent):
            by[s.epsilon][s.seed] = s.success_percent
    settings = sorted(by, key=privacy_order)  # non-LDP first, then epsilon falling
    label = {e: ("non-LDP" if e is None else f"eps={e:g}") for e in settings}
    cases = [
        compare(
            f"{label[hi]} vs {label[lo]}",
            (label[hi], by[hi]),
            (label[lo], by[lo]),
            lower_is_better=False,
        )
        for hi, lo in itertools.pairwise(settings)
    ]
    measure = "the spy's hits over its predictions of the target's next action, whole run, in % (chance: 25 %)"
    out = [
        Claim(
            "The inference attack succeeds less as epsilon falls (more privacy)",
            "Fig. 6b, section V (protection from inference attacks)",
            measure,
            "%",
            cases,
            missing="needs spy runs (`brnes spy`) against swarms at several privacy settings",
        )
    ]
    base = by.get(None, {})
    out.append(
        Claim(
            "Without LDP the attacker's success rate is over 70 %",
            "Fig. 6b (the paper: within 3000 episodes)",
            measure,
            "%",
            [compare("non-LDP vs 70 %", ("non-LDP", base), ("70 %", dict.fromkeys(base, 70.0)), lower_is_better=False)]
            if base
            else [],
            missing="needs spy runs against a swarm without LDP",
        )
    )
    return out


def _fmt(value: float, unit: str) -> str:
    if math.isnan(value):
        return "n/a"
    if unit == "%":
        return f"{value:.1f} %"
    if abs(value) >= 100:
        return f"{value:,.0f}"
    return f"{value:.3g}"


def claim_lines(claim: Claim) -> list[str]:
    """The markdown of one claim: its measure and a table of its cases with their verdicts."""
    lines = [f"### {claim.text}", "", f"Where the paper says it: {claim.source}. Measured by {claim.measure}.", ""]
    if not claim.cases:
        return [*lines, f"Not judged: no runs to judge by ({claim.missing}).", ""]
    extra = f" {claim.also} |" if claim.also else ""
    lines += [
        f"| case | favoured by the paper | other | margin (95 %) | seeds | verdict |{extra}",
        "|---|---|---|---|---|---|" + ("---|" if claim.also else ""),
    ]
    for c in claim.cases:
        ci = "no interval" if math.isnan(c.margin_ci95) else f"± {_fmt(c.margin_ci95, claim.unit)}"
        margin = f"{_fmt(c.margin, claim.unit)} {ci}"
        if claim.unit == "%":  # a difference of two rates: percentage points
            margin = margin.replace(" %", "") + " points"
        note = f" ({c.note})" if c.note else ""
        row = (
            f"| {c.name} | {c.favoured}: {_fmt(c.favoured_mean, claim.unit)} | {c.other}: "
            f"{_fmt(c.other_mean, claim.unit)} | {margin} | {c.seeds} | "
            f"**{c.verdict}**{note} |"
        )
        lines.append(row + (f" {c.also} |" if claim.also else ""))
    counts = {v: sum(c.verdict == v for c in claim.cases) for v in (SUPPORTED, CONTRADICTED, INCONCLUSIVE)}
    summary = ", ".join(f"{n} {v}" for v, n in counts.items() if n)
    return [*lines, "", f"In {_plural(len(claim.cases), 'case')}: {summary}.", ""]


def format_seconds(mean: float, ci: float) -> str:
    """``mean ± ci`` with three significant digits of the mean, in ms below one second."""
    unit, scale = ("ms", 1000.0) if abs(mean) < 1.0 else ("s", 1.0)
    m = mean * scale
    decimals = 0 if m == 0 else max(0, 2 - math.floor(math.log10(abs(m))))
    return f"{m:,.{decimals}f} ± {ci * scale:,.{decimals}f} {unit}"


PAPER_EPISODES, PAPER_SEEDS = 1000, 5  # the paper's runs: 1000 episodes (its seeds are not stated; our full preset: 5)
PAPER_SPY_EPISODES = 3000  # Fig. 6b's horizon
TG_NOTE = (
    "TG here is the sum of the episodes' wall times on this machine: the learning loop only (the compiled "
    "simulator's steps, sharing included; no kernel compilation, no file writing; a swarm's is the environment's "
    "time per episode). The paper's TG (its Table III) is the wall time of the authors' Python loop on their "
    "laptop over 1000 episodes, everything included. Compare the frameworks' ratios, not the seconds; "
    "environment steps (the sum of the episodes' lengths) do not depend on the machine."
)
SILENT_ATTACKERS = (
    "A Byzantine agent learns like an honest one and differs only in the answers it gives. Under the paper's "
    "rules an agent asks about a state only once it has visited it more than 100 times (tau = 100 and "
    "EHC < kappa = 0.1), and the `paper` attacker answers only when its EGC lets it: when it has visited that "
    "state more often than the asker. Until it first answers, a run with attackers is the run without them of "
    "the same seed, step for step; with few episodes at the small scale (one attacker of five) it may never "
    "answer at all."
)


def _caveat(runs: list[RunFigures], rows: list[Table3Row], spies: list[SpyRecord]) -> list[str]:
    episodes = min(r.episodes for r in runs)
    seeds = min(r.seeds for r in rows)
    spy_episodes = min((len(s.hits) for s in spies), default=PAPER_SPY_EPISODES)
    if episodes >= PAPER_EPISODES and seeds >= PAPER_SEEDS and spy_episodes >= PAPER_SPY_EPISODES:
        return []
    t = _T975[seeds - 2] if seeds >= 2 else math.nan
    quantile = f"t = {t:.2f}" if seeds >= 2 else "no interval at all"
    spy = (
        f" The spy runs have {spy_episodes} episodes (the paper's Fig. 6b: {PAPER_SPY_EPISODES:,})."
        if spy_episodes < PAPER_SPY_EPISODES
        else ""
    )
    return [
        f"**Caveat: few episodes, few seeds.** Some cases here have {episodes} episodes (the paper: "
        f"{PAPER_EPISODES}) and {_plural(seeds, 'seed')} (the full preset: {PAPER_SEEDS}), as the `--quick` preset "
        f"runs. With {_plural(seeds, 'seed')} a 95 % interval uses {quantile}, so most verdicts are inconclusive, and "
        f"{episodes} episodes cover only the start of learning, before the paper's curves settle.{spy} A verdict "
        "here is about these short runs, not a replication of the paper: run `brnes bench paper` (1000 episodes, "
        "5 seeds) for that.",
        "",
    ]


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _silent_attackers(runs: list[RunFigures]) -> list[str]:
    silent: dict[tuple[str, float, str], list[int]] = defaultdict(list)
    total: dict[tuple[str, float, str], int] = defaultdict(int)
    for r in runs:
        if r.fraction > 0 and r.framework != "independent" and is_canonical(r.framework, r.privacy):
            total[(r.scale, r.fraction, r.framework)] += 1
            if r.byzantine_answers == 0:
                silent[(r.scale, r.fraction, r.framework)].append(r.seed)
    if not silent:
        return []
    lines = ["## Attackers that never answered", "", SILENT_ATTACKERS, ""]
    for key in sorted(silent, key=lambda k: (_scale_key((k[0], k[1])), FRAMEWORK_ORDER.index(k[2]))):
        scale, fraction, fw = key
        seeds = ", ".join(map(str, sorted(silent[key])))
        lines.append(
            f"- {scale}, {fraction:.0%} attackers, {fw}: the attackers answered no request in "
            f"{len(silent[key])} of {_plural(total[key], 'seed')} ({seeds}): "
            "those runs equal the 0 % runs of their seed."
        )
    return [*lines, ""]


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
    spies = _read_spies(collect_spies(paths))
    judged = claims(runs, spies)
    lines = [
        "# BRNES: the paper's tables and claims, from our runs",
        "",
        f"{len(runs)} complete runs and {len(spies)} spy runs from {where}. Intervals are 95 % (Student t over seeds).",
        "",
        "## How to read it",
        "",
        VERDICT_RULE,
        "",
        TG_NOTE,
        "",
        *_caveat(runs, rows, spies),
        "## Table III analogue",
        "",
        "| scale | attackers | framework | privacy | seeds | episodes | TG, learning only | env steps "
        "| attacker answers | paper TG, whole loop, 1000 episodes |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        paper = "" if r.paper_tg_s is None else f"{r.paper_tg_s:,.1f} s"
        case = f"{r.scale} | {r.attackers:.0%} | {r.framework} | {r.privacy} | {r.seeds} | {r.episodes}"
        measured = f"{format_seconds(r.tg_s, r.tg_ci95)} | {r.env_steps:,.0f} ± {r.env_steps_ci95:,.0f}"
        answers = "" if r.attackers == 0 else f"{r.attacker_answers:,.0f}"
        lines.append(f"| {case} | {measured} | {answers} | {paper} |")
    lines += [
        "",
        "Attacker answers: requests the Byzantine agents answered, mean over seeds (0: they changed nothing; "
        "`independent` shares nothing, so its attackers never do).",
    ]
    if empty:
        lines += ["", f"Left out: {len(empty)} complete run(s) with no episodes ({', '.join(map(str, empty))})."]
    lines += ["", *_silent_attackers(runs)]
    lines += _headline_lines(rows, judged)
    lines += ["## The paper's claims, checked", "", "| claim | source | supported | contradicted | inconclusive |"]
    lines.append("|---|---|---|---|---|")
    for c in judged:
        n = {v: sum(x.verdict == v for x in c.cases) for v in (SUPPORTED, CONTRADICTED, INCONCLUSIVE)}
        counts = " | ".join(str(n[v]) for v in (SUPPORTED, CONTRADICTED, INCONCLUSIVE)) if c.cases else "not judged | |"
        lines.append(f"| {c.text} | {c.source} | {counts} |")
    lines.append("")
    for c in judged:
        lines += claim_lines(c)
    lines += ["## Figures", ""]
    try:
        figures = all_figures(runs, rows, spies, out)
    except ImportError:  # matplotlib is loaded by the first figure drawn
        figures = []
        lines.append("matplotlib is missing (a dependency: reinstall with `pip install -e .`): no figures drawn.")
    lines += [f"- {caption(f)}: ![{f.stem}]({f.name})" for f in figures]
    if not spies:
        lines.append(
            "- Fig. 6b (inference success) needs spy runs: `brnes spy --target K --out DIR` "
            "against swarms at several epsilons."
        )
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _read_spies(folders: list[Path]) -> list[SpyRecord]:
    """The spy records that read back; one of another version's config or a torn ``spy.csv`` is passed over."""
    out = []
    for folder in folders:
        try:
            out.append(read_spy(folder))
        except (BrnesError, OSError, KeyError, ValueError, TypeError):
            continue
    return out


def _headline_lines(rows: list[Table3Row], judged: list[Claim]) -> list[str]:
    lines = ["## Headline ratios (medium scale, 40 % attackers)", ""]
    ratios = headline(rows)
    if not ratios:
        return [*lines, "Not enough runs (needs medium scale, 40 % attackers, with brnes and the baselines).", ""]
    verdicts = {c.text: {x.name: x for x in c.cases} for c in judged}
    for fw, ratio in ratios.items():
        by = f"{ratio['by_tg']:.2f}x by TG, {ratio['by_steps']:.2f}x by environment steps"
        case = verdicts.get(f"Under attackers BRNES reaches the goal faster than {LABEL[fw]}", {}).get(
            "medium, 40% attackers"
        )
        said = f"; this case's verdict: {case.verdict} by steps, {case.also} by TG" if case else ""
        lines.append(f"- {fw} / brnes: {by} (paper: {ratio['paper']}x by TG){said}")
    return [
        *lines,
        "",
        "A ratio of means above 1 is not a win by itself: the verdicts say whether the seeds' intervals allow it.",
        "",
    ]
