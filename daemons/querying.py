"""Asking for advice: many requests at once, every reply checked."""

from __future__ import annotations

from collections.abc import Hashable
from typing import TypeVar

import zenoh

from brnes.daemons import protocol as p
from brnes.daemons.inbound import Inbound

T = TypeVar("T", bound=Hashable)


def gather_advice(
    session: zenoh.Session, requests: list[tuple[T, str, bytes]], timeout: float, inbound: Inbound
) -> list[tuple[T, p.Advice]]:
    """Send every ``(tag, key, payload)`` request at once, then collect the valid ``advice`` replies by tag.

    All gets go out before any reply is awaited, so the wait is the slowest advisor's, not
    the sum; every reply goes through ``inbound`` (malformed, other runs' and replies whose id
    is not the replier's key's are counted and dropped).
    """
    pending = [(tag, session.get(key, payload=payload, timeout=timeout)) for tag, key, payload in requests]
    out: list[tuple[T, p.Advice]] = []
    for tag, replies in pending:
        for reply in replies:
            if reply.ok is None:
                continue
            advice = inbound.read("advice", p.Advice.decode, reply.ok.payload.to_bytes(), str(reply.ok.key_expr))
            if advice is not None:
                out.append((tag, advice))
    return out
