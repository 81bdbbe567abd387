"""The paper's experiments as a sweep of run folders: every core busy, resumable at any point.

A sweep folder holds ``sweep.json`` (what was asked) and ``runs/<name>/``, one ordinary run
folder per (scale, attacker fraction, framework, seed), plus the privacy sweep's. A run
counts as done only when its ``summary.json`` says complete; anything else found on resume
(a run killed midway) is deleted and run again, so a sweep stopped at any point and started
again runs exactly what is missing.
"""

from __future__ import annotations

import json
import multiprocessing
import shutil
import time
from collections.abc import Callable
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from brnes.config import AttackConfig, Framework, RunConfig, SharingConfig, scale_grid
from brnes.errors import BrnesError
from brnes.experiments.jobs import estimate_seconds, run_jobs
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


def warm_up() -> None:
    """Compile (or load) the simulator's kernels in a worker before its first run: TG counts learning only."""
    from brnes.simulator import warm_up as compile_kernels  # imported in the worker, where the kernels load

    compile_kernels()


def run_one(name: str, group: str, config: dict[str, Any], out: str, command: list[str]) -> dict[str, Any]:
    """Run one spec into ``out`` (in a worker process); return its summary figures."""
    from brnes.simulator import Simulator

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


MANIFEST_KEYS = ("episodes", "seeds", "scales")
"""The manifest's fields that decide which runs a sweep holds (its preset's name is only a label)."""

REFERENCE_S_PER_COST = 2.5e-6
"""Seconds per unit of :attr:`RunSpec.cost` when no run of the sweep has finished yet: measured here (2 cores),
a medium-scale run of 1000 episodes (cost 10^6) takes about 2.5 s."""


RUN_OVERHEAD_S = 0.3
"""Seconds a run costs beyond its learning here (its folder, its tables, the report to the parent; early episodes)."""


class SweepMismatchError(BrnesError):
    """The folder holds a sweep asked with other options: resuming it would mix two sweeps."""

    def __init__(self, message: str, differences: dict[str, tuple[Any, Any]]) -> None:
        super().__init__(message, field="out")
        self.differences = differences
        """Field -> (the folder's value, this call's value)."""


def manifest_differences(root: Path, manifest: dict[str, Any]) -> dict[str, tuple[Any, Any]]:
    """The fields of :data:`MANIFEST_KEYS` where ``root/sweep.json`` (if any) differs from ``manifest``."""
    path = root / "sweep.json"
    if not path.exists():
        return {}
    try:
        held = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}  # unreadable: the run folders themselves decide what is done
    out = {}
    for key in MANIFEST_KEYS:
        if key in held and key in manifest and _plain(held[key]) != _plain(manifest[key]):
            out[key] = (held[key], manifest[key])
    return out


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple | list) else value  # JSON keeps a tuple as a list


def estimate_s(todo: list[RunSpec], root: Path, workers: int) -> tuple[float, str]:
    """Expected wall time of ``todo`` on ``workers`` processes, and what the per-run cost comes from.

    The cost per unit of :attr:`RunSpec.cost` is the one measured on this sweep's finished runs
    when there are any (their TG), else :data:`REFERENCE_S_PER_COST`.
    """
    spent, units = 0.0, 0
    runs = root / "runs"
    if runs.exists():
        for path in runs.iterdir():
            try:
                record = read_run(path)
            except RunFolderError:
                continue
            if record.complete:
                g, episodes = record.config.grid, record.config.episodes
                spent += float(record.summary.get("tg_seconds", 0.0))
                units += g.cells * g.agents * episodes
    if units and spent > 0:
        rate, source = spent / units, "the pace of this sweep's finished runs"
    else:
        rate, source = REFERENCE_S_PER_COST, "a medium-scale 1000-episode run taking 2.5 s here"
    return estimate_seconds([RUN_OVERHEAD_S + s.cost * rate for s in todo], workers), source


def run_sweep(
    specs: list[RunSpec],
    root: Path,
    *,
    workers: int | None = None,
    command: list[str] | None = None,
    manifest: dict[str, Any] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every pending spec with ``workers`` processes (default: every core); return what ran.

    Refuses (:class:`SweepMismatchError`, nothing written) a ``manifest`` whose runs differ from
    the folder's ``sweep.json``. Each run is written into its own folder as it goes; the first
    Ctrl-C or SIGTERM terminates the workers and raises ``KeyboardInterrupt`` (what finished is
    kept, a run cut short is run again next time).
    """
    differences = manifest_differences(root, manifest or {})
    if differences:
        said = ", ".join(f"{k} {old!r} (asked: {new!r})" for k, (old, new) in differences.items())
        raise SweepMismatchError(f"{root} holds a sweep with {said}", differences)
    root.mkdir(parents=True, exist_ok=True)
    (root / "runs").mkdir(exist_ok=True)
    atomic_write_json(
        root / "sweep.json", {**(manifest or {}), "runs": [s.name for s in specs], "updated": time.time()}
    )
    todo = sorted(pending(specs, root), key=lambda s: -s.cost)
    done: list[dict[str, Any]] = []
    jobs = [(s.name, s.group, s.config.to_dict(), str(root / "runs" / s.name), command or []) for s in todo]
    # closing(): a stop raised in on_done terminates the workers at once, not when the generator is collected
    with closing(
        run_jobs(run_one, jobs, workers=workers or multiprocessing.cpu_count(), initializer=warm_up)
    ) as results:
        for result in results:
            done.append(result)
            if on_done is not None:
                on_done(result)
    return done
