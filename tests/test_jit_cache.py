"""Numba's cache and the core's kernels: an edited callee in another file recompiles its callers.

Numba keys a cached kernel on its own file, yet a kernel inlines what it calls: without the
core's stamp (``brnes/_jit.py``), editing ``ldp.laplace_noise`` left ``byzantine.mimic_answer``
(and ``run_steps``, which calls nearly everything) running the old code from the cache. The
end-to-end test runs a copy of the core in fresh processes with their own cache folder.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from brnes import _jit, byzantine, simulator
from brnes._jit import CORE, kernels_stamp

# A cross-file call: mimic_answer (byzantine.py) draws its noise with laplace_noise (ldp.py).
PROBE = """
import numpy as np
from brnes._jit import watch_compiles
from brnes.byzantine import mimic_answer
from brnes.ldp import KIND_LAPLACE, LdpParams

out = np.zeros(4)
with watch_compiles() as log:
    mimic_answer(np.array([1.0, 2.0, 3.0, 4.0]), np.full(4, 0.9), LdpParams(KIND_LAPLACE, 1.0, 0.0, -1.0, 1.0), out)
print(repr(float(out[0])), log.kernels)
"""


def test_the_stamp_covers_every_kernel_file_and_only_those(tmp_path):
    for name in ("a.py", "b.py", "_jit.py", "notes.py"):
        (tmp_path / name).write_text("@kernel\ndef f(): pass\n" if name in ("a.py", "b.py") else "x = 1\n")
    stamp = kernels_stamp.__wrapped__  # the digest itself, not the per-process memo
    first = stamp(tmp_path)
    (tmp_path / "notes.py").write_text("x = 2\n")  # no kernel in it: no recompilation for it
    assert stamp(tmp_path) == first
    (tmp_path / "b.py").write_text("@kernel\ndef f(): return 1\n")
    assert stamp(tmp_path) != first
    (tmp_path / "_jit.py").write_text("x = 3\n")  # the decorator's own file counts, kernels or not
    assert len({first, stamp(tmp_path)}) == 2


def test_every_core_kernel_is_cached_under_the_core_stamp():
    for dispatcher in (simulator.run_steps, byzantine.mimic_answer):
        locator = dispatcher._cache._impl.locator
        assert isinstance(locator, _jit._CoreStamp)
        assert locator.get_source_stamp() == kernels_stamp()
    assert Path(simulator.__file__).resolve().parent == CORE


def probe(root: Path) -> tuple[float, int]:
    env = {**os.environ, "PYTHONPATH": str(root), "NUMBA_CACHE_DIR": str(root / "cache")}
    done = subprocess.run([sys.executable, "-c", PROBE], env=env, cwd=root, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    value, compiled = done.stdout.split()
    return float(value), int(compiled)


@pytest.mark.slow
def test_editing_a_callee_in_another_file_recompiles_its_caller(tmp_path):
    core = tmp_path / "brnes"
    core.mkdir()
    for path in CORE.glob("*.py"):
        shutil.copy(path, core / path.name)
    cold, compiled = probe(tmp_path)
    assert compiled > 0
    assert probe(tmp_path) == (cold, 0)  # from the cache, unchanged
    ldp = core / "ldp.py"
    source = ldp.read_text()
    assert "return -scale * math.copysign" in source
    ldp.write_text(source.replace("return -scale * math.copysign", "return 100.0 - scale * math.copysign"))
    edited, compiled = probe(tmp_path)
    assert compiled > 0 and edited != cold  # mimic_answer itself (byzantine.py) did not change
    assert edited == pytest.approx(cold + 100.0)  # action 0 is the worst: high + |L|, and |100 + L| = 100 + |L| here
