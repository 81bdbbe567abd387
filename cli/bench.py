"""``brnes bench paper`` and ``brnes report``."""

from __future__ import annotations

import multiprocessing
import sys
import time
from pathlib import Path
from typing import Any

from brnes.cli import display
from brnes.cli.progress import JobProgress
from brnes.cli.sim import warm_up_kernels
from brnes.daemons.lifecycle import stop_signals
from brnes.errors import OptionError
from brnes.experiments.inference import INFERENCE_EPSILONS, label_of, run_inference, spy_done
from brnes.experiments.jobs import duration
from brnes.experiments.sweep import QUICK, estimate_s, manifest_differences, paper_specs, pending, run_sweep
from brnes.records.report import write_report
from brnes.records.runfolder import RunFolderError, check_writable

FLAG_OF_MANIFEST = {"episodes": "--episodes", "seeds": "--seeds", "scales": "--quick"}
"""The sweep manifest's fields as the flags that set them (the scales come with --quick or without it)."""


def bench_paper(out: Path | None, quick: bool, episodes: int | None, seeds: int | None, workers: int | None) -> int:
    """Run (or resume) the paper's sweep into ``out`` and write its report (``episodes``, ``seeds`` >= 1 when given).

    The first Ctrl-C or SIGTERM stops it within seconds, workers included; finished runs are kept
    and the same command goes on with the rest. A folder holding a sweep of other options is
    refused before anything is written.
    """
    preset: dict[str, Any] = (
        dict(QUICK) if quick else {"episodes": 1000, "seeds": 5, "scales": ("small", "medium", "large")}
    )
    if episodes is not None:
        preset["episodes"] = episodes
    if seeds is not None:
        preset["seeds"] = seeds
    out = out or Path("runs") / ("paper-quick" if quick else "paper")
    try:
        check_writable(out, "out")  # a file, or a folder that cannot be written: said now, not after the sweep
    except RunFolderError as e:  # this command's --out (its field "out" names the sweep's own run folders)
        raise OptionError(f"--out: {e.message}") from e
    manifest = {"preset": "quick" if quick else "paper", **preset}
    differences = manifest_differences(out, manifest)
    if differences:
        held = ", ".join(f"{FLAG_OF_MANIFEST[k]} {_shown(old)}" for k, (old, _) in differences.items())
        asked = ", ".join(f"{FLAG_OF_MANIFEST[k]} {_shown(new)}" for k, (_, new) in differences.items())
        raise OptionError(
            f"--out: {out} holds a sweep run with {held}, not {asked}; "
            "repeat its options to resume it, or choose another --out"
        )
    specs = paper_specs(episodes=preset["episodes"], seeds=preset["seeds"], scales=tuple(preset["scales"]))
    todo = pending(specs, out) if (out / "runs").exists() else specs
    n_workers = workers or multiprocessing.cpu_count()
    expected, source = estimate_s(todo, out, n_workers)
    spy_seeds = tuple(range(1, preset["seeds"] + 1))
    spies = [(e, k) for e in INFERENCE_EPSILONS for k in spy_seeds if not spy_done(out / "inference" / label_of(e, k))]
    spy_episodes = min(int(preset["episodes"]), 30 if quick else 200)  # fewer when --episodes asks for fewer
    display.console.print(
        f"sweep: {len(specs)} runs, {len(specs) - len(todo)} already done, into {out}; "
        f"expected about {duration(expected)} on {n_workers} workers (from {source}), "
        f"then {len(spies)} inference swarms, about {duration(len(spies) * swarm_s(spy_episodes))}",
        highlight=False,
        soft_wrap=True,
    )
    t0 = time.perf_counter()
    steps = {"agent": 0}
    ran: list[dict[str, Any]] = []
    with stop_signals():
        try:
            warm_up_kernels()  # once here, so the workers load them from numba's cache
            with JobProgress("paper sweep", len(todo), console=display.console) as progress:

                def done(result: dict[str, Any]) -> None:
                    steps["agent"] += int(result["agent_steps"])
                    ran.append(result)
                    progress.advance(f"{result['name']}, {result['tg_seconds']:.1f} s")

                run_sweep(specs, out, workers=n_workers, command=sys.argv, manifest=manifest, on_done=done)
            display.console.print(
                "inference stage (Fig. 6b): one swarm with a spy per privacy setting and seed", highlight=False
            )
            with JobProgress("inference", len(spies), unit="swarms", console=display.console) as spy_progress:
                inferred = run_inference(out, episodes=spy_episodes, seeds=spy_seeds, on_done=spy_progress.advance)
        except KeyboardInterrupt:
            finished = len(specs) - len(todo) + len(ran)
            display.console.print(
                f"interrupted: {finished} of {len(specs)} runs are done and kept in {out}; "
                "the same command goes on with the rest",
                highlight=False,
                soft_wrap=True,
            )
            return 130
    wall = time.perf_counter() - t0
    report = write_report([out], out)
    display.console.print(
        f"inference swarms run: {len(inferred)} ({', '.join(inferred) or 'all done before'})", highlight=False
    )
    display.console.print(
        f"ran {len(ran)} runs in {wall:.1f} s ({steps['agent']:,} agent-steps); report: {report}", highlight=False
    )
    return 0


def swarm_s(episodes: int) -> float:
    """Rough wall time of one small-scale inference swarm: recorded here, 55 s for 30 episodes (start-up included)."""
    return 20.0 + 1.2 * episodes


def _shown(value: object) -> str:
    if isinstance(value, list | tuple):
        return "(scales " + ", ".join(map(str, value)) + ")"
    return str(value)


def report(paths: list[Path], out: Path | None) -> int:
    """Rebuild the report from existing run folders."""
    path = write_report(paths, out or paths[0])
    display.out.print(path.read_text(), markup=False, highlight=False)
    return 0
