"""Crashes, restarts and shutdowns of real swarm processes lose nothing (issue 7)."""

from __future__ import annotations

import csv
import json
import shlex
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from swarmkit import BRNES, Swarm, processes_with

from brnes.daemons.zconf import free_tcp_port
from brnes.records.checkpoint import load_checkpoint
from brnes.records.events import read_events
from brnes.records.runfolder import read_run

SMALL = ["--scale", "small", "--framework", "brnes", "--attackers", "0.4"]


def rows_of(run: Path) -> list[dict[str, str]]:
    with (run / "episodes.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def assert_no_gap_no_duplicate(run: Path, episodes: int) -> list[dict[str, str]]:
    rows = rows_of(run)
    pairs = [(int(r["episode"]), int(r["agent"])) for r in rows]
    assert len(pairs) == len(set(pairs)), "an (episode, agent) row appears twice"
    assert sorted({e for e, _ in pairs}) == list(range(episodes)), "an episode is missing"
    return rows


@pytest.mark.slow
def test_an_agent_killed_mid_episode_comes_back_from_its_checkpoint(tmp_path, capsys):
    sw = Swarm(tmp_path, [*SMALL, "--episodes", "60", "--seed", "4"], step_timeout=5)
    ckpt = tmp_path / "agents" / "agent-2.npz"
    try:
        for k in range(5):
            sw.agent(k)
        sw.wait_episodes(8, timeout=120)
        sw.agents[2].send_signal(signal.SIGKILL)  # mid-episode, most likely: episodes are short but steps are shorter
        sw.agents[2].wait(timeout=10)
        killed_at = sw.episodes_done()
        sw.wait_event(30, event="gone", agent=2)  # noticed: its connection closed
        run_id = json.loads((tmp_path / "run" / "events.jsonl").read_text().splitlines()[0])["run"]
        saved = load_checkpoint(ckpt, run_id=run_id, agent=2)
        sw.wait_episodes(killed_at + 3, timeout=120)  # the swarm goes on without it
        sw.agent(2)  # the same command again
        sw.wait_log("agent-2", "resumed from its checkpoint", timeout=60)
        assert sw.wait(timeout=600) == 0, sw.log_tail()
    finally:
        sw.close()
    run = read_run(tmp_path / "run")
    final = run.qtables()
    rows = assert_no_gap_no_duplicate(tmp_path / "run", 60)
    played = sorted(int(r["episode"]) for r in rows if r["agent"] == "2")
    missing = sorted(set(range(60)) - set(played))
    with capsys.disabled():
        print(
            f"\nagent 2 killed after {killed_at} episodes, its checkpoint from episode {saved['episode']} "
            f"({int(saved['visits'].sum())} visits); away for episodes {missing[0]}..{missing[-1]}; "
            f"back with {int(final['visits'][2].sum())} visits at the end"
        )
    assert run.complete and missing and played[-1] == 59  # it missed some episodes, then played to the end
    # Agents write their checkpoint before they report, so every episode the environment recorded before
    # the kill is in it (the one running at the kill, and at most the next, are not).
    assert saved["episode"] >= killed_at - 2
    # Nothing learned before the checkpoint was lost: every visit count only grew from it, by the later episodes' steps.
    assert np.all(final["visits"][2] >= saved["visits"])
    # (The episode it was killed in is lost to it, as is its row's tail: it learned from the next one it played.)
    after = sum(int(r["steps"]) for r in rows if r["agent"] == "2" and int(r["episode"]) > missing[-1])
    assert (
        int(final["visits"][2].sum()) - int(saved["visits"].sum()) >= after
    )  # (more if a deadline was missed: visits count, steps not)
    assert not np.array_equal(final["q"][2], saved["q"])  # and it went on learning


@pytest.mark.slow
def test_the_environment_killed_mid_run_is_restarted_and_resumes(tmp_path):
    args = [*SMALL, "--episodes", "40", "--seed", "4"]
    sw = Swarm(tmp_path, args, step_timeout=5)
    try:
        for k in range(5):
            sw.agent(k)
        sw.wait_episodes(6, timeout=120)
        sw.env.send_signal(signal.SIGKILL)
        sw.env.wait(timeout=10)
        done_before = sw.episodes_done()
        for k in range(5):
            sw.wait_log(f"agent-{k}", "the environment of swarm", timeout=30)  # a visible status, not a hang
        time.sleep(2)
        assert all(a.poll() is None for a in sw.agents.values())  # they wait
        sw.env = sw._spawn(
            "env",
            [
                "env",
                "--resume",
                "--out",
                str(sw.out),
                "--swarm",
                sw.name,
                "--listen",
                sw.endpoint,
                "--step-timeout",
                "5",
                "--join-timeout",
                "60",
            ],
        )
        sw.wait_log("env", "resuming run", timeout=60)
        assert sw.wait(timeout=600) == 0, sw.log_tail()
        for k in range(5):
            assert sw.agents[k].wait(timeout=30) == 0
    finally:
        sw.close()
    run = read_run(sw.out)
    assert run.complete and run.summary["episodes"] == 40
    assert_no_gap_no_duplicate(sw.out, 40)
    resumed = [e for e in read_events(sw.out / "events.jsonl") if e["event"] == "resumed"]
    assert len(resumed) == 1 and resumed[0]["episode"] == done_before and resumed[0]["epoch"] == 1
    assert all("is back" in (sw.logs / f"agent-{k}.log").read_text() for k in range(5))


UP_EPISODES = 40
"""Episodes of the swarm the signal test stops after 10 and resumes: enough that the signal lands mid-run."""


def swarm_up(out: Path, *extra: str, listen: str | None = None) -> subprocess.Popen[str]:
    # A port of its own: two tests that each found the default port (7447) free could race for it, and the
    # loser's environment fails to bind (seen when the suite ran on three workers).
    listen = listen or f"tcp/127.0.0.1:{free_tcp_port()}"
    return subprocess.Popen(
        [
            *BRNES,
            "swarm",
            "up",
            "--listen",
            listen,
            *SMALL,
            "--episodes",
            str(UP_EPISODES),
            "--seed",
            "5",
            "--no-live",
            "--out",
            str(out),
            "--swarm",
            "up" + out.parent.name[-8:],
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_rows(out: Path, n: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not ((out / "episodes.csv").exists() and len(rows_of(out)) >= n):
        assert time.monotonic() < deadline, "the swarm did not get going"
        time.sleep(0.1)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=lambda sig: signal.Signals(sig).name)
def test_swarm_up_stops_every_child_on_a_signal_and_can_resume(tmp_path, sig, capsys):
    out = tmp_path / "run"
    listen = f"tcp/127.0.0.1:{free_tcp_port()}"
    up = swarm_up(out, listen=listen)
    wait_rows(out, 5 * 10, timeout=120)
    up.send_signal(sig)
    t0 = time.monotonic()
    _, err = up.communicate(timeout=60)  # a bound on a hang, not the claim: the claim is what follows
    assert up.returncode == 130, err[-2000:]  # the signal was handled: the interrupted exit code
    deadline = time.monotonic() + 30
    while processes_with(str(out)) and time.monotonic() < deadline:  # a zombie's reaping by init may lag a little
        time.sleep(0.05)
    stopped = time.monotonic() - t0
    assert processes_with(str(out)) == [], "orphans left behind"
    with capsys.disabled():
        print(
            f"\n{signal.Signals(sig).name}: swarm up and its 6 children gone in {stopped:.2f} s (information, not a bound)"
        )
    run = read_run(out)
    assert run.summary["status"] == "interrupted" and run.summary["episodes"] >= 2  # the folder is marked
    done = sorted({int(r["episode"]) for r in run.episodes})
    assert done == list(range(len(done))) and len(done) >= 10  # what ran is on disk, whole
    # Said as news, not as an error: how far it got, and the exact command that goes on.
    assert "error:" not in err, err[-2000:]
    said = [ln for ln in err.splitlines() if ln.startswith("interrupted: after ")]
    assert len(said) == 1, err[-2000:]
    head, _, command = said[0].partition("; to go on: ")
    assert head == f"interrupted: after {len(done)} episodes, saved in {out}", said[0]
    assert command == (
        f"brnes swarm up --resume --out {out} --swarm up{out.parent.name[-8:]} --listen {listen} --no-live"
    ), said[0]

    again = subprocess.run(
        [*BRNES, "swarm", "up", "--out", str(out), "--no-live"], capture_output=True, text=True, timeout=60
    )
    assert again.returncode == 1 and "--resume" in again.stderr  # refuses, and says how to go on

    resumed = subprocess.Popen(  # the command it printed, as printed
        [*BRNES, *shlex.split(command)[1:]], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    _, err = resumed.communicate(timeout=600)
    assert resumed.returncode == 0, err[-2000:]
    run = read_run(out)
    assert run.complete and run.summary["episodes"] == UP_EPISODES
    assert_no_gap_no_duplicate(out, UP_EPISODES)
    assert "resumed from its checkpoint" in (out / "logs" / "agent-0.log").read_text()


@pytest.mark.slow
def test_a_swarm_up_killed_outright_takes_its_children_with_it(tmp_path):
    """SIGKILL cannot be caught, so swarm up cannot stop its children: they stop themselves (PR_SET_PDEATHSIG)."""
    out = tmp_path / "run"
    up = swarm_up(out, "--episodes", "100000")  # left to themselves, its children would run for hours
    wait_rows(out, 5 * 4, timeout=120)
    children = processes_with(str(out))
    assert len(children) >= 6, children  # the environment and the five agents (swarm up itself names --out too)
    up.kill()
    up.communicate(timeout=60)
    assert up.returncode == -signal.SIGKILL
    deadline = time.monotonic() + 60  # a bound on a hang, not the claim: the claim is that they go
    while processes_with(str(out)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert processes_with(str(out)) == [], "orphans left behind"
    run = read_run(out)
    assert run.summary["status"] == "interrupted"  # each child's clean stop: the environment marked the folder
    done = sorted({int(r["episode"]) for r in run.episodes})
    assert done == list(range(len(done))) and len(done) >= 4  # what ran is on disk, whole
    run_id = json.loads((out / "events.jsonl").read_text().splitlines()[0])["run"]
    for k in range(5):  # and every agent left its checkpoint, for a --resume
        assert load_checkpoint(out / "agents" / f"agent-{k}.npz", run_id=run_id, agent=k)["episode"] >= 0


@pytest.mark.skipif(shutil.which("mount") is None, reason="needs mount (tmpfs) to make a full and a read-only folder")
@pytest.mark.parametrize("fault", ["full", "read-only"])
def test_a_full_or_read_only_output_folder_is_a_clear_error_at_start(tmp_path, fault):
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    opts = "size=256k" if fault == "full" else "ro,size=256k"
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(mnt)], capture_output=True, text=True, timeout=20
    )
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.strip()}")
    try:
        if fault == "full":
            (mnt / "filler").write_bytes(b"\0" * (252 * 1024))
        for cmd in (["sim", "--episodes", "5"], ["env", "--episodes", "5", "--listen", "tcp/127.0.0.1:0"]):
            r = subprocess.run([*BRNES, *cmd, "--out", str(mnt / "run")], capture_output=True, text=True, timeout=60)
            assert r.returncode == 1, r.stderr  # at start, by itself (the timeout fails a hang)
            assert "--out" in r.stderr and (
                "No space left" in r.stderr or "Read-only" in r.stderr or "free" in r.stderr
            ), r.stderr
        r = subprocess.run(
            [*BRNES, "agent", "--id", "0", "--checkpoint-dir", str(mnt / "ck"), "--connect", "tcp/127.0.0.1:9"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 1 and "--checkpoint-dir" in r.stderr, r.stderr
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True, timeout=20)


def test_an_agent_with_a_corrupt_checkpoint_stops_with_a_clear_error(tmp_path):
    sw = Swarm(tmp_path, [*SMALL, "--episodes", "5", "--seed", "4"], step_timeout=5)
    try:
        sw.wait_log("env", "waiting for", timeout=60)
        ck = tmp_path / "agents"
        ck.mkdir()
        (ck / "agent-0.npz").write_bytes(
            b"PK\x03\x04 half a zip file"
        )  # what a crash mid-write would leave without the rename
        proc = sw.agent(0)
        assert proc.wait(timeout=60) == 1
        log = (sw.logs / "agent-0.log").read_text()
        assert "agent-0.npz is corrupt or truncated" in log and "Traceback" not in log
        assert (
            (ck / "agent-0.npz").read_bytes().startswith(b"PK\x03\x04 half")
        )  # left as it was, for the user to look at
    finally:
        sw.close()
