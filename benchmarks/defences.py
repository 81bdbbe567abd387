"""Which defences make sharing pay: honest agents' mean steps to goal, per LDP mechanism and aggregator.

Medium scale (10x10, 10 agents), BRNES's zone and weight, every LDP mechanism x every aggregator,
with no attackers and with 40 % attackers of each strategy (``paper``, ``liar``, ``spoof`` as the
simulator models it, ``mimic``); the paper's baselines (AdhocTD, DA-RL) and ``independent``
(no sharing: the control) as reference rows. The figure is honest agents' steps to goal per
episode, averaged over all episodes and over seeds (lower is better), with its 95 % interval.

A cell is marked ``BEATS`` when it is below the control in the same column and the two 95 %
intervals do not overlap, ``worse`` when above with the intervals apart, ``~`` otherwise.

Runs in worker processes with the in-process simulator; each finished run is appended to
``defences.csv`` in ``--out`` at once, and a rerun skips what is there (resumable).

    python benchmarks/defences.py [--episodes 1000] [--seeds 5] [--workers N] [--out runs/defences] [--quick]
"""

from __future__ import annotations

import argparse
import csv
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from brnes.config import AttackConfig, RunConfig, SharingConfig, scale_grid
from brnes.records.report import mean_ci
from brnes.simulator import Simulator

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


def table(done: dict[tuple[str, str, int], dict[str, str]], seeds: int) -> list[str]:
    """The table as Markdown lines."""
    stats: dict[tuple[str, str], tuple[float, float]] = {}
    for label, _ in rows():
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
    for label, _ in rows():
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, default=Path("runs/defences"))
    ap.add_argument("--quick", action="store_true", help="300 episodes, 3 seeds")
    args = ap.parse_args()
    if args.quick:
        args.episodes, args.seeds = 300, 3
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "defences.csv"
    done = load(path, args.episodes)
    todo = [
        (label, sharing, column, fraction, strategy, seed)
        for label, sharing in rows()
        for column, fraction, strategy in COLUMNS
        for seed in range(1, args.seeds + 1)
        if (label, column, seed) not in done
    ]
    print(
        f"{len(todo)} runs to do ({len(done)} on disk), medium scale, {args.episodes} episodes, "
        f"{args.seeds} seeds, {args.workers} workers"
    )
    t0 = time.perf_counter()
    new = not path.exists()
    with (
        path.open("a", newline="") as f,
        ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool,
    ):
        w = csv.DictWriter(f, FIELDS)
        if new:
            w.writeheader()
        futures = [pool.submit(one_run, *job, args.episodes) for job in todo]
        for k, fut in enumerate(as_completed(futures), 1):
            result = fut.result()
            w.writerow(result)
            f.flush()
            done[(str(result["row"]), str(result["column"]), int(result["seed"]))] = {
                key: str(v) for key, v in result.items()
            }  # type: ignore[arg-type]
            if k % 25 == 0 or k == len(futures):
                print(f"  {k}/{len(futures)} runs, {time.perf_counter() - t0:.0f} s", flush=True)
    lines = table(done, args.seeds)
    header = [
        f"Honest agents' mean steps to goal per episode (lower is better), medium scale, {args.episodes} episodes, "
        f"mean +- 95 % interval over {args.seeds} seeds. BEATS: below the `independent` control (no sharing) with the "
        "intervals apart; worse: above it, apart; ~: within noise.",
        "",
    ]
    (args.out / "defences.md").write_text("\n".join(header + lines) + "\n")
    print("\n".join(header + lines))
    print(f"\nwall time {time.perf_counter() - t0:.0f} s; table in {args.out / 'defences.md'}")


if __name__ == "__main__":
    main()
