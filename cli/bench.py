"""``brnes bench paper`` and ``brnes report``."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from brnes.cli import display
from brnes.errors import OptionError
from brnes.experiments.inference import run_inference
from brnes.experiments.sweep import QUICK, paper_specs, pending, run_sweep
from brnes.records.report import write_report
from brnes.records.runfolder import RunFolderError, check_writable


def bench_paper(out: Path | None, quick: bool, episodes: int | None, seeds: int | None, workers: int | None) -> int:
    """Run (or resume) the paper's sweep into ``out`` and write its report (``episodes``, ``seeds`` >= 1 when given)."""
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
    specs = paper_specs(episodes=preset["episodes"], seeds=preset["seeds"], scales=tuple(preset["scales"]))
    todo = len(pending(specs, out)) if (out / "runs").exists() else len(specs)
    display.console.print(f"sweep: {len(specs)} runs, {len(specs) - todo} already done, into {out}", highlight=False)
    t0 = time.perf_counter()
    steps = {"agent": 0}
    progress = Progress(
        TextColumn("[bold]paper sweep"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[steps]:>14,} agent-steps"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=display.console,
        disable=not display.console.is_terminal,
    )
    with progress:
        task = progress.add_task("sweep", total=todo, steps=0)

        def done(result: dict[str, Any]) -> None:
            steps["agent"] += int(result["agent_steps"])
            progress.update(task, advance=1, steps=steps["agent"])
            if not display.console.is_terminal:
                print(f"done {result['name']} ({result['tg_seconds']:.1f} s)", file=sys.stderr, flush=True)

        ran = run_sweep(
            specs,
            out,
            workers=workers,
            command=sys.argv,
            manifest={"preset": "quick" if quick else "paper", **preset},
            on_done=done,
        )
    display.console.print(
        "inference stage (Fig. 6b): one swarm with a spy per privacy setting and seed", highlight=False
    )
    # The spy swarms play at most 30 (quick) or 200 episodes, fewer when --episodes asks for fewer.
    inferred = run_inference(
        out,
        episodes=min(int(preset["episodes"]), 30 if quick else 200),
        seeds=tuple(range(1, preset["seeds"] + 1)),
    )
    wall = time.perf_counter() - t0
    report = write_report([out], out)
    display.console.print(
        f"inference swarms run: {len(inferred)} ({', '.join(inferred) or 'all done before'})", highlight=False
    )
    display.console.print(
        f"ran {len(ran)} runs in {wall:.1f} s ({steps['agent']:,} agent-steps); report: {report}", highlight=False
    )
    return 0


def report(paths: list[Path], out: Path | None) -> int:
    """Rebuild the report from existing run folders."""
    path = write_report(paths, out or paths[0])
    display.out.print(path.read_text(), markup=False, highlight=False)
    return 0
