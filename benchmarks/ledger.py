"""The spy against the privacy ledger: its success rate as its number of queries grows.

Three real swarms on loopback (an environment, 5 agent processes and a `brnes spy` process on
agent 0), the same run (small scale, brnes, the sound Piecewise mechanism at epsilon 4 per answer)
and the same seed, with: no ledger; the ledger memoizing answers per row version, no cap; and the
ledger with a cap of 20 (five fresh answers per requester). Prints, per window of episodes, the
queries sent so far, the distinct answers got so far, and the spy's success rate in that window;
and how well it rebuilt the target's table, scored against the target's real final table.

Each setting's swarm leaves its folder in ``--out``; the first Ctrl-C or SIGTERM stops the swarm
going (the launcher stops every process of it) and keeps the settings that finished, which the
same command does not run again. ``--quick`` (a minute or two: three swarms) runs each setting for 4
episodes into ``runs/ledger-quick``, in windows of 2 episodes.

    python benchmarks/ledger.py [--episodes 40] [--out runs/ledger] [--quick]
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

from brnes.cli.display import CHANCE, FEW_PREDICTIONS, success_text, wilson_interval
from brnes.cli.progress import JobProgress
from brnes.daemons.lifecycle import stop_signals
from brnes.experiments.inference import spy_swarm
from brnes.experiments.jobs import duration
from brnes.records.inference import reconstruction, spy_done

SETTINGS = {
    "no ledger": [],
    "ledger (memo only)": ["--ledger"],
    "ledger, cap 20": ["--privacy-cap", "20"],
}
ASKED = "asked.json"
"""A setting's record of the run options it ran with: a finished setting of the same options is not run again."""


def swarm_s(episodes: int) -> float:
    """Rough wall time of one setting's swarm, recorded here: start-up, then about 1.2 s per small-scale episode."""
    return 20.0 + 1.2 * episodes


def finished(folder: Path, args: list[str]) -> bool:
    """Whether ``folder`` holds a finished setting run with ``args``."""
    try:
        return spy_done(folder) and json.loads((folder / ASKED).read_text()) == args
    except (OSError, ValueError):
        return False


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=None, help="episodes per swarm (40; 4 with --quick)")
    ap.add_argument("--epsilon", type=float, default=4.0)
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--out", type=Path, default=None, help="results folder (runs/ledger; runs/ledger-quick)")
    ap.add_argument("--quick", action="store_true", help="a minute or two, not ten: 4 episodes per setting")
    args = ap.parse_args()
    args.episodes = args.episodes or (4 if args.quick else 40)
    args.out = args.out or Path("runs/ledger-quick" if args.quick else "runs/ledger")
    window = 2 if args.quick else 10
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
    folders = {
        label: args.out / label.replace(" ", "-").replace(",", "").replace("(", "").replace(")", "")
        for label in SETTINGS
    }
    todo = [label for label in SETTINGS if not finished(folders[label], base + SETTINGS[label])]
    print(
        f"{len(todo)} of {len(SETTINGS)} swarms to run ({len(SETTINGS) - len(todo)} done before), "
        f"{args.episodes} episodes each; expected about {duration(len(todo) * swarm_s(args.episodes))}",
        flush=True,
    )
    results = {}
    totals: dict[str, tuple[int, int]] = {}  # hits, predictions over the whole run
    with stop_signals():
        try:
            with JobProgress("ledger", len(todo), unit="swarms") as progress:
                for label, extra in SETTINGS.items():
                    t0 = time.perf_counter()
                    folder = folders[label]
                    if label in todo:
                        spy_swarm(folder, base + extra)
                        (folder / ASKED).write_text(json.dumps(base + extra))
                        progress.advance(label)
                    spy = folder / "spy"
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
                        f"({time.perf_counter() - t0:.0f} s)",
                        flush=True,
                    )
                    totals[label] = (int(summary["hits"]), int(summary["predictions"]))
        except KeyboardInterrupt:
            print(
                f"interrupted: the settings above are kept in {args.out}; the same command goes on with the rest",
                file=sys.stderr,
                flush=True,
            )
            return 130
    windows = [(lo, min(lo + window, args.episodes)) for lo in range(0, args.episodes, window)]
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
    return 0


if __name__ == "__main__":
    sys.exit(main())
