"""The inference stage of the paper's sweep (Fig. 6b): real swarms, each with a `brnes spy` process.

For each privacy setting of BRNES (the privacy sweep's epsilons and the non-LDP baseline) and
each seed it starts an environment, the agents and a spy on the first honest agent, on loopback,
as separate processes, and keeps the spy's run folder (``inference/<setting>-s<seed>``). Resumable
like the rest of the sweep: a setting and seed whose spy summary is complete is skipped.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from brnes.byzantine import choose_byzantine
from brnes.config import AttackConfig, RunConfig, scale_grid
from brnes.experiments.launcher import LocalSwarm
from brnes.records.runfolder import STATUS_COMPLETE

SPY_EXIT_S = 60.0
"""How long the spy may take to write its record and end after the run."""
INFERENCE_EPSILONS: tuple[float | None, ...] = (0.01, 0.1, 0.5, 1.0, None)  # the privacy sweep's; None: no LDP
INFERENCE_SEEDS: tuple[int, ...] = (1, 2)
"""Seeds per setting by default: more than one, so that Fig. 6b has a band and the report an interval."""
ATTACKERS = 0.4


def label_of(epsilon: float | None, seed: int | None = None) -> str:
    """Folder name of a setting (and seed)."""
    name = "noldp" if epsilon is None else f"eps{epsilon:g}"
    return name if seed is None else f"{name}-s{seed}"


def spy_done(folder: Path) -> bool:
    """Whether a setting's spy finished."""
    try:
        return bool(json.loads((folder / "spy" / "summary.json").read_text()).get("status") == STATUS_COMPLETE)
    except (OSError, ValueError):
        return False


def honest_target(scale: str, seed: int) -> int:
    """The first honest agent of the swarm of ``seed``: a spy on a Byzantine agent would read its false answers."""
    cfg = RunConfig(grid=scale_grid(scale), attack=AttackConfig(fraction=ATTACKERS), seed=seed)
    return int(np.flatnonzero(~choose_byzantine(cfg))[0])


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


def reconstruction(spy_folder: Path, run_folder: Path, target: int = 0) -> dict[str, float]:
    """How well a spy rebuilt its target's table, scored against the target's final Q-table.

    ``recovered``: share of all states where the spy's argmax is the target's greedy action
    (a state the spy knows nothing of counts as not recovered); ``error``: mean absolute
    error of the rebuilt values over the states it knows.
    """
    est = np.load(spy_folder / "rebuilt.npz")["q"]
    true = np.load(run_folder / "qtables.npz")["q"][target]
    known = ~np.isnan(est).any(axis=1)
    hits = np.argmax(np.where(known[:, None], est, 0.0), axis=1) == np.argmax(true, axis=1)
    return {
        "states": float(true.shape[0]),
        "known": float(known.sum()),
        "recovered": float((hits & known).sum() / true.shape[0]),
        "error": float(np.abs(est[known] - true[known]).mean()) if known.any() else float("nan"),
    }
