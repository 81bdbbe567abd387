"""A swarm's start through the real commands (issue 12): a failed start leaves nothing in the way and says why.

Each test runs the worktree's ``brnes`` console script as a subprocess, on loopback with real
Zenoh sessions, and asserts what the process did: its exit code, the line naming the cause,
what is (or is not) on disk, and that the next attempt is not blocked. The failing starts are
fast (no agent ever runs); the one test that runs a swarm is marked slow.
"""

from __future__ import annotations

import contextlib
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from swarmkit import summary_of

from brnes.daemons import security
from brnes.daemons.zconf import free_tcp_port
from brnes.records.events import ENV_UP, read_events
from brnes.records.runfolder import read_run

BRNES_BIN = str(Path(sys.executable).with_name("brnes"))
"""The worktree's console script, as a user runs it."""


def brnes(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([BRNES_BIN, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def error_lines(r: subprocess.CompletedProcess[str]) -> list[str]:
    return [line for line in r.stderr.splitlines() if line.startswith("error:")]


@contextlib.contextmanager
def busy_port() -> Iterator[int]:
    """A port on 127.0.0.1 that a plain socket listens on, as another program would."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield int(s.getsockname()[1])


@contextlib.contextmanager
def default_port_taken() -> Iterator[None]:
    """7447 taken for the duration: by this test if it can, else it already is (another swarm holds it)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        with contextlib.suppress(OSError):
            s.bind(("127.0.0.1", 7447))
            s.listen()
        yield
    finally:
        s.close()


QUICK = ["--episodes", "2", "--seed", "1"]


@pytest.mark.parametrize(
    ("args", "flag", "cause"),
    [
        ("env --listen tcp/127.0.0.1:{busy}", "--listen", "Address already in use"),
        ("env --listen foo", "--listen", "'foo' is not an endpoint like tcp/"),
        ("env --listen tcp/127.0.0.1:99999", "--listen", "the port must be a number in 0..65535, got '99999'"),
        ("swarm up --connect 127.0.0.1:7447", "--connect", "did you mean tcp/127.0.0.1:7447?"),
        ("swarm up --listen tcp/127.0.0.1:{busy}", "--listen", "Address already in use"),
        ("swarm up --attack spoof", "--attack spoof", "brnes rogue --strategy spoof"),
    ],
    ids=["env-busy-port", "env-foo", "env-port-99999", "up-connect-no-protocol", "up-busy-port", "up-attack-spoof"],
)
def test_a_start_refused_on_its_options_writes_nothing(tmp_path, args, flag, cause):
    with busy_port() as port:
        r = brnes(*args.format(busy=port).split(), *QUICK, "--out", "run", cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    (line,) = [line for line in r.stderr.splitlines() if line.strip()]  # one line, and no traceback
    assert line.startswith(f"error: {flag}") and cause in line, line
    assert not (tmp_path / "run").exists()  # nothing written: the next attempt finds nothing in its way
    command = args.split(" --")[0].split()
    r = brnes(*command, "--resume", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1 and error_lines(r) == [
        "error: --resume: run holds no run: nothing to resume (start a new run there instead)"
    ]


def test_a_session_zenoh_cannot_open_writes_nothing(tmp_path):
    dead = f"tcp/127.0.0.1:{free_tcp_port()}"  # nobody listens: Zenoh's own failure, after every check passed
    r = brnes(
        "env", "--connect", dead, "--listen", f"tcp/127.0.0.1:{free_tcp_port()}", *QUICK, "--out", "run", cwd=tmp_path
    )
    assert r.returncode == 1 and error_lines(r)[-1].startswith(f"error: --connect: cannot reach {dead}"), r.stderr
    assert not (tmp_path / "run").exists()


def test_a_run_that_failed_before_its_first_episode_does_not_block_the_next(tmp_path):
    listen = ["--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--join-timeout", "1"]
    r = brnes("env", *listen, "--episodes", "2", "--seed", "1", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1 and "only 0 of 5 agents joined" in error_lines(r)[-1], r.stderr
    run = read_run(tmp_path / "run")  # the environment was up: its folder says how the run ended
    assert run.summary["status"] == "failed" and run.summary["episodes"] == 0 and run.episodes == []

    r = brnes("env", "--resume", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1 and error_lines(r) == [
        "error: --resume: nothing to resume in run: its run failed before its first episode; "
        "start it anew instead, in the same folder"
    ]
    # The same folder takes a new run (here another seed): not "already holds a run".
    r = brnes("env", *listen, "--episodes", "2", "--seed", "2", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1 and "already holds a run" not in r.stderr and "only 0 of 5" in r.stderr, r.stderr
    run = read_run(tmp_path / "run")
    assert run.meta["seed"] == 2 and run.meta["command"][-6:] == ["--episodes", "2", "--seed", "2", "--out", "run"]
    assert [e["event"] for e in read_events(tmp_path / "run" / "events.jsonl")] == [ENV_UP]  # the first try's: gone

    # A run with an episode on record is a run: never taken over.
    rows = (tmp_path / "run" / "episodes.csv").read_text()
    (tmp_path / "run" / "episodes.csv").write_text(rows + "0,0,honest,1,10.0,0.0,0,0,0,0,0,0,1,0.1\n")
    r = brnes("env", *listen, "--episodes", "2", "--seed", "3", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1 and error_lines(r) == ["error: --out: run already holds a run; choose another folder"]


def test_swarm_up_says_why_its_environment_failed_and_where_its_log_is(tmp_path):
    dead = f"tcp/127.0.0.1:{free_tcp_port()}"
    with default_port_taken():
        r = brnes("swarm", "up", "--connect", dead, *QUICK, "--out", "run", "--no-live", cwd=tmp_path, timeout=180)
    assert r.returncode == 1, r.stderr
    # 7447 was taken: said so, with the port taken instead.
    busy = re.search(r"port 7447 is busy \(.*\): this swarm listens on port (\d+) instead", r.stderr)
    assert busy is not None and busy.group(1) != "7447", r.stderr
    log = tmp_path / "run" / "logs" / "env.log"
    (line,) = error_lines(r)
    assert line.startswith("error: the environment did not come up (it exited with code 1): ")
    assert f"--connect: cannot reach {dead} within 5000 ms" in line and line.endswith(
        f"; see {log.relative_to(tmp_path)}"
    )
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["logs"]  # its log, and no run
    r = brnes("swarm", "up", "--resume", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1 and "nothing to resume" in error_lines(r)[0]


@pytest.fixture
def secured_env(tmp_path: Path) -> Iterator[str]:
    """A secured environment (mutual TLS) waiting for its agents: the endpoint it listens on."""
    security.issue_swarm(tmp_path / "creds", 5)
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    args = ["env", "--creds", "creds", "--listen", endpoint, "--swarm", "sec", "--out", "run", "--join-timeout", "300"]
    with (tmp_path / "env.log").open("w") as log:
        env = subprocess.Popen([BRNES_BIN, *args, *QUICK], cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT)
    try:
        events = tmp_path / "run" / "events.jsonl"
        for _ in range(600):
            if any(e["event"] == ENV_UP for e in read_events(events)) or env.poll() is not None:
                break
            time.sleep(0.1)
        assert env.poll() is None, (tmp_path / "env.log").read_text()
        yield endpoint
    finally:
        env.terminate()
        env.wait(timeout=30)


def test_guests_without_creds_say_credentials_may_be_what_is_missing(tmp_path, secured_env):
    tls, tcp = secured_env, secured_env.replace("tls/", "tcp/", 1)
    attempts = {
        "watch over tls": ["watch", "--connect", tls],
        "rogue over tls": ["rogue", "--connect", tls],
        "spy over tcp": ["spy", "--target", "0", "--connect", tcp, "--out", "spy"],
        "watch over tcp": ["watch", "--connect", tcp],
    }
    procs = {
        what: subprocess.Popen(
            [BRNES_BIN, *args, "--swarm", "sec", "--join-timeout", "3"],
            cwd=tmp_path,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        for what, args in attempts.items()
    }
    for what, proc in procs.items():
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 1, (what, err)
        line = [ln for ln in err.splitlines() if ln.startswith("error:")][-1]
        assert "cannot reach" in line and "if the swarm is secured" in line and "--creds" in line, (what, line)


@pytest.mark.slow
def test_an_agent_that_dies_at_start_is_named_with_its_cause_and_the_same_command_then_runs(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "agents").write_text("a file where the agents' checkpoints go")  # every agent fails on it
    port = free_tcp_port()
    # A tiny step deadline: every action misses it, so the run that follows is short and its summary must say so.
    # Eight episodes, so that it still runs when the guest, a new interpreter, connects (two were over before it).
    up = ["swarm", "up", "--listen", f"tcp/127.0.0.1:{port}", "--step-timeout", "0.001", "--episodes", "8"]
    up += ["--seed", "1", "--out", "run"]
    r = brnes(*up, "--no-live", cwd=tmp_path, timeout=300)
    assert r.returncode == 1, r.stderr
    (line,) = error_lines(r)
    agent = re.match(r"error: agent (\d) did not come up \(it exited with code 1\): ", line)
    assert agent is not None, line
    assert "--checkpoint-dir: " in line and "agents is a file, not a folder" in line
    assert line.endswith(f"; see run/logs/agent-{agent.group(1)}.log"), line
    run = read_run(tmp_path / "run")  # the environment was up, and stopped
    assert run.summary["status"] == "interrupted" and run.summary["episodes"] == 0
    r = brnes("swarm", "up", "--resume", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1 and error_lines(r) == [
        "error: --resume: nothing to resume in run: its run was interrupted before its first episode; "
        "start it anew instead, in the same folder"
    ]

    (tmp_path / "run" / "agents").unlink()
    # The very same command: the folder is taken over. A guest joins by the command it prints, pasted as printed.
    retry = subprocess.Popen(
        [BRNES_BIN, *up, "--no-live"], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert retry.stderr is not None
        said = []
        for line in retry.stderr:
            said.append(line.rstrip("\n"))
            if line.strip().startswith("brnes rogue "):
                break
        paste = shlex.split(said[-1])
        assert paste[:2] == ["brnes", "rogue"], said
        rogue = subprocess.run([BRNES_BIN, *paste[1:]], cwd=tmp_path, capture_output=True, text=True, timeout=600)
        out, err = retry.communicate(timeout=600)
    finally:
        if retry.poll() is None:
            retry.kill()
    err = "\n".join(said) + "\n" + err
    assert retry.returncode == 0 and rogue.returncode == 0, err + rogue.stderr
    run = read_run(tmp_path / "run")
    assert run.complete and run.summary["episodes"] == 8
    assert run.meta["command"] == [BRNES_BIN, *up, "--no-live"]  # what the user typed, not the internal env command
    assert f"swarm default listening on tcp/127.0.0.1:{port};" in err  # --listen is what it shows
    assert paste[-2:] == ["--connect", f"tcp/127.0.0.1:{port}"] and "port 7447 is busy" not in err
    table = summary_of(out)
    assert table["guests joined"] == "5 rogue liar" and run.summary["guests"]["5"]["strategy"] == "liar"
    misses = sum(int(row["deadline_misses"]) for row in run.episodes)
    assert table["deadline misses"] == f"{misses:,}" and misses > 0
    note = [ln for ln in err.splitlines() if ln.startswith("deadline misses:")]
    assert note == [
        f"deadline misses: {misses:,} times an agent's action came after the step's deadline (0.001 s) and it stayed "
        "put; so this run is no longer the one brnes sim --seed 1 computes with the same options. For an exact run, "
        "raise --step-timeout (or load the machine less)."
    ], err
    # brnes env (here the swarm's child, its output in its log) ends with the same summary and the same note.
    env_log = (tmp_path / "run" / "logs" / "env.log").read_text()
    assert "brnes env: complete" in env_log and note[0] in env_log.replace("\n", " ")


def test_brnes_env_stopped_before_its_first_episode_says_so_as_news_and_the_same_command_starts_anew(tmp_path):
    args = ["env", "--listen", f"tcp/127.0.0.1:{free_tcp_port()}", *QUICK, "--out", "run"]
    env = subprocess.Popen([BRNES_BIN, *args], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not any(e["event"] == ENV_UP for e in read_events(tmp_path / "run" / "events.jsonl")):
            assert env.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        env.send_signal(signal.SIGINT)  # Ctrl-C while it waits for its agents
        out, err = env.communicate(timeout=60)
    finally:
        if env.poll() is None:
            env.kill()
    assert env.returncode == 130 and "error:" not in err, err
    assert "interrupted: before the first episode: nothing to resume; the same command starts anew in run" in err
    assert "brnes env: interrupted" in out  # its summary table
    assert read_run(tmp_path / "run").summary["status"] == "interrupted"
    r = brnes(*args[:-2], "--join-timeout", "1", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1 and "already holds a run" not in r.stderr and "only 0 of 5" in r.stderr, r.stderr


def test_a_port_taken_after_swarm_up_chose_it_is_replaced_by_a_free_one(tmp_path, capsys):
    """The race of two swarms started in the same second: the port checked free is taken before the environment binds it.

    The environment's bind fails on the port ``swarm up`` chose; the port is busy now, so another is
    tried, said so, and the swarm comes up there. A port the user gave is kept, and its error goes up.
    """
    from brnes.cli.swarm import EndpointPlan, start_on_a_free_port
    from brnes.experiments.launcher import LocalSwarm, NotUpError

    def make(plan: EndpointPlan) -> LocalSwarm:
        run_args = ["--scale", "small", "--agents", "2", *QUICK]
        return LocalSwarm(tmp_path / "run", run_args, endpoint=plan.endpoint, env_listen=plan.listen)

    with busy_port() as taken:
        endpoint = f"tcp/127.0.0.1:{taken}"
        with pytest.raises(NotUpError, match="Address already in use"):  # the user's own port: kept, and the error
            start_on_a_free_port(
                make(EndpointPlan([endpoint], endpoint, [])), EndpointPlan([endpoint], endpoint, []), make
            )
        chosen = EndpointPlan([endpoint], endpoint, [], taken)
        swarm, plan = start_on_a_free_port(make(chosen), chosen, make)
        with swarm:
            assert plan.port is not None and plan.port != taken and plan.endpoint == f"tcp/127.0.0.1:{plan.port}"
            assert [e["event"] for e in read_events(swarm.layout.events)] == [ENV_UP]
            assert swarm.env is not None and swarm.env.poll() is None  # up, on the new port
    said = "".join(capsys.readouterr())
    assert f"port {taken} was taken while the swarm started: it listens on port {plan.port} instead" in said
