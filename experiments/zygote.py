"""Warm starts for a swarm's processes: one parent that imported ``brnes`` and loaded its kernels; each child a fork.

A ``brnes`` process spends about a second of CPU before it does anything of its own: the
interpreter, numpy, numba, Zenoh and the CLI imported, then every kernel loaded from numba's
cache (measured here: 1.5 to 2.3 CPU s per process of a 2-episode small swarm, of which the run
itself is a fraction). A 20-agent swarm on 2 cores waited many seconds for that, and the test
suite, which starts hundreds of swarm processes, spent about half its CPU there. The zygote pays
it once per swarm. A fork is safe because the zygote runs no thread a fork could copy mid-work
when it forks (checked each time: no Python thread but its own, no Zenoh runtime; numpy's idle
OpenBLAS pool handles forks itself).

Each child is what ``python -m brnes.cli.app ARGS`` would be: a process group of its own, the
environment it is given, stdout and stderr appended to its log, stdin from ``/dev/null``, and
:func:`brnes.cli.app.run` as its whole life. It dies with the zygote (``PDEATHSIG``), which dies
with the launcher, so a ``kill -9`` of the launcher still leaves no orphan. A fork keeps its
parent's command line: the zygote's names the swarm and the run folder, so ``ps`` (and the
tests that look for leftover processes by either) still sees every child.

A process that starts swarms one after another (a test worker, a benchmark, a sweep's inference
stage) would pay the imports and the warm-up once per swarm. So a swarm's zygote is itself a
fork of a :class:`Mother`: one warm process per launching process (and environment), started
with the first swarm, that forks each swarm's zygote with two pipes the launcher sends it over a
Unix socket, the zygote's own log, and its command line rewritten to the fresh zygote's
(``set_title``: the swarm's name and run folder, so ``ps`` and the orphan checks see it as
before). Measured here (``python benchmarks/startup.py``): four 1-episode small swarms in a row
took 1.5 s of wall and 1.7 CPU s less per swarm than with a new interpreter per zygote. The
mother dies with the launcher (``PDEATHSIG``), each zygote with the mother; it is closed at the
launcher's exit (``close_mothers``).

The zygote process is :mod:`brnes.cli.zygote` (it runs the CLI's commands, so it lives in the
CLI's layer); this module is the launcher's side. The protocol, over the zygote's stdin and
stdout, one JSON object per line: the launcher writes ``{"args", "env", "log", "cwd"}``; the
zygote answers ``{"ready": true}`` once, ``{"pid": N}`` (or ``{"error": "..."}``) per request
in order, and ``{"exited": N, "code": C}`` when a child ends (``C`` as ``Popen.returncode``:
negative for a signal). When its stdin closes it exits.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from brnes.daemons.lifecycle import PARENT_ENV
from brnes.errors import BrnesError

PYTHON: tuple[str, ...] = (sys.executable, "-P")
"""How a child runs Python: this interpreter, so it runs its parent's install; ``-P``, so it imports that install.

Without ``-P``, ``python -m`` puts the working directory first on ``sys.path``: run from a folder
holding a ``brnes/`` (a checkout, or the README test's copy of one), a child took the core from
there and the rest from the install, and filled a numba cache of its own (10 to 26 s of compiling
per swarm in the README test's copies)."""
ZYGOTE_COMMAND: tuple[str, ...] = (*PYTHON, "-m", "brnes.cli.zygote")
"""How the launcher starts a zygote or a mother (the command line a swarm's zygote shows, before its names)."""
MOTHER_FLAG = "--mother"
"""Runs ``python -m brnes.cli.zygote`` as a mother (``brnes.cli.zygote.mother``) rather than a swarm's zygote."""
TITLE_ROOM = 4096
"""Bytes of padding on the mother's command line: room for a swarm zygote's own (its run folder's path included)."""


def title_bytes(words: Sequence[str]) -> bytes:
    """A command line as ``/proc/PID/cmdline`` holds it: each word NUL-terminated."""
    return b"".join(w.encode() + b"\0" for w in words)


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie does not: whoever reaps it, it is done)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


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

    def kill(self) -> None:
        """SIGKILL, unless it ended."""
        self.send_signal(signal.SIGKILL)


class _Forker:
    """What the launcher's side of a zygote and of a mother share: answers in order, and exit reports of children."""

    def __init__(self, log: Path, what: str, on_compile: Callable[[], None] | None) -> None:
        self.log = log
        self.what = what
        self.on_compile = on_compile
        """Called (on the reader's thread) if the process says it compiles numba's kernels (a cold cache)."""
        self.proc: subprocess.Popen[bytes] | Forked
        self._answers: queue.Queue[dict[str, Any]] = queue.Queue()
        self._children: dict[int, Forked] = {}
        self._early: dict[int, int] = {}  # exit codes of children not registered yet
        self._registry = threading.Lock()
        self._asking = threading.Lock()

    def _start_process(self, command: Sequence[str], stdin: Any, stdout: Any) -> subprocess.Popen[bytes]:
        """Start ``command`` as this one's process: its own group, its output to the log, dying with this process."""
        with self.log.open("ab") as f:
            return subprocess.Popen(
                command,
                stdin=stdin,
                stdout=stdout,
                stderr=f,
                process_group=0,
                env={**os.environ, PARENT_ENV: str(os.getpid())},
            )

    def _wait_or_kill(self, timeout: float) -> None:
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def _message(self, message: dict[str, Any]) -> None:
        if "compiling" in message:
            if self.on_compile is not None:
                self.on_compile()
            return
        if "exited" not in message:
            self._answers.put(message)
            return
        with self._registry:
            child = self._children.get(message["exited"])
            if child is None:
                self._early[message["exited"]] = message["code"]
        if child is not None:
            child._end(message["code"])

    def _gone(self) -> None:
        """It ended: its children got SIGTERM (PDEATHSIG), reaped by init; their exit codes are all that is unknown."""
        self._answers.put({"error": f"the {self.what} ended"})
        while True:
            with self._registry:
                left = [c for c in self._children.values() if c.returncode is None]
            if not left:
                return
            for c in left:
                if not alive(c.pid):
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
                    raise ZygoteError(f"the {self.what} did not {doing} ({why}); see {self.log}") from None

    def _register(self, pid: int, args: Sequence[str]) -> Forked:
        child = Forked(pid, args)
        with self._registry:
            self._children[child.pid] = child
            code = self._early.pop(child.pid, None)
        if code is not None:
            child._end(code)
        return child


class Mother(_Forker):
    """A warm process that forks each swarm's zygote: one per launching process and environment (:func:`mother`).

    A swarm's zygote costs a second of CPU and more of waiting to import and warm up; a process
    that starts one swarm after another (a test worker, a benchmark, a sweep's inference stage)
    pays that once here. Its own output goes to ``log`` (the log of the first swarm's zygote, so a
    cold cache's compiling is said where a fresh zygote would say it).
    """

    def __init__(self, log: Path, *, ready_timeout: float, on_compile: Callable[[], None] | None = None) -> None:
        super().__init__(log, "mother zygote", on_compile)
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        with theirs:
            command = [*ZYGOTE_COMMAND, MOTHER_FLAG, " " * TITLE_ROOM]
            self.proc = self._start_process(command, theirs.fileno(), subprocess.DEVNULL)
        self._channel = ours
        threading.Thread(target=self._read, daemon=True, name="mother-reader").start()
        answer = self._answer(ready_timeout, "get ready")
        if not answer.get("ready"):
            self.close()
            raise ZygoteError(f"the mother zygote did not get ready: {answer.get('error')}; see {log}")
        self.room = int(answer.get("room", 0))
        """Bytes a swarm zygote's command line may take."""
        self.users = 0
        """Zygotes of it not yet closed (:func:`mother_for` counts them, :func:`release` uncounts)."""

    def _read(self) -> None:
        while True:
            try:
                data = self._channel.recv(1 << 16)
            except OSError:
                data = b""
            if not data:
                break
            self._message(json.loads(data))
        self._gone()

    def fork_zygote(self, title: Sequence[str], log: Path) -> tuple[Forked, int, int]:
        """A new zygote named ``title`` (its command line), logging to ``log``: it, and its input and output fds."""
        inp, to_zygote = os.pipe()
        from_zygote, out = os.pipe()
        try:
            with self._asking:
                request = json.dumps({"title": list(title), "log": str(log)}).encode()
                try:
                    socket.send_fds(self._channel, [request], [inp, out])
                except OSError as e:
                    raise ZygoteError(f"the mother zygote is gone ({e}); see {self.log}") from None
                answer = self._answer(60.0, "fork a zygote")
            if "pid" not in answer:
                raise ZygoteError(f"the mother zygote could not fork a zygote: {answer.get('error')}; see {self.log}")
        except BaseException:
            os.close(to_zygote)
            os.close(from_zygote)
            raise
        finally:
            os.close(inp)  # the zygote's ends: the mother passed them on
            os.close(out)
        return self._register(answer["pid"], title), to_zygote, from_zygote

    def close(self, timeout: float = 10.0) -> None:
        """Close its channel (it exits; a zygote still running gets SIGTERM), wait; SIGKILL if it does not end."""
        with contextlib.suppress(OSError):
            self._channel.shutdown(socket.SHUT_RDWR)
        self._channel.close()
        self._wait_or_kill(timeout)


_MOTHERS: dict[tuple[object, ...], Mother] = {}
_MOTHERS_LOCK = threading.Lock()
VOLATILE_ENV = ("PYTEST_CURRENT_TEST", "ZENOH_RUNTIME", PARENT_ENV)
"""Variables that may differ between swarms of one mother: none of them is read while it imports and warms up
(a child's environment is its own, sent with each request)."""


def mother_for(log: Path, *, ready_timeout: float, on_compile: Callable[[], None] | None = None) -> Mother:
    """The mother of this process and its current environment, started (logging to ``log``) unless one is alive."""
    env = tuple(sorted((k, v) for k, v in os.environ.items() if k not in VOLATILE_ENV))
    key = (os.getpid(), sys.executable, os.getcwd(), env)  # a fork of this process has a mother of its own
    with _MOTHERS_LOCK:
        found = _MOTHERS.get(key)
        if found is None or found.proc.poll() is not None:
            # One warm mother at a time where it can be: another environment's, with no zygote of it alive, goes.
            idle = [k for k, m in _MOTHERS.items() if k != key and k[0] == key[0] and m.users == 0]
            for k in idle:
                _MOTHERS.pop(k).close()
            found = _MOTHERS[key] = Mother(log, ready_timeout=ready_timeout, on_compile=on_compile)
        found.users += 1
        return found


def release(mother: Mother) -> None:
    """A zygote of ``mother`` (got from :func:`mother_for`) ended, or was not made."""
    with _MOTHERS_LOCK:
        mother.users -= 1


@atexit.register
def close_mothers() -> None:
    """Close this process's mothers (each swarm stopped its zygote and children first)."""
    with _MOTHERS_LOCK:
        mine = [m for key, m in _MOTHERS.items() if key[0] == os.getpid()]
        _MOTHERS.clear()
    for m in mine:
        m.close()


class Zygote(_Forker):
    """The launcher's side: start the zygote (it warms up, then says ready), fork children through it, close it.

    ``names`` go on its command line (the swarm's name and run folder, so that the children, which
    share it, are found by them); its own output goes to ``log``. With ``mother`` (the default)
    it is a fork of this process's :class:`Mother`, ready at once; otherwise a fresh interpreter.
    ``on_compile`` is called if the process that warms up (the mother, or a fresh zygote) compiles.
    """

    def __init__(
        self,
        names: Sequence[str],
        log: Path,
        *,
        ready_timeout: float,
        mother: bool = True,
        on_compile: Callable[[], None] | None = None,
    ) -> None:
        super().__init__(log, "zygote", on_compile)
        title = [*ZYGOTE_COMMAND, *names]
        forker = mother_for(log, ready_timeout=ready_timeout, on_compile=on_compile) if mother else None
        self._mother: Mother | None = None
        if forker is not None and len(title_bytes(title)) <= forker.room:
            try:
                self.proc, to_zygote, from_zygote = forker.fork_zygote(title, log)
            except BaseException:
                release(forker)
                raise
            self._mother = forker
            self._in: IO[bytes] = os.fdopen(to_zygote, "wb")
            stream: IO[bytes] = os.fdopen(from_zygote, "rb")
        else:
            if forker is not None:
                release(forker)
            popen = self._start_process(title, subprocess.PIPE, subprocess.PIPE)
            assert popen.stdin is not None and popen.stdout is not None
            self.proc, self._in, stream = popen, popen.stdin, popen.stdout
        threading.Thread(target=self._read, args=(stream,), daemon=True, name="zygote-reader").start()
        answer = self._answer(ready_timeout, "get ready")
        if not answer.get("ready"):
            self.close()
            raise ZygoteError(f"the zygote did not get ready: {answer.get('error')}; see {log}")

    def _read(self, stream: IO[bytes]) -> None:
        with stream:
            for line in stream:
                self._message(json.loads(line))
        self._gone()

    def spawn(self, args: Sequence[str], env: Mapping[str, str], log: Path, cwd: Path) -> Forked:
        """Fork ``brnes <args>`` with environment ``env`` (its PARENT_ENV set to the zygote), output to ``log``."""
        request = {"args": list(args), "env": {**env, PARENT_ENV: str(self.proc.pid)}, "log": str(log), "cwd": str(cwd)}
        with self._asking:
            try:
                self._in.write((json.dumps(request) + "\n").encode())
                self._in.flush()
            except (BrokenPipeError, ValueError):
                raise ZygoteError(f"the zygote is gone (code {self.proc.poll()}); see {self.log}") from None
            answer = self._answer(60.0, "fork a child")
        if "pid" not in answer:
            raise ZygoteError(f"the zygote could not fork {args[0]}: {answer.get('error')}; see {self.log}")
        return self._register(answer["pid"], args)

    def close(self, timeout: float = 10.0) -> None:
        """Close its input (it exits), wait for it; SIGKILL if it does not end within ``timeout``."""
        with contextlib.suppress(OSError):
            self._in.close()
        self._wait_or_kill(timeout)
        if self._mother is not None:
            release(self._mother)
            self._mother = None
