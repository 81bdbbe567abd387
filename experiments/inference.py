"""The inference stage of the paper's sweep (Fig. 6b): real swarms, each with a `brnes spy` process.

For each privacy setting of BRNES (the privacy sweep's epsilons and the non-LDP baseline) and
each seed it starts an environment, the agents and a spy on the first honest agent, on loopback,
as separate processes, and keeps the spy's run folder (``inference/<setting>-s<seed>``). Resumable
like the rest of the sweep: a setting and seed whose spy summary is complete is skipped. The
folders' names and what a spy rebuilt are read by :mod:`brnes.records.inference`.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

from brnes.experiments.launcher import LocalSwarm
from brnes.records.inference import (
    ATTACKERS,
    INFERENCE_EPSILONS,
    INFERENCE_SEEDS,
    honest_target,
    label_of,
    spy_done,
)

SPY_EXIT_S = 60.0
"""How long the spy may take to write its record and end after the run."""


def run_inference(
    root: Path,
    *,
    episodes: int,
    epsilons: tuple[float | None, ...] = INFERENCE_EPSILONS,
    seeds: tuple[int, ...] = INFERENCE_SEEDS,
    scale: str = "small",
    timeout: float = 1800.0,
    on_done: Callable[[str], None] | None = None,
) -> list[str]:
    """Run the settings and seeds not done yet under ``root/inference``; return the labels that ran.

    ``on_done(label)`` is called as each swarm finishes (a progress display).
    """
    ran = []
    for seed in seeds:
        for eps in epsilons:
            folder = root / "inference" / label_of(eps, seed)
            if spy_done(folder):
                continue
            privacy = ["--ldp", "none"] if eps is None else ["--epsilon", repr(eps)]
            run_args = [
                "--scale",
                scale,
                "--framework",
                "brnes",
                *privacy,
                "--attackers",
                str(ATTACKERS),
                "--episodes",
                str(episodes),
                "--seed",
                str(seed),
            ]
            spy_swarm(folder, run_args, target=honest_target(scale, seed), timeout=timeout)
            ran.append(label_of(eps, seed))
            if on_done is not None:
                on_done(ran[-1])
    return ran


def spy_swarm(folder: Path, run_args: list[str], *, target: int = 0, timeout: float = 1800.0) -> Path:
    """One swarm on loopback (environment, agents, and a spy on agent ``target``) in ``folder``, from nothing.

    ``run_args`` are the run options of ``brnes env``. The spy is in the swarm before the agents
    start, so it sees every episode. Returns the spy's folder (``spy.csv``, ``summary.json``);
    a process that does not come up, or a run that does not end in ``timeout`` seconds, raises
    :class:`~brnes.experiments.launcher.LaunchError`.
    """
    if folder.exists():
        shutil.rmtree(folder)  # killed midway: from nothing again
    with LocalSwarm(folder / "run", run_args, step_timeout=10.0, logs=folder / "logs") as swarm:
        swarm.guest("spy", "--target", str(target), "--out", str(folder / "spy"), label="spy")
        swarm.start_agents()
        swarm.wait(timeout)
        swarm.wait_exit("spy", SPY_EXIT_S)  # it ends by itself once the environment says stop, its record written
    return folder / "spy"
