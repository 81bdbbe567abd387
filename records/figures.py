"""The paper's figures, drawn from run folders alone (matplotlib; the ``figures`` extra).

Curves are moving averages of the honest agents' per-episode means, averaged over seeds,
with a band of one standard deviation over seeds. Each function writes one PNG and
returns its path (or ``None`` when the runs it needs are not there).
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from brnes.records.layout import RunLayout
from brnes.records.runstats import CANONICAL, FRAMEWORK_ORDER, RunFigures, Table3Row

if TYPE_CHECKING:  # matplotlib is optional (the ``figures`` extra) and loaded by the first figure drawn
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

DPI = 100
LABELS = {"adhoctd": "AdhocTD", "darl": "DA-RL", "brnes": "BRNES", "independent": "independent"}


def _plt() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")  # files only: no display needed
    import matplotlib.pyplot as plt

    return plt


def smooth(values: list[float], window: int) -> np.ndarray[tuple[int], np.dtype[np.float64]]:
    """Moving average (shorter at the start)."""
    x = np.asarray(values, dtype=float)
    c = np.cumsum(np.insert(x, 0, 0.0))
    out = np.empty_like(x)
    for i in range(x.size):
        lo = max(0, i - window + 1)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def _band(ax: Axes, runs: list[RunFigures], attr: str, label: str) -> None:
    length = min(r.episodes for r in runs)
    if length == 0:
        return  # nothing to draw (report leaves runs of no episodes out)
    window = max(1, length // 20)
    curves = np.array([smooth(getattr(r, attr)[:length], window) for r in runs])
    mean, sd = curves.mean(axis=0), curves.std(axis=0)
    x = np.arange(length)
    (line,) = ax.plot(x, mean, label=f"{label} ({len(runs)} seeds)", lw=1.2)
    ax.fill_between(x, mean - sd, mean + sd, color=line.get_color(), alpha=0.2, lw=0)


def _groups(runs: list[RunFigures]) -> dict[tuple[str, float, str, str], list[RunFigures]]:
    g: dict[tuple[str, float, str, str], list[RunFigures]] = defaultdict(list)
    for r in runs:
        if r.episodes:  # a run of no episodes has no curve
            g[(r.scale, r.fraction, r.framework, r.privacy)].append(r)
    return g


def fig4_curves(runs: list[RunFigures], out: Path, scale: str = "medium") -> Path | None:
    """Fig. 4a-d: SG and reward over episodes per attacker case, one line per framework."""
    groups = {k: v for k, v in _groups(runs).items() if k[0] == scale and CANONICAL.get(k[2]) == k[3]}
    fractions = sorted({k[1] for k in groups})
    if not fractions:
        return None
    plt = _plt()
    fig, axes = plt.subplots(2, len(fractions), figsize=(4 * len(fractions), 6), squeeze=False, dpi=DPI)
    for c, frac in enumerate(fractions):
        for fw in FRAMEWORK_ORDER:
            if (scale, frac, fw, CANONICAL[fw]) in groups:
                rs = groups[(scale, frac, fw, CANONICAL[fw])]
                _band(axes[0][c], rs, "honest_sg", LABELS[fw])
                _band(axes[1][c], rs, "honest_reward", LABELS[fw])
        axes[0][c].set_title(f"{scale}, {frac:.0%} attackers")
        axes[0][c].set_yscale("log")
        axes[1][c].set_xlabel("episode")
    axes[0][0].set_ylabel("steps to goal (honest mean)")
    axes[1][0].set_ylabel("reward (honest mean)")
    axes[0][0].legend(fontsize=7)
    return _save(fig, out / f"fig4_sg_reward_{scale}.png")


def fig4e_privacy(runs: list[RunFigures], out: Path) -> Path | None:
    """Fig. 4e: BRNES SG and reward per privacy budget (medium scale, 30 % attackers)."""
    groups = {k[3]: v for k, v in _groups(runs).items() if k[:3] == ("medium", 0.3, "brnes")}
    if len(groups) < 2:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5), dpi=DPI)
    for privacy in sorted(groups):
        label = "non-LDP" if privacy == "none" else privacy.replace("eps", "epsilon")
        _band(axes[0], groups[privacy], "honest_sg", label)
        _band(axes[1], groups[privacy], "honest_reward", label)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("steps to goal")
    axes[1].set_ylabel("reward")
    for ax in axes:
        ax.set_xlabel("episode")
    axes[0].legend(fontsize=7)
    fig.suptitle("BRNES, medium scale, 30 % attackers, by privacy budget")
    return _save(fig, out / "fig4e_privacy.png")


def fig5_convergence(runs: list[RunFigures], out: Path) -> Path | None:
    """Fig. 5: mean |dQ| over episodes, (a) for two privacy budgets, (b) for the three frameworks (medium, 30 %)."""
    groups = _groups(runs)
    by_eps = {k[3]: v for k, v in groups.items() if k[:3] == ("medium", 0.3, "brnes") and k[3] in ("eps=0.01", "eps=1")}
    by_fw = {
        k[2]: v
        for k, v in groups.items()
        if k[:2] == ("medium", 0.3) and k[2] in ("adhoctd", "darl", "brnes") and CANONICAL[k[2]] == k[3]
    }
    if not by_eps and not by_fw:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5), dpi=DPI)
    for privacy, rs in sorted(by_eps.items()):
        _band(axes[0], rs, "honest_dq", privacy.replace("eps", "epsilon"))
    for fw in ("adhoctd", "darl", "brnes"):
        if fw in by_fw:
            _band(axes[1], by_fw[fw], "honest_dq", LABELS[fw])
    axes[0].set_title("(a) BRNES by privacy budget")
    axes[1].set_title("(b) by framework")
    for ax in axes:
        ax.set_xlabel("episode")
        ax.set_ylabel("mean |dQ|")
        if ax.lines:
            ax.legend(fontsize=7)
    return _save(fig, out / "fig5_convergence.png")


def fig6a_tg(rows: list[Table3Row], out: Path) -> Path | None:
    """Fig. 6a: TG (environment steps, machine-independent) per case and framework, with 95 % intervals."""
    shown = [r for r in rows if r.canonical and r.framework != "independent" and r.env_steps > 0]  # > 0: a log axis
    scales = ("small", "medium", "large")
    cases = sorted(
        {(r.scale, r.attackers) for r in shown}, key=lambda c: (scales.index(c[0]) if c[0] in scales else 9, c[1])
    )
    if not cases:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(max(6, 1.3 * len(cases)), 3.8), dpi=DPI)
    width = 0.27
    for k, fw in enumerate(("adhoctd", "darl", "brnes")):
        vals = {(r.scale, r.attackers): r for r in shown if r.framework == fw}
        xs = [i + (k - 1) * width for i, c in enumerate(cases) if c in vals]
        ys = [vals[c].env_steps for c in cases if c in vals]
        es = [vals[c].env_steps_ci95 for c in cases if c in vals]
        ax.bar(xs, ys, width, yerr=es, label=LABELS[fw], capsize=2)
    ax.set_xticks(range(len(cases)), [f"{s}\n{f:.0%}" for s, f in cases])
    ax.set_yscale("log")
    ax.set_ylabel("TG: environment steps")
    ax.legend(fontsize=7)
    return _save(fig, out / "fig6a_tg.png")


CHANCE_PERCENT = 25.0
"""A spy guessing the target's next action among the four at random is right this often."""


@dataclass(frozen=True)
class SpyRecord:
    """One spy's run (Fig. 6b): the privacy setting of the swarm it attacked and its hits per episode."""

    path: Path
    epsilon: float | None
    """The swarm's privacy budget; ``None``: no LDP (the non-LDP baseline)."""
    seed: int
    predictions: list[int]
    hits: list[int]

    @property
    def label(self) -> str:
        """``non-LDP`` or ``eps=<epsilon>``."""
        return "non-LDP" if self.epsilon is None else f"eps={self.epsilon:g}"

    @property
    def success_percent(self) -> float:
        """Hits over predictions of the whole run, in percent (nan without a prediction)."""
        total = sum(self.predictions)
        return 100.0 * sum(self.hits) / total if total else float("nan")

    @property
    def cumulative_percent(self) -> list[float]:
        """Success so far after each episode (hits / predictions up to it), in percent."""
        hits = np.cumsum(self.hits)
        preds = np.maximum(np.cumsum(self.predictions), 1)
        return list(100.0 * hits / preds)


def read_spy(folder: Path) -> SpyRecord:
    """The spy record in ``folder`` (``config.json`` with the attacked swarm's config, ``spy.csv``)."""
    meta = json.loads(RunLayout(folder).config.read_text())
    swarm = meta["swarm_config"]
    s = swarm["sharing"]
    private = s["framework"] in ("brnes", "darl") and s.get("ldp") != "none"
    with (folder / "spy.csv").open() as f:
        rows = list(csv.DictReader(f))
    return SpyRecord(
        path=folder,
        epsilon=float(s["epsilon"]) if private else None,
        seed=int(swarm["seed"]),
        predictions=[int(r["predictions"]) for r in rows],
        hits=[int(r["hits"]) for r in rows],
    )


def privacy_order(epsilon: float | None) -> float:
    """Sort key of a privacy setting from the least private (no LDP) to the most private (smallest epsilon)."""
    return -math.inf if epsilon is None else -epsilon


def fig6b_inference(spy_dirs: list[Path], out: Path) -> Path | None:
    """Fig. 6b: the spy's success rate over episodes, one line per privacy setting of the swarm it attacked."""
    series: dict[str, list[list[float]]] = defaultdict(list)
    for d in spy_dirs:
        meta = json.loads(RunLayout(d).config.read_text())
        s = meta["swarm_config"]["sharing"]
        label = (
            "non-LDP"
            if s["framework"] in ("adhoctd", "independent") or s.get("ldp") == "none"
            else f"epsilon={s['epsilon']:g}"
        )
        with (d / "spy.csv").open() as f:
            rows = list(csv.DictReader(f))
        hits = np.cumsum([int(r["hits"]) for r in rows])
        preds = np.maximum(np.cumsum([int(r["predictions"]) for r in rows]), 1)
        series[label].append(list(100.0 * hits / preds))
    if not series:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=DPI)
    for label, curves in sorted(series.items()):
        n = min(len(c) for c in curves)
        arr = np.array([c[:n] for c in curves])
        ax.plot(np.arange(n), arr.mean(axis=0), label=f"{label} ({len(curves)} runs)")
    ax.set_xlabel("episode")
    ax.set_ylabel("inference success (%)")
    ax.legend(fontsize=7)
    return _save(fig, out / "fig6b_inference.png")


def fig3_heatmap(run_dir: Path, out: Path) -> Path | None:
    """Fig. 3: each agent's visit counts over the run, darker where it went more often."""
    path = RunLayout(run_dir).heatmaps
    if not path.exists():
        return None
    with np.load(path) as z:
        visits, roles = z["visits"], z["roles"].tolist()
    n = visits.shape[0]
    cols = min(n, 5)
    rows = (n + cols - 1) // cols
    plt = _plt()
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.2 * rows), squeeze=False, dpi=DPI)
    for i, ax in enumerate(axes.flat):
        ax.axis("off")
        if i < n:
            ax.imshow(visits[i], cmap="Greys", interpolation="nearest")
            ax.set_title(f"P{i}" + ("" if roles[i] == "honest" else " (Byz.)"), fontsize=8)
    fig.suptitle(f"visit counts: {run_dir.name}", fontsize=9)
    return _save(fig, out / "fig3_heatmap.png")


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def all_figures(runs: list[RunFigures], rows: list[Table3Row], spy_dirs: list[Path], out: Path) -> list[Path]:
    """Every figure the runs allow; returns the files written."""
    made = [fig4_curves(runs, out, scale) for scale in sorted({r.scale for r in runs})]
    made += [fig4e_privacy(runs, out), fig5_convergence(runs, out), fig6a_tg(rows, out), fig6b_inference(spy_dirs, out)]
    brnes = sorted((r for r in runs if r.framework == "brnes"), key=lambda r: (-r.episodes, r.fraction, str(r.path)))
    if brnes:
        made.append(fig3_heatmap(brnes[0].path, out))
    return [p for p in made if p is not None]
