"""Checkpoints a hostile or broken writer could leave: non-finite tables and headers that declare huge arrays.

A ``.npz`` entry's ``.npy`` header says its shape; a few hundred bytes can declare a table of
2^40 elements. Read as is, numpy tries to allocate it (``MemoryError``, or a machine that
swaps); the loader must refuse it from the header, with the file's name, before reading it.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np
import pytest
from conftest import run_config

from brnes.learner import Learner
from brnes.qlearning import N_ACTIONS
from brnes.records.checkpoint import (
    CheckpointError,
    checkpoint_path,
    load_checkpoint,
    load_env_state,
    save_checkpoint,
    save_env_state,
)

HUGE = (1 << 20, 1 << 20)
"""2^40 elements: 8 TiB of float64, declared in a header of 128 bytes."""


def saved(tmp_path, agent=1, q=None):
    cfg = run_config("small", episodes=5)
    learner = Learner(cfg, agent)
    learner.begin_episode(0)
    learner.observe(0, 3, False)
    checkpoint = learner.checkpoint()
    if q is not None:
        checkpoint["q"] = q
    path = checkpoint_path(tmp_path, agent)
    save_checkpoint(path, checkpoint, "run1")
    return cfg, path


def forge_header(path, name, shape, descr="<f8"):
    """Rewrite entry ``name`` of the npz in ``path`` as a header declaring ``shape`` and ``descr``, with 8 bytes of data."""
    entries = {}
    with zipfile.ZipFile(path) as z:
        for info in z.infolist():
            entries[info.filename] = z.read(info)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": descr, "fortran_order": False, "shape": shape})
    entries[f"{name}.npy"] = header.getvalue() + bytes(8)  # the header starts with numpy's magic and version
    with zipfile.ZipFile(path, "w") as z:
        for filename, data in entries.items():
            z.writestr(filename, data)


def test_a_checkpoint_whose_q_table_is_nan_is_refused(tmp_path):
    cells = run_config("small").grid.cells
    _, path = saved(tmp_path, q=np.full((cells, N_ACTIONS), np.nan))
    with pytest.raises(CheckpointError, match="not finite") as e:
        load_checkpoint(path, run_id="run1", agent=1)
    assert str(path) in str(e.value) and "move it away" in str(e.value)
    assert f"({cells * N_ACTIONS} NaN" in str(e.value)


def test_a_checkpoint_with_one_infinite_value_is_refused(tmp_path):
    q = np.zeros((run_config("small").grid.cells, N_ACTIONS))
    q[3, 2] = np.inf
    _, path = saved(tmp_path, q=q)
    with pytest.raises(CheckpointError, match="not finite"):
        load_checkpoint(path, run_id="run1", agent=1)


def test_a_q_table_declaring_2_to_the_40_elements_is_refused_from_its_header(tmp_path):
    _, path = saved(tmp_path)
    forge_header(path, "q", HUGE)
    assert path.stat().st_size < 100_000  # the file is small: only its header lies
    with pytest.raises(CheckpointError, match=r"its q declares shape \(1048576, 1048576\)") as e:
        load_checkpoint(path, run_id="run1", agent=1)  # without the run's sizes: the default bound
    assert str(path) in str(e.value) and "move it away" in str(e.value)


def test_tables_larger_than_the_run_needs_are_refused(tmp_path):
    cfg, path = saved(tmp_path)
    table = cfg.grid.cells * N_ACTIONS
    load_checkpoint(path, run_id="run1", agent=1, max_elements=table, max_requesters=cfg.grid.agents)  # fits
    forge_header(path, "visits", (table + 1,), "<i8")
    with pytest.raises(CheckpointError, match=f"its visits declares shape \\({table + 1},\\).*more than the {table}"):
        load_checkpoint(path, run_id="run1", agent=1, max_elements=table, max_requesters=cfg.grid.agents)


def test_a_ledger_larger_than_the_runs_requesters_is_refused(tmp_path):
    cfg, path = saved(tmp_path)
    table = cfg.grid.cells * N_ACTIONS
    forge_header(path, "ledger_answers", (1 << 30, cfg.grid.cells, N_ACTIONS))
    with pytest.raises(CheckpointError, match="its ledger_answers declares"):
        load_checkpoint(path, run_id="run1", agent=1, max_elements=table, max_requesters=cfg.grid.agents)


def test_an_array_that_is_not_numbers_is_refused(tmp_path):
    _, path = saved(tmp_path)
    forge_header(path, "q", (4,), "<U100000")  # text, 400 kB an element
    with pytest.raises(CheckpointError, match="its q has type"):
        load_checkpoint(path, run_id="run1", agent=1)


def test_an_environment_state_declaring_a_huge_entry_is_refused(tmp_path):
    save_env_state(tmp_path, {"run": "run1", "epoch": 0})
    assert load_env_state(tmp_path)["run"] == "run1"
    forge_header(tmp_path / "env-state.npz", "meta", HUGE, "<U8")
    with pytest.raises(
        CheckpointError, match=r"env-state.npz is not a state this environment wrote: its meta declares"
    ):
        load_env_state(tmp_path)
