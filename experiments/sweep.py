"""Sweeps of run folders (any grid of run options, :mod:`brnes.experiments.spec`), resumable at any point.

A sweep folder holds ``sweep.json`` (the spec it runs, and its runs' names) and ``runs/<name>/``,
one ordinary run folder per cell and seed, as ``brnes sim --out`` writes it. A run counts as
done only when its ``summary.json`` says complete; anything else found on resume (a run killed
midway) is deleted and run again, so a sweep stopped at any point and started again runs
exactly what is missing. A folder holding another spec's sweep is refused before anything is
written (:class:`SweepMismatchError`).

The runs go to an executor (:mod:`brnes.experiments.executors`: local processes by default, or
a Ray cluster), which hands back each run's whole record; this module writes its folder.
"""

from __future__ import annotations

import json
import multiprocessing
import shutil
import time
from collections.abc import Callable
from contextlib import closing
from dataclasses import replace
from pathlib import Path
from typing import Any

from brnes.daemons.lifecycle import signals_deferred
from brnes.errors import BrnesError
from brnes.experiments.executors import Executor, LocalExecutor, Outcome
from brnes.experiments.jobs import estimate_seconds
from brnes.experiments.spec import RunSpec, SweepSpec, load_preset, spec_differences
from brnes.records.runfolder import RunFolderError, atomic_write_json, read_run, write_simulation

PRIVACY_EPSILONS = (0.01, 0.1, 0.5, 1.0)
"""The paper preset's privacy grid (epsilon 1.0 is Table III's medium 30 % BRNES run), plus no LDP."""

MANIFEST = "sweep.json"


def paper_spec(
    *, episodes: int = 1000, seeds: int = 5, scales: tuple[str, ...] = ("small", "medium", "large")
) -> SweepSpec:
    """The paper preset (``presets/paper.toml``) at ``episodes`` and ``seeds``, Table III at ``scales`` only."""
    spec = load_preset("paper").with_options(episodes=episodes, seeds=seeds)
    return replace(spec, grids=tuple(g for g in spec.grids if g.group != "table3" or g.label in scales))


def paper_specs(
    *, episodes: int = 1000, seeds: int = 5, scales: tuple[str, ...] = ("small", "medium", "large")
) -> list[RunSpec]:
    """The runs of :func:`paper_spec`."""
    return paper_spec(episodes=episodes, seeds=seeds, scales=scales).cells()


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


REFERENCE_S_PER_COST = 2.5e-6
"""Seconds per unit of :attr:`RunSpec.cost` when no run of the sweep has finished yet: measured here (2 cores),
a medium-scale run of 1000 episodes (cost 10^6) takes about 2.5 s."""


RUN_OVERHEAD_S = 0.3
"""Seconds a run costs beyond its learning here (its folder, its tables, the report to the parent; early episodes)."""


class SweepMismatchError(BrnesError):
    """The folder holds a sweep of another spec: resuming it would mix two sweeps."""

    def __init__(self, message: str, differences: dict[str, tuple[Any, Any]]) -> None:
        super().__init__(message, field="out")
        self.differences = differences
        """Spec key (``episodes``, ``seeds``, ``axes.epsilon`` ...) -> (the folder's value, this call's value)."""


def held_spec(root: Path) -> dict[str, Any] | None:
    """The spec data ``root/sweep.json`` holds: ``{}`` for a sweep of an older brnes (no spec), ``None`` for none."""
    path = root / MANIFEST
    if not path.exists():
        return None
    try:
        held = json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # unreadable: the run folders themselves decide what is done
    spec = held.get("spec") if isinstance(held, dict) else None
    return spec if isinstance(spec, dict) else {}


def manifest_differences(root: Path, spec: SweepSpec) -> dict[str, tuple[Any, Any]]:
    """Where the sweep in ``root`` (if any) differs from ``spec`` in what it runs (:func:`spec_differences`)."""
    held = held_spec(root)
    if held is None:
        return {}
    if not held:
        return {"spec": ("of an older brnes", spec.name)}
    return spec_differences(held, spec.to_dict())


def prepare(spec: SweepSpec, root: Path) -> tuple[list[RunSpec], list[RunSpec]]:
    """Check ``root`` against ``spec`` and record the spec there; (every run, the runs still to do, longest first).

    Raises :class:`SweepMismatchError`, with nothing written, when ``root`` holds another spec's sweep.
    """
    differences = manifest_differences(root, spec)
    if differences:
        said = ", ".join(f"{k} {_said(old)} (asked: {_said(new)})" for k, (old, new) in differences.items())
        raise SweepMismatchError(f"{root} holds a sweep with {said}", differences)
    cells = spec.cells()
    (root / "runs").mkdir(parents=True, exist_ok=True)
    atomic_write_json(
        root / MANIFEST, {"spec": spec.to_dict(), "runs": [c.name for c in cells], "updated": time.time()}
    )
    return cells, sorted(pending(cells, root), key=lambda c: -c.cost)


def _said(value: Any) -> str:
    return "none" if value is None else str(value)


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
    specs: list[RunSpec] | SweepSpec,
    root: Path,
    *,
    executor: Executor | None = None,
    workers: int | None = None,
    command: list[str] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Run every pending run of ``specs`` on ``executor`` (default: ``workers`` local processes); what ran.

    ``specs``: a spec (checked against ``root``'s and recorded, :func:`prepare`) or a plain list
    of runs. Each run's folder is written as its record comes back, and ``on_done`` gets its
    figures (``name``, ``tg_seconds``, ``env_steps``, ``agent_steps``, ``ran_on``), or ``name``
    and ``error`` for a run that failed (no folder: the next resume runs it again). The first
    Ctrl-C or SIGTERM stops the executor's work and raises ``KeyboardInterrupt``; what finished
    is kept.
    """
    if isinstance(specs, SweepSpec):
        _, todo = prepare(specs, root)
    else:
        (root / "runs").mkdir(parents=True, exist_ok=True)
        todo = sorted(pending(specs, root), key=lambda c: -c.cost)
    done: list[dict[str, Any]] = []
    if not todo:
        return done
    runner = executor or LocalExecutor(workers or multiprocessing.cpu_count())
    by_name = {c.name: c for c in todo}
    # closing(): a stop raised in on_done ends the executor's work at once, not when the generator is collected
    with closing(runner.run([(c.name, c.config.to_dict()) for c in todo])) as outcomes:
        for outcome in outcomes:
            result = write_outcome(root, by_name[outcome.name], outcome, command or [])
            done.append(result)
            if on_done is not None:
                on_done(result)
    return done


def write_outcome(root: Path, spec: RunSpec, outcome: Outcome, command: list[str]) -> dict[str, Any]:
    """Write a finished run's folder (nothing for a failed one); its figures for the caller."""
    record = outcome.record
    if record is None:
        return {"name": spec.name, "error": outcome.error}
    extra: dict[str, Any] = {"mode": "sweep", "sweep_run": spec.name, "group": spec.group, "axes": dict(spec.axes)}
    if spec.label:
        extra["grid"] = spec.label
    with signals_deferred():  # a Ctrl-C now would leave a folder half written: it lands once the folder is whole
        write_simulation(root / "runs" / spec.name, record, command, extra)
    t = record.totals
    return {
        "name": spec.name,
        "tg_seconds": t.wall_s,
        "env_steps": t.env_steps,
        "agent_steps": t.agent_steps,
        "ran_on": record.summary.get("ran_on", ""),
    }
