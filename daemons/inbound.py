"""One way in for every message a daemon receives: decode, validate, check the run and the sender, count the drops.

The environment, the agents, the spy and the monitor all read through :class:`Inbound`, so a
message is judged the same way everywhere: it must decode into a valid message of its kind
(:mod:`brnes.daemons.protocol` checks every field against the run's :class:`~brnes.daemons.protocol.Limits`),
be of this run, and, when its key carries an agent id (``brnes/<swarm>/agent/<id>/...``), name
that same id as its sender: an id inside a payload is whatever the sender wrote, the key is what
the access control checked. Whatever fails is counted in :class:`~brnes.daemons.counters.Counters`
by reason, and the first few of each kind are logged.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, TypeVar

import zenoh

from brnes.daemons import protocol as p
from brnes.daemons.counters import MALFORMED, SPOOFED, WRONG_RUN, Counters


class RunMessage(Protocol):
    """A message of a run: it carries the run's id."""

    @property
    def run(self) -> str:
        """The run it belongs to."""
        ...


M = TypeVar("M", bound=RunMessage)


def sender_of(msg: RunMessage) -> int | None:
    """The id a message says it comes from (``None`` for the environment's)."""
    if isinstance(msg, p.Ask):
        return msg.advisee
    if isinstance(msg, p.Advice):
        return msg.advisor
    if isinstance(msg, p.Position | p.Act | p.Report | p.Hello):
        return msg.agent
    return None


class Inbound:
    """The inbound checks of one daemon in one run (``run`` may be set once the daemon has joined)."""

    def __init__(self, keys: p.Keys, lim: p.Limits, run: str, counters: Counters | None = None) -> None:
        self.keys = keys
        self.lim = lim
        self.run = run
        self.counters = counters if counters is not None else Counters()

    def read(self, kind: str, decode: Callable[[bytes, p.Limits], M], data: bytes, key: str | None = None) -> M | None:
        """The checked message in ``data`` (received on ``key``, if it came on one that names its sender), or ``None``.

        ``None`` means it was dropped, and counted: malformed, of another run, or spoofed (the
        key's id is not the payload's).
        """
        try:
            msg = decode(data, self.lim)
        except p.ProtocolError as e:
            self.counters.drop(MALFORMED, kind, str(e))
            return None
        if msg.run != self.run:
            self.counters.drop(WRONG_RUN, kind, f"run {msg.run!r}")
            return None
        if key is not None:
            keyed = self.keys.agent_of(key)
            said = sender_of(msg)
            if keyed is not None and said is not None and keyed != said:
                self.counters.drop(SPOOFED, kind, f"id {said} on the key of agent {keyed}")
                return None
        return msg

    def sample(self, kind: str, decode: Callable[[bytes, p.Limits], M], sample: zenoh.Sample) -> M | None:
        """:meth:`read` for a publication: its payload, checked against the key it came on."""
        return self.read(kind, decode, sample.payload.to_bytes(), str(sample.key_expr))

    def subscriber(
        self, kind: str, decode: Callable[[bytes, p.Limits], M], sink: Callable[[M], None]
    ) -> Callable[[zenoh.Sample], None]:
        """A subscriber callback: every message that passes :meth:`sample` goes to ``sink`` (which must not block)."""

        def handle(sample: zenoh.Sample) -> None:
            msg = self.sample(kind, decode, sample)
            if msg is not None:
                sink(msg)

        return handle
