"""Check a run folder that a container swarm wrote: complete, every agent's rows, no deadline misses.

Usage: ``python docker/check_run.py RUN_FOLDER``. Exit 0 and one line of figures if the run is
good, else exit 1 and what is wrong. With no deadline missed, the swarm must also have played
exactly the simulator's run of the same config (the image's brnes is this checkout's), so that
is checked too: containers change where processes run, never what they compute.
"""

from __future__ import annotations

import sys
from pathlib import Path

from brnes.records.runfolder import read_run
from brnes.simulator import Simulator


def problems(folder: Path) -> tuple[list[str], str]:
    """What is wrong with the run in ``folder`` (nothing if it is good), and its figures in one line."""
    run = read_run(folder)
    cfg = run.config
    agents, episodes = cfg.grid.agents, cfg.episodes
    wrong = []
    if not run.complete:
        wrong.append(f"status {run.summary.get('status')!r}, not 'complete'")
    per_agent = {k: sum(1 for r in run.episodes if int(r["agent"]) == k) for k in range(agents)}
    short = {k: n for k, n in per_agent.items() if n != episodes}
    if short:
        wrong.append(f"rows per agent should be {episodes}: {short}")
    misses = sum(int(r["deadline_misses"]) for r in run.episodes)
    if misses:
        wrong.append(f"{misses} deadline misses")
    elif not short:
        played = [{k: v for k, v in r.items() if k != "wall_s"} for r in run.episodes]
        simulated = [{k: str(v) for k, v in r.items() if k != "wall_s"} for m in Simulator(cfg).run() for r in m.rows()]
        if played != simulated:
            first = next(i for i, (a, b) in enumerate(zip(played, simulated, strict=False)) if a != b)
            wrong.append(f"rows differ from brnes sim's from row {first}: {played[first]} vs {simulated[first]}")
    figures = f"{folder}: {run.summary.get('status')}, {agents} agents x {episodes} episodes, {misses} deadline misses"
    return wrong, figures


def main(argv: list[str]) -> int:
    """Check the one run folder ``argv`` names; the exit code."""
    if len(argv) != 1:
        print((__doc__ or "").split("\n\n")[1], file=sys.stderr)
        return 2
    wrong, figures = problems(Path(argv[0]))
    print(figures + ("" if wrong else ", rows equal brnes sim's"))
    for w in wrong:
        print(f"  wrong: {w}", file=sys.stderr)
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
