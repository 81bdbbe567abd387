"""Joining a swarm: find its environment and learn the run's config; settle an id (an agent's own, or a guest slot)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import zenoh

from brnes.config import RunConfig
from brnes.daemons import protocol as p
from brnes.daemons.zconf import NetError
from brnes.errors import BrnesError, SettingsError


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
            except p.VersionError as e:
                raise NetError(
                    f"the environment of swarm {keys.swarm!r} speaks protocol version {e.version!r}, this brnes "
                    f"speaks {p.PROTOCOL_VERSION}: run the same brnes release on every machine of the swarm"
                ) from None
            except (p.ProtocolError, BrnesError, TypeError):
                continue  # not a valid environment answer: keep looking
        time.sleep(0.2)
    raise NetError(
        f"no environment answered for swarm {keys.swarm!r} within {timeout:g} s "
        "(is `brnes env` running for that swarm, and does the connect endpoint point at it?)"
    )


def guest_id(session: zenoh.Session, keys: p.Keys, wanted: int | None, kind: str) -> int:
    """Ask the environment for an id: ``wanted``, or (guests) the lowest free one; a clear error if refused.

    A refused ``wanted`` id is a :class:`SettingsError` of the ``agent`` setting (taken, or outside
    the slots of its kind); no free guest slot, or no answer, a :class:`NetError`.
    """
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        # The id wanted is in the key too: in a secured swarm the ACL lets agent-K ask for K alone.
        key = keys.join(p.ANY_ID if wanted is None else wanted)
        for reply in session.get(key, payload=p.encode_join(kind, -1 if wanted is None else wanted), timeout=2.0):
            if reply.ok is None:
                continue
            try:
                agent, reason = p.decode_joined(reply.ok.payload.to_bytes())
            except p.ProtocolError:
                continue
            if agent < 0:
                refused = f"swarm {keys.swarm!r} refused {'the' if kind == 'agent' else 'a'} {kind}: {reason}"
                if wanted is None:
                    raise NetError(refused)
                raise SettingsError(refused, field="agent")
            return int(agent)
        time.sleep(0.2)
    raise NetError(f"the environment of swarm {keys.swarm!r} did not hand out a guest id")


class IdSource(Protocol):
    """Where an agent's id comes from, and what it tells the environment about itself."""

    def acquire(self, session: zenoh.Session, keys: p.Keys, joined: Joined) -> int:
        """The agent's id in the run ``joined`` (the environment settles it); a clear error if there is none."""
        ...

    def hello(self, run: str, me: int) -> p.Hello | None:
        """What a guest says it is before it joins (``None``: an agent of the run says nothing)."""
        ...


@dataclass(frozen=True)
class OwnId:
    """An honest agent's id: fixed, one of the run's ``0..N-1`` that nobody holds (the environment says which are)."""

    agent: int

    def acquire(self, session: zenoh.Session, keys: p.Keys, joined: Joined) -> int:
        """``agent``, once it is known to be in range and free."""
        n = joined.config.grid.agents
        if not 0 <= self.agent < n:
            raise SettingsError(f"{self.agent} is outside 0..{n - 1} for swarm {keys.swarm!r}", field="agent")
        return guest_id(session, keys, self.agent, "agent")

    def hello(self, run: str, me: int) -> p.Hello | None:
        """Nothing: the run's own agents need no introduction."""
        return None


@dataclass(frozen=True)
class GuestSlot:
    """A guest's id, granted by the environment (``wanted``, else its lowest free guest slot), and its ``hello``.

    ``target`` is the agent it is after (``-1``: none); ``target_needed``, when set, says why
    it must name one (checked against the run before a slot is asked for).
    """

    kind: str
    strategy: str
    target: int = -1
    body: bool = True
    wanted: int | None = None
    target_needed: str = ""

    def acquire(self, session: zenoh.Session, keys: p.Keys, joined: Joined) -> int:
        """A guest slot, once ``target`` is known to be an agent of the run."""
        n = joined.config.grid.agents
        if self.target_needed and not 0 <= self.target < n:
            raise SettingsError(f"{self.target_needed} (0..{n - 1}), got {self.target}", field="target")
        if self.target >= n:
            raise SettingsError(f"must be an agent id in 0..{n - 1}, or -1 for none, got {self.target}", field="target")
        return guest_id(session, keys, self.wanted, self.kind)

    def hello(self, run: str, me: int) -> p.Hello:
        """Its kind, strategy and target, and whether it wants a body on the grid."""
        return p.Hello(run, me, self.kind, self.strategy, self.target, self.body)
