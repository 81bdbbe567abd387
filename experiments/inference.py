"""The inference stage of the paper's sweep (Fig. 6b): real swarms, each with a `brnes spy` process.

For each privacy setting of BRNES (the paper's epsilons and the non-LDP baseline) it starts an
environment, the agents and a spy on loopback, as separate processes, and keeps the spy's run
folder. Resumable like the rest of the sweep: a setting whose spy summary is complete is skipped.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from brnes.daemons.zconf import free_tcp_port

BRNES = [sys.executable, "-m", "brnes.cli.app"]
INFERENCE_EPSILONS: tuple[float | None, ...] = (0.1, 0.5, 1.0, None)  # None: the non-LDP baseline


def label_of(epsilon: float | None) -> str:
    """Folder name of a setting."""
    return "noldp" if epsilon is None else f"eps{epsilon:g}"


def spy_done(folder: Path) -> bool:
    """Whether a setting's spy finished."""
    try:
        return json.loads((folder / "spy" / "summary.json").read_text()).get("status") == "complete"
    except (OSError, ValueError):
        return False


def run_inference(root: Path, *, episodes: int, epsilons: tuple[float | None, ...] = INFERENCE_EPSILONS, seed: int = 4,
                  scale: str = "small", timeout: float = 1800.0) -> list[str]:  # fmt: skip
    """Run the settings not done yet under ``root/inference``; return the labels that ran."""
    ran = []
    for eps in epsilons:
        folder = root / "inference" / label_of(eps)
        if spy_done(folder):
            continue
        privacy = ["--ldp", "none"] if eps is None else ["--epsilon", repr(eps)]
        run_args = ["--scale", scale, "--framework", "brnes", *privacy, "--attackers", "0.4", "--episodes", str(episodes), "--seed", str(seed)]
        spy_swarm(folder, run_args, timeout=timeout)
        ran.append(label_of(eps))
    return ran


def spy_swarm(folder: Path, run_args: list[str], *, target: int = 0, timeout: float = 1800.0) -> Path:
    """One swarm on loopback (environment, agents, and a spy on agent ``target``) in ``folder``, from nothing.

    ``run_args`` are the run options of ``brnes env``. Returns the spy's folder (``spy.csv``, ``summary.json``).
    """
    if folder.exists():
        shutil.rmtree(folder)  # killed midway: from nothing again
    (folder / "logs").mkdir(parents=True)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    common = ["--swarm", "spy" + uuid.uuid4().hex[:8]]
    procs: list[subprocess.Popen[bytes]] = []
    try:
        env_args = ["env", *run_args, "--out", str(folder / "run"), *common, "--listen", endpoint, "--step-timeout", "10"]
        env = _spawn(folder, procs, "env", env_args)
        spy = _spawn(folder, procs, "spy", ["spy", "--target", str(target), "--out", str(folder / "spy"), *common, "--connect", endpoint])
        _wait_for_text(folder / "logs" / "env.log", "joined: spy", env, 120)
        agents = int(json.loads((folder / "run" / "config.json").read_text())["config"]["grid"]["agents"])
        for k in range(agents):
            _spawn(folder, procs, f"agent-{k}", ["agent", "--id", str(k), *common, "--connect", endpoint])
        env.wait(timeout=timeout)
        spy.wait(timeout=60)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
    return folder / "spy"


def _spawn(folder: Path, procs: list[subprocess.Popen[bytes]], label: str, args: list[str]) -> subprocess.Popen[bytes]:
    """Start ``brnes <args>`` logging to ``folder/logs/<label>.log``; remember it in ``procs``."""
    with (folder / "logs" / f"{label}.log").open("wb") as log:
        proc = subprocess.Popen([*BRNES, *args], stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    procs.append(proc)
    return proc


def _wait_for_text(path: Path, text: str, proc: subprocess.Popen[bytes], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not (path.exists() and text in path.read_text(errors="replace")):
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the inference swarm did not start (see {path})")
        time.sleep(0.1)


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
