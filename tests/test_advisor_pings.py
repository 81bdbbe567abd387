"""An advisor answers a ping of its own run with a pong, and refuses one of another run (counted ``wrong_run``).

The pinger checks a pong's run anyway (a pong of another run proves nothing about this swarm's
link), so the advisor need not tell a stranger its run id. The advisor is a real ``AgentDaemon`` on a
real Zenoh session; the pinger is another session on loopback, asking on the key an agent pings.
"""

from __future__ import annotations

import time

import pytest
from advisorkit import lone_advisor

from brnes.config import RunConfig, SharingConfig, scale_grid
from brnes.daemons import protocol as p

RUN = "pings000001"


@pytest.mark.usefixtures("kernels_cached")
def test_a_ping_of_another_run_gets_no_pong_and_is_counted() -> None:
    cfg = RunConfig(grid=scale_grid("small"), sharing=SharingConfig(framework="brnes"), episodes=1, seed=1)
    with lone_advisor(cfg, RUN, "ping") as lone:
        keys, peer, advisor = lone.keys, lone.peer, lone.advisor

        def pongs(run: str) -> list[p.Pong]:
            replies = peer.get(keys.advice(0, 1), payload=p.encode("ping", run=run, id=1), timeout=2.0)
            return [p.Pong.decode(r.ok.payload.to_bytes(), lone.joined.limits) for r in replies if r.ok is not None]

        deadline = time.monotonic() + 20
        answered = pongs(RUN)
        while not answered and time.monotonic() < deadline:  # until the link and the queryable are up
            answered = pongs(RUN)
        assert answered == [p.Pong(RUN, 0)]
        assert pongs("another0001") == []
        assert advisor.counters.wrong_run == 1 and advisor.counters.rejected == 1  # that one, nothing else
