"""The event log of a swarm run (``events.jsonl``): one JSON object per line, flushed as it happens.

The environment daemon writes it; launchers, tests and reports read it. Readiness of a swarm
is read from here (``env-up``, then ``alive`` per agent), never from log wording.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from types import TracebackType
from typing import Any, TextIO

# Event names (the ``event`` field); docs/protocol.md lists their fields.
ENV_UP = "env-up"
RESUMED = "resumed"
ALIVE = "alive"
GONE = "gone"
EPISODE = "episode"
MISSED = "missed"
NOT_READY = "not-ready"
LEFT = "left"
NO_REPORT = "no-report"
GUEST_ID = "guest-id"
GUEST = "guest"


class EventLog:
    """Appends events to ``path``; each line is written and flushed at once (a crash loses none)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: TextIO | None = path.open("a")

    def write(self, event: str, **fields: Any) -> dict[str, Any]:
        """Append one event (with the wall-clock ``time``); return the record written."""
        record = {"time": round(time.time(), 3), "event": event, **fields}
        if self._file is not None:
            self._file.write(json.dumps(record) + "\n")
            self._file.flush()
        return record

    def close(self) -> None:
        """Close the file (later writes are dropped)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()


def read_events(path: Path) -> list[dict[str, Any]]:
    """Every complete event in ``path`` so far (a half-written last line is skipped); ``[]`` if there is no file."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    out = []
    for line in text.splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if isinstance(record, dict):
            out.append(record)
    return out
