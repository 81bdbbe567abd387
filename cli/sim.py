"""``brnes sim``: run the in-process simulator and write a run folder."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from brnes.cli import display
from brnes.cli.options import RunOptions
from brnes.daemons.lifecycle import signals_deferred, stop_signals
from brnes.metrics import EpisodeMetrics
from brnes.records.runfolder import STATUS_COMPLETE, STATUS_FAILED, STATUS_INTERRUPTED, RunFolder
from brnes.seeding import draw_seed

if TYPE_CHECKING:  # the simulator imports numba (a second of CPU): only a command that runs kernels imports it
    from brnes._jit import CompileLog
    from brnes.simulator import Simulator


def default_out(command: str, seed: int) -> Path:
    """``runs/<command>-<UTC time>-s<seed>``."""
    return Path("runs") / f"{command}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-s{seed}"


def run_sim(options: RunOptions, seed: int | None, out: Path | None) -> int:
    """Run ``brnes sim``; return the exit code."""
    if seed is None:
        seed = draw_seed()
        display.console.print(f"seed: [bold]{seed}[/] (pass --seed {seed} to repeat this run)", highlight=False)
    config = RunOptions(**{**options.__dict__, "seed": seed}).to_config()
    with stop_signals() as stop:
        compiled = warm_up_kernels()  # before the folder and the clock: TG counts learning only
        if stop.seen:  # a Ctrl-C while numba compiled can be swallowed in there: nothing ran, nothing to keep
            raise KeyboardInterrupt
        from brnes.simulator import Simulator  # after the options are checked: a mistake is said without numba

        folder = RunFolder.create(out or default_out("sim", seed), config, command=sys.argv)
        sim = Simulator(config)
        history: list[EpisodeMetrics] = []
        recorded = replace(sim.totals)  # the totals of the episodes episodes.csv holds
        status = STATUS_FAILED
        g = config.grid
        title = f"{config.sharing.framework} {g.height}x{g.width}"
        try:
            with display.EpisodeProgress(config.episodes, title) as progress:
                for m in sim.episodes(config.episodes):
                    # A Ctrl-C is held while an episode is recorded, so the summary counts exactly the episodes
                    # episodes.csv holds: one can land after the simulator counted an episode and before its rows
                    # were written (seen under load: the summary said 4 episodes, the rows held 3).
                    with signals_deferred():
                        folder.append([m])
                        history.append(m)
                        recorded = replace(sim.totals)
                    progress.update(m)
                    if stop.seen:  # its KeyboardInterrupt was lost (raised inside a __del__): stop all the same
                        raise KeyboardInterrupt
            status = STATUS_COMPLETE
        except KeyboardInterrupt:
            status = STATUS_INTERRUPTED
        finally:
            folder.finish_simulation(status, sim, extra=compile_record(compiled), totals=recorded)
    rows = summary_rows(sim, history, folder.path)
    if compiled.kernels:
        rows.insert(4, ("kernels compiled (s)", f"{compiled.seconds:.1f}, not in TG"))
    display.out.print(display.summary_table(f"brnes sim: {status}", rows))
    if status == STATUS_INTERRUPTED:
        display.error(f"interrupted after {len(history)} episodes; what ran is saved in {folder.path}")
        return 130
    return 0


def warm_up_kernels(warm: Callable[[Callable[[], None] | None], CompileLog] | None = None) -> CompileLog:
    """Compile the simulator's kernels (or ``warm``'s) or load them from numba's cache; say so while it compiles.

    Said only when numba really compiles (its cache answers first, without a word): on a
    terminal a spinner until it is done, elsewhere one line.
    """
    if warm is None:
        from brnes.simulator import warm_up

        warm = warm_up
    t0 = time.perf_counter()
    said = "compiling kernels (first run only) ..."
    with ExitStack() as stack:

        def started() -> None:
            if display.console.is_terminal:
                stack.enter_context(display.console.status(said))
            else:
                display.console.print(said, highlight=False)

        log = warm(started)
    if log.kernels:
        display.console.print(
            f"kernels compiled in {time.perf_counter() - t0:.1f} s (kept in numba's cache; not counted in TG)",
            highlight=False,
        )
    return log


def compile_record(log: CompileLog) -> dict[str, object]:
    """The summary's record of compiling, apart from TG: seconds (0.0 when loaded from the cache) and how many."""
    return {"compile_seconds": round(log.seconds, 3), "kernels_compiled": log.kernels}


def summary_rows(sim: Simulator, history: list[EpisodeMetrics], path: Path) -> list[tuple[str, str]]:
    """Figures of the summary table."""
    t = sim.totals
    rows = [
        ("framework", sim.config.sharing.framework),
        ("Byzantine agents", f"{int(sim.byzantine.sum())} of {sim.config.grid.agents} ({sim.config.attack.strategy})"),
        *display.sharing_rows(sim.config),
        ("episodes", str(t.episodes)),
        ("TG (s)", f"{t.wall_s:.3f}"),
        ("environment steps", f"{t.env_steps:,}"),
        ("agent-steps", f"{t.agent_steps:,}"),
    ]
    if history:
        sg = [float(m.honest_mean(m.steps.astype(float))) for m in history]
        reward = [float(m.honest_mean(m.reward)) for m in history]
        rows += display.learning_rows(
            sg, reward, {key: sum(int(getattr(m, key).sum()) for m in history) for key in display.ADVICE}
        )
    rows.append(("run folder", str(path)))
    return rows
