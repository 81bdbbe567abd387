"""Long jobs behave like short ones: kernels compile before the clock, stops are clean, what finished is kept.

Benchmarks and ``brnes bench paper`` run here as real processes, each in a process group of its
own (as a terminal starts a command): a test waits until a first result is on disk, sends the
signal a user would (Ctrl-C reaches the whole group; ``kill`` reaches the parent only), and
checks, through ``/proc``, that no process of the group is left.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import run_config, simulated
from swarmkit import BRNES, episode_rows, swarm_name

from brnes.daemons.zconf import free_tcp_port
from brnes.experiments.launcher import WARM_START_ENV
from brnes.experiments.spec import load_preset
from brnes.experiments.sweep import prepare
from brnes.records.report import collect

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
STOP_WAIT_S = 60.0
"""How long a stopped job may take to exit (a bound for the test, not the claim: it stops in about a second)."""


def live_processes() -> list[tuple[int, int, str]]:
    """``(pid, process group, command line)`` of every live process (from ``/proc``; zombies are not counted)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, pgrp, ...
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if fields[0] != "Z":
            out.append((int(d.name), int(fields[2]), cmd))
    return out


def group_members(pgid: int) -> list[int]:
    """Live processes of process group ``pgid``."""
    return [pid for pid, group, _ in live_processes() if group == pgid]


def wait_group_gone(pgid: int, timeout: float = 15.0) -> list[int]:
    """Wait until no process of ``pgid`` is alive; return those still alive at the timeout."""
    deadline = time.monotonic() + timeout
    while (left := group_members(pgid)) and time.monotonic() < deadline:
        time.sleep(0.1)
    return left


def start(args: list[str], cwd: Path, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    """``args`` in a process group of its own (its pgid is its pid), output collected."""
    return subprocess.Popen(
        args,
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        process_group=0,
        env=env,
    )


def wait_for(predicate, proc: subprocess.Popen[str], timeout: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not predicate():
        if proc.poll() is not None:
            out, err = proc.communicate()
            raise AssertionError(f"exited ({proc.returncode}) before {what}: {out}{err}")
        if time.monotonic() > deadline:
            os.killpg(proc.pid, signal.SIGKILL)
            raise AssertionError(f"no {what} after {timeout} s")
        time.sleep(0.1)


def stopped(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    """Wait (bounded) for ``proc`` to exit; its code and output; no process of its group may be left."""
    try:
        out, err = proc.communicate(timeout=STOP_WAIT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        raise AssertionError(f"still running {STOP_WAIT_S} s after the signal") from None
    left = wait_group_gone(proc.pid)
    if left:
        os.killpg(proc.pid, signal.SIGKILL)
    assert left == [], f"processes left behind: {left}"
    return proc.returncode, out, err


def defence_rows(path: Path) -> list[dict[str, str]]:
    """The rows of a csv file (a benchmark's samples), none if it is not there yet."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def complete_runs(out: Path) -> dict[str, bytes]:
    """The complete run folders of the sweep in ``out``: name -> its episodes.csv."""
    runs = out / "runs"
    if not runs.exists():
        return {}
    done = {}
    for p in sorted(runs.iterdir()):
        try:
            if json.loads((p / "summary.json").read_text())["status"] == "complete":
                done[p.name] = (p / "episodes.csv").read_bytes()
        except (OSError, ValueError, KeyError):
            continue
    return done


DEFENCES = [PYTHON, str(ROOT / "benchmarks" / "defences.py"), "--quick", "--episodes", "20", "--workers", "2"]
DEFENCE_RUNS = 5 * 5 * 3  # --quick: 5 rows x 5 columns x 3 seeds


def test_defences_stops_on_the_first_ctrl_c_keeps_its_runs_and_resumes(tmp_path):
    out = tmp_path / "defences"
    proc = start([*DEFENCES, "--out", str(out)], tmp_path)
    wait_for(lambda: len(complete_runs(out)) >= 1, proc, 120, "first result on disk")
    os.killpg(proc.pid, signal.SIGINT)  # a terminal's Ctrl-C: the whole foreground group
    code, stdout, stderr = stopped(proc)
    assert code == 130, stdout + stderr
    assert "Traceback" not in stdout + stderr
    assert "interrupted:" in stderr and "the same command goes on with the rest" in stderr
    kept = complete_runs(out)
    assert 1 <= len(kept) < DEFENCE_RUNS
    assert f"{DEFENCE_RUNS} runs (6 grids x 3 seeds), 0 already done" in stderr and "expected about" in stderr

    again = subprocess.run([*DEFENCES, "--out", str(out)], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    print(again.stderr.splitlines()[0])
    assert f"{DEFENCE_RUNS} runs (6 grids x 3 seeds), {len(kept)} already done" in again.stderr
    assert f"ran {DEFENCE_RUNS - len(kept)} runs" in again.stderr
    runs = complete_runs(out)
    assert len(runs) == DEFENCE_RUNS
    assert {name: runs[name] for name in kept} == kept  # what finished before the stop is kept as it was
    assert "| brnes piecewise median |" in again.stdout and "| independent |" in again.stdout


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
def test_defences_killed_leaves_no_worker_behind(tmp_path, how):
    out = tmp_path / "defences"
    proc = start([*DEFENCES, "--out", str(out)], tmp_path)
    wait_for(lambda: len(complete_runs(out)) >= 1, proc, 120, "first result on disk")
    workers = [p for p in group_members(proc.pid) if p != proc.pid]
    assert workers, "no worker process seen"
    proc.send_signal(getattr(signal, how))  # `kill` / `kill -9`: the parent only
    code, stdout, stderr = stopped(proc)  # the workers are gone too (for SIGKILL: they notice within a second)
    if how == "SIGTERM":
        assert code == 130 and "Traceback" not in stderr and "interrupted:" in stderr, stdout + stderr
    assert len(complete_runs(out)) >= 1


SWEEP = [*BRNES, "bench", "paper", "--quick", "--episodes", "20", "--seeds", "1", "--workers", "2"]


@pytest.mark.slow
def test_bench_paper_stops_on_ctrl_c_or_sigterm_and_resumes_what_is_missing(tmp_path):
    out = tmp_path / "sweep"
    proc = start([*SWEEP, "--out", str(out)], tmp_path)
    wait_for(lambda: (out / "runs").exists() and len(collect([out / "runs"])) >= 1, proc, 180, "first run on disk")
    os.killpg(proc.pid, signal.SIGINT)
    code, stdout, stderr = stopped(proc)
    assert code == 130 and "Traceback" not in stdout + stderr, stdout + stderr
    assert "interrupted:" in stderr and "expected about" in stderr
    kept = len(collect([out / "runs"]))
    assert kept >= 1
    manifest = (out / "sweep.json").read_text()

    # Run again: only what is missing; stopped by SIGTERM to the parent alone (`kill`), once it has said so.
    again = start([*SWEEP, "--out", str(out)], tmp_path)
    wait_for(lambda: len(collect([out / "runs"])) > kept, again, 180, "a new run on disk")
    again.terminate()
    code, stdout, stderr = stopped(again)
    assert code == 130 and "Traceback" not in stdout + stderr, stdout + stderr
    print(stderr.splitlines()[0])
    assert f"runs (4 grids x 1 seed), {kept} already done" in stderr
    assert json.loads((out / "sweep.json").read_text())["spec"] == json.loads(manifest)["spec"]  # the same sweep


def test_bench_paper_refuses_a_folder_holding_a_sweep_of_other_options(tmp_path):
    out = tmp_path / "paper-quick"
    prepare(load_preset("paper-quick"), out)  # a quick sweep's folder (100 episodes, 2 seeds) before any run
    before = (out / "sweep.json").read_bytes()
    r = subprocess.run(
        [*BRNES, "bench", "paper", "--quick", "--episodes", "50", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    print(lines)
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert "--episodes 100" in lines[0] and "not --episodes 50" in lines[0] and "--seeds" not in lines[0]
    assert (out / "sweep.json").read_bytes() == before  # nothing rewritten
    assert sorted(p.name for p in out.iterdir()) == ["runs", "sweep.json"]


@pytest.mark.slow
def test_a_cold_sim_reports_compiling_apart_from_tg(tmp_path):
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    args = [*BRNES, "sim", "--scale", "small", "--episodes", "20", "--seed", "3"]
    cold = subprocess.run([*args, "--out", "cold"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    warm = subprocess.run([*args, "--out", "warm"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert cold.returncode == 0 and warm.returncode == 0, cold.stderr + warm.stderr
    assert "compiling kernels (first run only)" in cold.stderr
    assert "compiling kernels" not in warm.stderr  # numba's cache had them: no word of compiling
    s_cold = json.loads((tmp_path / "cold" / "summary.json").read_text())
    s_warm = json.loads((tmp_path / "warm" / "summary.json").read_text())
    print({k: (s_cold[k], s_warm[k]) for k in ("tg_seconds", "compile_seconds", "kernels_compiled")})
    assert s_cold["kernels_compiled"] > 0 and s_cold["compile_seconds"] > 0
    assert s_warm["kernels_compiled"] == 0 and s_warm["compile_seconds"] == 0
    # Compiling is not in TG: the cold run's TG is less than its compile time (were it inside, TG would exceed it).
    assert s_cold["tg_seconds"] < s_cold["compile_seconds"]
    with (tmp_path / "cold" / "episodes.csv").open() as f:
        wall = {r["episode"]: float(r["wall_s"]) for r in csv.DictReader(f)}  # a row per agent, the episode's time
    assert sum(wall.values()) == pytest.approx(s_cold["tg_seconds"])


@pytest.mark.slow
@pytest.mark.parametrize("how", ["warm-start", "new-interpreters", "agents-alone"])
def test_a_swarm_on_a_cold_numba_cache_misses_no_deadline_and_equals_the_simulator(tmp_path, how):
    """Whoever compiles, the swarm runs as the simulator does, every deadline met.

    ``swarm up`` (the default, warm start): the zygote's mother compiles what the swarm runs before the
    environment starts. ``swarm up`` with new interpreters: ``swarm up`` itself, before any child. A
    launcher that does not warm up (``LocalSwarm`` with new interpreters, as a benchmark or a test runs
    it): the first agent compiles before its token, and the others, waiting for it, load its cache.
    """
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    # Every process of the swarm compiles from nothing.
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), WARM_START_ENV: "1" if how == "warm-start" else "0"}
    cfg = run_config("small", "brnes", 0.4, episodes=10, seed=4)
    run_args = ["--scale", "small", "--framework", "brnes", "--attackers", "0.4", "--episodes", "10", "--seed", "4"]
    if how == "agents-alone":
        script = (
            "from pathlib import Path\n"
            "from brnes.experiments.launcher import LocalSwarm\n"
            f"with LocalSwarm(Path('run'), {run_args!r}) as sw:\n"
            "    sw.start_agents()\n"
            "    assert sw.wait(timeout=900) == 0\n"
        )
        command = [sys.executable, "-P", "-c", script]
    else:
        command = [
            *BRNES,
            "swarm",
            "up",
            *run_args,
            *("--out", "run", "--swarm", swarm_name(), "--no-live"),
            *("--listen", f"tcp/127.0.0.1:{free_tcp_port()}"),
        ]  # the default --step-timeout, as a user runs it
    r = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    logs = sorted((tmp_path / "run" / "logs").glob("agent-*.log"))
    assert len(logs) == 5
    texts = [log.read_text() for log in logs]
    compiled = [t for t in texts if "compiling kernels (first run only)" in t]
    if how == "agents-alone":
        assert compiled, (
            texts
        )  # the cache was cold: an agent compiled (the others waited for it, then loaded its cache)
        for text in compiled:
            assert text.index("kernels compiled in") < text.index("joined swarm"), text  # compiled before its token
    else:
        # The user is told why it waits: by swarm up itself (new interpreters), or as the warm zygote's mother compiles.
        assert "compiling kernels (first run only" in r.stdout + r.stderr, r.stdout + r.stderr
        assert not compiled, texts  # nothing left to compile: the agents loaded what was compiled for them
        if how == "warm-start":
            zygote = (tmp_path / "run" / "logs" / "zygote.log").read_text()
            assert "compiling kernels (first run only)" in zygote and "kernels compiled in" in zygote, zygote
        else:
            assert "kernels compiled in" in r.stdout + r.stderr, r.stdout + r.stderr
    rows = episode_rows(tmp_path / "run")
    assert sum(int(r["deadline_misses"]) for r in rows) == 0
    assert rows == simulated(cfg).rows
    assert np.array_equal(np.load(tmp_path / "run" / "qtables.npz")["q"], simulated(cfg).q)


@pytest.mark.slow
def test_the_paper_benchmark_stops_keeps_its_time_and_resumes(tmp_path):
    out = tmp_path / "paper-bench"
    args = [PYTHON, str(ROOT / "benchmarks" / "paper.py"), "--quick", "--out", str(out)]
    proc = start(args, tmp_path)
    wait_for(lambda: (out / "runs").exists() and len(collect([out / "runs"])) >= 1, proc, 180, "first run on disk")
    os.killpg(proc.pid, signal.SIGINT)
    code, stdout, stderr = stopped(proc)
    assert code == 130 and "Traceback" not in stdout + stderr and "interrupted:" in stderr, stdout + stderr
    state = json.loads((out / "paper-bench.json").read_text())
    kept = len(collect([out / "runs"]))
    assert state["finished"] is False and state["spent_s"] > 0
    again = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    print(again.stdout.splitlines()[0])
    assert f"{28 - kept} of 28 runs to do" in again.stdout  # the quick grid: 28 runs
    assert json.loads((out / "paper-bench.json").read_text())["finished"] is True
    assert "wall time:" in again.stdout and (out / "report.md").exists()


def swarm_processes(name: str) -> list[int]:
    """Live processes whose command line names swarm ``name`` (a swarm's children have process groups of their own)."""
    return [pid for pid, _, cmd in live_processes() if f" {name} " in f"{cmd} "]


@pytest.mark.slow
def test_the_soak_benchmark_stops_on_sigterm_and_leaves_no_swarm_process(tmp_path):
    out = tmp_path / "soak"
    args = [PYTHON, str(ROOT / "benchmarks" / "soak.py"), "--quick", "--minutes", "10", "--out", str(out)]
    proc = start(args, tmp_path)
    wait_for(lambda: len(defence_rows(out / "samples.csv")) >= 1, proc, 240, "a first sample on disk")
    name = f"soak{proc.pid}"
    assert swarm_processes(name), "no swarm process seen"
    proc.terminate()
    code, stdout, stderr = stopped(proc)
    assert code == 130 and "Traceback" not in stdout + stderr and "interrupted:" in stderr, stdout + stderr
    deadline = time.monotonic() + 15
    while swarm_processes(name) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert swarm_processes(name) == []
    assert "largest memory growth" in stdout  # the summary of the samples taken
