"""Joining a swarm: find its environment and learn the run's config; pick a free guest id."""

from __future__ import annotations

import time
from dataclasses import dataclass

import zenoh

from brnes.config import RunConfig
from brnes.daemons import protocol as p
from brnes.daemons.zconf import NetError
from brnes.errors import BrnesError


@dataclass(frozen=True)
class Joined:
    """What the environment told a newcomer."""

    run: str
    config: RunConfig
    roles: list[str]
    guests: int

    @property
    def limits(self) -> p.Limits:
        """Range limits of this run's messages."""
        return p.Limits.of(self.config, self.guests)


def fetch_config(session: zenoh.Session, keys: p.Keys, timeout: float) -> Joined:
    """Ask the swarm's environment for the run's config, retrying until ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for reply in session.get(keys.config, timeout=1.0):
            if reply.ok is None:
                continue
            try:
                answer = p.ConfigReply.decode(reply.ok.payload.to_bytes())
                return Joined(answer.run, RunConfig.from_dict(answer.config), answer.roles, answer.guests)
            except (p.ProtocolError, BrnesError, TypeError):
                continue  # not a valid environment answer: keep looking
        time.sleep(0.2)
    raise NetError(
        f"no environment answered for swarm {keys.swarm!r} within {timeout:g} s "
        "(is `brnes env` running for that swarm, and is --connect pointing at it?)"
    )


def guest_id(session: zenoh.Session, keys: p.Keys, wanted: int | None, kind: str) -> int:
    """Ask the environment for an id: ``wanted``, or (guests) the lowest free one; a clear error if refused."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        for reply in session.get(keys.join, payload=p.encode_join(kind, -1 if wanted is None else wanted), timeout=2.0):
            if reply.ok is None:
                continue
            try:
                agent, reason = p.decode_joined(reply.ok.payload.to_bytes())
            except p.ProtocolError:
                continue
            if agent < 0:
                raise NetError(f"swarm {keys.swarm!r} refused {'the' if kind == 'agent' else 'a'} {kind}: {reason}")
            return agent
        time.sleep(0.2)
    raise NetError(f"the environment of swarm {keys.swarm!r} did not hand out a guest id")
