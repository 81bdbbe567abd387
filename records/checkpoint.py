"""Agent checkpoints on disk: written atomically at every episode end, read back with every field checked.

A checkpoint is one ``.npz``: the arrays of :meth:`brnes.learner.Learner.checkpoint` plus a
JSON ``meta`` entry (run id, agent, episode, budgets, generator states). It is written to a
temporary file and renamed, so a crash mid-write leaves the previous checkpoint whole; a file
that is truncated, corrupt, of another run or of another agent is refused with a message
that says so, never taken for a fresh start.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from brnes.errors import BrnesError
from brnes.records.runfolder import atomic_savez

CHECKPOINT_VERSION = 2
_ARRAYS = (
    "q",
    "visits",
    "version",
    "pending",
    "ledger_requesters",
    "ledger_spent",
    "ledger_versions",
    "ledger_answers",
)


class CheckpointError(BrnesError):
    """A checkpoint cannot be read or does not belong here; the text says which file and why."""


def checkpoint_path(folder: Path, agent: int) -> Path:
    """Where agent ``agent``'s checkpoint lives in ``folder``."""
    return folder / f"agent-{agent}.npz"


def save_checkpoint(path: Path, checkpoint: dict[str, Any], run_id: str) -> None:
    """Write ``checkpoint`` (from ``Learner.checkpoint``) for run ``run_id`` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    stream, ledger = checkpoint["stream"], checkpoint["ledger"]
    meta = {
        "format": CHECKPOINT_VERSION,
        "run": run_id,
        "agent": checkpoint["agent"],
        "episode": checkpoint["episode"],
        "ask_budget": checkpoint["ask_budget"],
        "give_budget": checkpoint["give_budget"],
        "bit_generator": stream["bit_generator"],
        "guest_noise": checkpoint["guest_noise"],
    }
    atomic_savez(
        path,
        q=checkpoint["q"],
        visits=checkpoint["visits"],
        version=checkpoint["version"],
        pending=stream["pending"],
        ledger_requesters=ledger["requesters"],
        ledger_spent=ledger["spent"],
        ledger_versions=ledger["versions"],
        ledger_answers=ledger["answers"],
        meta=np.array(json.dumps(meta)),
    )


def load_checkpoint(path: Path, *, run_id: str, agent: int) -> dict[str, Any]:
    """The checkpoint in ``path`` as ``Learner.restore`` takes it, checked to be run ``run_id``'s agent ``agent``'s.

    Errors name the ``checkpoint_dir`` setting: the folder the agent was told to keep its checkpoints in.
    """
    field = "checkpoint_dir"
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in _ARRAYS}
            meta = json.loads(str(data["meta"]))
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path}: no such file", field=field) from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise CheckpointError(
            f"checkpoint {path} is corrupt or truncated ({type(e).__name__}: {e}); "
            "move it away to start this agent from nothing",
            field=field,
        ) from e
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_VERSION:
        why = f"checkpoint {path}: not a BRNES agent checkpoint of format {CHECKPOINT_VERSION}"
        raise CheckpointError(why, field=field)
    if meta.get("run") != run_id:
        raise CheckpointError(
            f"checkpoint {path} is of run {meta.get('run')}, not of this run {run_id}: "
            "move it away, or give this agent another checkpoint folder",
            field=field,
        )
    if meta.get("agent") != agent:
        raise CheckpointError(f"checkpoint {path} is agent {meta.get('agent')}'s, not agent {agent}'s", field=field)
    try:
        return {
            "agent": int(meta["agent"]),
            "episode": int(meta["episode"]),
            "q": arrays["q"],
            "visits": arrays["visits"],
            "version": arrays["version"],
            "ask_budget": int(meta["ask_budget"]),
            "give_budget": int(meta["give_budget"]),
            "stream": {"bit_generator": meta["bit_generator"], "pending": arrays["pending"]},
            "guest_noise": meta["guest_noise"],
            "ledger": {
                "requesters": arrays["ledger_requesters"],
                "spent": arrays["ledger_spent"],
                "versions": arrays["ledger_versions"],
                "answers": arrays["ledger_answers"],
            },
        }
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path}: its metadata is incomplete ({e})", field=field) from e


ENV_STATE = "env-state.npz"


def save_env_state(folder: Path, state: dict[str, Any], pending: np.ndarray) -> None:
    """The environment's state after a complete episode (run id, epoch, counts, generator states), atomically."""
    atomic_savez(
        folder / ENV_STATE, pending=pending, meta=np.array(json.dumps({"format": CHECKPOINT_VERSION, **state}))
    )


def load_env_state(folder: Path) -> tuple[dict[str, Any], np.ndarray]:
    """What :func:`save_env_state` wrote in ``folder``; a clear error when it is missing or damaged."""
    path = folder / ENV_STATE
    try:
        with np.load(path, allow_pickle=False) as data:
            pending = data["pending"]
            meta = json.loads(str(data["meta"]))
    except FileNotFoundError:
        why = f"{folder} has no {ENV_STATE}: no episode of it was completed by a swarm environment"
        raise CheckpointError(why, field="resume") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, json.JSONDecodeError) as e:
        raise CheckpointError(f"{path} is corrupt or truncated ({type(e).__name__}: {e})", field="resume") from e
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path} is not a BRNES environment state of format {CHECKPOINT_VERSION}", field="resume")
    return meta, pending
