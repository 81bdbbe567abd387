"""The zygote process of a warm swarm (see :mod:`brnes.experiments.zygote`, the launcher's side).

It imports every command and loads every kernel once, says ready, then forks one child per
request on its stdin: each child becomes ``brnes ARGS`` (:func:`_become`), and the zygote reports
its exit code when it ends. It forks only while no thread a fork could copy mid-work runs.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import select
import signal
import sys
import threading
import traceback
from typing import Any

ZENOH_THREADS = r"(app|acc|net|rx|tx)-\d+"
"""Zenoh's runtime threads, by name (tests/test_zenoh_runtime.py picks them out with it too)."""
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
