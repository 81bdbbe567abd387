"""Separate machines, for real: the environment and the agents in different network namespaces over TCP."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import run_config
from netns import NetBed, namespaces_left, netns_unavailable
from swarmkit import Swarm, episode_rows, sim_rows

from brnes.records.runfolder import read_run
from brnes.simulator import Simulator

WHY_NOT = netns_unavailable()


@pytest.mark.skipif(WHY_NOT is not None, reason=f"network namespaces unusable here: {WHY_NOT}")
def test_three_hosts_over_tcp_equal_the_simulator(tmp_path):
    episodes = 20  # enough for advice to cross hosts (126 answers at this seed)
    run_args = ["--scale", "small", "--framework", "brnes", "--attackers", "0.4", "--episodes", str(episodes), "--seed", "4"]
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
    assert rows == sim_rows(cfg)
    assert sum(int(r["advice_received"]) for r in rows) > 0
    sim = Simulator(cfg)
    sim.run()
    assert np.array_equal(run.qtables()["q"], sim.state.q)
