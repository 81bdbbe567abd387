"""A forged tick in an unsecured swarm: one from the far future must not stall the run, one inside the bounds is undone.

The forger below is a real Zenoh peer in this test process, connected to an unsecured swarm of
5 agent processes. It copies a genuine tick it received and publishes it again with another
epoch: 1 000 000 (far future), and, in the second test, epoch + 1 on a copy of the episode's
``start`` tick (a "restart": inside every bound, nothing tells it from the environment's).
An agent that took any tick greater than its last one dropped every genuine tick after the
first forgery as a replay, for good (issue 13): the run could not finish.

What must hold: the far-future tick is refused and counted ``future`` by every agent, and the
run is the simulator's, bit for bit; after the in-bounds one, every agent follows the
environment again a few ticks later (it acted on the forgery meanwhile, so its rows differ
from the simulator's from that episode on), and the run completes.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import run_config, simulated
from swarmkit import Swarm, episode_rows, run_with_insider

from brnes.daemons.ticks import RECOVER_AFTER
from brnes.daemons.zconf import NetOptions
from brnes.experiments.insiders import FAR_EPOCH, TickForger

SEED = 13
EPISODES = 5  # the forgeries come in episodes 1 and 2; the run must go on, and complete, after them
SMALL = ["--scale", "small", "--framework", "brnes", "--episodes", str(EPISODES), "--seed", str(SEED)]
CFG = run_config("small", "brnes", 0.0, episodes=EPISODES, seed=SEED)
AGENTS = 5
FAR = FAR_EPOCH
"""The far-future epoch of issue 13."""
NEAR_AT = (2, 1)
"""(episode, step) of the genuine step tick after which the in-bounds forgery (a copy of its episode's start) goes."""


def _forger(near: bool) -> TickForger:
    """The forger of (episode 1, step 1)'s tick, and (``near``) of episode 2's start after its step 1."""
    return TickForger(
        NetOptions(mode="peer", listen=("tcp/127.0.0.1:0",)), far_at=(1, 1), near_at=NEAR_AT if near else None
    )


def _agent_logs(sw: Swarm) -> list[str]:
    return [sw.launcher.log(f"agent-{k}").read_text(errors="replace") for k in range(AGENTS)]


def _figures(sw: Swarm, forger: TickForger, label: str, ended: str) -> str:
    rows = episode_rows(sw.out) if (sw.out / "episodes.csv").exists() else []
    episodes = len({r["episode"] for r in rows})
    misses = sum(int(r["deadline_misses"]) for r in rows)
    summary = json.loads((sw.out / "summary.json").read_text()) if (sw.out / "summary.json").exists() else {}
    by_agents = summary.get("dropped_messages", {}).get("by_agents", {})
    logs = _agent_logs(sw)
    future = sum("dropped a future tick message" in log for log in logs)
    replayed = sum("dropped a replayed tick message" in log for log in logs)
    recovered = sum("following the environment's ticks again" in log for log in logs)
    return (
        f"\n{label}: {ended}; {episodes} of {EPISODES} episodes, {misses} deadline misses in the rows; "
        f"the forger saw {forger.ticks} ticks and sent {forger.sent} ({forger.error or 'session open'}); "
        f"agents that logged a future tick {future}, a replayed tick {replayed}, a recovery {recovered}; "
        f"rejected by the agents: {by_agents}; equal to the simulator: {rows == simulated(CFG).rows}"
    )


def _assert_completed(sw: Swarm, forger: TickForger, ended: str, sent: int) -> list[dict[str, str]]:
    assert ended == "completed", sw.log_tail()
    assert len(forger.forged) == sent and not forger.error, forger
    rows = episode_rows(sw.out)
    assert len({r["episode"] for r in rows}) == EPISODES
    logs = _agent_logs(sw)
    for k, log in enumerate(logs):  # every agent refused the far-future tick, counted and logged it
        assert "dropped a future tick message" in log and f"{FAR}" in log, f"agent {k}: {log[-2000:]}"
    summary = json.loads((sw.out / "summary.json").read_text())
    by_agents = summary["dropped_messages"]["by_agents"]
    assert sorted(by_agents) == [str(k) for k in range(AGENTS)] and all(v >= 1 for v in by_agents.values())
    return rows


@pytest.mark.slow
def test_a_far_future_forged_tick_is_refused_and_the_run_is_the_simulators(tmp_path, capsys):
    forger = _forger(near=False)
    sw, ended, _ = run_with_insider(tmp_path, SMALL, forger)
    with capsys.disabled():
        print(_figures(sw, forger, "unsecured, a tick of epoch 1 000 000", ended))
    rows = _assert_completed(sw, forger, ended, sent=1)
    assert rows == simulated(CFG).rows  # the forgery changed nothing: the honest run is the simulator's, bit for bit
    assert sum(int(r["deadline_misses"]) for r in rows) == 0
    assert np.array_equal(np.load(sw.out / "qtables.npz")["q"], simulated(CFG).q)


@pytest.mark.slow
def test_an_in_bounds_forged_tick_is_recovered_from_and_the_run_completes(tmp_path, capsys):
    forger = _forger(near=True)
    sw, ended, _ = run_with_insider(tmp_path, SMALL, forger)
    with capsys.disabled():
        print(_figures(sw, forger, "unsecured, epoch 1 000 000 then a start of epoch + 1", ended))
    rows = _assert_completed(sw, forger, ended, sent=2)
    near = forger.forged[1]
    forged_order = (near["epoch"], near["episode"], 0, near["step"])
    for k, log in enumerate(_agent_logs(sw)):  # every agent took the forged start, then followed the environment again
        assert "following the environment's ticks again" in log and str(forged_order) in log, f"agent {k}"
        assert "dropped a replayed tick message" in log, f"agent {k}"
    # The agents acted on the forgery (a fresh start mid-episode, then RECOVER_AFTER - 1 genuine ticks dropped):
    # the episodes before it are the simulator's; from it on they are not, and that is what an unsecured swarm allows.
    before = [r for r in rows if int(r["episode"]) < NEAR_AT[0]]
    assert before == [r for r in simulated(CFG).rows if int(r["episode"]) < NEAR_AT[0]]
    missed = sum(int(r["deadline_misses"]) for r in rows if int(r["episode"]) == NEAR_AT[0])
    assert 0 < missed <= AGENTS * (RECOVER_AFTER + 1), missed  # the steps dropped until recovery, nothing after
    assert sum(int(r["deadline_misses"]) for r in rows if int(r["episode"]) != NEAR_AT[0]) == 0
