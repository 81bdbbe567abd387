"""Tallies of the inbound messages a daemon dropped, by reason (kept in the run record)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger("brnes.net")

MALFORMED = "malformed"
"""Not a valid message of its kind (size, msgpack, version, type, a field's type or range)."""
WRONG_RUN = "wrong_run"
"""A valid message of another run (an old swarm of the same name, a restarted one)."""
STALE = "stale"
"""A valid message for a step that is over (late), or one nobody waits for."""
SPOOFED = "spoofed"
"""A payload whose id is not the one its key (the sender's) carries, or an id that may not say what it says."""
REPLAYED = "replayed"
"""A message seen before (ticks only move forward)."""
FUTURE = "future"
"""A valid request for a step this daemon has not reached and is not about to (an insider's flood): refused at once."""
OVERFLOW = "overflow"
"""A valid message over its sender's bounded queue (a member flooding its own key): dropped, the others untouched."""
REASONS = (MALFORMED, WRONG_RUN, STALE, SPOOFED, REPLAYED, FUTURE, OVERFLOW)

_LOG_FIRST = 5
"""How many drops of each reason and kind are logged one by one (then every 1000th)."""


@dataclass
class Counters:
    """Inbound traffic the daemon dropped, by reason (reported in ``summary.json``)."""

    malformed: int = 0
    wrong_run: int = 0
    stale: int = 0
    spoofed: int = 0
    replayed: int = 0
    future: int = 0
    overflow: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)
    """Malformed messages per kind (``tick``, ``pos``, ``ask``, ...)."""
    _seen: dict[tuple[str, str], int] = field(default_factory=dict, repr=False)

    @property
    def total(self) -> int:
        """Every message dropped, whatever the reason."""
        return self.rejected + self.stale

    @property
    def rejected(self) -> int:
        """Messages dropped because something is wrong with them: all but the stale ones.

        Stale ones are apart: a valid message that came after its step was over is the normal cost
        of a lock-step swarm (every peer's position reaches every agent, most of them late), and
        counting them with the rest would hide the one forged message among thousands of late ones.
        """
        return self.malformed + self.wrong_run + self.spoofed + self.replayed + self.future + self.overflow

    def rejected_dict(self) -> dict[str, Any]:
        """For ``summary.json``: the count per reason of rejection (not stale), and the malformed ones per kind."""
        return {
            **{reason: getattr(self, reason) for reason in REASONS if reason != STALE},
            "by_kind": dict(self.by_kind),
        }

    def drop(self, reason: str, kind: str, why: str = "") -> None:
        """Count one dropped ``kind`` message for ``reason`` (one of :data:`REASONS`); log the first few of each.

        Late messages are normal under load, so stale ones are logged at info level rather than as warnings, but
        logged all the same (bounded like the rest): their ``why`` names the sender, so a peer that keeps sending
        messages for steps that are over shows in the log, where the count alone cannot say who it was.
        """
        setattr(self, reason, getattr(self, reason) + 1)
        if reason == MALFORMED:
            self.by_kind[kind] = self.by_kind.get(kind, 0) + 1
        n = self._seen.get((reason, kind), 0) + 1
        self._seen[(reason, kind)] = n
        if n <= _LOG_FIRST or n % 1000 == 0:
            level = logging.INFO if reason == STALE else logging.WARNING
            log.log(
                level,
                "dropped a %s %s message (%d so far)%s",
                reason.replace("_", "-"),
                kind,
                n,
                f": {why}" if why else "",
            )

    def bad(self, kind: str, why: str) -> None:
        """Count one malformed ``kind`` message."""
        self.drop(MALFORMED, kind, why)

    def as_dict(self) -> dict[str, Any]:
        """For ``summary.json``: the count per reason, and the malformed ones per kind."""
        return {**{reason: getattr(self, reason) for reason in REASONS}, "by_kind": dict(self.by_kind)}
