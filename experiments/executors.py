"""Where a sweep's cells run: local worker processes, or (:mod:`brnes.experiments.ray_executor`) a Ray cluster.

An executor takes ``(name, config)`` jobs and yields an :class:`Outcome` per job as it finishes:
the run's :class:`~brnes.records.runfolder.SimulationRecord` (everything its folder holds, in
memory), or why it failed. The worker never touches the sweep's folder; the driver writes it
(:func:`brnes.experiments.sweep.run_sweep`), so a worker on another machine needs no shared
filesystem, and the folders are the same whoever ran them: the seed decides everything.

Both stop alike: the first Ctrl-C or SIGTERM raises ``KeyboardInterrupt`` in the driver within a
second or so, and every cell still running is stopped (local workers terminated; Ray tasks
cancelled, their worker processes killed) before it goes up.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Generator
from contextlib import closing
from dataclasses import dataclass
from typing import Any, Protocol

from brnes.config import RunConfig
from brnes.experiments.jobs import run_jobs
from brnes.records.runfolder import SimulationRecord


@dataclass(frozen=True)
class Outcome:
    """One job's end: its record, or the error that ended it (``record`` is ``None`` then)."""

    name: str
    record: SimulationRecord | None
    error: str = ""


class Executor(Protocol):
    """Runs a sweep's jobs somewhere and yields their outcomes in the order they finish."""

    slots: int
    """How many jobs run at once (what the estimate divides by)."""
    where: str
    """Where they run, as a person reads it: ``2 local workers``, ``the Ray cluster at ... (4 CPUs)``."""

    def run(self, jobs: list[tuple[str, dict[str, Any]]]) -> Generator[Outcome, None, None]:
        """Run every job; stop all that still run when the caller stops iterating or is interrupted."""
        ...


def warm_up() -> None:
    """Compile (or load) the simulator's kernels in a worker before its first run: TG counts learning only."""
    from brnes.simulator import warm_up as compile_kernels  # imported in the worker, where the kernels load

    compile_kernels()


def simulate(config: dict[str, Any], ran_on: str) -> SimulationRecord:
    """Run the in-process simulator on ``config`` (a :meth:`RunConfig.to_dict`) and keep everything it leaves.

    ``ran_on`` (the machine) goes into the summary: the one field of a run folder that says which executor ran it.
    """
    from brnes.simulator import Simulator

    cfg = RunConfig.from_dict(config)
    sim = Simulator(cfg)
    episodes = list(sim.episodes(cfg.episodes))
    return SimulationRecord.of(sim, episodes, {"ran_on": ran_on})


def cell_task(name: str, config: dict[str, Any], ran_on: str = "") -> Outcome:
    """One job in a worker: its record, or its error as one line (the other jobs go on).

    ``ran_on``: where it runs (a Ray node's address); this machine's host name when not given.
    """
    warm_up()  # before the clock (cached: instant after a worker's first job)
    try:
        return Outcome(name, simulate(config, ran_on or socket.gethostname()))
    except Exception as e:  # a failed run is counted and reported; the sweep goes on with the rest
        return Outcome(name, None, f"{type(e).__name__}: {e}")


WARM_KERNELS = "brnes.experiments.warm_kernels"
"""What the workers' fork server imports: the simulator, its kernels loaded, so every worker forks with them."""


class LocalExecutor:
    """``workers`` processes on this machine (:func:`~brnes.experiments.jobs.run_jobs`), forked with the kernels."""

    def __init__(self, workers: int | None = None) -> None:
        self.slots = workers or os.cpu_count() or 1
        self.where = f"{self.slots} local worker{'s' if self.slots != 1 else ''}"

    def run(self, jobs: list[tuple[str, dict[str, Any]]]) -> Generator[Outcome, None, None]:
        """Every job on the pool, longest first as given; the pool is terminated when this ends, however it ends."""
        jobs_run = run_jobs(cell_task, jobs, workers=self.slots, initializer=warm_up, preload=[WARM_KERNELS])
        with closing(jobs_run) as results:
            yield from results
