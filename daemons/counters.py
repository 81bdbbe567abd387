"""Tallies of the inbound messages a daemon dropped, by reason (kept in the run record)."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

log = logging.getLogger("brnes.net")


@dataclass
class Counters:
    """Inbound traffic the daemon dropped, by reason (reported in ``summary.json``)."""

    malformed: int = 0
    wrong_run: int = 0
    stale: int = 0
    spoofed: int = 0
    replayed: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)

    @property
    def total(self) -> int:
        """Every message dropped, whatever the reason."""
        return self.malformed + self.wrong_run + self.stale + self.spoofed + self.replayed

    def bad(self, kind: str, why: str) -> None:
        """Count one dropped message and log the first few of each kind."""
        self.malformed += 1
        n = self.by_kind.get(kind, 0) + 1
        self.by_kind[kind] = n
        if n <= 5 or n % 1000 == 0:
            log.warning("dropped a malformed %s message (%d so far): %s", kind, n, why)
