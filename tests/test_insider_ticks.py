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
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from conftest import run_config, simulated
from swarmkit import Swarm, episode_rows

from brnes.daemons import protocol as p
from brnes.daemons.ticks import RECOVER_AFTER
from brnes.daemons.zconf import NetOptions, open_session

SEED = 13
EPISODES = 20
SMALL = ["--scale", "small", "--framework", "brnes", "--episodes", str(EPISODES), "--seed", str(SEED)]
CFG = run_config("small", "brnes", 0.0, episodes=EPISODES, seed=SEED)
AGENTS = 5
FAR = 1_000_000
"""The far-future epoch of issue 13."""
FAR_AT = (1, 1)
"""(episode, step) of the genuine step tick the far-future forgery copies, sent as soon as it is seen."""
NEAR_AT = (2, 1)
"""(episode, step) of the genuine step tick after which the in-bounds forgery (a copy of its episode's start) goes."""


@dataclass
class TickForger:
    """Publishes a copy of a genuine tick with epoch :data:`FAR`, then (``near``) a copy of a start tick with epoch + 1."""

    opts: NetOptions
    near: bool
    ticks: int = 0
    sent: list[dict] = field(default_factory=list)
    error: str = ""
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        keys = p.Keys(self.opts.swarm)
        genuine: list[dict] = []

        def on_tick(sample: zenoh.Sample) -> None:  # only records: never block a callback
            m = msgpack.unpackb(sample.payload.to_bytes())
            if m.get("epoch") == 0:  # its own forgeries come back to it too
                self.ticks += 1
                genuine.append(m)

        try:
            with open_session(self.opts) as session:
                sub = session.declare_subscriber(keys.tick, on_tick)
                plan = [(FAR_AT, self._far)] + ([(NEAR_AT, self._near)] if self.near else [])
                deadline = time.monotonic() + 120
                while plan and not self.stop.is_set() and time.monotonic() < deadline:
                    at, forge = plan[0]
                    seen = [m for m in list(genuine) if m["phase"] == "step" and (m["episode"], m["step"]) == at]
                    if seen:
                        forged = forge(seen[0], genuine)
                        session.put(keys.tick, msgpack.packb(forged))
                        self.sent.append(forged)
                        plan.pop(0)
                    time.sleep(0.001)
                while not self.stop.is_set() and time.monotonic() < deadline:  # stay connected: a peer that leaves ...
                    time.sleep(0.05)  # ... while the run goes on would test its departure, not the forgery
                del sub
        except Exception as e:
            self.error = f"{type(e).__name__}: {e}"

    @staticmethod
    def _far(tick: dict, genuine: list[dict]) -> dict:
        return {**tick, "epoch": FAR}

    @staticmethod
    def _near(tick: dict, genuine: list[dict]) -> dict:
        start = next(m for m in genuine if m["phase"] == "start" and m["episode"] == tick["episode"])
        return {**start, "epoch": start["epoch"] + 1}

    def start(self) -> threading.Thread:
        thread = threading.Thread(target=self.run, daemon=True)
        thread.start()
        return thread


def _run_under_forger(tmp: Path, forger: TickForger, port: int) -> tuple[Swarm, str]:
    """A 5-agent unsecured swarm with the forger connected from before the start; returns it and how the wait ended."""
    sw = Swarm(tmp, SMALL, step_timeout=5, endpoint=f"tcp/127.0.0.1:{port}")
    thread = None
    ended = "completed"
    try:
        sw.wait_log("env", "waiting for", timeout=60)
        forger.opts = NetOptions(**{**forger.opts.__dict__, "swarm": sw.name, "connect": (sw.endpoint,)})
        thread = forger.start()
        time.sleep(1.0)  # let the forger connect before the run starts
        for k in range(AGENTS):
            sw.agent(k)
        try:
            code = sw.wait(timeout=150)
            if code != 0:
                ended = f"exit {code}"
        except AssertionError as e:
            ended = f"not finished ({str(e).splitlines()[0][:120]})"
    finally:
        forger.stop.set()
        if thread is not None:
            thread.join(timeout=10)
        sw.close()
    return sw, ended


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
        f"the forger saw {forger.ticks} ticks and sent {len(forger.sent)} ({forger.error or 'session open'}); "
        f"agents that logged a future tick {future}, a replayed tick {replayed}, a recovery {recovered}; "
        f"rejected by the agents: {by_agents}; equal to the simulator: {rows == simulated(CFG).rows}"
    )


def _assert_completed(sw: Swarm, forger: TickForger, ended: str, sent: int) -> list[dict[str, str]]:
    assert ended == "completed", sw.log_tail()
    assert len(forger.sent) == sent and not forger.error, forger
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
    forger = TickForger(NetOptions(mode="peer", listen=("tcp/127.0.0.1:0",)), near=False)
    sw, ended = _run_under_forger(tmp_path, forger, 27810)
    with capsys.disabled():
        print(_figures(sw, forger, "unsecured, a tick of epoch 1 000 000", ended))
    rows = _assert_completed(sw, forger, ended, sent=1)
    assert rows == simulated(CFG).rows  # the forgery changed nothing: the honest run is the simulator's, bit for bit
    assert sum(int(r["deadline_misses"]) for r in rows) == 0
    assert np.array_equal(np.load(sw.out / "qtables.npz")["q"], simulated(CFG).q)


@pytest.mark.slow
def test_an_in_bounds_forged_tick_is_recovered_from_and_the_run_completes(tmp_path, capsys):
    forger = TickForger(NetOptions(mode="peer", listen=("tcp/127.0.0.1:0",)), near=True)
    sw, ended = _run_under_forger(tmp_path, forger, 27811)
    with capsys.disabled():
        print(_figures(sw, forger, "unsecured, epoch 1 000 000 then a start of epoch + 1", ended))
    rows = _assert_completed(sw, forger, ended, sent=2)
    near = forger.sent[1]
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
