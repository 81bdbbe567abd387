"""Helpers to run real swarm processes in tests, on the launcher (``brnes.experiments.launcher``)."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import time
import uuid
from pathlib import Path

from brnes.daemons.zconf import NetOptions, free_tcp_port
from brnes.experiments.insiders import Insider
from brnes.experiments.launcher import BRNES_COMMAND, LaunchError, LocalSwarm
from brnes.records.events import read_events

BRNES = list(BRNES_COMMAND)


def swarm_name() -> str:
    return "t" + uuid.uuid4().hex[:10]


class Swarm:
    """An environment plus agents, each a process, on loopback; everything is stopped at close (a LocalSwarm).

    The environment is up when this returns (its ``env-up`` event); agents are started without
    waiting, so a test can start one meant to fail. Logs go to ``tmp/logs``, the run to
    ``tmp/run``, checkpoints to ``tmp/agents``.
    """

    def __init__(
        self,
        tmp: Path,
        run_args: list[str],
        *,
        step_timeout: float = 5.0,
        env_args: tuple[str, ...] = (),
        endpoint: str | None = None,
        env_ns: str | None = None,
        name: str | None = None,
    ) -> None:
        self.tmp = tmp
        self.launcher = LocalSwarm(
            tmp / "run",
            run_args,
            swarm=name or swarm_name(),
            endpoint=endpoint,
            step_timeout=step_timeout,
            env_args=["--join-timeout", "60", *env_args],
            logs=tmp / "logs",
            checkpoints=tmp / "agents",
            env_ns=env_ns,
        )
        self.launcher.start()

    @property
    def name(self) -> str:
        return self.launcher.name

    @property
    def endpoint(self) -> str:
        return self.launcher.endpoint

    @property
    def out(self) -> Path:
        return self.launcher.out

    @property
    def logs(self) -> Path:
        return self.launcher.logs

    @property
    def agents(self) -> dict[int, subprocess.Popen[bytes]]:
        return self.launcher.agents

    @property
    def env(self) -> subprocess.Popen[bytes]:
        assert self.launcher.env is not None
        return self.launcher.env

    @env.setter
    def env(self, proc: subprocess.Popen[bytes]) -> None:
        self.launcher.env = proc  # an environment started again (``_spawn``) takes the first one's place

    def _spawn(self, label: str, args: list[str], ns: str | None = None) -> subprocess.Popen[bytes]:
        return self.launcher.spawn(label, args, ns=ns)

    def agent(
        self, k: int, *extra: str, connect: str | None = None, listen: str = "tcp/127.0.0.1:0", ns: str | None = None
    ) -> subprocess.Popen[bytes]:
        return self.launcher.agent(k, "--listen", listen, *extra, connect=connect, ns=ns, ready=False)

    def wait(self, timeout: float) -> int:
        try:
            return self.launcher.wait(timeout)
        except LaunchError as e:
            raise AssertionError(f"{e}; logs: {self.log_tail()}") from None

    def episodes_done(self) -> int:
        return self.launcher.episodes_done()

    def wait_episodes(self, n: int, timeout: float) -> None:
        try:
            self.launcher.wait_episodes(n, timeout)
        except LaunchError as e:
            raise AssertionError(f"{e}; logs: {self.log_tail()}") from None

    def wait_event(self, timeout: float, **match: object) -> dict[str, object]:
        """The first event of ``events.jsonl`` with every field of ``match`` (e.g. ``event="guest", kind="spy"``).

        A tuple in ``match`` is the values allowed (``event=("gone", "left")``).
        """
        deadline = time.monotonic() + timeout
        while True:
            for e in read_events(self.out / "events.jsonl"):
                if all(e.get(k) in v if isinstance(v, tuple) else e.get(k) == v for k, v in match.items()):
                    return e
            if time.monotonic() > deadline or self.env.poll() is not None:
                raise AssertionError(f"no event {match} after {timeout} s; logs: {self.log_tail()}")
            time.sleep(0.1)

    def wait_log(self, label: str, text: str, timeout: float) -> None:
        """Wait until the log of ``label`` contains ``text``."""
        log = self.launcher.log(label)
        deadline = time.monotonic() + timeout
        while not (log.exists() and text in log.read_text(errors="replace")):
            if time.monotonic() > deadline:
                raise AssertionError(f"{label} never logged {text!r}; logs: {self.log_tail()}")
            time.sleep(0.1)

    def log_tail(self, lines: int = 8) -> str:
        out = []
        for log in sorted(self.logs.glob("*.log")):
            text = log.read_text(errors="replace").splitlines()[-lines:]
            out.append(f"--- {log.name}\n" + "\n".join(text))
        return "\n".join(out)

    def adopt(self, label: str, proc: subprocess.Popen[bytes]) -> subprocess.Popen[bytes]:
        """``proc`` (started by the test) is stopped with the swarm."""
        return self.launcher.adopt(label, proc)

    def close(self) -> None:
        self.launcher.stop()


def guest(sw: Swarm, label: str, *args: str) -> subprocess.Popen[bytes]:
    """Start ``brnes rogue|spy|watch ...`` against ``sw``, logging to its log folder; it is stopped with the swarm.

    Forked from the swarm's zygote like its agents (the command is the same ``brnes`` command a user
    types): a new interpreter would spend a second of CPU importing before it joins.
    """
    return sw._spawn(label, [*args, "--swarm", sw.name, "--connect", sw.endpoint, "--listen", "tcp/127.0.0.1:0"])


def run_with_insider(
    tmp: Path,
    run_args: list[str],
    insider: Insider,
    *,
    creds: Path | None = None,
    agents: int = 5,
    timeout: float = 150,
) -> tuple[Swarm, str, float]:
    """A swarm of ``agents`` agent processes with ``insider`` connected before the first joins (secured by ``creds``).

    Returns the swarm (closed), how its wait ended (``completed``, ``exit N`` or ``not finished (...)``)
    and the seconds from the first agent's start to the end.
    """
    secure = ("--creds", str(creds)) if creds is not None else ()
    endpoint = f"{'tls' if creds else 'tcp'}/127.0.0.1:{free_tcp_port()}"
    sw = Swarm(tmp, run_args, step_timeout=5, env_args=secure, endpoint=endpoint)
    ended, t0 = "completed", time.monotonic()
    try:
        sw.wait_log("env", "waiting for", timeout=60)
        insider.opts = NetOptions(**{**insider.opts.__dict__, "swarm": sw.name, "connect": (sw.endpoint,)})
        insider.start()
        time.sleep(1.0)  # let it connect before the run starts
        t0 = time.monotonic()
        for k in range(agents):
            sw.agent(k, *secure)
        try:
            code = sw.wait(timeout=timeout)
            if code != 0:
                ended = f"exit {code}"
        except AssertionError as e:
            ended = f"not finished ({str(e).splitlines()[0][:120]})"
    finally:
        insider.finish()
        sw.close()
    return sw, ended, time.monotonic() - t0


def episode_rows(run: Path) -> list[dict[str, str]]:
    with (run / "episodes.csv").open() as f:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]


def sim_rows(cfg) -> list[dict[str, str]]:  # type: ignore[no-untyped-def]
    """The simulator's rows for ``cfg``, formatted as ``episodes.csv`` holds them."""
    from brnes.simulator import Simulator

    sim = Simulator(cfg)
    rows = []
    for m in sim.run():
        for r in m.rows():
            rows.append({k: str(v) for k, v in r.items() if k != "wall_s"})
    return rows


def processes_with(text: str) -> list[int]:
    """PIDs of live processes whose command line contains ``text`` (read from /proc)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = (d / "stat").read_text().split(") ")[-1][:1]
        except OSError:
            continue
        if text in cmd and state != "Z":
            pids.append(int(d.name))
    return pids


def wait_port(port: int, host: str = "127.0.0.1", timeout: float = 30) -> None:
    """Wait until something accepts TCP connections on ``host:port``."""
    import socket

    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise AssertionError(f"nothing listens on {host}:{port} after {timeout} s") from None
            time.sleep(0.05)


def summary_of(stdout: str) -> dict[str, str]:
    """The figures of a command's summary table as printed (its ``│ figure │ value │`` rows)."""
    return {m.group(1): m.group(2) for m in re.finditer(r"^│ (.+?) +│ +(.+?) │$", stdout, re.MULTILINE)}


def why_rows_differ(run: Path, expected: list[dict[str, str]]) -> str:
    """For an equality assertion's message: where the swarm's rows first leave ``expected``, and what the run saw.

    A swarm that is not the simulator's run lost or reordered something on the way (a late or refused ask, a
    dropped message): the drops the summary counts and the agents' warnings are where to look.
    """
    rows = episode_rows(run)
    first = next(
        (i for i, (a, b) in enumerate(zip(rows, expected, strict=False)) if a != b), min(len(rows), len(expected))
    )
    lines = [f"{len(rows)} rows against {len(expected)}; the first that differs is row {first}"]
    if first < min(len(rows), len(expected)):
        a, b = rows[first], expected[first]
        lines.append("  " + ", ".join(f"{k}: {a.get(k)} != {b.get(k)}" for k in b if a.get(k) != b.get(k)))
    summary = run / "summary.json"
    if summary.exists():
        lines.append(f"dropped: {json.loads(summary.read_text()).get('dropped_messages')}")
    for log in sorted((run / "logs").glob("*.log")):
        noted = [ln for ln in log.read_text(errors="replace").splitlines() if " WARNING " in ln or "dropped" in ln]
        lines += [f"{log.name}: {ln}" for ln in noted[:5]]
    return "\n".join(lines)
