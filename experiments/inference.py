"""The inference stage of the paper's sweep (Fig. 6b): real swarms, each with a `brnes spy` process.

For each privacy setting of BRNES (the paper's epsilons and the non-LDP baseline) it starts an
environment, the agents and a spy on loopback, as separate processes, and keeps the spy's run
folder. Resumable like the rest of the sweep: a setting whose spy summary is complete is skipped.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from brnes.experiments.launcher import LocalSwarm
from brnes.records.runfolder import STATUS_COMPLETE

SPY_EXIT_S = 60.0
"""How long the spy may take to write its record and end after the run."""
INFERENCE_EPSILONS: tuple[float | None, ...] = (0.1, 0.5, 1.0, None)  # None: the non-LDP baseline


def label_of(epsilon: float | None) -> str:
    """Folder name of a setting."""
    return "noldp" if epsilon is None else f"eps{epsilon:g}"


def spy_done(folder: Path) -> bool:
    """Whether a setting's spy finished."""
    try:
        return bool(json.loads((folder / "spy" / "summary.json").read_text()).get("status") == STATUS_COMPLETE)
    except (OSError, ValueError):
        return False


def run_inference(
    root: Path,
    *,
    episodes: int,
    epsilons: tuple[float | None, ...] = INFERENCE_EPSILONS,
    seed: int = 4,
    scale: str = "small",
    timeout: float = 1800.0,
) -> list[str]:
    """Run the settings not done yet under ``root/inference``; return the labels that ran."""
    ran = []
    for eps in epsilons:
        folder = root / "inference" / label_of(eps)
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
            "0.4",
            "--episodes",
            str(episodes),
            "--seed",
            str(seed),
        ]
        spy_swarm(folder, run_args, timeout=timeout)
        ran.append(label_of(eps))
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
