"""Soak: a 10-agent swarm on loopback for a long time; throughput, deadline misses and memory over time.

Starts `brnes env` (medium scale: 10x10, 10 agents, BRNES, 40 % attackers, more episodes than can
run) and 10 `brnes agent` processes with the launcher (``LocalSwarm``), samples every ``--every``
seconds, and stops everything cleanly (the launcher's SIGINT and grace) after ``--minutes``.
Prints, per sample: environment steps per second over the interval, episodes done, deadline
misses so far, and the resident memory (RSS) of the environment and of the largest agent; at
the end, each process's RSS at the first sample and at the last, and the growth. Targets
(issue 7): no deadline misses on an idle machine, memory growth under 10 %.

    python benchmarks/soak.py [--minutes 30] [--every 60] [--out runs/soak]
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import time
from pathlib import Path

from brnes.experiments.launcher import LocalSwarm


def rss_kib(pid: int) -> int:
    """Resident memory of process ``pid`` in KiB (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def progress(run: Path) -> tuple[int, int, int]:
    """(episodes done, environment steps, deadline misses) from ``episodes.csv`` so far (whole episodes only)."""
    path = run / "episodes.csv"
    if not path.exists():
        return 0, 0, 0
    episodes: dict[int, int] = {}
    misses = 0
    with path.open(newline="") as f:
        for r in csv.DictReader(f):
            episodes[int(r["episode"])] = int(r["episode_steps"])
            misses += int(r["deadline_misses"])
    return len(episodes), sum(episodes.values()), misses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--every", type=float, default=60.0)
    ap.add_argument("--out", type=Path, default=Path("runs/soak"))
    ap.add_argument("--step-timeout", type=float, default=2.0)
    args = ap.parse_args()
    if args.out.exists():
        shutil.rmtree(args.out)
    run = args.out / "run"
    run_args = ["--scale", "medium", "--framework", "brnes", "--attackers", "0.4", "--episodes", "1000000"]
    swarm = LocalSwarm(
        run,
        [*run_args, "--seed", "1"],
        swarm=f"soak{os.getpid()}",
        step_timeout=args.step_timeout,
        logs=args.out / "logs",
        checkpoints=args.out / "agents",
    )
    with swarm:
        swarm.start_agents()  # the environment is up, then every agent is in the swarm: no sleep
        procs = swarm.procs
        t0 = time.monotonic()
        first: dict[str, int] = {}
        last_steps, last_t = 0, t0
        print(f"soak: 10 agents, medium scale, {args.minutes:g} min, sample every {args.every:g} s; run folder {run}")
        print(
            f"{'minute':>7} {'steps/s':>8} {'episodes':>9} {'env steps':>10} {'misses':>7} "
            f"{'env RSS MiB':>12} {'max agent RSS MiB':>18}"
        )
        while time.monotonic() - t0 < args.minutes * 60:
            time.sleep(min(args.every, max(0.0, args.minutes * 60 - (time.monotonic() - t0))))
            if any(p.poll() is not None for p in procs.values()):
                dead = [k for k, p in procs.items() if p.poll() is not None]
                raise SystemExit(f"soak: {', '.join(dead)} exited early (see {swarm.logs})")
            now = time.monotonic()
            episodes, steps, misses = progress(run)
            rss = {k: rss_kib(p.pid) for k, p in procs.items()}
            if not first:
                first = rss
            rate = (steps - last_steps) / (now - last_t)
            last_steps, last_t = steps, now
            agents = max(v for k, v in rss.items() if k != "env")
            env_mib, agent_mib = rss["env"] / 1024, agents / 1024
            print(
                f"{(now - t0) / 60:7.1f} {rate:8.1f} {episodes:9d} {steps:10d} {misses:7d} "
                f"{env_mib:12.1f} {agent_mib:18.1f}",
                flush=True,
            )
        end = {k: rss_kib(p.pid) for k, p in procs.items()}
    episodes, steps, misses = progress(run)
    print(
        f"\nafter {args.minutes:g} min: {episodes} episodes, {steps} environment steps "
        f"({steps / (args.minutes * 60):.1f}/s overall), deadline misses {misses} (target 0)"
    )
    print(f"{'process':>9} {'RSS first MiB':>14} {'RSS last MiB':>13} {'growth':>8}")
    worst = 0.0
    for k in procs:
        growth = (end[k] - first[k]) / first[k] if first.get(k) else float("nan")
        worst = max(worst, growth)
        print(f"{k:>9} {first[k] / 1024:14.1f} {end[k] / 1024:13.1f} {growth:8.1%}")
    print(
        f"largest memory growth {worst:.1%} (target under 10 %): {'met' if worst < 0.10 else 'NOT met'}; "
        f"deadline misses {'none: met' if misses == 0 else f'{misses}: NOT met'}"
    )


if __name__ == "__main__":
    main()
