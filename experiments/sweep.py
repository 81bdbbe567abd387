"""The paper's experiments as a sweep of run folders: every core busy, resumable at any point.

A sweep folder holds ``sweep.json`` (what was asked) and ``runs/<name>/``, one ordinary run
folder per (scale, attacker fraction, framework, seed), plus the privacy sweep's. A run
counts as done only when its ``summary.json`` says complete; anything else found on resume
(a run killed midway) is deleted and run again, so a sweep stopped at any point and started
again runs exactly what is missing.
"""

from __future__ import annotations

import multiprocessing
import shutil
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from brnes.config import AttackConfig, Framework, RunConfig, SharingConfig, scale_grid
from brnes.records.runfolder import STATUS_COMPLETE, RunFolder, RunFolderError, atomic_write_json, read_run

# Table III's attacker fractions per scale.
PAPER_FRACTIONS = {"small": (0.0, 0.2, 0.4), "medium": (0.0, 0.3, 0.4), "large": (0.0, 0.3, 0.4)}
PAPER_FRAMEWORKS: tuple[Framework, ...] = ("adhoctd", "darl", "brnes", "independent")
PRIVACY_EPSILONS = (0.01, 0.1, 0.5, 1.0)  # plus the non-LDP baseline


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep."""

    name: str
    group: str
    config: RunConfig

    @property
    def cost(self) -> int:
        """A rough size, to start the longest runs first (cells x agents x episodes)."""
        g = self.config.grid
        return g.cells * g.agents * self.config.episodes


def paper_specs(
    *,
    episodes: int = 1000,
    seeds: int = 5,
    scales: tuple[str, ...] = ("small", "medium", "large"),
    privacy: bool = True,
) -> list[RunSpec]:
    """The paper's grid: scales x Table III fractions x frameworks x seeds, and the privacy sweep."""
    specs = []
    for scale in scales:
        for fraction in PAPER_FRACTIONS[scale]:
            for framework in PAPER_FRAMEWORKS:
                for seed in range(1, seeds + 1):
                    cfg = RunConfig(
                        grid=scale_grid(scale),
                        sharing=SharingConfig(framework=framework),
                        attack=AttackConfig(fraction=fraction),
                        episodes=episodes,
                        seed=seed,
                    )
                    specs.append(RunSpec(f"{scale}-att{round(fraction * 100):02d}-{framework}-s{seed}", "table3", cfg))
    if privacy:
        for eps in (*PRIVACY_EPSILONS, None):
            if eps == 1.0 and "medium" in scales:
                continue  # the same runs as Table III's medium 30 % brnes: not twice
            for seed in range(1, seeds + 1):
                sharing = SharingConfig(framework="brnes", epsilon=eps or 1.0, ldp="paper-grr" if eps else "none")
                cfg = RunConfig(
                    grid=scale_grid("medium"),
                    sharing=sharing,
                    attack=AttackConfig(fraction=0.3),
                    episodes=episodes,
                    seed=seed,
                )
                specs.append(RunSpec(f"privacy-{'eps' + str(eps) if eps else 'noldp'}-s{seed}", "privacy", cfg))
    return specs


QUICK = {"episodes": 100, "seeds": 2, "scales": ("small", "medium")}
"""The ``--quick`` preset: fewer episodes and seeds, small and medium scales only (what CI runs)."""


def run_one(name: str, group: str, config: dict[str, Any], out: str, command: list[str]) -> dict[str, Any]:
    """Run one spec into ``out`` (in a worker process); return its summary figures."""
    from brnes.simulator import Simulator  # imported in the worker, where the kernels load

    cfg = RunConfig.from_dict(config)
    folder = RunFolder.create(Path(out), cfg, command, extra={"mode": "sweep", "sweep_run": name, "group": group})
    sim = Simulator(cfg)
    for m in sim.episodes(cfg.episodes):
        folder.append([m])
    folder.finish_simulation(STATUS_COMPLETE, sim)
    t = sim.totals
    return {"name": name, "tg_seconds": t.wall_s, "env_steps": t.env_steps, "agent_steps": t.agent_steps}


def pending(specs: list[RunSpec], root: Path) -> list[RunSpec]:
    """The specs whose run folder is not complete; incomplete folders are removed first."""
    todo = []
    for spec in specs:
        path = root / "runs" / spec.name
        if path.exists():
            try:
                if read_run(path).complete:
                    continue
            except RunFolderError:
                pass
            shutil.rmtree(path)  # a run killed midway: start it again from nothing
        todo.append(spec)
    return todo


def run_sweep(
    specs: list[RunSpec],
    root: Path,
    *,
    workers: int | None = None,
    command: list[str] | None = None,
    manifest: dict[str, Any] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every pending spec with ``workers`` processes (default: every core); return what ran."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "runs").mkdir(exist_ok=True)
    atomic_write_json(
        root / "sweep.json", {**(manifest or {}), "runs": [s.name for s in specs], "updated": time.time()}
    )
    todo = sorted(pending(specs, root), key=lambda s: -s.cost)
    done: list[dict[str, Any]] = []
    if not todo:
        return done
    ctx = multiprocessing.get_context("spawn")  # never fork a process that may hold numba or zenoh threads
    with ProcessPoolExecutor(max_workers=workers or multiprocessing.cpu_count(), mp_context=ctx) as pool:
        futures: set[Future[dict[str, Any]]] = {
            pool.submit(run_one, s.name, s.group, s.config.to_dict(), str(root / "runs" / s.name), command or [])
            for s in todo
        }
        try:
            while futures:
                finished, futures = wait(futures, return_when=FIRST_COMPLETED)
                for f in finished:
                    result = f.result()
                    done.append(result)
                    if on_done is not None:
                        on_done(result)
        except BaseException:
            for f in futures:
                f.cancel()
            raise
    return done
