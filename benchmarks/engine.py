"""Simulator speed: agent-steps per second of one process (issue: the learning core, item 10).

Framework ``brnes`` with 40 % Byzantine advisors (the paper's strategy), medium scale for
200 episodes and large scale for 50, seed 0. Kernels are compiled (or loaded from the
cache) by a warm-up run first, so the figures are learning time only.

Two counts are printed: *agent-steps* are actions taken (an agent that reached the goal
stops acting but still answers advice until the episode ends); *slot-steps* are
environment steps times agents. The target, 250,000 agent-steps/s, is judged on the
first, the stricter one. The last column counts agent-steps per second of the process's
own CPU time: on a shared, loaded machine wall time moves by a factor of several between
runs while CPU time barely does, so compare two versions side by side on that column.

A speed measurement is measured again on every run (nothing is resumed); the first Ctrl-C
or SIGTERM stops it at once, after the rows already printed. ``--quick`` (seconds) times
medium for 20 episodes and large for 5, once each: the same columns, noisier.

    python benchmarks/engine.py [--repeat 3] [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time

from brnes.cli.progress import JobProgress
from brnes.config import AttackConfig, RunConfig, SharingConfig, scale_grid
from brnes.daemons.lifecycle import stop_signals
from brnes.experiments.jobs import duration
from brnes.simulator import Simulator, warm_up

TARGET = 250_000
CASES = (("medium", 200), ("large", 50))
QUICK_CASES = (("medium", 20), ("large", 5))
RECORDED_S = {("medium", 200): 2.0, ("large", 50): 6.0, ("medium", 20): 0.6, ("large", 5): 1.0}
"""Seconds per run of each case measured here (2 cores, loaded): the expected duration said up front."""


def measure(scale: str, episodes: int, seed: int) -> tuple[float, int, int, float]:
    cfg = RunConfig(
        grid=scale_grid(scale),
        sharing=SharingConfig(framework="brnes"),
        attack=AttackConfig(fraction=0.4, strategy="paper"),
        episodes=episodes,
        seed=seed,
    )
    sim = Simulator(cfg)
    t0, c0 = time.perf_counter(), time.process_time()
    sim.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    t = sim.totals
    return wall, t.agent_steps, t.env_steps * cfg.grid.agents, cpu


def case_row(scale: str, episodes: int, repeat: int, progress: JobProgress) -> str:
    """The table's row of one case: the best of ``repeat`` runs."""
    runs = []
    for _ in range(repeat):
        runs.append(measure(scale, episodes, seed=0))
        progress.advance(f"{scale} {episodes} episodes")
    wall, agent_steps, slot_steps, _ = min(runs)
    cpu = min(r[3] for r in runs)
    rate = agent_steps / wall
    verdict = f"{'met' if rate >= TARGET else 'MISSED'} ({TARGET:,})"
    row = f"{scale:<8}{episodes:>9}{wall:>9.2f}{agent_steps:>13,}{rate:>15,.0f}{slot_steps / wall:>14,.0f}"
    return f"{row}  {verdict:<22}{agent_steps / cpu:>17,.0f}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--repeat", type=int, default=None, help="runs per case; the best is reported (3; 1 with --quick)"
    )
    parser.add_argument("--quick", action="store_true", help="seconds: medium 20 episodes, large 5, once each")
    args = parser.parse_args()
    cases = QUICK_CASES if args.quick else CASES
    repeat = args.repeat or (1 if args.quick else 3)
    expected = sum(RECORDED_S.get(case, 5.0) * repeat for case in cases)
    print(f"{len(cases)} cases x {repeat} runs; expected about {duration(expected)} after the warm-up", flush=True)
    with stop_signals():
        try:
            t0 = time.perf_counter()
            warm_up(on_compile=lambda: print("compiling kernels (first run only) ...", file=sys.stderr, flush=True))
            print(f"warm-up (compile or load kernels): {time.perf_counter() - t0:.2f} s")
            head = f"{'scale':<8}{'episodes':>9}{'wall s':>9}{'agent-steps':>13}{'agent-steps/s':>15}"
            print(f"{head}{'slot-steps/s':>14}  {'target':<22}{'agent-steps/cpu-s':>17}", flush=True)
            with JobProgress("engine", len(cases) * repeat) as progress:
                for scale, episodes in cases:
                    print(case_row(scale, episodes, repeat, progress), flush=True)
        except KeyboardInterrupt:
            print("interrupted: the rows above are the cases measured", file=sys.stderr, flush=True)
            return 130
    print(
        "reference: the authors' research code, run alone here, ~1,500 agent-steps/s on the medium scale"
        " (docs/design.md section 4)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
