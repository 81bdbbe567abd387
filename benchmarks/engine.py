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

    python benchmarks/engine.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

from brnes.config import AttackConfig, RunConfig, SharingConfig, scale_grid
from brnes.simulator import Simulator

TARGET = 250_000
CASES = (("medium", 200), ("large", 50))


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3, help="runs per case; the best is reported")
    args = parser.parse_args()
    t0 = time.perf_counter()
    measure("small", 5, 0)
    print(f"warm-up (compile or load kernels): {time.perf_counter() - t0:.2f} s")
    head = f"{'scale':<8}{'episodes':>9}{'wall s':>9}{'agent-steps':>13}{'agent-steps/s':>15}{'slot-steps/s':>14}"
    print(f"{head}  {'target':<22}{'agent-steps/cpu-s':>17}")
    for scale, episodes in CASES:
        runs = [measure(scale, episodes, seed=0) for _ in range(args.repeat)]
        wall, agent_steps, slot_steps, _ = min(runs)
        cpu = min(r[3] for r in runs)
        rate = agent_steps / wall
        verdict = f"{'met' if rate >= TARGET else 'MISSED'} ({TARGET:,})"
        row = f"{scale:<8}{episodes:>9}{wall:>9.2f}{agent_steps:>13,}{rate:>15,.0f}{slot_steps / wall:>14,.0f}"
        print(f"{row}  {verdict:<22}{agent_steps / cpu:>17,.0f}")
    print(
        "reference: the authors' research code, run alone here, ~1,500 agent-steps/s on the medium scale"
        " (docs/design.md section 4)"
    )


if __name__ == "__main__":
    main()
