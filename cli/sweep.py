"""``brnes sweep`` (and ``brnes bench paper``, its paper preset): any grid of runs, local or on a Ray cluster.

The spec comes from a TOML file, a preset shipped with brnes, or the command line (``--grid``);
run options typed on the command line are its base. Every mistake in it is one line naming the
flag, or the file and key, before anything runs or is written.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from brnes.cli import display
from brnes.cli.progress import JobProgress
from brnes.cli.sim import warm_up_kernels
from brnes.daemons.lifecycle import stop_signals
from brnes.errors import OptionError, SettingsError
from brnes.experiments.executors import Executor, LocalExecutor
from brnes.experiments.jobs import duration
from brnes.experiments.spec import SpecError, SweepSpec, grid_axes, load_preset, read_spec, spec_from_dict
from brnes.experiments.sweep import SweepMismatchError, estimate_s, prepare, run_sweep
from brnes.records.runfolder import RunFolderError, check_writable

SPEC_FLAGS = {"seeds": "--seeds", "episodes": "--episodes", "preset": "--preset", "grid": "--grid"}


def flag_of_key(key: str, source: str, typed: set[str]) -> str:
    """Where a spec key came from, as typed: ``--seeds``, ``--epsilon``, ``--grid epsilon``, ``spec.toml: axes.x``.

    ``typed``: the keys the command line gave (base options by name, axes as ``axes.NAME``).
    """
    if key in SPEC_FLAGS and (key in typed or not source):
        return SPEC_FLAGS[key]
    name = key.removeprefix("base.")
    if name in typed and not key.startswith("axes."):
        return "--" + name.replace("_", "-")
    if key.startswith("axes.") and (key in typed or not source):
        return f"--grid {key.removeprefix('axes.')}"
    return f"{source}: {key}" if source else key


def build_spec(
    spec_file: Path | None,
    preset: str | None,
    grid: list[str],
    seeds: int | None,
    episodes: int | None,
    base: dict[str, Any],
) -> tuple[SweepSpec, str]:
    """The sweep asked for, and where its spec came from: a file's path, ``preset NAME``, or "" (the command line)."""
    if spec_file is not None and preset is not None:
        raise OptionError("--preset: give a SPEC file or a preset, not both")
    source = str(spec_file) if spec_file is not None else f"preset {preset}" if preset else ""
    typed = {*base, *(["seeds"] if seeds is not None else []), *(["episodes"] if episodes is not None else [])}
    try:
        typed |= {f"axes.{k.replace('-', '_')}" for k in grid_axes(grid)}
        if spec_file is not None:
            spec = read_spec(spec_file)
        elif preset is not None:
            spec = load_preset(preset)
        else:
            if not grid:
                raise OptionError("--grid: give a SPEC file, a --preset, or at least one --grid NAME=V1,V2,...")
            spec = spec_from_dict({}, "sweep")
        return spec.with_options(episodes=episodes, seeds=seeds, base=base, axes=dict(grid_axes(grid))), source
    except SpecError as e:
        if e.field in ("spec", "preset"):
            raise OptionError(f"{'SPEC' if e.field == 'spec' else '--preset'}: {e.message}") from None
        raise OptionError(f"{flag_of_key(e.field or '', source, typed)}: {e.message}") from None


def executor_of(ray: str | None, workers: int | None, retries: int) -> Executor:
    """Local processes, or the Ray cluster at ``ray``; its errors as the flag's."""
    if workers is not None and workers < 1:
        raise OptionError(f"--workers: must be >= 1, got {workers}")
    if ray is None:
        return LocalExecutor(workers)
    if workers is not None:
        raise OptionError("--workers: with --ray the cluster's CPUs run the cells; give one or the other")
    from brnes.experiments.ray_executor import RayExecutor

    try:
        return RayExecutor(ray, retries=retries)
    except SettingsError as e:
        raise OptionError(f"--{e.field}: {e.message}") from None


def sweep(
    spec_file: Path | None,
    preset: str | None,
    grid: list[str],
    seeds: int | None,
    base: dict[str, Any],
    out: Path | None,
    workers: int | None,
    ray: str | None,
    retries: int,
) -> int:
    """``brnes sweep``: the spec asked for (``base``: the run options typed, episodes too), run; the exit code."""
    options = dict(base)
    episodes = options.pop("episodes", None)
    spec, source = build_spec(spec_file, preset, grid, seeds, episodes, options)
    typed = {*options, *(["seeds"] if seeds is not None else []), *(["episodes"] if episodes is not None else [])}
    return run_sweep_command(spec, source, out, executor_of(ray, workers, retries), typed)


def run_sweep_command(
    spec: SweepSpec, source: str, out: Path | None, executor: Executor | None, typed: set[str] | None = None
) -> int:
    """Run (or resume) ``spec`` into ``out`` on ``executor``, then its reports; the exit code.

    Says the count and the expected duration first; the first Ctrl-C or SIGTERM stops it within
    seconds, every worker or task included (exit 130; what finished is kept). A run that failed
    is reported and left for the next resume (exit 1).
    """
    out = out or Path("runs") / spec.name
    try:
        check_writable(out, "out")  # a file, or a folder that cannot be written: said now, not after the sweep
    except RunFolderError as e:
        raise OptionError(f"--out: {e.message}") from e
    try:
        cells, todo = prepare(spec, out)
    except SweepMismatchError as e:
        where = typed or set()
        # The axes' order is bookkeeping: it differs only when the axes do, and those are said.
        differences = {k: v for k, v in e.differences.items() if k != "axis_order"} or e.differences
        held = ", ".join(f"{flag_of_key(k, source, where)} {_shown(old)}" for k, (old, _) in differences.items())
        asked = ", ".join(f"{flag_of_key(k, source, where)} {_shown(new)}" for k, (_, new) in differences.items())
        raise OptionError(
            f"--out: {out} holds a sweep run with {held}, not {asked}; "
            "repeat its options to resume it, or choose another --out"
        ) from None
    runner = executor or LocalExecutor()
    expected, basis = estimate_s(todo, out, runner.slots)
    inference = _inference_plan(spec, out)
    then = (
        f", then {len(inference[2])} inference swarms, about {duration(len(inference[2]) * swarm_s(inference[0]))}"
        if inference
        else ""
    )
    display.console.print(
        f"{_title(spec)}: {len(cells)} runs ({_shape(spec)}), {len(cells) - len(todo)} already done, into {out}; "
        f"expected about {duration(expected)} on {runner.where} (from {basis}){then}",
        highlight=False,
        soft_wrap=True,
    )
    t0 = time.perf_counter()
    ran: list[dict[str, Any]] = []
    failed: list[dict[str, Any]] = []
    with stop_signals():
        try:
            if isinstance(runner, LocalExecutor):
                warm_up_kernels()  # once here, so the workers load them from numba's cache
            with JobProgress(_title(spec), len(todo), console=display.console, states=True) as progress:
                progress.set_running(min(runner.slots, len(todo)))

                def done(result: dict[str, Any]) -> None:
                    (failed if "error" in result else ran).append(result)
                    what = f"{result['name']}: {result['error']}" if "error" in result else result["name"]
                    progress.set_running(min(runner.slots, len(todo) - progress.done - 1))
                    progress.advance(what, failed="error" in result)
                    if "error" in result:
                        display.error(f"run {result['name']} failed: {result['error']}")

                run_sweep(cells, out, executor=runner, command=sys.argv, on_done=done)
            if inference:
                _run_inference(out, *inference)
        except KeyboardInterrupt:
            finished = len(cells) - len(todo) + len(ran)
            display.console.print(
                f"interrupted: {finished} of {len(cells)} runs are done and kept in {out}; "
                "the same command goes on with the rest",
                highlight=False,
                soft_wrap=True,
            )
            return 130
    wall = time.perf_counter() - t0
    steps = sum(int(r["agent_steps"]) for r in ran)
    reports = write_reports(out, out, spec.report)
    display.console.print(
        f"ran {len(ran)} runs in {wall:.1f} s ({steps:,} agent-steps); report: {', '.join(map(str, reports))}",
        highlight=False,
        soft_wrap=True,
    )
    if failed:
        display.error(
            f"{len(failed)} runs failed ({', '.join(r['name'] for r in failed)}); the same command runs them again"
        )
        return 1
    return 0


def _title(spec: SweepSpec) -> str:
    return "sweep" if spec.name == "sweep" else f"sweep {spec.name}"


def _shape(spec: SweepSpec) -> str:
    seeds = f"{len(spec.seeds)} seed{'s' * (len(spec.seeds) != 1)}"
    if len(spec.grids) > 1:
        return f"{len(spec.grids)} grids x {seeds}"
    axes = [f"{len(v)} {k.replace('_', '-')}" for k, v in spec.grids[0].axes.items()]
    return " x ".join([*axes, seeds])


def _shown(value: object) -> str:
    if value is None:
        return "(none)"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(map(str, value)) + "]"
    return str(value)


def swarm_s(episodes: int) -> float:
    """Rough wall time of one small-scale inference swarm: recorded here, 55 s for 30 episodes (start-up included)."""
    return 20.0 + 1.2 * episodes


def _inference_plan(spec: SweepSpec, out: Path) -> tuple[int, tuple[int, ...], list[tuple[float | None, int]]] | None:
    """For the paper's report: (episodes of each spy swarm, seeds, the (epsilon, seed) swarms still to run)."""
    if spec.report != "paper":
        return None
    from brnes.records.inference import INFERENCE_EPSILONS, label_of, spy_done

    episodes = min(int(spec.base.get("episodes", 1000)), spec.inference_episodes or 200)
    todo = [(e, k) for e in INFERENCE_EPSILONS for k in spec.seeds if not spy_done(out / "inference" / label_of(e, k))]
    return episodes, spec.seeds, todo


def _run_inference(out: Path, episodes: int, seeds: tuple[int, ...], todo: list[tuple[float | None, int]]) -> None:
    from brnes.experiments.inference import run_inference

    display.console.print(
        "inference stage (Fig. 6b): one swarm with a spy per privacy setting and seed", highlight=False
    )
    with JobProgress("inference", len(todo), unit="swarms", console=display.console) as progress:
        inferred = run_inference(out, episodes=episodes, seeds=seeds, on_done=progress.advance)
    display.console.print(
        f"inference swarms run: {len(inferred)} ({', '.join(inferred) or 'all done before'})", highlight=False
    )


def write_reports(root: Path, out: Path, kind: str) -> list[Path]:
    """The sweep's own report (``sweep.md``) and the one its spec asks for: the paper's, defences or sharing."""
    from brnes.records.sweepreport import write_sweep_report

    try:
        paths = [write_sweep_report(root, out)]
    except RunFolderError:
        return []  # nothing complete yet (every run failed, or a sweep of no runs)
    if kind == "paper":
        from brnes.records.report import write_report

        paths.append(write_report([root], out))
    elif kind == "defences":
        from brnes.records.defences import write_defences_report

        paths.append(write_defences_report(root, out))
    elif kind == "sharing":
        from brnes.records.sharing import write_sharing_report
        from brnes.records.sweepreport import is_sweep

        # benchmarks/sharing.py runs the large scale as a second sweep beside this one, ``<root>-large``.
        large = root.parent / f"{root.name}-large"
        paths.append(write_sharing_report(root, out, [large] if large != root and is_sweep(large) else []))
    return paths
