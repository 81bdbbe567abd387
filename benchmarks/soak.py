"""Soak: a 10-agent swarm on loopback for a long time; throughput, deadline misses and memory over time.

Starts `brnes env` (medium scale: 10x10, 10 agents, BRNES, 40 % attackers, more episodes than can
run) and 10 `brnes agent` processes with the launcher (``LocalSwarm``), samples every ``--every``
seconds, and stops everything cleanly (the launcher's SIGINT and grace) after ``--minutes``.
Prints, per sample: environment steps per second over the interval, episodes done, deadline
misses so far, and the resident memory (RSS) of the environment and of the largest agent; at
the end, each process's RSS at the first sample and at the last, and the growth. Targets
(issue 7): no deadline misses on an idle machine, memory growth under 10 %.

The first Ctrl-C or SIGTERM ends the soak early, cleanly (the launcher stops every process of
the swarm), with the summary of the samples taken so far; every sample is written to
``samples.csv`` in ``--out`` as it is taken. A soak is measured afresh each time (nothing is
resumed). ``--quick`` (seconds) soaks the small scale's 5 agents for 6 s, a sample every 2 s.

    python benchmarks/soak.py [--minutes 30] [--every 60] [--out runs/soak] [--quick]
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

from brnes.cli.progress import JobProgress
from brnes.daemons.lifecycle import stop_signals
from brnes.experiments.jobs import duration
from brnes.experiments.launcher import LocalSwarm

START_S = 25.0
"""Rough start-up time of the swarm here (spawn, import, join): part of the expected duration said up front."""


def rss_kib(pid: int) -> int:
    """Resident memory of process ``pid`` in KiB (0 once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def progress_of(run: Path) -> tuple[int, int, int]:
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=None, help="how long (30; 0.1 with --quick)")
    ap.add_argument("--every", type=float, default=None, help="seconds between samples (60; 2 with --quick)")
    ap.add_argument("--out", type=Path, default=None, help="folder (runs/soak; runs/soak-quick with --quick)")
    ap.add_argument("--step-timeout", type=float, default=2.0)
    ap.add_argument("--quick", action="store_true", help="seconds: 5 agents (small scale) for 6 s")
    args = ap.parse_args()
    minutes = args.minutes or (0.1 if args.quick else 30.0)
    every = args.every or (2.0 if args.quick else 60.0)
    out = args.out or Path("runs/soak-quick" if args.quick else "runs/soak")
    scale, agents = ("small", 5) if args.quick else ("medium", 10)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    run = out / "run"
    run_args = ["--scale", scale, "--framework", "brnes", "--attackers", "0.4", "--episodes", "1000000"]
    print(f"soak: expected about {duration(START_S + minutes * 60)} (start-up included)", flush=True)
    samples: list[dict[str, float]] = []
    first: dict[str, int] = {}
    end: dict[str, int] = {}
    interrupted = False
    with stop_signals():
        try:
            swarm = LocalSwarm(
                run,
                [*run_args, "--seed", "1"],
                swarm=f"soak{os.getpid()}",
                step_timeout=args.step_timeout,
                logs=out / "logs",
                checkpoints=out / "agents",
            )
            with swarm:
                swarm.start_agents()  # the environment is up, then every agent is in the swarm: no sleep
                procs = swarm.procs
                print(
                    f"soak: {agents} agents, {scale} scale, {minutes:g} min, sample every {every:g} s; run folder {run}"
                )
                print(
                    f"{'minute':>7} {'steps/s':>8} {'episodes':>9} {'env steps':>10} {'misses':>7} "
                    f"{'env RSS MiB':>12} {'max agent RSS MiB':>18}",
                    flush=True,
                )
                with JobProgress("soak", max(1, int(minutes * 60 // every)), unit="samples") as progress:
                    first, end = soak(swarm, procs, run, minutes, every, samples, out / "samples.csv", progress)
        except KeyboardInterrupt:
            interrupted = True
    if interrupted:
        print(f"interrupted: {len(samples)} samples kept in {out / 'samples.csv'}", file=sys.stderr, flush=True)
    if not samples:
        return 130 if interrupted else 1
    episodes, steps, misses = progress_of(run)
    elapsed = samples[-1]["minute"]
    print(
        f"\nafter {elapsed:.1f} min: {episodes} episodes, {steps} environment steps "
        f"({steps / max(elapsed * 60, 1e-9):.1f}/s overall), deadline misses {misses} (target 0)"
    )
    print(f"{'process':>9} {'RSS first MiB':>14} {'RSS last MiB':>13} {'growth':>8}")
    worst = 0.0
    for k in first:
        last = end.get(k, 0) or first[k]
        growth = (last - first[k]) / first[k] if first.get(k) else float("nan")
        worst = max(worst, growth)
        print(f"{k:>9} {first[k] / 1024:14.1f} {last / 1024:13.1f} {growth:8.1%}")
    print(
        f"largest memory growth {worst:.1%} (target under 10 %): {'met' if worst < 0.10 else 'NOT met'}; "
        f"deadline misses {'none: met' if misses == 0 else f'{misses}: NOT met'}"
    )
    return 130 if interrupted else 0


def soak(
    swarm: LocalSwarm,
    procs: dict[str, subprocess.Popen[bytes]],
    run: Path,
    minutes: float,
    every: float,
    samples: list[dict[str, float]],
    path: Path,
    progress: JobProgress,
) -> tuple[dict[str, int], dict[str, int]]:
    """Sample until ``minutes`` have passed; each sample printed, kept in ``samples`` and appended to ``path``."""
    t0 = time.monotonic()
    first: dict[str, int] = {}
    end: dict[str, int] = {}
    last_steps, last_t = 0, t0
    while time.monotonic() - t0 < minutes * 60:
        time.sleep(min(every, max(0.0, minutes * 60 - (time.monotonic() - t0))))
        if any(p.poll() is not None for p in procs.values()):
            dead = [k for k, p in procs.items() if p.poll() is not None]
            raise SystemExit(f"soak: {', '.join(dead)} exited early (see {swarm.logs})")
        now = time.monotonic()
        episodes, steps, misses = progress_of(run)
        rss = {k: rss_kib(p.pid) for k, p in procs.items()}
        if not first:
            first.update(rss)
        end.update(rss)
        rate = (steps - last_steps) / (now - last_t)
        last_steps, last_t = steps, now
        agents = max(v for k, v in rss.items() if k != "env")
        sample = {
            "minute": (now - t0) / 60,
            "steps_per_s": rate,
            "episodes": episodes,
            "env_steps": steps,
            "misses": misses,
            "env_rss_mib": rss["env"] / 1024,
            "max_agent_rss_mib": agents / 1024,
        }
        new = not path.exists()
        with path.open("a", newline="") as f:
            w = csv.DictWriter(f, list(sample))
            if new:
                w.writeheader()
            w.writerow(sample)
        samples.append(sample)
        print(
            f"{sample['minute']:7.1f} {rate:8.1f} {episodes:9d} {steps:10d} {misses:7d} "
            f"{sample['env_rss_mib']:12.1f} {sample['max_agent_rss_mib']:18.1f}",
            flush=True,
        )
        progress.advance()
    return first, end


if __name__ == "__main__":
    sys.exit(main())
