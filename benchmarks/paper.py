"""Wall time of the paper's full default sweep on this machine (issue: reproduce the paper, item 5).

Runs ``brnes bench paper``'s default grid (3 scales x Table III fractions x 4 frameworks x 5 seeds
x 1000 episodes, plus the privacy sweep) from nothing into a fresh folder with every core, and
prints the wall time (target: under 60 minutes), the number of runs and the total agent-steps.

    python benchmarks/paper.py [--out runs/paper-bench] [--episodes 1000] [--seeds 5]
"""

from __future__ import annotations

import argparse
import multiprocessing
import shutil
import time
from pathlib import Path

from brnes.experiments.sweep import paper_specs, run_sweep
from brnes.records.report import write_report

TARGET_MIN = 60.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("runs/paper-bench"))
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)  # from nothing: a resumed sweep would time only what was missing
    specs = paper_specs(episodes=args.episodes, seeds=args.seeds)
    t0 = time.perf_counter()
    done = run_sweep(
        specs,
        args.out,
        command=["benchmarks/paper.py"],
        on_done=lambda r: print(
            f"  {r['name']}: {r['tg_seconds']:.1f} s, {r['agent_steps']:,} agent-steps", flush=True
        ),
    )
    wall = time.perf_counter() - t0
    steps = sum(int(r["agent_steps"]) for r in done)
    write_report([args.out / "runs"], args.out)
    print(
        f"full default sweep: {len(done)} runs, {args.episodes} episodes, {args.seeds} seeds, "
        f"{multiprocessing.cpu_count()} workers"
    )
    print(
        f"wall time: {wall / 60:.1f} min ({'met' if wall / 60 < TARGET_MIN else 'MISSED'}: target {TARGET_MIN:.0f} min)"
    )
    print(f"total agent-steps: {steps:,} ({steps / wall:,.0f} per second over the sweep)")
    print(f"report: {args.out / 'report.md'}")


if __name__ == "__main__":
    main()
