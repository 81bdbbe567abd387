"""Which ticks an agent takes: forward only, within bounds, and back on track after a forged one.

A tick's :attr:`brnes.daemons.protocol.Tick.order` is ``(epoch, episode, phase rank, step)``.
The environment only ever moves it forward, and by small amounts: within an epoch, ``start``,
steps ``0, 1, ...``, ``end``, then the next episode's ``start``; a restarted environment
begins the next epoch (exactly one more) with a ``start``, from its last complete episode
(so the episode may go back). An agent that took any tick greater than the last one was
stalled for good by a single forged tick of epoch 1 000 000 in an unsecured swarm: every
genuine tick after it looked like a replay.

:class:`TickGate` keeps two rules:

- **Bounded acceptance.** After the last accepted order, a tick is taken only if it could be
  the environment's next one, give or take lost ticks: at most one epoch ahead (and then a
  ``start``, or the ``stop`` of a run already complete), at most one episode ahead, at most
  :data:`STEP_BOUND` steps ahead. Anything further is refused as from the future.
- **Recovery.** A forged tick inside those bounds is taken (nothing tells it from the
  environment's) and raises the baseline: the genuine ticks after it then look like replays.
  When :data:`RECOVER_AFTER` refused ticks in a row, with no accepted one between them, form
  a forward sequence of their own (each admissible after the one before), they are what the
  environment is sending: the gate takes the last of them as its new baseline. The same
  rule takes an agent back after a gap longer than the bounds (a long outage): the ticks
  after it are refused as from the future, and are consistent among themselves.

A lone replayed or forged tick never moves the gate; it takes :data:`RECOVER_AFTER` of them,
in order, and the next genuine ticks undo it the same way.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import ClassVar

Order = tuple[int, int, int, int]
"""``(epoch, episode, phase rank, step)``: :attr:`brnes.daemons.protocol.Tick.order`."""

STEP_BOUND = 50
"""How many steps ahead of the last accepted tick a tick of the same episode may be.

Ticks are lost when an agent stalls or its link drops: the environment goes on, one step
per deadline, without it. 50 steps is 50 deadlines (a minute or more at the defaults) of
outage taken without question; a longer one is taken up by recovery after
:data:`RECOVER_AFTER` ticks. A forged step far ahead is refused either way.
"""
RECOVER_AFTER = 3
"""Consecutive refused ticks, consistent among themselves, that make the gate follow them.

Three: one forged or replayed tick (or two) never moves the gate, and an agent stopped by an
in-bounds forged tick is back at the environment's third tick after it.
"""

_START = 0  # the phase ranks of brnes.daemons.protocol (a tick's order carries the rank, not the name)
_STOP = 3


@dataclass(frozen=True)
class Verdict:
    """What the gate made of a tick: ``kind`` is :attr:`ACCEPT`, :attr:`REPLAY` or :attr:`FUTURE`."""

    ACCEPT: ClassVar[str] = "accept"
    REPLAY: ClassVar[str] = "replay"
    """Not after the last accepted tick: a duplicate, a replay, or a genuine tick after an in-bounds forged one."""
    FUTURE: ClassVar[str] = "future"
    """After it, but further than the environment could have gone (see :func:`ahead`)."""

    kind: str
    why: str = ""
    """For a refusal, what is wrong with it; for a recovery, which baseline was given up."""
    replaced: Order | None = None
    """On a recovery, the baseline this tick replaced (a forged tick's order, or where a gap began)."""


def ahead(last: Order, order: Order) -> str:
    """Why ``order`` cannot be the environment's next tick after ``last`` (too far ahead), or "" if it can.

    ``order`` must already be greater than ``last``.
    """
    epoch, episode, rank, step = order
    if epoch > last[0] + 1:
        return f"epoch {epoch} is more than one restart after {last[0]}"
    if epoch == last[0] + 1:
        if rank not in (_START, _STOP):
            return f"epoch {epoch} (a restart) must begin with a start tick"
        if episode > last[1] + 1:
            return f"a restart resumes at most at episode {last[1] + 1}, not {episode}"
        return _steps_from(0, step)
    if episode > last[1] + 1:
        return f"episode {episode} is more than one after {last[1]}"
    if episode == last[1] + 1:
        return _steps_from(0, step)
    return _steps_from(last[3], step)


def _steps_from(base: int, step: int) -> str:
    return f"step {step} is more than {STEP_BOUND} steps after {base}" if step > base + STEP_BOUND else ""


def admissible(last: Order, order: Order) -> bool:
    """Whether ``order`` could be the environment's next tick after ``last``: forward, and within the bounds."""
    return order > last and not ahead(last, order)


REMEMBER = 4096
"""Accepted orders remembered, to tell a replay from the environment's own ticks after a forgery."""


class TickGate:
    """Decides, tick by tick, which ones an agent takes (the module's rules); not thread-safe: call it under a lock."""

    def __init__(self) -> None:
        self.last: Order | None = None
        """The last accepted order (``None`` before the first tick)."""
        self._refused: list[Order] = []
        """Refused ticks since the last accepted one, when they form a forward sequence of their own."""
        self._taken: set[Order] = set()
        self._taken_order: deque[Order] = deque()
        """The last :data:`REMEMBER` accepted orders: a tick among them again is a replay, never a recovery."""

    def admit(self, order: Order) -> Verdict:
        """Take ``order`` or refuse it; a refused one may, with the ones before it, make the gate recover."""
        last = self.last
        if last is None:  # the first tick this agent sees: it may join mid-run, anywhere
            return self._accept(order)
        if order <= last:
            verdict = Verdict(Verdict.REPLAY, f"order {order} is not after {last}")
        else:
            why = ahead(last, order)
            if not why:
                return self._accept(order)
            verdict = Verdict(Verdict.FUTURE, f"order {order} after {last}: {why}")
        return self._refuse(order, verdict)

    def _accept(self, order: Order, replaced: Order | None = None, why: str = "") -> Verdict:
        self.last = order
        self._refused.clear()
        self._taken.add(order)
        self._taken_order.append(order)
        if len(self._taken_order) > REMEMBER:
            self._taken.discard(self._taken_order.popleft())
        return Verdict(Verdict.ACCEPT, why, replaced)

    def _refuse(self, order: Order, verdict: Verdict) -> Verdict:
        """Keep ``order`` in the run of refusals (or start a new one with it); recover when the run is long enough.

        A tick this gate already took is a replay of the run's own traffic: it never counts towards a
        recovery (genuine ticks after a forged one are ticks it has not seen yet).
        """
        if order in self._taken:
            return verdict
        if self._refused and admissible(self._refused[-1], order):
            self._refused.append(order)
        else:
            self._refused = [order]
        if len(self._refused) < RECOVER_AFTER:
            return verdict
        replaced, first = self.last, self._refused[0]
        why = f"{RECOVER_AFTER} ticks in order from {first} to {order} did not follow {replaced}"
        return self._accept(order, replaced, why)
