"""The spy against the privacy ledger: its success rate as its number of queries grows.

Three real swarms on loopback (an environment, 5 agent processes and a `brnes spy` process on
agent 0), the same run (small scale, brnes, the sound Piecewise mechanism at epsilon 4 per answer)
and the same seed, with: no ledger; the ledger memoizing answers per row version, no cap; and the
ledger with a cap of 20 (five fresh answers per requester). Prints, per window of episodes, the
queries sent so far, the distinct answers got so far, and the spy's success rate in that window;
and how well it rebuilt the target's table, scored against the target's real final table.

    python benchmarks/ledger.py [--episodes 40] [--out runs/ledger]
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

from brnes.cli.display import CHANCE, FEW_PREDICTIONS, success_text, wilson_interval
from brnes.experiments.inference import reconstruction, spy_swarm

SETTINGS = {
    "no ledger": [],
    "ledger (memo only)": ["--ledger"],
    "ledger, cap 20": ["--privacy-cap", "20"],
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--epsilon", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--out", type=Path, default=Path("runs/ledger"))
    args = ap.parse_args()
    base = [
        "--scale",
        "small",
        "--framework",
        "brnes",
        "--ldp",
        "piecewise",
        "--epsilon",
        repr(args.epsilon),
        "--episodes",
        str(args.episodes),
        "--seed",
        str(args.seed),
    ]
    results = {}
    totals: dict[str, tuple[int, int]] = {}  # hits, predictions over the whole run
    for label, extra in SETTINGS.items():
        t0 = time.perf_counter()
        folder = args.out / label.replace(" ", "-").replace(",", "").replace("(", "").replace(")", "")
        spy = spy_swarm(folder, base + extra)
        with (spy / "spy.csv").open() as f:
            results[label] = list(csv.DictReader(f))
        summary = json.loads((spy / "summary.json").read_text())
        score = reconstruction(spy, folder / "run")
        print(
            f"{label}: {summary['queries']} queries, {summary['answers']} answers, "
            f"{summary['distinct_answers']} distinct; "
            f"rebuilt {score['known']:.0f} of {score['states']:.0f} states, "
            f"mean |error| vs the target's final table {score['error']:.2f}; "
            f"action predictions right {success_text(summary['hits'], summary['predictions'])} "
            f"({time.perf_counter() - t0:.0f} s)"
        )
        totals[label] = (int(summary["hits"]), int(summary["predictions"]))
    windows = [(lo, min(lo + 10, args.episodes)) for lo in range(0, args.episodes, 10)]
    print(
        "\nspy success rate by window of episodes "
        f"(target: agent 0; piecewise, epsilon {args.epsilon:g} per answer; chance {CHANCE:.0%})"
    )
    print(f"{'episodes':>10} | " + " | ".join(f"{label:^42}" for label in SETTINGS))
    print(f"{'':>10} | " + " | ".join(f"{'queries':>9} {'distinct':>9} {'success [95% CI]':>22}" for _ in SETTINGS))
    for lo, hi in windows:
        cells = []
        for label in SETTINGS:
            rows = results[label]
            upto = [r for r in rows if int(r["episode"]) < hi]
            inside = [r for r in rows if lo <= int(r["episode"]) < hi]
            queries = sum(int(r["queries"]) for r in upto)
            distinct = sum(int(r["distinct_answers"]) for r in upto)
            preds = sum(int(r["predictions"]) for r in inside)
            hits = sum(int(r["hits"]) for r in inside)
            low, high = wilson_interval(hits, preds)
            rate = f"{hits / preds:.0%} of {preds} [{100 * low:.0f}-{100 * high:.0f}]" if preds else "-"
            if 0 < preds < FEW_PREDICTIONS:
                rate = f"too few ({preds})"
            cells.append(f"{queries:>9} {distinct:>9} {rate:>22}")
        print(f"{lo:>4}-{hi - 1:<5} | " + " | ".join(cells))
    print(
        f"[a-b]: the rate's 95% interval (Wilson); a window of under {FEW_PREDICTIONS} predictions shows no rate. "
        "Rates whose intervals overlap are not told apart by this run."
    )
    base_label, *others = SETTINGS
    base_low, base_high = wilson_interval(*totals[base_label])
    print(f"whole run: {base_label}: {success_text(*totals[base_label])}")
    for label in others:
        low, high = wilson_interval(*totals[label])
        apart = low > base_high or high < base_low
        verdict = (
            f"differs from {base_label}" if apart else f"is not told apart from {base_label}: the intervals overlap"
        )
        print(f"whole run: {label}: {success_text(*totals[label])}\n  {verdict}")


if __name__ == "__main__":
    main()
