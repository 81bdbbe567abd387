"""The launcher (LocalSwarm): real processes on loopback, readiness from events, one stop policy, no orphans."""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from conftest import run_config
from swarmkit import episode_rows, processes_with, sim_rows, why_rows_differ

from brnes.daemons.zconf import free_tcp_port
from brnes.experiments.launcher import WARM_START_ENV, LocalSwarm, NotUpError
from brnes.experiments.zygote import ZYGOTE_COMMAND, Forked, alive
from brnes.records.events import ALIVE, ENV_UP, read_events
from brnes.records.runfolder import STATUS_INTERRUPTED, read_run

SMALL_40 = ["--scale", "small", "--framework", "brnes", "--attackers", "0.4"]


def test_a_local_swarm_runs_to_completion_and_equals_the_simulator(tmp_path):
    cfg = run_config("small", "brnes", 0.4, episodes=10, seed=4)
    with LocalSwarm(tmp_path / "run", [*SMALL_40, "--episodes", "10", "--seed", "4"], step_timeout=10) as sw:
        assert [e["event"] for e in read_events(sw.layout.events)] == [ENV_UP]  # up, and nobody joined yet
        sw.start_agents()
        # start_agents returned once the environment had seen every agent: its events say so.
        alive = {e["agent"] for e in read_events(sw.layout.events) if e["event"] == ALIVE}
        assert alive == set(range(5)) and sorted(sw.agents) == [0, 1, 2, 3, 4]
        assert sw.wait(timeout=600) == 0
        assert sw.episodes_done() == 10
    assert processes_with(sw.name) == []
    assert all(p.returncode == 0 for p in sw.procs.values()), {k: p.returncode for k, p in sw.procs.items()}
    assert episode_rows(sw.out) == sim_rows(cfg), why_rows_differ(sw.out, sim_rows(cfg))
    from brnes.simulator import Simulator

    sim = Simulator(cfg)
    sim.run()
    assert np.array_equal(read_run(sw.out).qtables()["q"], sim.state.q)
    assert sorted(p.name for p in sw.logs.iterdir()) == [
        "agent-0.log",
        "agent-1.log",
        "agent-2.log",
        "agent-3.log",
        "agent-4.log",
        "env.log",
        "zygote.log",
    ]
    assert sw.logs == sw.out / "logs"  # the run layout's, by default


def _parent_and_group(pid: int) -> tuple[int, int]:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, pgrp
    return int(fields[1]), int(fields[2])


def _cmdline(pid: int) -> str:
    with open(f"/proc/{pid}/cmdline", "rb") as f:
        return f.read().replace(b"\0", b" ").decode()


def _zenoh_threads(pid: int) -> list[str]:
    """The names of a process's Zenoh runtime threads (``app-0``, ``rx-1``, ...), from /proc."""
    from brnes.cli.zygote import ZENOH_THREADS

    names = []
    for task in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError), open(f"/proc/{pid}/task/{task}/comm") as f:
            names.append(f.read().strip())
    return sorted(n for n in names if re.fullmatch(ZENOH_THREADS, n))


@pytest.mark.slow
def test_a_warm_swarms_children_are_forks_of_its_zygote_each_in_a_group_of_its_own(tmp_path, monkeypatch):
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    with LocalSwarm(tmp_path / "run", [*SMALL_40, "--episodes", "100000", "--seed", "1"]) as sw:
        sw.start_agents()
        zygote = sw._zygote
        assert zygote is not None
        for label, proc in sw.procs.items():
            assert isinstance(proc, Forked), label
            assert _parent_and_group(proc.pid) == (zygote.proc.pid, proc.pid), label
        # The zygote is a fork of this process's warm mother, in a group of its own, named for the swarm.
        mother = _parent_and_group(zygote.proc.pid)[0]
        assert _parent_and_group(zygote.proc.pid)[1] == zygote.proc.pid
        assert _parent_and_group(mother)[0] == os.getpid()
        assert sw.name in _cmdline(zygote.proc.pid) and sw.name not in _cmdline(mother)
        sw.wait_episodes(1, timeout=300)
        # On loopback alone, every child's Zenoh runs on its application runtime (ONE_RUNTIME: app-0, and more
        # app-N threads as it grows), none of rx, tx, acc or net.
        assert sw.on_loopback
        for label, proc in sw.procs.items():
            threads = _zenoh_threads(proc.pid)
            assert "app-0" in threads and all(t.startswith("app-") for t in threads), (label, threads)
    assert processes_with(sw.name) == []  # the zygote too: it names the swarm, and so do its forks
    assert zygote.proc.returncode == 0  # it ended when the launcher closed its input
    assert _cmdline(mother).split() == [*ZYGOTE_COMMAND, "--mother"]  # kept for the next
    assert all(p.returncode == 130 for p in sw.procs.values()), {k: p.returncode for k, p in sw.procs.items()}


@pytest.mark.slow
def test_a_cold_swarm_starts_each_child_as_a_new_interpreter(tmp_path):
    cfg = run_config("small", "brnes", 0.4, episodes=3, seed=4)
    with LocalSwarm(tmp_path / "run", [*SMALL_40, "--episodes", "3", "--seed", "4"], warm=False) as sw:
        sw.start_agents()
        assert sw.wait(timeout=600) == 0
    assert all(isinstance(p, subprocess.Popen) for p in sw.procs.values())
    assert not (sw.logs / "zygote.log").exists()
    assert episode_rows(sw.out) == sim_rows(cfg), why_rows_differ(sw.out, sim_rows(cfg))


@pytest.mark.slow
def test_a_swarm_listening_beyond_loopback_keeps_zenohs_own_runtime_layout(tmp_path, monkeypatch):
    """Across a network, one runtime thread rejoins slowly after a cut link (docs/performance.md): not used there."""
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    port = free_tcp_port()
    listen = [f"tcp/0.0.0.0:{port}"]  # every interface: a remote agent could join (nothing is sent anywhere here)
    args = [*SMALL_40, "--episodes", "100000", "--seed", "1"]
    with LocalSwarm(tmp_path / "run", args, endpoint=f"tcp/127.0.0.1:{port}", env_listen=listen) as sw:
        sw.start_agents([0])
        assert not sw.on_loopback
        for label, proc in sw.procs.items():
            threads = _zenoh_threads(proc.pid)
            assert {"app-0", "acc-0", "net-0"} <= set(threads), (label, threads)


@pytest.mark.slow
def test_a_zygote_killed_mid_run_takes_its_children_with_it_cleanly(tmp_path):
    """Its children die with it (PDEATHSIG: SIGTERM, their clean stop), and the launcher neither hangs nor orphans."""
    with LocalSwarm(tmp_path / "run", [*SMALL_40, "--episodes", "100000", "--seed", "1"]) as sw:
        sw.start_agents()
        sw.wait_episodes(1, timeout=300)
        assert sw._zygote is not None
        sw._zygote.proc.kill()
        # Not sw.wait(): it reports "every agent process failed" if the agents happen to end before the environment.
        # An exit code nobody reaped for us: the signal they got.
        assert sw.env is not None and sw.env.wait(timeout=120) == -signal.SIGTERM
        assert all(p.wait(timeout=120) == -signal.SIGTERM for p in sw.agents.values())
    assert processes_with(sw.name) == []
    assert read_run(sw.out).summary["status"] == STATUS_INTERRUPTED  # the environment's clean stop wrote it


def test_the_zygote_sees_a_zenoh_session_as_a_reason_not_to_fork():
    """Zenoh's runtime threads would be copied mid-work by a fork: the zygote's check names them (and then refuses)."""
    import zenoh

    from brnes.cli.zygote import ZENOH_THREADS, _unsafe_threads

    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(config):
        threads = _unsafe_threads()
    assert any(re.fullmatch(ZENOH_THREADS, t) for t in threads), threads


def test_an_agent_that_fails_at_start_is_reported_with_its_log_not_a_hang(tmp_path):
    with LocalSwarm(tmp_path / "run", [*SMALL_40, "--episodes", "5", "--seed", "1"], logs=tmp_path / "logs") as sw:
        with pytest.raises(NotUpError) as caught:
            sw.agent(7)  # outside 0..4: it exits at once
        message = str(caught.value)
        assert (
            "agent 7" in message
            and "exited with code 1" in message
            and str(tmp_path / "logs" / "agent-7.log") in message
        )
        assert "outside 0..4" in message  # the last lines of its log
    assert processes_with(sw.name) == []


def test_an_environment_that_fails_at_start_leaves_nothing_behind(tmp_path):
    sw = LocalSwarm(tmp_path / "run", [*SMALL_40, "--episodes", "5"], env_args=["--min-agents", "9"])
    with pytest.raises(NotUpError) as caught:
        sw.__enter__()
    message = str(caught.value)
    assert "the environment" in message and str(sw.log("env")) in message and "--min-agents" in message
    assert sw.env is not None and sw.env.returncode == 1
    assert processes_with(sw.name) == []


@pytest.mark.parametrize("leave", ["end of block", "exception"])
def test_leaving_the_block_while_running_stops_every_child_and_marks_the_run_interrupted(tmp_path, leave):
    class Boom(Exception):
        pass

    with pytest.raises(Boom) if leave == "exception" else contextlib.nullcontext():
        # A grace long enough for a loaded machine: here every child must end by itself, from the SIGINT.
        with LocalSwarm(tmp_path / "run", [*SMALL_40, "--episodes", "100000", "--seed", "1"], grace=120) as sw:
            sw.start_agents()
            sw.wait_episodes(2, timeout=300)
            if leave == "exception":
                raise Boom
    assert processes_with(sw.name) == []
    # Each handled the SIGINT (none was killed): the environment wrote the folder, the agents their checkpoints.
    assert sw.env is not None and sw.env.returncode == 130
    assert all(p.returncode == 130 for p in sw.agents.values()), {k: p.returncode for k, p in sw.agents.items()}
    run = read_run(sw.out)
    assert run.summary["status"] == STATUS_INTERRUPTED and run.summary["episodes"] >= 2


def test_a_child_that_does_not_answer_sigint_is_killed_after_the_grace_period(tmp_path):
    with LocalSwarm(tmp_path / "run", [*SMALL_40, "--episodes", "100000", "--seed", "1"], grace=3.0) as sw:
        sw.start_agents()
        sw.wait_episodes(1, timeout=300)
        sw.agents[2].send_signal(signal.SIGSTOP)  # frozen: the SIGINT waits, unhandled, until the grace is over
    assert processes_with(sw.name) == []
    assert sw.agents[2].returncode == -signal.SIGKILL
    # The environment handled its SIGINT (it wrote the folder), whether or not it was done exiting within the grace.
    assert read_run(sw.out).summary["status"] == STATUS_INTERRUPTED


def test_sigterm_to_the_parent_while_agents_start_leaves_no_child(tmp_path):
    # The parent keeps SIGTERM's default (it would just die): the launcher turns it into a clean stop.
    script = textwrap.dedent(f"""
        import sys
        from pathlib import Path
        from brnes.experiments.launcher import WARM_START_ENV, LocalSwarm, NotUpError
        try:
            run_args = {[*SMALL_40, "--episodes", "100000"]!r}
            with LocalSwarm(Path({str(tmp_path / "run")!r}), run_args, swarm="term" + sys.argv[1]) as sw:
                print("up", flush=True)
                sw.start_agents()
                print("agents up", flush=True)
                sw.wait()
        except KeyboardInterrupt:
            print("stopped", flush=True)
            sys.exit(130)
    """)
    name = "term" + tmp_path.name[-8:]
    parent = subprocess.Popen([sys.executable, "-c", script, tmp_path.name[-8:]], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None and parent.stdout.readline().strip() == "up"
        assert len(processes_with(name)) >= 1  # the environment (agents may be starting)
        parent.send_signal(signal.SIGTERM)
        out, _ = parent.communicate(timeout=120)
    finally:
        if parent.poll() is None:
            parent.kill()
    assert parent.returncode == 130 and out.strip().splitlines()[-1] == "stopped"
    assert processes_with(name) == []
    run = read_run(tmp_path / "run")
    assert run.summary["status"] == STATUS_INTERRUPTED


@pytest.mark.slow
def test_swarms_one_after_another_fork_their_zygotes_from_one_warm_mother_that_dies_with_its_launcher(tmp_path):
    """A launcher pays the imports and warm-up once: each swarm's zygote is a fork of its mother, named for its swarm.

    Another environment gets a mother of its own (the idle one is closed); the mother dies with the launcher,
    even a SIGKILLed one, and the swarm running then with it: no orphan.
    """
    script = textwrap.dedent(f"""
        import os, sys
        from pathlib import Path
        from brnes.experiments.launcher import LocalSwarm
        base = Path({str(tmp_path)!r})
        for i in range(2):
            with LocalSwarm(base / f"run{{i}}", {[*SMALL_40, "--episodes", "1", "--seed", "3"]!r}) as sw:
                sw.start_agents()
                assert sw.wait(timeout=600) == 0
                zygote = sw._zygote.proc.pid
                print("done", sw.name, zygote, open(f"/proc/{{zygote}}/stat").read().rsplit(")", 1)[1].split()[1],
                      flush=True)
        os.environ["BRNES_TEST_OTHER"] = "1"  # another environment: another mother, and the idle first one goes
        with LocalSwarm(base / "run2", {[*SMALL_40, "--episodes", "100000", "--seed", "3"]!r}) as sw:
            sw.start_agents()
            mother = open(f"/proc/{{sw._zygote.proc.pid}}/stat").read().rsplit(")", 1)[1].split()[1]
            print("running", sw.name, mother, flush=True)
            sw.wait()
    """)
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        first, second = (parent.stdout.readline().split() for _ in range(2))
        assert first[0] == second[0] == "done", (first, second)
        assert first[1] != second[1] and first[2] != second[2]  # a swarm, and a zygote, each
        mother = int(first[3])
        assert second[3] == first[3]  # forked from the same mother
        assert _parent_and_group(mother)[0] == parent.pid and alive(mother)
        running, name, other = parent.stdout.readline().split()
        assert running == "running" and len(processes_with(name)) >= 7  # its zygote, the environment, 5 agents
        assert int(other) != mother and not alive(mother)  # one warm mother at a time, where none is in use
        mother = int(other)
        for run in ("run0", "run1"):
            assert read_run(tmp_path / run).complete
            assert (tmp_path / run / "logs" / "zygote.log").exists()
        parent.kill()
        parent.communicate(timeout=60)
    finally:
        if parent.poll() is None:
            parent.kill()
    deadline = time.monotonic() + 60  # a bound on a hang, not the claim: the claim is that they go
    while (alive(mother) or processes_with(name)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not alive(mother) and processes_with(name) == []
    assert read_run(tmp_path / "run2").summary["status"] == STATUS_INTERRUPTED  # each child's clean stop


@pytest.mark.slow
def test_a_warm_swarms_children_import_nothing_after_the_fork(tmp_path, monkeypatch):
    """What a command imports as it runs is imported by the zygote (``PRELOAD``), not again by every child.

    ``PYTHONPROFILEIMPORTTIME`` makes every import a process does a line on its stderr, its log:
    a child's lines are the imports it did itself, after the fork (0.1-0.2 CPU s each, before).
    """
    monkeypatch.setenv("PYTHONPROFILEIMPORTTIME", "1")
    args = [*SMALL_40, "--episodes", "3", "--seed", "2"]
    with LocalSwarm(tmp_path / "run", args) as sw:
        sw.start_agents()
        sw.guest("rogue", "--strategy", "liar")
        sw.guest("spy", "--target", "0", "--out", str(tmp_path / "spy"))
        assert sw.wait(timeout=600) == 0
    imported = {}
    for log in sorted(sw.logs.glob("*.log")):
        lines = [line for line in log.read_text().splitlines() if line.startswith("import time:")]
        imported[log.stem] = [line.rsplit("|", 1)[-1].strip() for line in lines]
    assert len(imported["zygote"]) > 100  # the check sees imports: the zygote's (its mother's) are there
    children = {label: modules for label, modules in imported.items() if label != "zygote"}
    assert sorted(children) == ["agent-0", "agent-1", "agent-2", "agent-3", "agent-4", "env", "rogue-5", "spy-6"]
    assert {label: modules for label, modules in children.items() if modules} == {}


@pytest.mark.parametrize(
    "warm", [pytest.param("1", id="forked"), pytest.param("0", id="new-interpreters", marks=pytest.mark.slow)]
)
def test_a_swarm_started_beside_a_brnes_folder_runs_its_launchers_install(tmp_path, warm):
    """Children import their launcher's ``brnes``, never a ``brnes/`` folder of the working directory.

    Run from a checkout's copy (as the README test does), ``python -m`` put that folder first on a
    child's path: its core came from the copy, the rest from the install, and its kernels compiled
    into a cache of their own. A folder whose ``brnes`` fails to import shows which one a child took.
    """
    decoy = tmp_path / "brnes"
    decoy.mkdir()
    (decoy / "__init__.py").write_text('raise ImportError("the brnes/ of the working directory was imported")\n')
    script = textwrap.dedent(f"""
        from pathlib import Path
        from brnes.experiments.launcher import LocalSwarm
        with LocalSwarm(Path("run"), {[*SMALL_40, "--episodes", "1", "--seed", "3"]!r}) as sw:
            sw.start_agents()
            assert sw.wait(timeout=600) == 0
    """)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the working directory is the question
    env[WARM_START_ENV] = warm
    # -P for the launcher too, as the `brnes` console script has: its own imports must not take the decoy either.
    done = subprocess.run([sys.executable, "-P", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True)
    logs = "".join(p.read_text() for p in sorted((tmp_path / "run" / "logs").glob("*.log")))
    assert done.returncode == 0, done.stderr[-3000:] + logs[-3000:]
    assert "working directory was imported" not in logs
    assert read_run(tmp_path / "run").complete
