"""Asking for advice: many requests at once, every reply checked."""

from __future__ import annotations

from collections.abc import Callable, Hashable
from typing import TypeVar

import zenoh

from brnes.daemons import protocol as p

T = TypeVar("T", bound=Hashable)


def gather_advice(
    session: zenoh.Session, requests: list[tuple[T, str, bytes]], timeout: float, lim: p.Limits, on_bad: Callable[[str], None]
) -> list[tuple[T, p.Advice]]:
    """Send every ``(tag, key, payload)`` request at once, then collect the valid ``advice`` replies by tag.

    All gets go out before any reply is awaited, so the wait is the slowest advisor's, not
    the sum; malformed replies go to ``on_bad`` and are dropped.
    """
    pending = [(tag, session.get(key, payload=payload, timeout=timeout)) for tag, key, payload in requests]
    out: list[tuple[T, p.Advice]] = []
    for tag, replies in pending:
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                out.append((tag, p.Advice.decode(reply.ok.payload.to_bytes(), lim)))
            except p.ProtocolError as e:
                on_bad(str(e))
    return out
