"""Long jobs on worker processes that stop like a short command: at once, leaving nothing behind.

:func:`run_jobs` runs a function over many arguments on a pool of worker processes and hands
back each result as it finishes (so a caller writes it to disk at once: what finished is
kept). The first Ctrl-C or SIGTERM stops it within a second or so: the pool is terminated
(every worker gets SIGTERM, and is joined), and ``KeyboardInterrupt`` goes up to the caller,
which says what is kept and how to go on. Workers ignore SIGINT, so a terminal's Ctrl-C, which
reaches the whole process group, is handled once, by the parent; a worker whose parent died
without stopping it (``kill -9``) exits on its own within a second.

Workers fork from a fork server (``multiprocessing``'s ``forkserver``): a clean process, started
once per launching process, that imported the ``preload`` modules, so each worker starts with
them (a sweep's: the simulator with its kernels loaded) instead of importing them itself. A
spawned worker spent about 1.4 s of CPU on that before its first job.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.context
import multiprocessing.pool
import os
import signal
import threading
import time
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from typing import Any, TypeVar

from brnes.daemons.lifecycle import signals_deferred, stop_signals
from brnes.errors import BrnesError

R = TypeVar("R")

ORPHAN_CHECK_S = 1.0
"""How often a worker checks that its parent is still there."""


class WorkerDied(BrnesError):
    """A worker process ended in the middle of a job (killed, out of memory, crashed): its job is lost."""


class _WatchedPool(multiprocessing.pool.Pool):
    """A pool that keeps every worker it ever started, so that one that died is found however soon it was replaced.

    ``multiprocessing.Pool`` replaces a dead worker within a tenth of a second and drops it from its
    list; a worker that took a job and died between two looks at that list was never seen (a
    sweep then waited for ever, on a machine fast enough). The pool creates every worker through
    its ``Process`` hook, initial ones and replacements alike: here that hook records each one.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.started: list[Any] = []  # before the pool's __init__, which starts the first workers
        super().__init__(*args, **kwargs)

    def Process(self, ctx: Any, *args: Any, **kwds: Any) -> Any:  # type: ignore[override]
        proc = _SigintHeldProcess(*args, **kwds)  # run_jobs's pools fork from the fork server, always
        self.started.append(proc)
        return proc


class _SigintHeldProcess(multiprocessing.context.ForkServerProcess):
    """A worker that begins with SIGINT blocked, until :func:`_worker_start` has it ignored.

    A terminal's Ctrl-C reaches the whole process group, workers still starting included,
    before they can ignore it: one then printed a ``KeyboardInterrupt`` traceback on top of the
    parent's clean stop. A blocked signal stays blocked through fork and exec, and one pending
    is dropped once ignored. The fork server is started by the first worker's start, so it too
    holds SIGINT blocked, and every worker it forks inherits that. Blocking applies to the calling
    thread only, so this is safe from the pool's own thread that replaces workers.
    """

    def start(self) -> None:
        held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            super().start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)


def _died(pool: _WatchedPool) -> str:
    """How a worker of ``pool`` ended while jobs were running (``""`` if every one is alive).

    ``multiprocessing.Pool`` replaces a dead worker but loses the job it held, so the caller
    would wait for that job's result forever. Its workers never end on their own while jobs
    remain (no ``maxtasksperchild``), so any that ended died.
    """
    for proc in list(pool.started):
        code = proc.exitcode
        if code is not None:
            how = f"signal {-code}" if code < 0 else f"exit code {code}"
            return f"a worker process (pid {proc.pid}) died with {how}"
    return ""


def _watch_parent(parent: int) -> None:
    while True:
        time.sleep(ORPHAN_CHECK_S)
        if os.getppid() != parent:
            os._exit(1)  # the fork server is gone, so is its launcher: nobody wants this work any more


def _worker_start(initializer: Callable[[], object] | None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C, once, for everyone
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # held since the start (_SigintHeldProcess)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # how the parent stops a worker
    # The worker's parent is the fork server, which exits as soon as its launcher does (its pipe from the
    # launcher ends): so a worker whose parent changed lost its launcher.
    threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True, name="parent-watch").start()
    if initializer is not None:
        initializer()


@contextlib.contextmanager
def _fork_server_env() -> Iterator[None]:
    """``PYTHONSAFEPATH=1`` in this process's environment meanwhile: what a fork server started now inherits.

    The fork server runs ``python -c``, which puts the working directory first on ``sys.path``, and
    Python 3.11 imports the preload (this command's main script, and through it ``brnes``) before it
    applies the caller's ``sys.path``. Run from a folder holding a ``brnes/`` (a checkout, or the
    README test's copy of one), the workers took the core from there and the parent from its
    install: two copies of the code in one sweep, and a numba cache of their own to fill (10 to 20 s
    of compiling per sweep in the README test's copies). Safe path, the fork server imports what its
    parent imports, as a swarm's children do (``python -P``, :data:`brnes.experiments.zygote.PYTHON`).
    """
    saved = os.environ.get(SAFE_PATH_ENV)
    os.environ[SAFE_PATH_ENV] = "1"
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop(SAFE_PATH_ENV, None)
        else:
            os.environ[SAFE_PATH_ENV] = saved


SAFE_PATH_ENV = "PYTHONSAFEPATH"


def _call(job: tuple[Callable[..., R], tuple[Any, ...]]) -> R:
    fn, args = job
    return fn(*args)


def run_jobs(
    fn: Callable[..., R],
    jobs: Iterable[tuple[Any, ...]],
    *,
    workers: int | None = None,
    initializer: Callable[[], object] | None = None,
    preload: Sequence[str] = (),
) -> Generator[R, None, None]:
    """Yield ``fn(*args)`` for every ``args`` of ``jobs``, in the order they finish, from ``workers`` processes.

    ``fn`` and ``initializer`` (run once in each worker, e.g. to compile kernels) must be
    importable module-level functions: workers fork from the fork server, never from the caller
    (which may hold numba's or Zenoh's threads). ``preload``: modules the fork server imports
    once, before its first fork (only the first call of a process that starts it sets them).
    Workers get the caller's working directory and ``sys.path`` at each call, but the environment
    variables of the fork server's start: a process that changes ``os.environ`` between calls (a
    cache folder, say) does not change its workers'.
    Jobs start in the order given. SIGTERM and SIGINT raise
    ``KeyboardInterrupt`` in the caller while this runs; on it, or on a worker's error, or when
    the caller stops iterating, every worker is terminated before this returns or raises (a
    caller that may stop between two results wraps it in ``contextlib.closing``). A worker that
    dies in a job (SIGKILL, the kernel's OOM killer) raises :class:`WorkerDied` within a second.
    """
    todo = [(fn, tuple(args)) for args in jobs]
    if not todo:
        return
    ctx = multiprocessing.get_context("forkserver")
    # Taken by the fork server when it starts, with the first worker. "__main__": the caller's main script (the
    # `brnes` command's), which a worker imports before its first job (as a spawned one did), imported once there.
    ctx.set_forkserver_preload(["__main__", *preload])
    pool: _WatchedPool | None = None
    with stop_signals() as stop:
        try:
            # A signal in the pool's __init__ would leave the workers it started running. The fork server starts
            # with the pool's first worker, in a safe-path environment (see _fork_server_env).
            with signals_deferred(), _fork_server_env():
                pool = _WatchedPool(
                    processes=min(len(todo), workers or os.cpu_count() or 1),
                    initializer=_worker_start,
                    initargs=(initializer,),
                    context=ctx,
                )
            results = pool.imap_unordered(_call, todo, chunksize=1)
            for _ in range(len(todo)):
                while True:
                    if stop.seen:  # its KeyboardInterrupt was raised inside a __del__ or a weakref callback: lost
                        raise KeyboardInterrupt
                    try:
                        result = results.next(timeout=0.5)  # short waits: a signal is acted on at once
                        break
                    except multiprocessing.TimeoutError:
                        died = _died(pool)
                        if died:  # its job will never come back: stop here rather than wait forever
                            raise WorkerDied(
                                f"{died} (killed, or out of memory?); what finished is kept, "
                                "and the same command goes on with the rest"
                            ) from None
                        continue
                yield result
            pool.close()
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()


def estimate_seconds(costs: Iterable[float], workers: int) -> float:
    """Wall time of jobs of ``costs`` seconds each on ``workers`` processes (longest first, greedy)."""
    loads = [0.0] * max(1, workers)
    for c in sorted(costs, reverse=True):
        loads[loads.index(min(loads))] += c
    return max(loads)


def duration(seconds: float) -> str:
    """``"40 s"``, ``"12 min"``, ``"2.5 h"``: a duration as a person reads it."""
    if seconds < 90:
        return f"{max(1.0, seconds):.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"
