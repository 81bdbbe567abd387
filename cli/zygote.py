"""The zygote process of a warm swarm (see :mod:`brnes.experiments.zygote`, the launcher's side).

It imports every command and loads every kernel once, says ready, then forks one child per
request on its stdin: each child becomes ``brnes ARGS`` (:func:`_become`), and the zygote reports
its exit code when it ends. It forks only while no thread a fork could copy mid-work runs.

A launcher that starts several swarms (a test process, a benchmark, a sweep's inference stage)
pays the imports and the warm-up once, in a *mother* (:func:`mother`, ``--mother``): each swarm's
zygote is then a fork of it, given its own pipes, log and command line (:func:`set_title`), and
otherwise the same as a fresh one.
"""

from __future__ import annotations

import contextlib
import gc
import importlib
import json
import logging
import os
import re
import select
import signal
import socket
import sys
import threading
import traceback
from collections.abc import Callable
from typing import Any

from brnes.experiments.zygote import MOTHER_FLAG, ZYGOTE_COMMAND, title_bytes

ZENOH_THREADS = r"(app|acc|net|rx|tx)-\d+"
"""Zenoh's runtime threads, by name (tests/test_zenoh_runtime.py picks them out with it too)."""
LOG_FORMAT = "%(asctime)s {role} %(levelname)s %(message)s"
PRELOAD = (
    "brnes.cli.swarm",  # where `env` and `agent` run their daemons
    "brnes.daemons.environment",
    "brnes.daemons.security",  # cryptography, for --creds
    "brnes.daemons.rogue",  # the guests'
    "brnes.daemons.spy",
    "brnes.records.guest",
    "typer._adapters",  # typer imports it (and pydantic) as it converts the first option's value
    "typer._click.decorators",
    "pydantic.plugin._loader",
    "email.parser",
    "encodings.idna",
    "rich._emoji_codes",
    "stringprep",
    "unicodedata",
)
"""Modules ``brnes.cli.app`` leaves to be imported when a command runs: imported here, before any fork.

Measured in forked children before this list (``set(sys.modules)`` at their exit against at the
fork): an agent imported 118 modules, the environment 125 (pydantic, cryptography, the swarm
commands), 0.1-0.2 s of CPU each; an agent of a 1-episode small swarm then spent 0.4 CPU s in
all, 0.1 since. ``tests/test_launcher.py`` runs a swarm with
``PYTHONPROFILEIMPORTTIME`` and checks that its children import nothing after the fork."""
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


def _reap(send: Callable[[dict[str, Any]], None]) -> None:
    """Reap every child that ended, telling ``send`` its exit code."""
    while True:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        send({"exited": pid, "code": os.waitstatus_to_exitcode(status)})


def _start(role: str, tell: Callable[[dict[str, Any]], None]) -> None:
    """A fresh process's set-up: die with the launcher, ignore Ctrl-C, log to stderr, import and warm up.

    ``tell`` gets ``{"compiling": true}`` if numba really compiles (a cold cache), so the
    launcher can say why it waits.
    """
    from brnes.daemons.lifecycle import die_with_parent

    die_with_parent()  # the launcher's PARENT_ENV: a SIGKILLed launcher takes this process, and so its children
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the launcher stops the children; this one ends with its input
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format=LOG_FORMAT.format(role=role))
    import brnes.cli.app  # noqa: F401  # every command and the daemons it runs

    for module in PRELOAD:
        importlib.import_module(module)
    from brnes.experiments.launcher import warm_up_swarm

    said: list[bool] = []

    def compiling() -> None:
        if not said:
            said.append(True)
            tell({"compiling": True})

    warm_up_swarm(compiling)  # an agent's kernels (every rule, mechanism and strategy) and the grid's, once for all
    # Every object so far out of the collector's sight (the fork-server practice): a child's full collections
    # then skip the imports' objects instead of touching, and so copying, their pages.
    gc.collect()
    gc.freeze()


def serve(inp: int = 0, out: int = 1, *, warm: bool = True) -> None:
    """Say ready on ``out``, then fork one child per request read from ``inp`` until it closes.

    ``warm``: import and warm up first (a fresh zygote); a fork of a warm mother has done so.
    """

    def tell(message: dict[str, Any]) -> None:
        _send(out, message)

    if warm:
        _start("zygote", tell)
    tell({"ready": True})
    pending = b""
    while True:
        readable, _, _ = select.select([inp], [], [], REAP_S)
        _reap(tell)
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
                tell({"error": f"the zygote runs threads {', '.join(threads)}: a fork could deadlock"})
                continue
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
            pid = os.fork()
            if pid == 0:
                _become(request, (inp, out))
            tell({"pid": pid})


# -- the mother: one warm process per launcher, forking each swarm's zygote ---------------------


def arg_area() -> tuple[int, int] | None:
    """Where this process's command line lives in its memory (``arg_start``, ``arg_end`` of /proc/self/stat)."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()  # from field 3 (state) on: arg_start is field 48
        return int(fields[45]), int(fields[46])
    except (OSError, IndexError, ValueError):
        return None


def set_title(words: list[str]) -> bool:
    """Make ``/proc/self/cmdline`` (what ``ps`` shows, and what a fork inherits) read ``words``.

    Written over the original arguments' memory, NUL-padded, as PostgreSQL and ``setproctitle``
    do; false, with nothing written, where they do not fit (the mother is given ``TITLE_ROOM`` bytes).
    """
    area = arg_area()
    data = title_bytes(words)
    if area is None or len(data) > area[1] - area[0]:
        return False
    import ctypes

    ctypes.memmove(area[0], data.ljust(area[1] - area[0], b"\0"), area[1] - area[0])
    return True


def _become_zygote(request: dict[str, Any], fds: list[int], channel: socket.socket, mother: int) -> None:
    """In a fork of the mother: become a swarm's zygote, talking to the launcher over the two pipes it sent."""
    try:
        os.setpgid(0, 0)
        log = os.open(request["log"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        channel.detach()  # its fd 0 is replaced just below, not closed (that would free 0 for the next open)
        for fd, onto in ((fds[0], 0), (fds[1], 1), (log, 2)):
            os.dup2(fd, onto)
        for fd in {*fds, log} - {0, 1, 2}:
            os.close(fd)
        set_title(request["title"])  # the swarm's name and run folder, as a fresh zygote's; its forks inherit it
        from brnes.daemons.lifecycle import PARENT_ENV, die_with_parent

        os.environ[PARENT_ENV] = str(mother)
        die_with_parent()  # the mother dies with the launcher, this zygote with the mother, its children with it
        for handler in logging.root.handlers:  # the mother's, now writing to this zygote's log
            handler.setFormatter(logging.Formatter(LOG_FORMAT.format(role="zygote")))
        names = request["title"][len(ZYGOTE_COMMAND) :]
        logging.getLogger(__name__).info("forked from the mother (pid %d): %s", mother, " ".join(names))
        serve(0, 1, warm=False)
        code = 0
    except BaseException:
        traceback.print_exc()
        code = 1
    os._exit(code)


def mother(channel_fd: int = 0) -> None:
    """Import and warm up once, then fork one swarm zygote per request on the channel (fd 0) until it closes.

    The channel is a ``SOCK_SEQPACKET`` Unix socket: each request is one JSON message
    ``{"title", "log"}`` carrying two file descriptors (the zygote's input and output pipes); the
    answers are ``{"compiling": true}`` if it compiles, ``{"ready": true, "room": BYTES}`` once,
    ``{"pid": N}`` (or ``{"error"}``) per request, and ``{"exited": N, "code": C}`` when a zygote ends.
    """
    channel = socket.socket(fileno=channel_fd)

    def tell(message: dict[str, Any]) -> None:
        channel.send(json.dumps(message).encode())

    _start("mother", tell)
    area = arg_area()
    set_title(sys.orig_argv[: sys.orig_argv.index(MOTHER_FLAG) + 1])  # without the padding it was given
    tell({"ready": True, "room": area[1] - area[0] if area else 0})
    while True:
        readable, _, _ = select.select([channel], [], [], REAP_S)
        _reap(tell)
        if not readable:
            continue
        data, fds, _, _ = socket.recv_fds(channel, 1 << 16, 2)
        if not data:
            return  # the launcher closed it (at its exit) or is gone
        request = json.loads(data)
        threads = _unsafe_threads()
        if threads or len(fds) != 2:
            why = f"the mother runs threads {', '.join(threads)}" if threads else f"{len(fds)} pipes sent, not 2"
            tell({"error": why})
        else:
            for stream in (sys.stdout, sys.stderr):
                stream.flush()
            me = os.getpid()
            pid = os.fork()
            if pid == 0:
                _become_zygote(request, fds, channel, me)
            tell({"pid": pid})
        for fd in fds:
            os.close(fd)


if __name__ == "__main__":
    if MOTHER_FLAG in sys.argv[1:]:
        mother()
    else:
        serve()
