"""Separate machines, for real: the environment and the agents in different network namespaces over TCP."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import run_config, simulated
from netns import NetBed, namespaces_left, netns_unavailable
from swarmkit import Swarm, episode_rows, why_rows_differ

from brnes.records.runfolder import read_run

WHY_NOT = netns_unavailable()

# A TCP server that greets every connection, and a client that prints the greeting (exit 1 if it gets none).
SERVER = """
import socket, sys
s = socket.create_server((sys.argv[1], int(sys.argv[2])))
print("ready", flush=True)
while True:
    c, _ = s.accept()
    c.sendall(b"hello from host 0")
    c.close()
"""
CLIENT = """
import socket, sys
try:
    with socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=2) as c:
        print(c.recv(100).decode())
except OSError as e:
    print(e)
    sys.exit(1)
"""


def _in(ns: str, script: str, *args: str) -> list[str]:
    return ["ip", "netns", "exec", ns, sys.executable, "-c", script, *args]


@pytest.mark.skipif(WHY_NOT is not None, reason=f"network namespaces unusable here: {WHY_NOT}")
def test_the_test_bed_joins_its_hosts_cuts_a_link_and_leaves_nothing():
    with NetBed(hosts=2) as bed:
        tag = bed.tag
        server = subprocess.Popen(
            _in(bed.hosts[0], SERVER, bed.addresses[0], "7447"), stdout=subprocess.PIPE, text=True
        )
        try:
            assert server.stdout is not None and server.stdout.readline().strip() == "ready"

            def reach() -> subprocess.CompletedProcess[str]:
                return subprocess.run(
                    _in(bed.hosts[1], CLIENT, bed.addresses[0], "7447"), capture_output=True, text=True, timeout=30
                )

            r = reach()
            assert r.returncode == 0 and r.stdout.strip() == "hello from host 0", (
                r.stdout + r.stderr
            )  # across the bridge
            bed.link(1, up=False)
            r = reach()
            assert r.returncode == 1, r.stdout  # cut off
            bed.link(1, up=True)
            r = reach()
            assert r.returncode == 0, r.stdout + r.stderr  # and back
        finally:
            server.kill()
            server.wait(timeout=10)
    assert namespaces_left(tag) == []


@pytest.mark.slow
@pytest.mark.skipif(WHY_NOT is not None, reason=f"network namespaces unusable here: {WHY_NOT}")
def test_three_hosts_over_tcp_equal_the_simulator(tmp_path):
    episodes = 20  # enough for advice to cross hosts (126 answers at this seed)
    run_args = [
        "--scale",
        "small",
        "--framework",
        "brnes",
        "--attackers",
        "0.4",
        "--episodes",
        str(episodes),
        "--seed",
        "4",
    ]
    with NetBed(hosts=3) as bed:
        endpoint = f"tcp/{bed.addresses[0]}:7447"
        sw = Swarm(tmp_path, run_args, step_timeout=10, endpoint=endpoint, env_ns=bed.hosts[0], name=f"mh{bed.tag}")
        try:
            for k in range(5):
                host = 1 + k % 2  # agents 0, 2, 4 on host 1; 1, 3 on host 2
                sw.agent(k, connect=endpoint, listen=f"tcp/{bed.addresses[host]}:0", ns=bed.hosts[host])
            assert sw.wait(timeout=300) == 0, sw.log_tail()
        finally:
            sw.close()
        tag = bed.tag
    assert namespaces_left(tag) == []
    run = read_run(tmp_path / "run")
    assert run.complete
    cfg = run_config("small", "brnes", 0.4, episodes=episodes, seed=4)
    rows = episode_rows(tmp_path / "run")
    assert rows == simulated(cfg).rows, why_rows_differ(tmp_path / "run", simulated(cfg).rows)
    assert sum(int(r["advice_received"]) for r in rows) > 0
    assert np.array_equal(run.qtables()["q"], simulated(cfg).q)


@pytest.mark.slow
@pytest.mark.skipif(WHY_NOT is not None, reason=f"network namespaces unusable here: {WHY_NOT}")
def test_a_host_cut_off_for_seconds_rejoins_without_a_restart(tmp_path, capsys):
    import json

    # A 10x10 grid with 5 agents: episodes long enough that the run is still going when the link comes back.
    episodes = 20
    run_args = [
        "--scale",
        "medium",
        "--agents",
        "5",
        "--framework",
        "brnes",
        "--episodes",
        str(episodes),
        "--seed",
        "4",
    ]
    with NetBed(hosts=3) as bed:
        endpoint = f"tcp/{bed.addresses[0]}:7447"
        sw = Swarm(tmp_path, run_args, step_timeout=3, endpoint=endpoint, env_ns=bed.hosts[0], name=f"pt{bed.tag}")
        try:
            for k in range(5):
                host = 1 if k != 3 else 2  # agent 3 alone on host 2
                sw.agent(k, connect=endpoint, listen=f"tcp/{bed.addresses[host]}:0", ns=bed.hosts[host])
            sw.wait_episodes(2, timeout=180)
            bed.link(2, up=False)
            cut_at = sw.episodes_done()
            cut_for = time.monotonic()
            # Cut off until the environment has noticed (the 3 s liveliness lease) and then played two whole
            # episodes without it: on a busy machine one episode can outlast any fixed outage.
            sw.wait_event(120, event=("gone", "left", "missed"), agent=3)
            sw.wait_episodes(sw.episodes_done() + 2, timeout=300)
            bed.link(2, up=True)
            cut_for = time.monotonic() - cut_for
            assert sw.wait(timeout=600) == 0, sw.log_tail()
            for k in range(5):
                assert sw.agents[k].wait(timeout=30) == 0, sw.log_tail()  # nobody was restarted, nobody failed
        finally:
            sw.close()
        tag = bed.tag
    assert namespaces_left(tag) == []
    run = read_run(tmp_path / "run")
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    gone = [e for e in events if e["event"] in ("gone", "left", "missed") and e.get("agent") == 3]
    back = [e for e in events if e["event"] == "alive" and e.get("agent") == 3]
    played = sorted({int(r["episode"]) for r in run.episodes if r["agent"] == "3"})
    missed = sorted(set(range(episodes)) - set(played))
    with capsys.disabled():
        print(
            f"\npartition: host 2 cut after {cut_at} episodes for {cut_for:.1f} s; agent 3: {len(gone)} gone/left/missed events, "
            f"{len(back)} alive events, away for episodes {missed}, played {len(played)} of {episodes}"
        )
    assert run.complete
    assert gone and len(back) >= 2  # recorded: it went, and it came back
    assert missed and played[-1] == episodes - 1  # it missed some episodes, then played to the end
    assert all(int(r["agent"]) != 3 or int(r["episode"]) not in missed for r in run.episodes)
