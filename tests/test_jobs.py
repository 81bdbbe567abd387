"""``run_jobs`` when a worker dies in a job: a clear error within a second or so, never a wait forever.

``multiprocessing.Pool`` replaces a worker killed from outside (SIGKILL, the kernel's OOM killer)
and silently loses the job it held, so a sweep waited for that result for ever. The worker here
kills itself in its job, as the OOM killer would.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from brnes.experiments.jobs import WorkerDied, run_jobs


def job(k: int) -> int:
    """Job 1 is killed by SIGKILL, in its worker; the others take a moment and return their number."""
    if k == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(0.2)
    return k


def test_a_worker_killed_in_its_job_is_an_error_naming_the_signal_and_no_worker_is_left() -> None:
    got: list[int] = []
    with pytest.raises(WorkerDied, match=r"died with signal 9") as raised:
        for result in run_jobs(job, [(0,), (1,), (2,), (3,)], workers=2):
            got.append(result)
    assert "the same command goes on with the rest" in raised.value.message
    assert 1 not in got  # the lost job never came back
    assert multiprocessing.active_children() == []  # every worker terminated and joined


def test_jobs_whose_workers_live_all_come_back() -> None:
    assert sorted(run_jobs(job, [(0,), (2,), (3,)], workers=2)) == [0, 2, 3]


def test_a_worker_that_died_and_was_replaced_before_anyone_looked_is_still_found() -> None:
    """The race that hung the first test on a busy machine (900 s, pytest's timeout): the pool had replaced the dead
    worker and dropped it from its list before the first look, so only its list was ever seen, all alive."""
    from brnes.experiments.jobs import _died, _WatchedPool

    pool = _WatchedPool(processes=1, context=multiprocessing.get_context("spawn"))
    try:
        [first] = pool._pool
        first.kill()
        for _ in range(200):  # the pool's maintainer replaces it within a tenth of a second or so
            if pool._pool and pool._pool[0] is not first:
                break
            time.sleep(0.05)
        assert pool._pool and first not in pool._pool  # gone from the pool's own list: a look at it sees no death
        assert len(pool.started) == 2
        assert _died(pool) == f"a worker process (pid {first.pid}) died with signal 9"
    finally:
        pool.terminate()
        pool.join()


DRIVER = """
import signal, sys, time
from brnes.experiments.jobs import run_jobs
signal.signal(signal.SIGINT, signal.default_int_handler)  # a shell's background job starts with SIGINT ignored
try:
    print("starting", flush=True)  # inside the try: a Ctrl-C right after this line is the driver's too
    for _ in run_jobs(time.sleep, [(5,), (5,), (5,)], workers=2):
        pass
except KeyboardInterrupt:
    print("stopped", flush=True)
    sys.exit(130)
"""


@pytest.mark.parametrize("delay_s", [0.0, 0.05, 0.15, 0.3])
def test_a_ctrl_c_while_the_workers_start_stops_everything_without_a_traceback(delay_s: float) -> None:
    """A terminal's Ctrl-C reaches every process of the group, workers still starting up included: in CI one was
    importing when it came, and its ``KeyboardInterrupt`` traceback reached the user. Workers start with SIGINT
    held, so the parent alone acts on it, whenever in their start it comes."""
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, "-c", DRIVER], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, process_group=0
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "starting\n"
        time.sleep(delay_s)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert (proc.returncode, out, err) == (130, "stopped\n", ""), err[-2000:]
    for _ in range(50):  # every worker was terminated and joined before the parent exited: the group is empty
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        raise AssertionError("a process of the driver's group is still there")


SWALLOWING_DRIVER = """
import os, signal, sys, time
import brnes.experiments.jobs as jobs
from brnes.experiments.jobs import run_jobs

class Finalizer:  # as gc may run one of multiprocessing's own in the parent's main thread, at any moment
    def __del__(self):
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(100_000):  # the handler runs in here: Python prints its KeyboardInterrupt and drops it
            pass

looked = jobs._died
def died_with_a_finalizer(pool):
    Finalizer()
    return looked(pool)
jobs._died = died_with_a_finalizer  # called in run_jobs's wait loop, every half second

try:
    for _ in run_jobs(time.sleep, [(5,), (5,), (5,)], workers=2):
        pass
except KeyboardInterrupt:
    print("stopped", flush=True)
    sys.exit(130)
print("ran to the end", flush=True)
"""


def test_a_ctrl_c_lost_inside_a_finalizer_still_stops_the_jobs() -> None:
    """Python drops an exception raised in a ``__del__`` ("Exception ignored in"), the handler's KeyboardInterrupt
    included: once, a Ctrl-C early in ``run_jobs`` was lost and its jobs ran to the end (exit 0). The stop is
    recorded as well as raised, and ``run_jobs`` acts on the record."""
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-c", SWALLOWING_DRIVER], capture_output=True, text=True, timeout=60, check=False
    )
    assert "KeyboardInterrupt" in proc.stderr  # the exception was raised in the finalizer, and dropped there
    assert (proc.returncode, proc.stdout) == (130, "stopped\n"), proc.stderr[-2000:]


def test_a_sweep_run_beside_another_copy_of_brnes_works_on_its_own_install(tmp_path) -> None:
    """Workers import what their parent imports, not a ``brnes/`` in the working directory.

    The fork server runs ``python -c``, which puts the working directory first on ``sys.path``; from
    a checkout or a copy of one, its workers took the core from there (and compiled every kernel
    into that copy's cache). Here the folder's ``brnes/`` leaves a mark when it is imported.
    """
    decoy, mark = tmp_path / "brnes", tmp_path / "decoy-imported"
    decoy.mkdir()
    (decoy / "__init__.py").write_text(f"open({str(mark)!r}, 'a').close()\nraise ImportError('a decoy')\n")
    brnes = Path(sys.executable).with_name("brnes")
    args = [str(brnes), "sweep", "--grid", "epsilon=0.1,1", "--scale", "small", "--episodes", "2", "--out", "sw"]
    done = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "ran 2 runs" in done.stdout + done.stderr
    assert not mark.exists()
