"""Which defences make sharing pay: honest agents' mean steps to goal, per LDP mechanism and aggregator.

Medium scale (10x10, 10 agents), BRNES's zone and weight, every LDP mechanism x every aggregator,
with no attackers and with 40 % attackers of each strategy (``paper``, ``liar``, ``spoof`` as the
simulator models it, ``mimic``); the paper's baselines (AdhocTD, DA-RL) and ``independent``
(no sharing: the control) as reference rows. The figure is honest agents' steps to goal per
episode, averaged over all episodes and over seeds (lower is better), with its 95 % interval.

A cell is marked ``BEATS`` when it is below the control in the same column and the two 95 %
intervals do not overlap, ``worse`` when above with the intervals apart, ``~`` otherwise.

Runs in worker processes with the in-process simulator; each finished run is appended to
``defences.csv`` in ``--out`` at once, and a rerun skips what is there (resumable). The first
Ctrl-C or SIGTERM stops it within seconds, workers included, keeping every finished run.
``--quick`` (seconds) runs five rows (the control, the baselines, ``brnes paper-grr mean``
and ``brnes piecewise median``) for 30 episodes and 3 seeds into ``runs/defences-quick``.

    python benchmarks/defences.py [--episodes 1000] [--seeds 5] [--workers N] [--out runs/defences] [--quick]
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from contextlib import closing
from pathlib import Path

import numpy as np

from brnes.cli.progress import JobProgress
from brnes.config import AttackConfig, RunConfig, SharingConfig, scale_grid
from brnes.experiments.jobs import duration, estimate_seconds, run_jobs
from brnes.experiments.sweep import warm_up
from brnes.records.report import mean_ci
from brnes.simulator import Simulator
from brnes.simulator import warm_up as compile_kernels

LDPS = ("paper-grr", "piecewise", "duchi", "laplace", "none")
AGGREGATORS = ("mean", "median", "trimmed-mean", "clipped-mean")
COLUMNS = (
    ("0 %", 0.0, "paper"),
    ("40 % paper", 0.4, "paper"),
    ("40 % liar", 0.4, "liar"),
    ("40 % spoof", 0.4, "spoof"),
    ("40 % mimic", 0.4, "mimic"),
)
CONTROL = "independent"
FIELDS = ("row", "column", "seed", "episodes", "honest_sg", "honest_reward", "seconds")


def rows() -> list[tuple[str, dict[str, object]]]:
    """(label, SharingConfig fields) of every row of the table."""
    out: list[tuple[str, dict[str, object]]] = [(CONTROL, {"framework": "independent"})]
    out += [("adhoctd (paper)", {"framework": "adhoctd"}), ("darl (paper)", {"framework": "darl"})]
    for ldp in LDPS:
        for agg in AGGREGATORS:
            out.append((f"brnes {ldp} {agg}", {"framework": "brnes", "ldp": ldp, "aggregate": agg}))
    return out


def one_run(
    label: str, sharing: dict[str, object], column: str, fraction: float, strategy: str, seed: int, episodes: int
) -> dict[str, object]:
    """One simulator run; its honest agents' mean SG and reward over all episodes."""
    cfg = RunConfig(
        grid=scale_grid("medium"),
        sharing=SharingConfig(**sharing),  # type: ignore[arg-type]
        attack=AttackConfig(fraction=fraction, strategy=strategy),
        episodes=episodes,
        seed=seed,
    )  # type: ignore[arg-type]
    t0 = time.perf_counter()
    history = Simulator(cfg).run()
    sg = float(np.mean([m.honest_mean(m.steps.astype(float)) for m in history]))
    reward = float(np.mean([m.honest_mean(m.reward) for m in history]))
    return {
        "row": label,
        "column": column,
        "seed": seed,
        "episodes": episodes,
        "honest_sg": sg,
        "honest_reward": reward,
        "seconds": round(time.perf_counter() - t0, 2),
    }


def load(path: Path, episodes: int) -> dict[tuple[str, str, int], dict[str, str]]:
    """Results already on disk for this episode count."""
    if not path.exists():
        return {}
    with path.open() as f:
        return {(r["row"], r["column"], int(r["seed"])): r for r in csv.DictReader(f) if int(r["episodes"]) == episodes}


def verdict(cell: tuple[float, float], control: tuple[float, float]) -> str:
    """``BEATS``/``worse``/``~`` against the control, by non-overlapping 95 % intervals."""
    (m, h), (c, hc) = cell, control
    if m + h < c - hc:
        return "BEATS"
    if m - h > c + hc:
        return "worse"
    return "~"


def table(
    done: dict[tuple[str, str, int], dict[str, str]], seeds: int, chosen: list[tuple[str, dict[str, object]]]
) -> list[str]:
    """The table of the ``chosen`` rows as Markdown lines."""
    stats: dict[tuple[str, str], tuple[float, float]] = {}
    for label, _ in chosen:
        for column, _, _ in COLUMNS:
            values = [
                float(done[(label, column, s)]["honest_sg"]) for s in range(1, seeds + 1) if (label, column, s) in done
            ]
            if values:
                stats[(label, column)] = mean_ci(values)
    lines = [
        "| row | " + " | ".join(c for c, _, _ in COLUMNS) + " | beats the control in |",
        "|---|" + "---|" * (len(COLUMNS) + 1),
    ]
    for label, _ in chosen:
        cells, wins = [], 0
        for column, _, _ in COLUMNS:
            if (label, column) not in stats:
                cells.append("-")
                continue
            m, h = stats[(label, column)]
            mark = (
                ""
                if label == CONTROL or (CONTROL, column) not in stats
                else " " + verdict((m, h), stats[(CONTROL, column)])
            )
            wins += mark == " BEATS"
            cells.append(f"{m:.1f} +- {h:.1f}{mark}")
        lines.append(
            f"| {label} | "
            + " | ".join(cells)
            + f" | {'(control)' if label == CONTROL else f'{wins} of {len(COLUMNS)}'} |"
        )
    return lines


QUICK_ROWS = ("independent", "adhoctd (paper)", "darl (paper)", "brnes paper-grr mean", "brnes piecewise median")
"""The rows of ``--quick``: the control, the baselines, the paper's BRNES, a sound mechanism and a robust mean."""

REFERENCE_S_PER_EPISODE = 2.5e-3
"""Seconds per episode of one run when none is recorded yet: the full preset, 575 runs of 1000 episodes, took 12 min
on 2 workers here."""


RUN_OVERHEAD_S = 0.15
"""Seconds a run costs here beyond the reference's average episodes (a short run's early episodes are the long ones)."""


def expected_s(
    done: dict[tuple[str, str, int], dict[str, str]], todo: list[tuple[object, ...]], episodes: int, workers: int
) -> tuple[float, str]:
    """Expected wall time of the ``todo`` runs, and where the per-run cost comes from.

    A run costs what the runs of its row on disk took on average, else what all runs on disk
    took, else :data:`REFERENCE_S_PER_EPISODE` per episode.
    """
    by_row: dict[str, list[float]] = {}
    for (label, _, _), r in done.items():
        by_row.setdefault(label, []).append(float(r["seconds"]))
    recorded = [x for xs in by_row.values() for x in xs]
    fallback = sum(recorded) / len(recorded) if recorded else RUN_OVERHEAD_S + REFERENCE_S_PER_EPISODE * episodes
    costs = [sum(by_row[str(j[0])]) / len(by_row[str(j[0])]) if str(j[0]) in by_row else fallback for j in todo]
    source = f"the {len(recorded)} runs on disk" if recorded else "the full preset's 12 min here"
    return estimate_seconds(costs, workers), source


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=None, help="episodes per run (1000; 30 with --quick)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per cell (5; 3 with --quick)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, default=None, help="results folder (runs/defences; runs/defences-quick)")
    ap.add_argument(
        "--quick",
        action="store_true",
        help=f"seconds, not minutes: {len(QUICK_ROWS)} rows, 30 episodes, 3 seeds",
    )
    args = ap.parse_args()
    episodes = args.episodes or (30 if args.quick else 1000)
    seeds = args.seeds or (3 if args.quick else 5)
    out = args.out or Path("runs/defences-quick" if args.quick else "runs/defences")
    chosen = [(label, sharing) for label, sharing in rows() if not args.quick or label in QUICK_ROWS]
    out.mkdir(parents=True, exist_ok=True)
    path = out / "defences.csv"
    done = load(path, episodes)
    todo = [
        (label, sharing, column, fraction, strategy, seed, episodes)
        for label, sharing in chosen
        for column, fraction, strategy in COLUMNS
        for seed in range(1, seeds + 1)
        if (label, column, seed) not in done
    ]
    expected, source = expected_s(done, todo, episodes, args.workers)
    print(
        f"{len(todo)} runs to do ({len(done)} on disk), medium scale, {episodes} episodes, {seeds} seeds, "
        f"{args.workers} workers; expected about {duration(expected)} (from {source})",
        flush=True,
    )
    t0 = time.perf_counter()
    # Compiled once here, so that the workers load the kernels from numba's cache instead of each compiling them.
    compile_kernels(on_compile=lambda: print("compiling kernels (first run only) ...", file=sys.stderr, flush=True))
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, FIELDS)
        if new:
            w.writeheader()
            f.flush()
        try:
            jobs = closing(run_jobs(one_run, todo, workers=args.workers, initializer=warm_up))
            with JobProgress("defences", len(todo)) as progress, jobs as results:
                for result in results:
                    w.writerow(result)
                    f.flush()  # on disk at once: a stop keeps every finished run
                    key = (str(result["row"]), str(result["column"]), int(str(result["seed"])))
                    done[key] = {k: str(v) for k, v in result.items()}
                    progress.advance(f"{result['row']}, {result['column']}")
        except KeyboardInterrupt:
            print(
                f"interrupted: {len(done)} runs are kept in {path}; the same command goes on with the rest",
                file=sys.stderr,
                flush=True,
            )
            return 130
    lines = table(done, seeds, chosen)
    header = [
        f"Honest agents' mean steps to goal per episode (lower is better), medium scale, {episodes} episodes, "
        f"mean +- 95 % interval over {seeds} seeds. BEATS: below the `independent` control (no sharing) with the "
        "intervals apart; worse: above it, apart; ~: within noise.",
        "",
    ]
    (out / "defences.md").write_text("\n".join(header + lines) + "\n")
    print("\n".join(header + lines))
    print(f"\nwall time {time.perf_counter() - t0:.0f} s; table in {out / 'defences.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
