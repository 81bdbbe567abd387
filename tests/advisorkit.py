"""One advisor on a real Zenoh session, and a peer session linked to it: for tests of what an advisor answers.

The advisor is a real ``AgentDaemon`` whose main loop runs only if the test starts it (``advisor.run``),
so what it has heard and played is the test's to decide.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from dataclasses import dataclass

import zenoh

from brnes.config import RunConfig
from brnes.daemons import protocol as p
from brnes.daemons.agent import AgentDaemon, honest
from brnes.daemons.join import Joined
from brnes.daemons.zconf import NetOptions, free_tcp_port, open_session
from brnes.learner import Learner


@dataclass
class LoneAdvisor:
    advisor: AgentDaemon
    """Agent 0, honest, of run ``joined.run``."""
    peer: zenoh.Session
    """Another session, linked to the advisor's: it publishes ticks and asks as agent 1."""
    keys: p.Keys
    joined: Joined

    def answers(self, step: int, episode: int = 0) -> list[bytes]:
        """The answers to agent 1's ask for ``(episode, step)`` (a timeout is an error reply, not an answer)."""
        payload = p.Ask(self.joined.run, 1, episode, step, 3, 100).encode()
        replies = self.peer.get(self.keys.advice(0, 1), payload=payload, timeout=0.5)
        return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]


@contextlib.contextmanager
def lone_advisor(cfg: RunConfig, run: str, prefix: str) -> Iterator[LoneAdvisor]:
    """Agent 0 of ``cfg`` in run ``run`` on its own session, a linked peer session; the advisor stopped on exit."""
    swarm, endpoint = f"{prefix}{time.monotonic_ns() % 10**8}", f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = p.Keys(swarm)
    with (
        open_session(NetOptions(swarm=swarm, listen=(endpoint,))) as mine,
        open_session(NetOptions(swarm=swarm, connect=(endpoint,), listen=("tcp/127.0.0.1:0",))) as peer,
    ):
        joined = Joined(run=run, config=cfg, roles=["honest"] * cfg.grid.agents, guests=0)
        advisor = AgentDaemon(mine, keys, honest(0), joined, 0, Learner(cfg, 0))
        try:
            yield LoneAdvisor(advisor, peer, keys, joined)
        finally:
            advisor.stop()
