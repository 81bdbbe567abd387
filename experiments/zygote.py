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

The zygote process is :mod:`brnes.cli.zygote` (it runs the CLI's commands, so it lives in the
CLI's layer); this module is the launcher's side. The protocol, over the zygote's stdin and
stdout, one JSON object per line: the launcher writes ``{"args", "env", "log", "cwd"}``; the
zygote answers ``{"ready": true}`` once, ``{"pid": N}`` (or ``{"error": "..."}``) per request
in order, and ``{"exited": N, "code": C}`` when a child ends (``C`` as ``Popen.returncode``:
negative for a signal). When its stdin closes it exits.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from brnes.daemons.lifecycle import PARENT_ENV
from brnes.errors import BrnesError


def _alive(pid: int) -> bool:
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


class Zygote:
    """The launcher's side: start the zygote (it warms up, then says ready), fork children through it, close it.

    ``names`` go on its command line (the swarm's name and run folder, so that the children, which
    share it, are found by them); its own output goes to ``log``.
    """

    def __init__(self, names: Sequence[str], log: Path, *, ready_timeout: float) -> None:
        self.log = log
        with log.open("ab") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "brnes.cli.zygote", *names],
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
