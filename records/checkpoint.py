"""Agent checkpoints on disk: written atomically at every episode end, read back with every field checked.

A checkpoint is one ``.npz``: the arrays of :meth:`brnes.learner.Learner.checkpoint` plus a
JSON ``meta`` entry (run id, agent, episode, budgets, generator states; the noise stream's unread
uniforms are not stored but drawn again from its generator's state, see ``UniformStream.state``).
It is written to a temporary file and renamed, so a crash mid-write leaves the previous checkpoint
whole; a file that is truncated, corrupt, of another run or of another agent is refused with a
message that says so, never taken for a fresh start.

Each array's shape and type are read from its ``.npy`` header before the array itself: a file
may declare a table of 2^40 elements in a few hundred bytes, and reading it would end in a
``MemoryError`` (or the machine swapping) instead of an error that names the file. A Q-table
holding NaN or infinity is refused too: it would silently poison every step it is read at.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from brnes.errors import BrnesError
from brnes.records.runfolder import atomic_savez

CHECKPOINT_VERSION = 4
"""3: the advisee's reputations of its advisors (``trust_*``) joined the checkpoint (issue 17). 4: the noise
stream's unread uniforms (``pending``) left it, for the state to draw them again from (``meta["stream"]``)."""
DEFAULT_MAX_ELEMENTS = 1 << 26
"""Elements any one array may declare when the caller does not know the run's sizes (512 MB of float64).

Far above any grid this project runs (the large scale's tables are 3600 elements), far below
what would exhaust memory: it turns a forged header into a clear error, whoever reads the file.
"""
_NUMERIC = "biuf"
"""The dtype kinds a checkpoint holds (bool, integers, floats), each at most 8 bytes an element."""
_META_BYTES = 4 << 20
"""The largest ``meta`` text (numpy stores 4 bytes a character): generator states and counts take a few KB."""
_TABLES = ("q", "visits", "version")
_GROUPS = {
    "ledger": ("requesters", "spent", "versions", "answers"),
    "trust": ("advisors", "reputation", "pending", "waiting", "own"),
}
"""The checkpoint's groups of arrays (``Learner.checkpoint()["ledger"]``, ...), stored as ``ledger_requesters``, ..."""
_ARRAYS = (*_TABLES, *(f"{group}_{key}" for group, keys in _GROUPS.items() for key in keys))
"""Every array of the file: the tables, then each group's."""


class CheckpointError(BrnesError):
    """A checkpoint cannot be read or does not belong here; the text says which file and why."""


def checkpoint_path(folder: Path, agent: int) -> Path:
    """Where agent ``agent``'s checkpoint lives in ``folder``."""
    return folder / f"agent-{agent}.npz"


def save_checkpoint(path: Path, checkpoint: dict[str, Any], run_id: str) -> None:
    """Write ``checkpoint`` (from ``Learner.checkpoint``) for run ``run_id`` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    stream = checkpoint["stream"]
    meta = {
        "format": CHECKPOINT_VERSION,
        "run": run_id,
        "agent": checkpoint["agent"],
        "episode": checkpoint["episode"],
        "ask_budget": checkpoint["ask_budget"],
        "give_budget": checkpoint["give_budget"],
        "stream": stream,
        "guest_noise": checkpoint["guest_noise"],
    }
    # Uncompressed: every agent writes one per episode between two episodes, on the swarm's critical path, and
    # compressing cost ~4 ms of CPU each for a few % smaller files.
    arrays = {name: checkpoint[name] for name in _TABLES}
    for group, keys in _GROUPS.items():
        arrays.update({f"{group}_{key}": checkpoint[group][key] for key in keys})
    atomic_savez(path, compressed=False, meta=np.array(json.dumps(meta)), **arrays)


def _caps(max_elements: int | None, max_requesters: int | None) -> dict[str, int]:
    """The most elements each array of a checkpoint may declare, given the run's table and requester counts.

    The tables (``q``, ``visits``, ``version``) are at most the run's Q-table; the ledger holds
    one such table per requester.
    Unknown sizes fall back to :data:`DEFAULT_MAX_ELEMENTS`.
    """
    table = DEFAULT_MAX_ELEMENTS if max_elements is None else max_elements
    requesters = DEFAULT_MAX_ELEMENTS if max_requesters is None else max_requesters
    per_requester = min(DEFAULT_MAX_ELEMENTS, table * requesters)
    return {
        "q": table,
        "visits": table,
        "version": table,
        "ledger_requesters": requesters,
        "ledger_spent": requesters,
        "ledger_versions": per_requester,
        "ledger_answers": per_requester,
        # The reputations hold one entry per advisor (agents and guests: as many as may ask) and one table each.
        "trust_advisors": requesters,
        "trust_reputation": requesters,
        "trust_pending": per_requester,
        "trust_waiting": per_requester,
        "trust_own": table,
        "meta": 1,
    }


def _declared(path: Path, caps: dict[str, int]) -> str:
    """Why an array of the ``.npz`` in ``path`` declares more than ``caps`` allows, from its header alone ("" if none).

    Only the few bytes of each ``.npy`` header are read (its magic, shape and dtype), never the
    data: a header can claim any shape, so it is checked before numpy allocates that shape.
    A missing entry or a damaged header raises what :func:`numpy.load` would (the caller's
    "corrupt or truncated").
    """
    with zipfile.ZipFile(path) as archive:
        present = set(archive.namelist())
        for name, cap in caps.items():
            if f"{name}.npy" not in present and name != "meta":
                continue  # said after the format check: an older format lacks the newer arrays
            with archive.open(f"{name}.npy") as f:
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                elif version == (2, 0):
                    shape, _, dtype = np.lib.format.read_array_header_2_0(f)
                else:  # numpy's savez writes 1.0 (2.0 for huge headers); anything else was not written by it
                    raise ValueError(f"{name}.npy has .npy format {version}")
            count = int(np.prod(shape, dtype=object))  # in Python integers: a forged shape cannot overflow
            if name == "meta":
                if dtype.kind != "U" or dtype.itemsize > _META_BYTES:
                    return f"its {name} has type {dtype}, not a text of at most {_META_BYTES // 4} characters"
            elif dtype.kind not in _NUMERIC or dtype.itemsize > 8:
                return f"its {name} has type {dtype}, not a number"
            if count > cap:
                return f"its {name} declares shape {tuple(shape)} ({count} elements), more than the {cap} allowed"
    return ""


def load_checkpoint(
    path: Path,
    *,
    run_id: str,
    agent: int,
    max_elements: int | None = None,
    max_requesters: int | None = None,
) -> dict[str, Any]:
    """The checkpoint in ``path`` as ``Learner.restore`` takes it, checked to be run ``run_id``'s agent ``agent``'s.

    ``max_elements`` is the run's Q-table size (cells x actions) and ``max_requesters`` how many
    ids may ask (agents and guests): no array may declare more than the run needs, checked from
    the headers before anything is read. Without them, :data:`DEFAULT_MAX_ELEMENTS` bounds each.
    Errors name the ``checkpoint_dir`` setting: the folder the agent was told to keep its checkpoints in.
    """
    field = "checkpoint_dir"
    oversized = ""
    try:
        oversized = _declared(path, _caps(max_elements, max_requesters))
        if not oversized:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in _ARRAYS if name in data.files}
                meta = json.loads(str(data["meta"]))
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path}: no such file", field=field) from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise CheckpointError(
            f"checkpoint {path} is corrupt or truncated ({type(e).__name__}: {e}); "
            "move it away to start this agent from nothing",
            field=field,
        ) from e
    if oversized:
        raise CheckpointError(
            f"checkpoint {path} does not fit this run: {oversized}; move it away to start this agent from nothing",
            field=field,
        )
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_VERSION:
        why = f"checkpoint {path}: not a BRNES agent checkpoint of format {CHECKPOINT_VERSION}"
        if isinstance(meta, dict) and isinstance(meta.get("format"), int) and meta["format"] < CHECKPOINT_VERSION:
            why += f" (it is of format {meta['format']}, written by an older release: move it away to start afresh)"
        raise CheckpointError(why, field=field)
    missing = [name for name in _ARRAYS if name not in arrays]
    if missing:
        raise CheckpointError(
            f"checkpoint {path} is corrupt or truncated (no {missing[0]}); "
            "move it away to start this agent from nothing",
            field=field,
        )
    if meta.get("run") != run_id:
        raise CheckpointError(
            f"checkpoint {path} is of run {meta.get('run')}, not of this run {run_id}: "
            "move it away, or give this agent another checkpoint folder",
            field=field,
        )
    if meta.get("agent") != agent:
        raise CheckpointError(f"checkpoint {path} is agent {meta.get('agent')}'s, not agent {agent}'s", field=field)
    if not np.isfinite(arrays["q"]).all():
        raise CheckpointError(
            f"checkpoint {path}: its Q-table is not finite ({int((~np.isfinite(arrays['q'])).sum())} NaN or "
            "infinite values); move it away to start this agent from nothing",
            field=field,
        )
    try:
        return {
            "agent": int(meta["agent"]),
            "episode": int(meta["episode"]),
            **{name: arrays[name] for name in _TABLES},
            "ask_budget": int(meta["ask_budget"]),
            "give_budget": int(meta["give_budget"]),
            "stream": dict(meta["stream"]),
            "guest_noise": meta["guest_noise"],
            **{group: {key: arrays[f"{group}_{key}"] for key in keys} for group, keys in _GROUPS.items()},
        }
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: its metadata is incomplete ({e})", field=field) from e


ENV_STATE = "env-state.npz"


def save_env_state(folder: Path, state: dict[str, Any]) -> None:
    """The environment's state after a complete episode (run id, epoch, counts, generator states), atomically."""
    meta = np.array(json.dumps({"format": CHECKPOINT_VERSION, **state}))
    atomic_savez(folder / ENV_STATE, compressed=False, meta=meta)  # after every episode: as above


def load_env_state(folder: Path) -> dict[str, Any]:
    """What :func:`save_env_state` wrote in ``folder``; a clear error when it is missing or damaged."""
    path = folder / ENV_STATE
    oversized = ""
    try:
        oversized = _declared(path, {"meta": 1})
        if not oversized:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["meta"]))
    except FileNotFoundError:
        why = f"{folder} has no {ENV_STATE}: no episode of it was completed by a swarm environment"
        raise CheckpointError(why, field="resume") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path} is corrupt or truncated ({type(e).__name__}: {e})", field="resume") from e
    if oversized:
        raise CheckpointError(f"{path} is not a state this environment wrote: {oversized}", field="resume")
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path} is not a BRNES environment state of format {CHECKPOINT_VERSION}", field="resume")
    return meta
