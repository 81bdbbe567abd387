"""Helpers to run real swarm processes in tests: unique swarm names, free ports, bounded waits."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

from brnes.daemons.zconf import free_tcp_port

BRNES = [sys.executable, "-m", "brnes.cli.app"]


def swarm_name() -> str:
    return "t" + uuid.uuid4().hex[:10]


class Swarm:
    """An environment plus agents, each a process, on loopback; everything is killed at close."""

    def __init__(
        self, tmp: Path, run_args: list[str], *, step_timeout: float = 5.0, env_args: tuple[str, ...] = (),
        endpoint: str | None = None, env_ns: str | None = None, name: str | None = None,
    ) -> None:  # fmt: skip
        self.tmp = tmp
        self.name = name or swarm_name()
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_tcp_port()}"
        self.out = tmp / "run"
        self.logs = tmp / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.agents: dict[int, subprocess.Popen[bytes]] = {}
        self.env = self._spawn(
            "env", ["env", *run_args, "--out", str(self.out), "--swarm", self.name, "--listen", self.endpoint,
                    "--step-timeout", str(step_timeout), "--join-timeout", "60", *env_args], ns=env_ns,
        )  # fmt: skip

    def _spawn(self, label: str, args: list[str], ns: str | None = None) -> subprocess.Popen[bytes]:
        cmd = [*BRNES, *args]
        if ns is not None:
            cmd = ["ip", "netns", "exec", ns, *cmd]
        log = (self.logs / f"{label}.log").open("ab")
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def agent(
        self, k: int, *extra: str, connect: str | None = None, listen: str = "tcp/127.0.0.1:0", ns: str | None = None
    ) -> subprocess.Popen[bytes]:
        proc = self._spawn(
            f"agent-{k}", ["agent", "--id", str(k), "--swarm", self.name, "--connect", connect or self.endpoint, "--listen", listen,
                           "--checkpoint-dir", str(self.tmp / "agents"), *extra], ns=ns,
        )  # fmt: skip
        self.agents[k] = proc
        return proc

    def wait(self, timeout: float) -> int:
        try:
            return self.env.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"the environment did not finish within {timeout} s; logs: {self.log_tail()}") from None

    def episodes_done(self) -> int:
        path = self.out / "episodes.csv"
        if not path.exists():
            return 0
        with path.open() as f:
            return len({r["episode"] for r in csv.DictReader(f)})

    def wait_episodes(self, n: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while self.episodes_done() < n:
            if time.monotonic() > deadline or self.env.poll() is not None:
                raise AssertionError(f"only {self.episodes_done()} episodes after {timeout} s; logs: {self.log_tail()}")
            time.sleep(0.1)

    def wait_log(self, label: str, text: str, timeout: float) -> None:
        """Wait until the log of ``label`` contains ``text``."""
        log = self.logs / f"{label}.log"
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

    def close(self) -> None:
        for proc in [self.env, *self.agents.values()]:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 5
        for proc in [self.env, *self.agents.values()]:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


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
