"""A member misbehaving under its own identity: asks for a step that has not happened must not stall the swarm.

The asker below is a real Zenoh session in this test process. At every step tick it sees, it sends
several valid ``ask`` queries to every agent, for a step far ahead (with this run's id). An advisor
that waited for that step inside its Zenoh query callback blocked Zenoh's threads: links lost their
lease and nobody met a deadline. Secured, the asker holds a genuine guest certificate (a member);
unsecured, it is any peer. Either way the run must be the simulator's and the advisors must count
the asks as ``future``.
"""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest
from conftest import run_config, simulated
from swarmkit import BRNES, Swarm, episode_rows, run_with_insider

from brnes.daemons import security
from brnes.daemons.zconf import NetOptions
from brnes.experiments.insiders import FutureAsker, FuturePositions, Insider
from brnes.records.events import GONE, MISSED, read_events

SEED = 11
EPISODES = 5  # 1068 steps at this seed: 16,000 asks from the asker, and the run must go on to its end
SMALL = ["--scale", "small", "--framework", "brnes", "--episodes", str(EPISODES), "--seed", str(SEED)]
CFG = run_config("small", "brnes", 0.0, episodes=EPISODES, seed=SEED)
AGENTS = 5
PER_AGENT = 3
"""Asks per agent per tick."""
ASKER = 5
"""The asker's id: the first guest slot (its certificate, secured, is ``agent-5``)."""


def _asker(opts: NetOptions) -> FutureAsker:
    """As itself (guest 5: secured, its certificate's id), so its asks pass the ACL; for the last step the run allows."""
    return FutureAsker(
        opts, me=ASKER, agents=AGENTS, per_agent=PER_AGENT, episodes=CFG.episodes, max_steps=CFG.grid.max_steps
    )


def _figures(sw: Swarm, asker: Insider, label: str, ended: str) -> str:
    rows = episode_rows(sw.out) if (sw.out / "episodes.csv").exists() else []
    episodes = len({r["episode"] for r in rows})
    misses = sum(int(r["deadline_misses"]) for r in rows)
    summary = json.loads((sw.out / "summary.json").read_text()) if (sw.out / "summary.json").exists() else {}
    by_agents = summary.get("dropped_messages", {}).get("by_agents", {})
    events = [e["event"] for e in read_events(sw.out / "events.jsonl")] if (sw.out / "events.jsonl").exists() else []
    return (
        f"\n{label}: {ended}; {episodes} of {CFG.episodes} episodes, {misses} deadline misses in the rows, "
        f"{events.count(MISSED)} missed and {events.count(GONE)} gone events; "
        f"the asker saw {asker.ticks} ticks and sent {asker.sent} asks ({asker.error or 'session open'}); "
        f"dropped by the agents: {by_agents}; equal to the simulator: {rows == simulated(CFG).rows}"
    )


def _assert_unharmed(sw: Swarm, asker: Insider, ended: str, kind: str = "ask") -> None:
    assert ended == "completed", sw.log_tail()
    rows = episode_rows(sw.out)
    assert rows == simulated(CFG).rows  # the honest run is the simulator's, bit for bit ...
    assert sum(int(r["deadline_misses"]) for r in rows) == 0  # ... nobody missed a deadline, no link was lost
    assert not [e for e in read_events(sw.out / "events.jsonl") if e["event"] in (MISSED, GONE)]
    assert np.array_equal(np.load(sw.out / "qtables.npz")["q"], simulated(CFG).q)
    assert asker.sent > 1000, asker
    summary = json.loads((sw.out / "summary.json").read_text())
    by_agents = summary["dropped_messages"]["by_agents"]
    assert sorted(by_agents) == [str(k) for k in range(AGENTS)]
    if kind == "pos":  # positions go to the environment (protocol 3), which counted and logged the claims ahead
        assert summary["dropped_messages"]["future"] > asker.sent // 2
        assert "dropped a future pos message" in sw.launcher.log("env").read_text(errors="replace")
        return
    # Every advisor counted the asks it refused (reported with its last episode, so a few may come after it).
    assert sum(by_agents.values()) > asker.sent // 2
    logs = "".join(sw.launcher.log(f"agent-{k}").read_text(errors="replace") for k in range(AGENTS))
    assert f"dropped a future {kind} message" in logs  # ... and logged them


@pytest.mark.slow
def test_asks_for_a_future_step_do_not_stall_a_secured_swarm(tmp_path, capsys):
    authority = tmp_path / "creds"
    security.issue_swarm(authority, AGENTS)
    guest = tmp_path / "guest-creds"
    r = subprocess.run(
        [*BRNES, "creds", str(authority), "--id", "5", "--out", str(guest)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    asker = _asker(NetOptions(mode="client", extra=security.tls_settings(security.load(guest, "agent-5"))))
    sw, ended, _ = run_with_insider(tmp_path, SMALL, asker, creds=authority)
    with capsys.disabled():
        print(_figures(sw, asker, "secured, a guest's certificate", ended))
    _assert_unharmed(sw, asker, ended)


@pytest.mark.slow
def test_asks_for_a_future_step_do_not_stall_an_unsecured_swarm(tmp_path, capsys):
    asker = _asker(NetOptions(mode="peer", listen=("tcp/127.0.0.1:0",)))
    sw, ended, _ = run_with_insider(tmp_path, SMALL, asker)
    with capsys.disabled():
        print(_figures(sw, asker, "unsecured, any peer", ended))
    _assert_unharmed(sw, asker, ended)


@pytest.mark.slow
def test_positions_claimed_for_steps_far_ahead_are_not_kept(tmp_path, capsys):
    # A member's own position, claimed for each of the 50 steps after the next at every tick: an agent keeps the
    # claims of the current step and the 8 after it only (they once piled up, a table entry per claimed step).
    authority = tmp_path / "creds"
    security.issue_swarm(authority, AGENTS)
    guest = tmp_path / "guest-creds"
    security.issue(authority, "agent-5", guest)
    opts = NetOptions(mode="client", extra=security.tls_settings(security.load(guest, "agent-5")))
    claimer = FuturePositions(opts, me=ASKER, ahead=50)
    sw, ended, _ = run_with_insider(tmp_path, SMALL, claimer, creds=authority)
    with capsys.disabled():
        print(_figures(sw, claimer, "secured, positions claimed ahead", ended))
    _assert_unharmed(sw, claimer, ended, kind="pos")
