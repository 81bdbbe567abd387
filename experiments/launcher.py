"""One launcher for a swarm on this machine: the environment, agents and guests as ``brnes`` processes.

:class:`LocalSwarm` is a context manager. Entering starts the environment and waits until it is
up; :meth:`~LocalSwarm.start_agents`, :meth:`~LocalSwarm.agent` and :meth:`~LocalSwarm.guest`
add processes, each waited for until it is in the swarm; leaving stops every process with one
grace policy. Readiness is read from the run's ``events.jsonl`` (``env-up``; ``alive`` with the
process's id), written by the environment from what it sees on the network, never from log
wording or a sleep: a process that exits or stays silent is reported by name, with the error
it exited with (the last ``error: ...`` line a ``brnes`` command writes, read from its log) and
the log's path.

Every child is a ``brnes ...`` process (:data:`BRNES_COMMAND`, or the same command forked from a
warm zygote: :mod:`brnes.experiments.zygote`) in a process group of its own, so
a terminal's Ctrl-C reaches only the parent, which then stops them all: SIGINT to every child at
once (the environment writes the run folder, agents their checkpoints), up to :data:`GRACE_S`
for them to end, then SIGKILL for what is left, and every child reaped. Nothing is orphaned:
not on an exception inside the ``with`` block, not on Ctrl-C or SIGTERM while it starts.
"""

from __future__ import annotations

import contextlib
import json
import re
import signal
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from os import environ, getpid
from pathlib import Path
from types import FrameType, TracebackType
from typing import TYPE_CHECKING, Any, TypeVar

from brnes.config import RunConfig
from brnes.daemons.lifecycle import PARENT_ENV, signals_deferred
from brnes.daemons.zconf import NetOptions, free_tcp_port, with_one_runtime
from brnes.errors import BrnesError
from brnes.experiments.zygote import PYTHON, Forked, Zygote
from brnes.records.events import ALIVE, ENV_UP, read_events
from brnes.records.layout import RunLayout
from brnes.records.runfolder import RunFolderError, clear_failed_start, read_run

if TYPE_CHECKING:  # numba and the kernels (a second of CPU): imported by what warms them up, not by every launcher
    from brnes._jit import CompileLog

BRNES_COMMAND: tuple[str, ...] = (*PYTHON, "-m", "brnes.cli.app")
"""How to run ``brnes`` as a child: the same install as its parent's (:data:`~brnes.experiments.zygote.PYTHON`)."""
GRACE_S = 5.0
"""How long stopped children get to end after SIGINT before SIGKILL (the one grace period).

The environment writes its folder and agents their checkpoints within a fraction of a second of
the SIGINT; what may take longer on a busy machine is the process's exit. Nothing is lost to a
SIGKILL then: every file of a run is written atomically, and agents checkpoint before they report."""
RECORD_COMMAND_ENV = "BRNES_RECORD_COMMAND"
"""Set for the environment child to the command the user typed (a JSON list), for its ``config.json``."""
WARM_START_ENV = "BRNES_WARM_START"
"""``0`` starts every child as a new interpreter (``python -m brnes.cli.app``) instead of a fork of the zygote."""
ZYGOTE_READY_TIMEOUT_S = 900.0
"""How long the zygote may take to be up: on a cold numba cache it compiles every kernel first (minutes, busy)."""
READY_TIMEOUT_S = 120.0
"""How long a process may take to be up (a child imports and compiles the kernels first, on a busy machine too)."""
LOOPBACK = re.compile(r"^[a-z]+/(127\.\d+\.\d+\.\d+|localhost|\[::1\]):\d+$")
"""An endpoint on this machine's loopback (``tcp/127.0.0.1:7447``): no link of it can be cut by a network."""
POLL_S = 0.05
GUEST_KINDS = ("rogue", "spy")
_Proc = TypeVar("_Proc", bound="subprocess.Popen[Any]")
Process = subprocess.Popen[bytes] | Forked
"""A child of the swarm: started as a new process, or forked from the swarm's zygote (a warm start)."""


def warm_up_swarm(on_compile: Callable[[], None] | None = None) -> CompileLog:
    """Compile what a swarm's processes run (or load it from numba's cache): an agent's kernels and the grid's.

    Not the simulator's loop, which no swarm process runs (on a cold cache it is 9 s more).
    ``on_compile`` runs as a compilation starts (never when everything comes from the cache).
    """
    from brnes._jit import CompileLog
    from brnes.daemons.agent import warm_up as warm_agent
    from brnes.daemons.environment import warm_up as warm_environment

    agent, grid = warm_agent(on_compile), warm_environment(on_compile)
    return CompileLog(agent.kernels + grid.kernels, agent.seconds + grid.seconds)


class LaunchError(BrnesError):
    """A process of a local swarm did not come up, or did not end, when it should have."""


class NotUpError(LaunchError):
    """A process exited, or was not in the swarm in time, before it was up."""


class NotDoneError(LaunchError):
    """A wait for the swarm's progress or end ran out."""


def log_tail(path: Path, lines: int = 4, start: int = 0) -> list[str]:
    """The last non-empty lines of a log from byte ``start`` on (none if it cannot be read)."""
    return [line for line in _log_lines(path, start) if line.strip()][-lines:]


def _log_lines(path: Path, start: int) -> list[str]:
    try:
        with path.open("rb") as f:
            f.seek(start)
            return f.read().decode(errors="replace").splitlines()
    except OSError:
        return []


_ERROR_LINE = re.compile(r"^(?:internal error|error): (.+)$")
"""How a ``brnes`` command says why it failed: its one last line on stderr (``brnes.cli.app.main``)."""


def error_of(path: Path, start: int = 0) -> str | None:
    """The error a ``brnes`` child gave as its reason to exit (its last ``error: ...`` line in its log), if any."""
    causes = [m.group(1).strip() for m in map(_ERROR_LINE.match, _log_lines(path, start)) if m]
    return causes[-1] if causes else None


def swarm_name() -> str:
    """A fresh swarm name, so swarms started side by side never hear each other."""
    return "local" + uuid.uuid4().hex[:10]


def net_args(net: NetOptions, *, listen: bool) -> list[str]:
    """Command-line form of the network options every child gets: the environment's (``listen``) or an agent's."""
    args = [arg for e in net.connect for arg in ("--connect", e)]
    if listen:
        args += [arg for e in net.listen for arg in ("--listen", e)]
    else:
        # Agents listen on the same hosts (any port), so peers joining from elsewhere reach them too.
        args += [arg for e in net.listen for arg in ("--listen", e.rsplit(":", 1)[0] + ":0")]
    if net.config_file is not None:
        args += ["--config", str(net.config_file.resolve())]
    if net.multicast:
        args.append("--multicast")
    return args


@dataclass
class Child:
    """One process of the swarm."""

    label: str
    """Its name in messages and its log's name (``env``, ``agent-3``, ``spy``)."""
    proc: subprocess.Popen[Any] | Forked
    log: Path
    events_before: int
    """Events in ``events.jsonl`` when it started: only later ones speak of it."""
    log_start: int = 0
    """Bytes in its log when it started (logs are appended to): only what follows is its own."""


def _stop_like_ctrl_c(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


class LocalSwarm:
    """An environment plus agents and guests on this machine, each a ``brnes`` process; stopped and reaped on exit.

    ``run_args`` are the run options of ``brnes env`` (``["--resume"]`` to go on with the run in
    ``out``); ``env_args`` more options for the environment only, ``agent_args`` for every agent.
    ``creds`` secures the swarm (the folder every process takes its credentials from). The
    environment listens on ``env_listen`` (default: ``endpoint``, where every child connects);
    ``command``, if given, is what its ``config.json`` records as the run's command (the one the
    user typed, e.g. ``brnes swarm up ...``) instead of the environment's own. Logs go to
    ``RunLayout(out).log(label)``, or to ``logs/<label>.log`` when ``logs`` is given; agents'
    checkpoints to ``RunLayout(out).agents`` unless ``checkpoints`` says where. ``env_ns`` (and
    ``ns`` per process) runs it in a network namespace (``ip netns exec NS``).

    ``warm`` (default: yes, unless ``BRNES_WARM_START=0``) forks every child outside a namespace
    from one :class:`~brnes.experiments.zygote.Zygote`, which imported ``brnes`` and loaded its
    kernels once: a child then costs a fork, not a second of CPU (see that module). Its log is
    ``zygote.log``; on a cold numba cache it is where the kernels are compiled, before the
    environment starts. With ``mother`` (the default) the zygote is itself a fork of this
    process's warm :class:`~brnes.experiments.zygote.Mother`, so swarms started one after another
    pay the imports and the warm-up once; without, each swarm's zygote is a new interpreter.
    ``on_compile`` is called (from another thread) if the warming process compiles the kernels.

    A swarm whose every link is on loopback (the environment listens on loopback endpoints only, and
    the child runs outside a namespace) runs its children's Zenoh on one runtime thread
    (:data:`~brnes.daemons.zconf.ONE_RUNTIME`), unless the user set ``ZENOH_RUNTIME``: on a
    2-core machine it is the faster layout, and its slow rejoin after a cut link cannot happen
    where no network is crossed (docs/performance.md).
    """

    def __init__(
        self,
        out: Path,
        run_args: Sequence[str],
        *,
        swarm: str | None = None,
        endpoint: str | None = None,
        step_timeout: float | None = None,
        env_args: Sequence[str] = (),
        agent_args: Sequence[str] = (),
        creds: Path | None = None,
        env_listen: Sequence[str] | None = None,
        command: Sequence[str] | None = None,
        logs: Path | None = None,
        checkpoints: Path | None = None,
        env_ns: str | None = None,
        ready_timeout: float = READY_TIMEOUT_S,
        grace: float = GRACE_S,
        warm: bool | None = None,
        mother: bool = True,
        on_compile: Callable[[], None] | None = None,
    ) -> None:
        self.out = out
        self.layout = RunLayout(out)
        self.name = swarm or swarm_name()
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_tcp_port()}"
        self.run_args = list(run_args)
        self.step_timeout = step_timeout
        self.env_args = list(env_args)
        self.agent_args = list(agent_args)
        self.creds = creds
        self.env_listen = list(env_listen) if env_listen is not None else [self.endpoint]
        self.command = list(command) if command is not None else None
        self.logs = logs or self.layout.logs
        self.checkpoints = checkpoints or self.layout.agents
        self.env_ns = env_ns
        self.ready_timeout = ready_timeout
        self.grace = grace
        self.warm = warm if warm is not None else environ.get(WARM_START_ENV, "1") != "0"
        self.mother = mother
        self.on_compile = on_compile
        self._zygote: Zygote | None = None
        self.env: Process | None = None
        """The environment process (the latest one, if it was started again)."""
        self.agents: dict[int, Process] = {}
        """Agent id -> its process (the latest one started with that id)."""
        self.guests: dict[int, Process] = {}
        """Guest id -> its process."""
        self._children: list[Child] = []
        self._saved_sigterm: Any = None
        self._config: RunConfig | None = None

    # -- start ------------------------------------------------------------------------------

    def __enter__(self) -> LocalSwarm:
        if self.env is None:  # (a swarm started already, e.g. on a second port, is only stopped at the exit)
            self.start()
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()

    def start(self) -> None:
        """Start the environment and wait until it is up; on any failure (Ctrl-C too) stop what started, then raise."""
        if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
            # A plain SIGTERM would end this process and leave the children running: stop them as on Ctrl-C.
            self._saved_sigterm = signal.signal(signal.SIGTERM, _stop_like_ctrl_c)
        args = ["env", *self.run_args, "--out", str(self.out), "--swarm", self.name]
        args += [arg for e in self.env_listen for arg in ("--listen", e)]
        if self.step_timeout is not None:
            args += ["--step-timeout", repr(self.step_timeout)]
        args += [*self._creds_args(), *self.env_args]
        if "--resume" not in self.run_args:
            # What a start that failed before its first episode left is no run: cleared before any child
            # starts, so the environment writes a fresh folder and the readiness waits read only its events.
            clear_failed_start(self.out)
        try:
            try:
                self.logs.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise LaunchError(f"cannot write logs to {self.logs}: {e.strerror or e}", field="out") from e
            if self.warm:
                names = ["--swarm", self.name, "--out", str(self.out)]  # the children's command line too
                self._zygote = Zygote(
                    names,
                    self.log("zygote"),
                    ready_timeout=ZYGOTE_READY_TIMEOUT_S,
                    mother=self.mother,
                    on_compile=self.on_compile,
                )
            self.env = self.spawn("env", args, ns=self.env_ns)
            self._wait_up([(self._child(self.env), "the environment", None)])
        except BaseException:
            self.stop()
            raise

    def spawn(self, label: str, args: Sequence[str], *, ns: str | None = None) -> Process:
        """Start ``brnes <args>``, logging to its log (appended to), without waiting; it is stopped with the rest."""
        log = self.log(label)
        cmd = [*BRNES_COMMAND, *args]
        if ns is not None:
            cmd = ["ip", "netns", "exec", ns, *cmd]
        before = len(read_events(self.layout.events))
        child_env = {**environ, "PYTHONUNBUFFERED": "1", PARENT_ENV: str(getpid())}
        if ns is None and self.on_loopback:
            child_env = with_one_runtime(child_env)
        if self.command is not None and args[:1] == ["env"]:
            child_env[RECORD_COMMAND_ENV] = json.dumps(list(self.command))
        with log.open("ab") as f, signals_deferred():
            start = f.tell()
            # A process group of its own: a terminal's Ctrl-C goes to the foreground group alone, the parent's,
            # which then stops the children in order. (Not a session of its own: the kernel's autogroup scheduler
            # would give each child the CPU share of a whole session, and a swarm would crowd out everything else.)
            proc: Process
            if self._zygote is not None and ns is None:  # a warm start; in a namespace, ``ip netns exec`` runs it
                proc = self._zygote.spawn(args, child_env, log, Path.cwd())
            else:
                proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, process_group=0, env=child_env)
            self._children.append(Child(label, proc, log, before, start))
        return proc

    @property
    def on_loopback(self) -> bool:
        """Whether the environment listens on loopback alone (so no child outside a namespace crosses a network)."""
        return self.env_ns is None and all(LOOPBACK.match(e) for e in self.env_listen)

    def adopt(self, label: str, proc: _Proc) -> _Proc:
        """Stop ``proc``, started by the caller (a ``brnes watch`` whose output it reads), with the rest."""
        self._children.append(Child(label, proc, self.log(label), len(read_events(self.layout.events))))
        return proc

    def agent(
        self, k: int, *extra: str, connect: str | None = None, ns: str | None = None, ready: bool = True
    ) -> Process:
        """Start agent ``k`` (``extra``: more ``brnes agent`` options); with ``ready``, wait until it is in."""
        args = [
            "agent",
            "--id",
            str(k),
            "--swarm",
            self.name,
            "--connect",
            connect or self.endpoint,
            "--checkpoint-dir",
            str(self.checkpoints),
            *self._creds_args(),
            *self.agent_args,
            *extra,
        ]
        proc = self.agents[k] = self.spawn(f"agent-{k}", args, ns=ns)
        if ready:
            self._wait_up([(self._child(proc), f"agent {k}", k)])
        return proc

    def start_agents(self, ids: Iterable[int] | None = None) -> None:
        """Start agents ``ids`` (default: every agent of the run) together; wait until all are in the swarm."""
        ids = list(range(self.config.grid.agents) if ids is None else ids)
        procs = [(k, self.agent(k, ready=False)) for k in ids]
        self._wait_up([(self._child(proc), f"agent {k}", k) for k, proc in procs])

    def guest(
        self,
        kind: str,
        *args: str,
        agent: int | None = None,
        label: str | None = None,
        ns: str | None = None,
        ready: bool = True,
    ) -> Process:
        """Start a guest (``kind``: ``rogue`` or ``spy``; ``args``: its options) as id ``agent`` (default: next slot).

        With ``ready``, wait until it is in the swarm. Its log is ``<label>.log`` (default ``<kind>-<id>``).
        """
        if kind not in GUEST_KINDS:
            raise LaunchError(f"a guest is one of {', '.join(GUEST_KINDS)}, not {kind!r}", field="kind")
        k = agent if agent is not None else self.config.grid.agents + len(self.guests)
        cmd = [kind, *args, "--id", str(k), "--swarm", self.name, "--connect", self.endpoint]
        proc = self.guests[k] = self.spawn(label or f"{kind}-{k}", cmd, ns=ns)
        if ready:
            self._wait_up([(self._child(proc), f"the {kind} (guest {k})", k)])
        return proc

    def _creds_args(self) -> list[str]:
        return [] if self.creds is None else ["--creds", str(self.creds)]

    def _child(self, proc: Process) -> Child:
        return next(c for c in self._children if c.proc is proc)

    def _wait_up(self, waiting: list[tuple[Child, str, int | None]]) -> None:
        """Wait until each child is up: ``env-up`` for the environment (id None), else ``alive`` with its id."""
        deadline = time.monotonic() + self.ready_timeout
        env = self._child(self.env) if self.env is not None else None
        while waiting:
            events = read_events(self.layout.events)
            waiting = [
                (c, what, k)
                for c, what, k in waiting
                if not any(
                    e.get("event") == (ENV_UP if k is None else ALIVE) and (k is None or e.get("agent") == k)
                    for e in events[c.events_before :]
                )
            ]
            if not waiting:
                return
            child, what, _ = waiting[0]
            for c, w, _ in waiting:
                if c.proc.poll() is not None:
                    raise self._not_up(c, w, f"it exited with code {c.proc.returncode}")
            if env is not None and env is not child and env.proc.poll() is not None:
                raise self._not_up(
                    env, "the environment", f"it exited with code {env.proc.returncode} while {what} was joining"
                )
            if time.monotonic() > deadline:
                raise self._not_up(child, what, f"not in the swarm after {self.ready_timeout:g} s")
            time.sleep(POLL_S)

    @staticmethod
    def _not_up(child: Child, what: str, why: str) -> NotUpError:
        """Why ``child`` is not up: the error it exited with (from its log) and the log's path, else the log's end."""
        cause = error_of(child.log, child.log_start) if child.proc.poll() is not None else None
        if cause is not None:
            return NotUpError(f"{what} did not come up ({why}): {cause}; see {child.log}")
        tail = " | ".join(log_tail(child.log, start=child.log_start))
        return NotUpError(
            f"{what} did not come up ({why}); see {child.log}" + (f", which ends: {tail}" if tail else "")
        )

    # -- while it runs ---------------------------------------------------------------------------

    def log(self, label: str) -> Path:
        """The log of process ``label``."""
        return self.logs / self.layout.log(label).name

    def error_of(self, label: str) -> str | None:
        """The error process ``label`` (its latest start) gave as its reason to exit, from its log; ``None`` if none."""
        child = next((c for c in reversed(self._children) if c.label == label), None)
        return None if child is None else error_of(child.log, child.log_start)

    @property
    def config(self) -> RunConfig:
        """The run's config, as the environment wrote it into the run folder (once it is up)."""
        if self._config is None:
            try:
                self._config = read_run(self.out).config
            except (RunFolderError, KeyError) as e:
                raise LaunchError(
                    f"the run folder {self.out} has no config yet: start the swarm first ({e})", field="out"
                ) from e
        return self._config

    @property
    def procs(self) -> dict[str, Process]:
        """Label -> process, for every process started (the latest per label)."""
        return {c.label: c.proc for c in self._children}

    def running(self) -> bool:
        """Whether the environment still runs; raises :class:`LaunchError` once every agent process has failed."""
        env = self._env()
        if env.proc.poll() is not None:
            return False
        if self.agents and all(p.poll() not in (None, 0) for p in self.agents.values()):
            raise LaunchError(f"every agent process failed (see {self.log('agent-*')})")
        return True

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the environment to end (the run complete, or interrupted, or failed); its exit code.

        An environment that ended cleanly has told every process to stop: they get the grace
        period to end by themselves (their last checkpoint and record written) before this returns.
        """
        env = self._env()
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.running():
            if deadline is not None and time.monotonic() > deadline:
                raise self._not_done(env, f"the environment did not end within {timeout:g} s")
            with contextlib.suppress(subprocess.TimeoutExpired):
                env.proc.wait(timeout=0.2)
        code = env.proc.wait()
        if code in (0, 130):
            until = time.monotonic() + self.grace
            for c in self._children:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.proc.wait(timeout=max(0.0, until - time.monotonic()))
        return code

    def wait_exit(self, label: str, timeout: float) -> int:
        """Wait for process ``label`` to end by itself; its exit code."""
        child = next(c for c in reversed(self._children) if c.label == label)
        try:
            return child.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise self._not_done(child, f"{label} did not end within {timeout:g} s") from None

    def episodes_done(self) -> int:
        """Episodes in ``episodes.csv`` so far."""
        try:
            return len({r["episode"] for r in read_run(self.out).episodes})
        except RunFolderError:
            return 0

    def wait_episodes(self, n: int, timeout: float) -> None:
        """Wait until ``n`` episodes are done."""
        env = self._env()
        deadline = time.monotonic() + timeout
        while self.episodes_done() < n:
            if not self.running():
                raise self._not_done(
                    env,
                    f"the environment ended (code {env.proc.returncode}) after {self.episodes_done()} of {n} episodes",
                )
            if time.monotonic() > deadline:
                raise self._not_done(env, f"only {self.episodes_done()} of {n} episodes after {timeout:g} s")
            time.sleep(POLL_S * 2)

    def _env(self) -> Child:
        if self.env is None:
            raise LaunchError("the swarm is not started")
        return self._child(self.env)

    @staticmethod
    def _not_done(child: Child, why: str) -> NotDoneError:
        tail = " | ".join(log_tail(child.log, start=child.log_start))
        return NotDoneError(f"{why}; see {child.log}" + (f", which ends: {tail}" if tail else ""))

    # -- stop -----------------------------------------------------------------------------------

    def stop(self) -> None:
        """SIGINT every live child at once, wait up to the grace period, SIGKILL what is left; reap all.

        A second Ctrl-C while waiting kills at once (and is raised again once every child is reaped).
        """
        live = [c.proc for c in self._children if c.proc.poll() is None]
        for proc in live:
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + self.grace
        interrupted = False
        try:
            for proc in live:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except KeyboardInterrupt:
            interrupted = True
        finally:
            for c in self._children:
                if c.proc.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        c.proc.kill()
            for c in self._children:
                c.proc.wait()
            if self._zygote is not None:
                self._zygote.close()
                self._zygote = None
            if self._saved_sigterm is not None:
                signal.signal(signal.SIGTERM, self._saved_sigterm)
                self._saved_sigterm = None
        if interrupted:
            raise KeyboardInterrupt
