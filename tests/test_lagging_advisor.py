"""An advisor that lags behind ticks it has received parks its peers' asks for those steps, not refuses them.

A done agent is waited for by nobody, so on a busy machine the environment can run more than
``PARK_STEPS`` steps ahead of it while its ticks queue up. Its peers' asks for those steps are
honest (the environment has reached them), and refusing them as "from the future" counted an
honest peer as rejected in a clean swarm run (seen in the full suite under load). Here the
advisor is a real ``AgentDaemon`` on a real Zenoh session whose main loop is not running, so
every tick it receives stays queued: it lags by construction, not by timing.
"""

from __future__ import annotations

import threading
import time

import pytest
from advisorkit import lone_advisor

from brnes.config import RunConfig, SharingConfig, scale_grid
from brnes.daemons import protocol as p
from brnes.daemons.agent import DONE_PARK_STEPS, PARK_STEPS

RUN = "lagging0001"


def _tick(cfg: RunConfig, episode: int, step: int, phase: str, members: list[int] | None = None) -> bytes:
    n = cfg.grid.agents
    return p.Tick(
        run=RUN,
        episode=episode,
        step=step,
        phase=phase,
        members=list(range(n)) if members is None else members,
        cells=list(range(n)),
        done=[True] + [False] * (n - 1),  # the advisor, agent 0, is done: nobody waits for it
        obstacles=[],
        freeways=[],
        last=None,
        final=False,
        deadline_ms=2000,
    ).encode()


@pytest.mark.usefixtures("kernels_cached")
def test_asks_for_received_but_unplayed_steps_are_parked_and_asks_beyond_are_refused() -> None:
    cfg = RunConfig(grid=scale_grid("small"), sharing=SharingConfig(framework="brnes"), episodes=3, seed=1)
    lag = PARK_STEPS + 12  # further behind than the parking room alone allows
    with lone_advisor(cfg, RUN, "lag") as lone:
        advisor = lone.advisor
        ticks = lone.peer.declare_publisher(lone.keys.tick)
        deadline = time.monotonic() + 20
        while advisor._heard == (-1, -1) and time.monotonic() < deadline:  # the link and the subscriber are up
            ticks.put(_tick(cfg, 0, 0, p.PHASE_START))
            time.sleep(0.1)
        for step in range(lag + 1):
            ticks.put(_tick(cfg, 0, step, p.PHASE_STEP))
        while advisor._heard != (0, lag) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert advisor._heard == (0, lag)  # received, every one queued, none played
        assert advisor._at == (-1, -1)

        assert lone.answers(lag) == []  # parked: no answer until the advisor plays that step (the get times out)
        assert advisor.counters.future == 0 and len(advisor._parked) == 1
        assert lone.answers(lag + PARK_STEPS + 5) == []  # beyond any tick it received: refused, as from the future
        assert advisor.counters.future == 1 and len(advisor._parked) == 1


@pytest.mark.usefixtures("kernels_cached")
def test_a_done_advisor_parks_asks_far_past_every_tick_it_heard_up_to_the_tick_bound() -> None:
    """Done, even its tick deliveries may fall behind its peers' asks (11 steps, seen in a full run under load)."""
    cfg = RunConfig(grid=scale_grid("small"), sharing=SharingConfig(framework="brnes"), episodes=3, seed=1)
    with lone_advisor(cfg, RUN, "done") as lone:
        advisor = lone.advisor
        loop = threading.Thread(target=advisor.run, daemon=True)  # its own loop: it plays what it hears
        loop.start()
        ticks = lone.peer.declare_publisher(lone.keys.tick)
        deadline = time.monotonic() + 20
        while advisor._heard == (-1, -1) and time.monotonic() < deadline:
            ticks.put(_tick(cfg, 0, 0, p.PHASE_START, members=[0]))  # no mesh to wait for: it plays alone
            time.sleep(0.1)
        ticks.put(_tick(cfg, 0, 0, p.PHASE_STEP, members=[0]))  # done at step 0: nobody waits for it
        while advisor._at != (0, 0) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert advisor._at == (0, 0) and advisor._heard == (0, 0) and advisor._done

        far = PARK_STEPS + 12  # past every tick it heard, and past what an agent still playing would park
        assert lone.answers(far) == []  # parked: answered when its tick of that step comes
        assert advisor.counters.future == 0 and len(advisor._parked) == 1
        assert lone.answers(DONE_PARK_STEPS + 5) == []  # past any tick an agent takes: refused, as from the future
        assert advisor.counters.future == 1 and len(advisor._parked) == 1
        for step in range(1, far + 1):  # its ticks arrive after all: the parked ask is answered at its step
            ticks.put(_tick(cfg, 0, step, p.PHASE_STEP, members=[0]))
        while advisor._parked and time.monotonic() < deadline:
            time.sleep(0.02)
        assert advisor._parked == [] and advisor._at == (0, far)
        assert advisor.counters.stale == 0  # answered with its row, not as too late
        ticks.put(_tick(cfg, 0, far, p.PHASE_STOP, members=[0]))
        loop.join(timeout=20)
        assert not loop.is_alive()
