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

import logging
import queue
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Generic, Protocol, TypeVar

import zenoh

from brnes.daemons import protocol as p
from brnes.daemons.counters import MALFORMED, OVERFLOW, SPOOFED, WRONG_RUN, Counters

log = logging.getLogger(__name__)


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
        if self.too_big(kind, data):
            return None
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

    def too_big(self, kind: str, data: bytes) -> bool:
        """Whether ``data`` is over what a ``kind`` message of this run can need; then it is counted, never decoded."""
        cap = self.lim.message_bytes(kind)
        if len(data) <= cap:
            return False
        self.counters.drop(MALFORMED, kind, f"{len(data)} bytes is over the {cap}-byte limit of a {kind} in this run")
        return True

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


class RawInbox(Generic[M]):
    """Raw messages a receive callback hands over, decoded later on the daemon's own thread.

    A Zenoh callback only copies the payload into the sender's bounded slot (the sender is the
    id in the key, which the access control checked), never decodes it: a message built to be
    costly to decode costs the daemon's thread, not the receive thread every link shares; one over
    ``max_bytes`` is refused (counted as malformed) before it is kept at all. Each
    sender has its own bound, so a member flooding its own key fills only its own slot: what is
    over it is dropped and counted as :data:`OVERFLOW`, and the other senders' messages wait
    untouched. :meth:`get` takes the senders in turn.
    """

    def __init__(
        self, inbound: Inbound, kind: str, decode: Callable[[bytes, p.Limits], M], max_bytes: int, per_sender: int = 4
    ) -> None:
        self.inbound, self.kind, self.decode, self.per_sender = inbound, kind, decode, per_sender
        self.max_bytes = max_bytes
        self._slots: dict[int | None, deque[tuple[bytes, str]]] = {}
        self._turn: deque[int | None] = deque()  # senders with something waiting, in the order to serve them
        self._cv = threading.Condition()

    def callback(self, sample: zenoh.Sample) -> None:
        """The subscriber callback: keep the raw payload, or drop and count it if its sender's slot is full."""
        key = str(sample.key_expr)
        sender = self.inbound.keys.agent_of(key)
        if sender is not None and not 0 <= sender <= self.inbound.lim.max_id:
            # No slot for an id the run does not have (unsecured, anyone may put on any key): the slots stay bounded.
            self.inbound.counters.drop(MALFORMED, self.kind, f"sender {sender} is not an id of this run")
            return
        data = sample.payload.to_bytes()
        if len(data) > self.max_bytes:  # refused at once: never held, never decoded
            self.inbound.counters.drop(
                MALFORMED, self.kind, f"{len(data)} bytes is over the {self.max_bytes}-byte limit"
            )
            return
        with self._cv:
            slot = self._slots.setdefault(sender, deque())
            full = len(slot) >= self.per_sender
            if not full:
                if not slot:
                    self._turn.append(sender)
                slot.append((data, key))
                self._cv.notify()
        if full:
            self.inbound.counters.drop(OVERFLOW, self.kind, f"from {sender}, over {self.per_sender} queued")

    def get(self, timeout: float) -> M:
        """The next checked message (decoded here, on the caller's thread); :class:`queue.Empty` after ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            with self._cv:
                while not self._turn:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise queue.Empty
                    self._cv.wait(left)
                sender = self._turn.popleft()
                slot = self._slots[sender]
                data, key = slot.popleft()
                if slot:
                    self._turn.append(sender)
            msg = self.inbound.read(self.kind, self.decode, data, key)  # counted there if dropped
            if msg is not None:
                return msg
            if time.monotonic() >= deadline:  # a sender that keeps its slot full of bad ones cannot hold the caller
                raise queue.Empty
