"""The records a guest of a swarm (``brnes spy``, ``brnes rogue``) keeps in its own folder.

Paths come from :class:`brnes.records.layout.GuestLayout`. Every file is written atomically
(a temporary name, then a rename), and a spy's ``summary.json`` is written first with the
status ``running`` and last with ``complete``, ``interrupted`` or ``failed``
(:mod:`brnes.records.runfolder`'s status constants), so a folder whose summary says
``complete`` is whole.
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from brnes.records.layout import GuestLayout
from brnes.records.runfolder import (
    STATUS_COMPLETE,
    STATUS_FAILED,
    STATUS_INTERRUPTED,
    STATUS_RUNNING,
    RunFolderError,
    atomic_savez,
    atomic_write_json,
)

SPY_COLUMNS = (
    "episode",
    "predictions",
    "hits",
    "success_rate",
    "queries",
    "answers",
    "distinct_answers",
    "states_known",
)
"""The columns of ``spy.csv``, in order."""

GUEST_STATUSES = (STATUS_RUNNING, STATUS_COMPLETE, STATUS_INTERRUPTED, STATUS_FAILED)


def _folder(root: Path) -> GuestLayout:
    """The layout of ``root``, created if need be (a clear error, naming the ``out`` setting, if it cannot be)."""
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunFolderError(f"cannot write to {root}: {e.strerror or e}", field="out") from e
    return GuestLayout(root)


class SpyRecord:
    """A spy's folder: ``config.json`` at joining, a ``spy.csv`` row per episode, ``rebuilt.npz``, ``summary.json``."""

    def __init__(self, root: Path) -> None:
        self.layout = _folder(root)

    def start(self, meta: Mapping[str, Any]) -> None:
        """What the spy attacks (swarm, run, id, target, the swarm's config); its summary says ``running``."""
        started = time.time()
        atomic_write_json(self.layout.config, {"kind": "spy", **meta, "started": started})
        atomic_write_json(self.layout.summary, {"status": STATUS_RUNNING, "started": started})

    def episode(self, row: Mapping[str, Any]) -> None:
        """Append one episode's row (the :data:`SPY_COLUMNS`) to ``spy.csv``, the header first in a new file."""
        path = self.layout.spy_csv
        new = not path.exists()
        with path.open("a", newline="") as f:
            writer = csv.writer(f)
            if new:
                writer.writerow(SPY_COLUMNS)
            writer.writerow([row[k] for k in SPY_COLUMNS])

    def finish(self, status: str, totals: Mapping[str, Any], rebuilt: tuple[np.ndarray, np.ndarray] | None) -> None:
        """``rebuilt.npz`` (the rebuilt table ``q``, the ``answers`` per state), then ``summary.json`` (``status``)."""
        if status not in GUEST_STATUSES:
            raise ValueError(f"status {status!r} is not one of {GUEST_STATUSES}")
        if rebuilt is not None:
            q, answers = rebuilt
            atomic_savez(self.layout.rebuilt, q=q, answers=answers)
        atomic_write_json(self.layout.summary, {"status": status, "finished": time.time(), **totals})


class RogueRecord:
    """A rogue's ``rogue.json``, rewritten whole (atomically) as the attack goes on; nothing at all without a folder."""

    def __init__(self, root: Path | None) -> None:
        self.layout = None if root is None else _folder(root)

    def write(self, record: Mapping[str, Any]) -> None:
        """Replace ``rogue.json`` with ``record`` (and the time it was written, ``updated``)."""
        if self.layout is not None:
            atomic_write_json(self.layout.rogue, {**record, "updated": time.time()})


def read_guest_summary(root: Path) -> dict[str, Any]:
    """A guest folder's ``summary.json``; a clear error if it is missing or malformed."""
    path = GuestLayout(root).summary
    try:
        summary = json.loads(path.read_text())
    except FileNotFoundError:
        raise RunFolderError(f"{root}: no guest record here ({path.name} missing)") from None
    except json.JSONDecodeError as e:
        raise RunFolderError(f"{path}: malformed JSON ({e})") from e
    if not isinstance(summary, dict):
        raise RunFolderError(f"{path}: not a summary")
    return summary
