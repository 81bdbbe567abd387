"""Warm starts for a swarm's processes: one parent that imported ``brnes`` and loaded its kernels; each child a fork.

A ``brnes`` process spends about a second of CPU before it does anything of its own: the
interpreter, numpy, numba, Zenoh and the CLI imported, then every kernel loaded from numba's
cache (measured here: 1.5 to 2.3 CPU s per process of a 2-episode small swarm, of which the run
itself is a fraction). A 20-agent swarm on 2 cores waited many seconds for that, and the test
suite, which starts hundreds of swarm processes, spent most of its CPU there. The zygote pays it
once per swarm. A fork is safe because the zygote has one thread when it forks (checked each
time: no Zenoh session, no numba or LLVM lock held elsewhere).

Each child is what ``python -m brnes.cli.app ARGS`` would be: a process group of its own, the
environment it is given, stdout and stderr appended to its log, stdin from ``/dev/null``, and
:func:`brnes.cli.app.run` as its whole life. It dies with the zygote (``PDEATHSIG``), which dies
with the launcher, so a ``kill -9`` of the launcher still leaves no orphan. A fork keeps its
parent's command line: the zygote's names the swarm and the run folder, so ``ps`` (and the
tests that look for leftover processes by either) still sees every child.

The protocol, over the zygote's stdin and stdout, one JSON object per line: the launcher writes
``{"args", "env", "log", "cwd"}``; the zygote answers ``{"ready": true}`` once, ``{"pid": N}``
(or ``{"error": "..."}``) per request in order, and ``{"exited": N, "code": C}`` when a child
ends (``C`` as ``Popen.returncode``: negative for a signal). When its stdin closes it exits.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import queue
import re
import select
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from brnes.daemons.lifecycle import PARENT_ENV
from brnes.errors import BrnesError

ZENOH_THREADS = r"(app|acc|net|rx|tx)-\d+"
"""Zenoh's runtime threads, by name (tests/test_zenoh_runtime.py reads them the same way)."""
REAP_S = 0.05
"""How often the zygote looks for children that ended, while no request comes."""


def _unsafe_threads() -> list[str]:
    """Threads that a fork would copy mid-work: any Python thread but this one, any of a Zenoh runtime.

    numpy's OpenBLAS starts an idle pool at import; it takes care of forks itself (``pthread_atfork``).
    """
    names = [t.name for t in threading.enumerate() if t is not threading.current_thread()]
    if os.path.isdir("/proc/self/task"):
        for task in os.listdir("/proc/self/task"):
            with contextlib.suppress(OSError), open(f"/proc/self/task/{task}/comm") as f:
                comm = f.read().strip()
                if re.fullmatch(ZENOH_THREADS, comm):
                    names.append(comm)
    return names


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie does not: whoever reaps it, it is done)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _send(fd: int, message: dict[str, Any]) -> None:
    os.write(fd, (json.dumps(message) + "\n").encode())


def _become(request: dict[str, Any], closing: tuple[int, ...]) -> None:
    """In the forked child: become ``brnes <args>``, as a fresh ``python -m brnes.cli.app <args>`` would be."""
    try:
        os.setpgid(0, 0)
        for fd in closing:
            os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        log = os.open(request["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        for fd, onto in ((null, 0), (log, 1), (log, 2)):
            if fd != onto:
                os.dup2(fd, onto)
        for fd in {null, log} - {0, 1, 2}:
            os.close(fd)
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        for stream in (sys.stdout, sys.stderr):  # as PYTHONUNBUFFERED: a log is current when a process dies
            stream.reconfigure(write_through=True)  # type: ignore[union-attr]
        for handler in list(logging.root.handlers):  # the zygote's: the command sets up its own
            logging.root.removeHandler(handler)
        logging.root.setLevel(logging.WARNING)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        from brnes.cli import app

        sys.argv = [app.__file__, *request["args"]]
        app.run()  # it ends the process (os._exit) with the command's exit code
    except BaseException:
        traceback.print_exc()
    os._exit(1)


def _reap(out: int) -> None:
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        _send(out, {"exited": pid, "code": os.waitstatus_to_exitcode(status)})


class ZygoteError(BrnesError):
    """The zygote did not start, or could not fork a child (the reason and its log are named)."""


class Forked:
    """A child of the zygote: as much of :class:`subprocess.Popen` as the launcher and its callers use.

    Not this process's child, so its exit code comes from the zygote, which reaps it.
    """

    def __init__(self, pid: int, args: Sequence[str]) -> None:
        self.pid = pid
        self.args = list(args)
        self.returncode: int | None = None
        self._ended = threading.Event()

    def _end(self, code: int) -> None:
        if self.returncode is None:
            self.returncode = code
            self._ended.set()

    def poll(self) -> int | None:
        """Its exit code once it ended (the zygote said so), else ``None``."""
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Its exit code once it ends; ``subprocess.TimeoutExpired`` after ``timeout`` seconds."""
        if not self._ended.wait(timeout):
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        assert self.returncode is not None
        return self.returncode

    def send_signal(self, sig: int) -> None:
        """Signal it, unless it ended."""
        if self.returncode is None:  # never a pid the zygote reaped (and the system may give to another)
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        """SIGTERM, unless it ended."""
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL, unless it ended."""
        self.send_signal(signal.SIGKILL)


class Zygote:
    """The launcher's side: start the zygote (it warms up, then says ready), fork children through it, close it.

    ``names`` go on its command line (the swarm's name and run folder, so that the children, which
    share it, are found by them); its own output goes to ``log``.
    """

    def __init__(self, names: Sequence[str], log: Path, *, ready_timeout: float) -> None:
        self.log = log
        with log.open("ab") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "brnes.experiments.zygote", *names],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=f,
                process_group=0,
                env={**os.environ, PARENT_ENV: str(os.getpid())},
            )
        self._answers: queue.Queue[dict[str, Any]] = queue.Queue()
        self._children: dict[int, Forked] = {}
        self._early: dict[int, int] = {}  # exit codes of children not registered yet
        self._registry = threading.Lock()
        self._asking = threading.Lock()
        assert self.proc.stdout is not None
        threading.Thread(target=self._read, args=(self.proc.stdout,), daemon=True, name="zygote-reader").start()
        answer = self._answer(ready_timeout, "get ready")
        if not answer.get("ready"):
            self.close()
            raise ZygoteError(f"the zygote did not get ready: {answer.get('error')}; see {log}")

    def _read(self, stream: IO[bytes]) -> None:
        for line in stream:
            message = json.loads(line)
            if "exited" not in message:
                self._answers.put(message)
                continue
            with self._registry:
                child = self._children.get(message["exited"])
                if child is None:
                    self._early[message["exited"]] = message["code"]
            if child is not None:
                child._end(message["code"])
        self._answers.put({"error": "the zygote ended"})
        # Gone: its children got SIGTERM (PDEATHSIG) and are reaped by init; an exit code is all that is unknown.
        while True:
            with self._registry:
                left = [c for c in self._children.values() if c.returncode is None]
            if not left:
                return
            for c in left:
                if not _alive(c.pid):
                    c._end(-signal.SIGTERM)
            time.sleep(0.1)

    def _answer(self, timeout: float, doing: str) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while True:
            try:
                return self._answers.get(timeout=0.5)
            except queue.Empty:
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    code = self.proc.poll()
                    why = f"it exited with code {code}" if code is not None else f"no answer after {timeout:g} s"
                    raise ZygoteError(f"the zygote did not {doing} ({why}); see {self.log}") from None

    def spawn(self, args: Sequence[str], env: Mapping[str, str], log: Path, cwd: Path) -> Forked:
        """Fork ``brnes <args>`` with environment ``env`` (its PARENT_ENV set to the zygote), output to ``log``."""
        request = {"args": list(args), "env": {**env, PARENT_ENV: str(self.proc.pid)}, "log": str(log), "cwd": str(cwd)}
        with self._asking:
            assert self.proc.stdin is not None
            try:
                self.proc.stdin.write((json.dumps(request) + "\n").encode())
                self.proc.stdin.flush()
            except BrokenPipeError:
                raise ZygoteError(f"the zygote is gone (code {self.proc.poll()}); see {self.log}") from None
            answer = self._answer(60.0, "fork a child")
        if "pid" not in answer:
            raise ZygoteError(f"the zygote could not fork {args[0]}: {answer.get('error')}; see {self.log}")
        child = Forked(answer["pid"], args)
        with self._registry:
            self._children[child.pid] = child
            code = self._early.pop(child.pid, None)
        if code is not None:
            child._end(code)
        return child

    def close(self, timeout: float = 10.0) -> None:
        """Close its stdin (it exits), wait for it; SIGKILL if it does not end within ``timeout``."""
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def serve(inp: int = 0, out: int = 1) -> None:
    """Import and warm up, say ready on ``out``, then fork one child per request read from ``inp`` until it closes."""
    from brnes.daemons.lifecycle import die_with_parent

    die_with_parent()  # the launcher's PARENT_ENV: a SIGKILLed launcher takes this zygote, and so its children
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher stops the children; this one ends with its stdin
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s zygote %(levelname)s %(message)s")
    import brnes.cli.app  # noqa: F401  # every command and the daemons it runs
    from brnes.daemons.agent import warm_up as warm_agent
    from brnes.simulator import warm_up as warm_simulator

    warm_agent()  # an agent's kernels (every rule, mechanism and strategy), loaded or compiled once for all
    warm_simulator()  # the environment's grid
    _send(out, {"ready": True})
    pending = b""
    while True:
        readable, _, _ = select.select([inp], [], [], REAP_S)
        _reap(out)
        if not readable:
            continue
        chunk = os.read(inp, 1 << 16)
        if not chunk:
            return  # the launcher is done (its children were stopped first) or gone
        pending += chunk
        while b"\n" in pending:
            line, pending = pending.split(b"\n", 1)
            request = json.loads(line)
            threads = _unsafe_threads()
            if threads:
                _send(out, {"error": f"the zygote runs threads {', '.join(threads)}: a fork could deadlock"})
                continue
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
            pid = os.fork()
            if pid == 0:
                _become(request, (inp, out))
            _send(out, {"pid": pid})


if __name__ == "__main__":
    serve()
