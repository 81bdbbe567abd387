"""The swarm on loopback: real processes, real Zenoh sessions, real files."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import run_config, simulated
from swarmkit import BRNES, Swarm, episode_rows, processes_with, summary_of, swarm_name, wait_port

from brnes.daemons.zconf import free_tcp_port
from brnes.records import events as ev
from brnes.records.runfolder import STATUS_INTERRUPTED, read_run

SMALL_40 = ["--scale", "small", "--framework", "brnes", "--attackers", "0.4"]


@dataclass(frozen=True)
class SwarmUpRun:
    """One finished ``brnes swarm up`` run, shared by the tests that each check one property of it."""

    folder: Path
    name: str
    console: str
    stdout: str
    stderr: str
    args: list[str]
    endpoint: str


@pytest.fixture(scope="module")
def swarm_up_run(tmp_path_factory: pytest.TempPathFactory) -> SwarmUpRun:
    # brnes, 40 % attackers, 30 episodes; seed 4 makes advice flow (Byzantine answers included).
    tmp = tmp_path_factory.mktemp("swarm-up")
    name = swarm_name()
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    args = [
        "swarm",
        "up",
        *SMALL_40,
        "--episodes",
        "30",
        "--seed",
        "4",
        "--out",
        "run",
        "--swarm",
        name,
        "--listen",
        endpoint,
        "--no-live",
        "--step-timeout",
        "10",
    ]
    r = subprocess.run([*BRNES, *args], cwd=tmp, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    return SwarmUpRun(tmp / "run", name, r.stdout + r.stderr, r.stdout, r.stderr, args, endpoint)


SWARM_UP_CFG = run_config("small", "brnes", 0.4, episodes=30, seed=4)


@pytest.mark.slow
def test_swarm_up_leaves_a_complete_swarm_run(swarm_up_run):
    run = read_run(swarm_up_run.folder)
    assert run.complete and run.meta["mode"] == "swarm"


@pytest.mark.slow
def test_swarm_up_equals_the_simulator(swarm_up_run):
    run = read_run(swarm_up_run.folder)
    rows = episode_rows(swarm_up_run.folder)
    assert rows == simulated(SWARM_UP_CFG).rows
    assert sum(int(r["deadline_misses"]) for r in rows) == 0
    assert sum(int(r["advice_received"]) for r in rows) > 0
    assert np.array_equal(run.qtables()["q"], simulated(SWARM_UP_CFG).q)


@pytest.mark.slow
def test_every_agent_checkpointed_its_tables_at_the_last_episode_end(swarm_up_run):
    q = simulated(SWARM_UP_CFG).q
    for k in range(5):
        with np.load(swarm_up_run.folder / "agents" / f"agent-{k}.npz") as ck:
            assert np.array_equal(ck["q"], q[k]) and json.loads(str(ck["meta"]))["episode"] == 29


@pytest.mark.slow
def test_swarm_up_leaves_no_child_behind(swarm_up_run):
    assert processes_with(f"--swarm {swarm_up_run.name}") == []


@pytest.mark.slow
def test_the_event_log_records_every_agent_and_every_episode(swarm_up_run):
    events = ev.read_events(swarm_up_run.folder / "events.jsonl")
    assert [e["event"] for e in events].count(ev.ENV_UP) == 1
    assert {e["agent"] for e in events if e["event"] == ev.ALIVE} == set(range(5))
    episodes = [e for e in events if e["event"] == ev.EPISODE]
    assert [e["episode"] for e in episodes] == list(range(30)) and all(
        sorted(e["members"]) == list(range(5)) for e in episodes
    )
    # nobody missed a deadline, a report or an episode start, nobody left mid-episode
    assert not [e for e in events if e["event"] in (ev.LEFT, ev.MISSED, ev.NOT_READY, ev.NO_REPORT)]


@pytest.mark.slow
def test_swarm_up_tells_all_that_sim_tells_of_the_same_run_and_what_only_a_swarm_has(swarm_up_run, tmp_path, capsys):
    sim = subprocess.run(
        [*BRNES, "sim", *SMALL_40, "--episodes", "30", "--seed", "4", "--out", str(tmp_path / "sim")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert sim.returncode == 0, sim.stderr
    swarm, simulator = summary_of(swarm_up_run.stdout), summary_of(sim.stdout)
    shared = [k for k in simulator if k not in ("TG (s)", "run folder")]
    assert "honest SG, first 3" in shared and "advice received / adopted" in shared
    assert {k: swarm.get(k) for k in shared} == {k: simulator[k] for k in shared}  # the same run, the same figures
    assert swarm["deadline misses"] == "0" and swarm["guests joined"] == "none"
    # Without the live view, a line per tenth of the run: the very lines brnes sim prints of it.
    progress = [ln for ln in swarm_up_run.stderr.splitlines() if ln.startswith("brnes 5x5: episode")]
    assert progress == [ln for ln in sim.stderr.splitlines() if ln.startswith("brnes 5x5: episode")]
    assert len(progress) == 10 and progress[-1].startswith("brnes 5x5: episode 30/30  SG ")
    # brnes env (the swarm's environment, its stderr in its log) prints them as it goes, too.
    env_log = (swarm_up_run.folder / "logs" / "env.log").read_text()
    assert [ln.split(" env INFO ", 1)[1] for ln in env_log.splitlines() if " env INFO brnes 5x5: episode" in ln] == (
        progress
    )
    # Nothing was wrong with any message of a clean run; late ones (requests an advisor had moved past) are counted
    # apart, not as drops. (Protocol 3's late positions, the usual ones, are gone: protocol 4 sends none here.)
    summary = read_run(swarm_up_run.folder).summary
    rejected, late = summary["dropped_messages"]["by_agents"], summary["stale_messages"]["by_agents"]
    # On failure, which reason and which message: the counts by reason and the drops each daemon logged.
    logged = [
        f"{log.name}: {ln}"
        for log in sorted((swarm_up_run.folder / "logs").glob("*.log"))
        for ln in log.read_text().splitlines()
        if "dropped a" in ln and "dropped a stale" not in ln
    ]
    assert rejected == {str(k): 0 for k in range(5)}, (summary["dropped_messages"], logged)
    assert len(late) == 5
    assert swarm["messages rejected / late"] == f"0 / {sum(late.values()) + summary['stale_messages']['environment']:,}"
    with capsys.disabled():
        print(f"\nclean swarm run: rejected by agent {rejected}, late (stale) by agent {late}")


@pytest.mark.slow
def test_swarm_up_records_the_command_typed_and_shows_the_endpoint_given(swarm_up_run):
    meta = read_run(swarm_up_run.folder).meta
    assert meta["command"][1:] == swarm_up_run.args  # not the internal "env ..." command of its child
    assert f"swarm {swarm_up_run.name} listening on {swarm_up_run.endpoint};" in swarm_up_run.stderr
    assert f"brnes watch --swarm {swarm_up_run.name} --connect {swarm_up_run.endpoint}" in swarm_up_run.stderr


@pytest.mark.slow
def test_the_papers_tables_rebuild_from_the_swarms_run_folder_alone(swarm_up_run, tmp_path):
    from brnes.records.report import write_report

    assert (
        "| small | 40% | brnes | eps=1 | 1 | 30 |"
        in write_report([swarm_up_run.folder], tmp_path / "report").read_text()
    )


@pytest.mark.slow
def test_late_joiner_waits_for_the_next_episode_and_the_dead_are_dropped(tmp_path):
    sw = Swarm(tmp_path, [*SMALL_40, "--episodes", "40", "--seed", "2"], step_timeout=2, env_args=["--min-agents", "3"])
    try:
        for k in (0, 1, 2):
            sw.agent(k)
        sw.wait_episodes(2, timeout=60)
        sw.agent(3)
        sw.wait_episodes(8, timeout=90)
        sw.agents[1].send_signal(signal.SIGKILL)
        assert sw.wait(timeout=240) == 0, sw.log_tail()
    finally:
        sw.close()
    run = read_run(sw.out)
    assert run.complete
    by_agent: dict[int, list[int]] = {}
    for r in run.episodes:
        by_agent.setdefault(int(r["agent"]), []).append(int(r["episode"]))
    assert by_agent[0] == list(range(40)) and by_agent[2] == list(range(40))
    assert min(by_agent[3]) >= 2 and by_agent[3] == list(range(min(by_agent[3]), 40))  # joined at an episode start
    # Episodes 0..7 were on disk when it was killed, so it played them; killed before episode 8 started (a loaded
    # machine leaves that gap: seen), it has no row of episode 8. It never reaches the last episode.
    assert 7 <= max(by_agent[1]) < 39 and 4 not in by_agent
    events = [json.loads(line) for line in (sw.out / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "alive" and e["agent"] == 3 for e in events)
    gone = [e for e in events if e["event"] == "gone" and e["agent"] == 1]
    assert gone  # killed: seen gone (mid-episode it is also "left"; between episodes it is simply not a member)
    last_start = max(e["time"] for e in events if e["event"] == "episode" and 1 in e["members"])
    assert all(1 not in e["members"] for e in events if e["event"] == "episode" and e["time"] > gone[0]["time"])
    assert last_start <= gone[0]["time"]


@pytest.mark.slow
def test_a_missed_deadline_is_counted_and_the_agent_stays_put(tmp_path):
    sw = Swarm(tmp_path, [*SMALL_40, "--episodes", "100000", "--seed", "3"], step_timeout=0.3)
    try:
        for k in range(5):
            sw.agent(k)
        sw.wait_episodes(1, timeout=60)
        # Frozen, not dead: each pause (1 s) is shorter than its lease (3 s). A pause can fall while agent 2
        # sits at the goal or between episodes, where nothing waits for its action (about half the time, in
        # CI): pause again, up to 20 times, while the run (a few episodes a second) goes on.
        missed = []
        for _ in range(20):
            sw.agents[2].send_signal(signal.SIGSTOP)
            time.sleep(1.0)
            sw.agents[2].send_signal(signal.SIGCONT)
            events = ev.read_events(sw.out / "events.jsonl")
            missed = [e for e in events if e["event"] == ev.MISSED and e["agent"] == 2]
            if missed:
                break
            time.sleep(0.5)
        assert missed, sw.log_tail()
        # The run goes on with agent 2 in it: five more episodes, then the swarm is stopped (its folder whole).
        sw.wait_episodes(sw.episodes_done() + 5, timeout=240)
    finally:
        sw.close()
    run = read_run(sw.out)
    assert run.summary["status"] == STATUS_INTERRUPTED
    rows = run.episodes
    misses = {int(r["agent"]): 0 for r in rows}
    for r in rows:
        misses[int(r["agent"])] += int(r["deadline_misses"])
    assert misses[2] >= 1, misses
    done = sorted({int(r["episode"]) for r in rows})
    assert done == list(range(len(done)))  # no episode lost or doubled around the miss
    later = [int(r["episode"]) for r in rows if int(r["agent"]) == 2 and int(r["episode"]) > missed[0]["episode"]]
    assert len(later) >= 4, (missed[0], later)  # it stayed put: it played the episodes after its miss


def _agent(tmp: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """``brnes agent ARGS``, to its end (the timeout fails a hang); how long it took is printed, not asserted."""
    t0 = time.monotonic()
    r = subprocess.run([*BRNES, "agent", *args], cwd=tmp, capture_output=True, text=True, timeout=60)
    print(f"brnes agent {' '.join(args)}: exit {r.returncode} after {time.monotonic() - t0:.1f} s")
    return r


def test_agent_errors_before_any_swarm_are_one_clear_line(tmp_path):
    dead = f"tcp/127.0.0.1:{free_tcp_port()}"
    r = _agent(tmp_path, "--id", "0", "--connect", dead)  # nobody listens: it gives up by itself
    assert r.returncode == 1 and "cannot reach" in r.stderr and "Traceback" not in r.stderr
    r = _agent(tmp_path, "--id", "0", "--connect", "nonsense")
    assert r.returncode == 1 and "--connect" in r.stderr
    r = _agent(tmp_path, "--id", "0", "--swarm", "bad/name")
    assert r.returncode == 1 and "--swarm" in r.stderr
    r = _agent(tmp_path, "--id", "0", "--config", "no-such-file.json5")
    assert r.returncode == 1 and "--config" in r.stderr
    (tmp_path / "broken.json5").write_text("{ this is not json5 ")
    r = _agent(tmp_path, "--id", "0", "--config", "broken.json5")
    assert r.returncode == 1 and "--config" in r.stderr and "Traceback" not in r.stderr


def test_agent_errors_against_a_running_environment_are_one_clear_line(tmp_path):
    sw = Swarm(tmp_path, [*SMALL_40, "--episodes", "1000", "--seed", "1"])
    try:
        # no such swarm: it gives up by itself after its join timeout
        r = _agent(tmp_path, "--id", "0", "--swarm", "nosuchswarm", "--connect", sw.endpoint, "--join-timeout", "2")
        assert r.returncode == 1 and "no environment answered for swarm 'nosuchswarm'" in r.stderr
        r = _agent(tmp_path, "--id", "7", "--swarm", sw.name, "--connect", sw.endpoint, "--listen", "tcp/127.0.0.1:0")
        assert r.returncode == 1 and "outside 0..4" in r.stderr
        sw.agent(0)
        sw.wait_event(60, event="alive", agent=0)
        r = _agent(tmp_path, "--id", "0", "--swarm", sw.name, "--connect", sw.endpoint, "--listen", "tcp/127.0.0.1:0")
        assert r.returncode == 1 and "already in the swarm" in r.stderr
    finally:
        sw.close()


def test_env_refuses_bad_options(tmp_path):
    r = subprocess.run(
        [*BRNES, "env", "--min-agents", "9", "--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--out", "r"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1 and "--min-agents" in r.stderr


@pytest.mark.slow
def test_watch_follows_a_swarm_to_its_end(tmp_path):
    sw = Swarm(tmp_path, [*SMALL_40, "--episodes", "6", "--seed", "1"])
    try:
        zconf = tmp_path / "zenoh.json5"
        zconf.write_text(
            "{ // a Zenoh config file, applied before the command-line options\n  scouting: { gossip: { enabled: true } },\n}\n"
        )
        watch_log = tmp_path / "watch.log"
        with watch_log.open("w") as log:
            watcher = subprocess.Popen(
                [
                    *BRNES,
                    "watch",
                    "--swarm",
                    sw.name,
                    "--connect",
                    sw.endpoint,
                    "--listen",
                    "tcp/127.0.0.1:0",
                    "--config",
                    str(zconf),
                ],
                stdout=subprocess.DEVNULL,
                stderr=log,
            )
        deadline = time.monotonic() + 60
        while "0/6 episodes" not in watch_log.read_text():  # attached: it prints where the swarm stands
            assert time.monotonic() < deadline and watcher.poll() is None, watch_log.read_text()
            time.sleep(0.1)
        for k in range(5):
            sw.agent(k)
        assert sw.wait(timeout=120) == 0
        watcher.wait(timeout=30)
        err = watch_log.read_text()
    finally:
        sw.close()
    assert watcher.returncode == 0 and "6/6 episodes" in err, err


@pytest.mark.slow
def test_a_swarm_through_a_router(tmp_path):
    # Everyone connects only to `brnes router`; nobody needs to reach anybody else directly.
    port = free_tcp_port()
    router = subprocess.Popen(
        [*BRNES, "router", "--listen", f"tcp/127.0.0.1:{port}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    try:
        wait_port(port)
        at = f"tcp/127.0.0.1:{port}"
        cfg = run_config("small", "brnes", 0.4, episodes=16, seed=4)
        sw = Swarm(
            tmp_path,
            [*SMALL_40, "--episodes", "16", "--seed", "4"],
            step_timeout=10,
            env_args=("--connect", at),
            endpoint=f"tcp/127.0.0.1:{free_tcp_port()}",
        )
        try:
            for k in range(5):
                sw.agent(k, connect=at)
            assert sw.wait(timeout=240) == 0, sw.log_tail()
        finally:
            sw.close()
        assert episode_rows(sw.out) == simulated(cfg).rows
    finally:
        router.send_signal(signal.SIGINT)
        assert router.wait(timeout=10) == 0
