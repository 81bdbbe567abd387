"""``brnes sweep --ray`` on a real Ray cluster of two "hosts": network namespaces of the test bed.

The head node runs in host 0, a second node in host 1 (its own network stack: the tasks it runs
really cross the bridge), the driver (``brnes sweep``) in host 0, as a user runs it on the head.
Each node is ``ray start --block`` in a process group of its own, started by the test with a
temporary folder and an authentication token of its own, and stopped by that group (SIGTERM, then
SIGKILL): never ``ray stop`` or a match on process names, which would reach any Ray on this machine.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from netns import NetBed, namespaces_left, netns_unavailable
from swarmkit import episode_rows

WHY_NOT = netns_unavailable()
VENV_BIN = Path(sys.executable).parent
BRNES_BIN = str(VENV_BIN / "brnes")
RAY_BIN = str(VENV_BIN / "ray")
PORT = 6379
TASK_TITLE = "ray::ray_cell_task"
"""The process title Ray gives a worker while it runs one of the sweep's tasks (``ray::IDLE`` between tasks)."""

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        importlib.util.find_spec("ray") is None, reason="ray is not installed: pip install -e '.[cluster]'"
    ),
    pytest.mark.skipif(WHY_NOT is not None, reason=f"network namespaces unusable here: {WHY_NOT}"),
]


def processes() -> list[tuple[int, int, int, str]]:
    """``(pid, parent, process group, command line)`` of every live process (from ``/proc``; zombies left out)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        if fields[0] != "Z":
            out.append((int(d.name), int(fields[1]), int(fields[2]), cmd))
    return out


def family(group: int) -> list[tuple[int, str]]:
    """``(pid, command line)`` of process group ``group`` and every descendant of its members.

    A raylet starts its workers in sessions of their own: they are its children, not in its group.
    """
    procs = processes()
    members = {pid for pid, _, pgid, _ in procs if pgid == group}
    grew = True
    while grew:  # bounded: each round adds a process, or ends
        more = {pid for pid, parent, _, _ in procs if parent in members} - members
        members |= more
        grew = bool(more)
    return [(pid, cmd) for pid, _, _, cmd in procs if pid in members]


def running_tasks(group: int | None = None) -> list[int]:
    """Processes running a sweep task now (of process group ``group`` and its descendants only, when given)."""
    procs = [(pid, cmd) for pid, _, _, cmd in processes()] if group is None else family(group)
    return [pid for pid, cmd in procs if cmd.startswith(TASK_TITLE)]


def wait_until(what: str, ready, timeout: float, poll: float = 0.05, what_else=None) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not ready():
        assert time.monotonic() < deadline, f"no {what} after {timeout:.0f} s" + (
            f": {what_else()}" if what_else else ""
        )
        time.sleep(poll)


class RayCluster:
    """A Ray head in host 0 of ``bed`` and worker nodes in its other hosts, each ``ray start --block`` in its own group."""

    def __init__(self, bed: NetBed) -> None:
        self.bed = bed
        self.tmp = Path(tempfile.mkdtemp(prefix="bray", dir="/tmp"))  # short: Ray's socket paths must fit 107 bytes
        self.address = f"{bed.addresses[0]}:{PORT}"
        self.env = {
            **os.environ,
            "RAY_AUTH_TOKEN": secrets.token_hex(32),  # this cluster's own: nothing else can join it, it joins nothing
            "RAY_USAGE_STATS_ENABLED": "0",  # no report leaves the machine
        }
        self.nodes: dict[int, subprocess.Popen[bytes]] = {}

    def in_host(self, host: int, *args: str) -> list[str]:
        return ["ip", "netns", "exec", self.bed.hosts[host], *args]

    def driver(self, *args: str) -> subprocess.Popen[str]:
        """``args`` (a ``brnes sweep --ray``) on host 0, in a process group of its own, its output captured."""
        return subprocess.Popen(
            self.in_host(0, *args),
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            process_group=0,
        )

    def start(self, host: int) -> None:
        """Ray's node on ``host``: the head on host 0 (one CPU for tasks), a worker node elsewhere (one CPU)."""
        role = (
            ["--head", "--port", str(PORT), "--include-dashboard=false"] if host == 0 else ["--address", self.address]
        )
        args = [RAY_BIN, "start", "--block", *role, "--node-ip-address", self.bed.addresses[host], "--num-cpus", "1"]
        args += ["--temp-dir", str(self.tmp / f"node{host}"), "--disable-usage-stats"]
        log = (self.tmp / f"node{host}.log").open("wb")
        self.nodes[host] = subprocess.Popen(
            self.in_host(host, *args), env=self.env, stdout=log, stderr=subprocess.STDOUT, process_group=0
        )

    def alive_nodes(self) -> int:
        """Nodes the cluster counts alive (asked from host 0, as a driver there would)."""
        probe = f"import ray; ray.init(address={self.address!r}); print(sum(n['Alive'] for n in ray.nodes()))"
        r = subprocess.run(
            self.in_host(0, sys.executable, "-c", probe), env=self.env, capture_output=True, text=True, timeout=60
        )
        return int(r.stdout.strip().splitlines()[-1]) if r.returncode == 0 and r.stdout.strip() else 0

    def wait_nodes(self, n: int, timeout: float = 120.0) -> None:
        for host, proc in self.nodes.items():
            assert proc.poll() is None, f"ray node {host} exited: {self.log(host)}"
        wait_until(f"{n} Ray nodes alive", lambda: self.alive_nodes() >= n, timeout, poll=1.0)

    def log(self, host: int) -> str:
        return (self.tmp / f"node{host}.log").read_text(errors="replace")[-3000:]

    def titles(self) -> dict[int, list[str]]:
        """The command lines of every node's processes (what a failed wait shows)."""
        return {h: [cmd[:80] for _, cmd in family(self.group(h))] for h in self.nodes}

    def group(self, host: int) -> int:
        return self.nodes[host].pid  # process_group=0: the group's id is its leader's pid

    def kill(self, host: int) -> None:
        """The machine of ``host`` dies: every process of its node at once (its group and their workers: SIGKILL)."""
        for pid, _ in family(self.group(host)):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self.nodes[host].wait(timeout=30)

    def stop(self) -> list[int]:
        """Stop every node (workers first, then the head): SIGTERM to its group, SIGKILL after a grace; pids left."""
        seen = {
            pid for h in self.nodes for pid, _ in family(self.group(h))
        }  # before a raylet dies and orphans its workers
        for host in sorted(self.nodes, reverse=True):
            proc = self.nodes[host]
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    # A node drains for up to 30 s when asked to stop: a test needs it gone, not drained, and
                    # whatever is left after a short grace is SIGKILLed below, as a dead machine's would be.
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    pass
            for pid, _ in family(proc.pid):  # whatever of the node is left, its raylet's workers too
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            proc.wait(timeout=30)
        deadline = time.monotonic() + 30
        while (left := [pid for pid, _, _, _ in processes() if pid in seen]) and time.monotonic() < deadline:
            time.sleep(0.2)
        shutil.rmtree(self.tmp, ignore_errors=True)
        return left


@pytest.fixture
def cluster():  # type: ignore[no-untyped-def]
    with NetBed(hosts=2) as bed:
        c = RayCluster(bed)
        try:
            c.start(0)
            c.wait_nodes(1)
            c.start(1)
            c.wait_nodes(2)
            yield c
        finally:
            assert c.stop() == [], "Ray processes left behind"
        tag = bed.tag
    assert namespaces_left(tag) == []


GRID = ["--scale", "medium", "--grid", "framework=brnes,adhoctd,darl", "--grid", "attackers=0,0.4", "--seeds", "2"]
EPISODES = ["--episodes", "1500"]  # runs of a few seconds: host 1 dies with one under way


def sweep_args(out: Path, *more: str) -> list[str]:
    return [BRNES_BIN, "sweep", *GRID, *EPISODES, "--out", str(out), *more]


def ran_on(out: Path) -> dict[str, str]:
    """Run name -> where its summary says it ran."""
    if not (out / "runs").exists():
        return {}
    return {
        p.name: json.loads((p / "summary.json").read_text()).get("ran_on", "")
        for p in sorted((out / "runs").iterdir())
        if (p / "summary.json").exists() and json.loads((p / "summary.json").read_text())["status"] == "complete"
    }


def test_a_sweep_on_two_hosts_equals_the_local_one_bit_for_bit_even_when_a_node_dies(cluster, tmp_path):
    local = subprocess.run(sweep_args(tmp_path / "local"), capture_output=True, text=True, timeout=600)
    assert local.returncode == 0, local.stdout + local.stderr

    out = tmp_path / "ray"
    driver = cluster.driver(*sweep_args(out, "--ray", cluster.address))
    try:
        # Host 1 has finished a run and is running another: then its machine dies.
        remote = f"ray node {cluster.bed.addresses[1]}"
        wait_until("a run finished on host 1", lambda: remote in ran_on(out).values(), 300)
        wait_until(
            "a task running on host 1", lambda: running_tasks(cluster.group(1)) != [], 120, what_else=cluster.titles
        )
        finished_before = len(ran_on(out))
        cluster.kill(1)
        stdout, stderr = driver.communicate(timeout=600)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
            driver.wait()
    assert driver.returncode == 0, stdout + stderr
    print(stderr.splitlines()[0], f"(host 1 killed after {finished_before} runs)")
    assert "on the Ray cluster at" in stderr and "2 CPUs on 2 nodes" in stderr and "0 failed" in stderr

    where = ran_on(out)
    assert len(where) == 12 and finished_before < 12  # every run, though host 1 died with one of them under way
    assert remote in where.values() and f"ray node {cluster.bed.addresses[0]}" in where.values()
    for name in where:  # the seed decides everything: the same folders, whoever ran them
        assert episode_rows(out / "runs" / name) == episode_rows(tmp_path / "local" / "runs" / name), name
        for tables in ("qtables.npz", "heatmaps.npz"):
            with np.load(out / "runs" / name / tables) as a, np.load(tmp_path / "local" / "runs" / name / tables) as b:
                assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files), (name, tables)
    assert (out / "sweep.md").read_text().count("| 2 |") == 6  # the report: 6 cells of 2 seeds


def test_ctrl_c_of_the_driver_leaves_no_task_running_on_any_host(cluster, tmp_path):
    out = tmp_path / "ray"
    args = [BRNES_BIN, "sweep", *GRID, "--episodes", "3000", "--out", str(out), "--ray", cluster.address]
    driver = cluster.driver(*args)
    try:
        wait_until("tasks running on both hosts", lambda: all(running_tasks(cluster.group(h)) for h in (0, 1)), 300)
        os.killpg(driver.pid, signal.SIGINT)  # a terminal's Ctrl-C: the driver's whole group
        stdout, stderr = driver.communicate(timeout=120)
    finally:
        if driver.poll() is None:
            os.killpg(driver.pid, signal.SIGKILL)
            driver.wait()
    assert driver.returncode == 130, stdout + stderr
    assert "Traceback" not in stdout + stderr and "interrupted:" in stderr, stdout + stderr
    wait_until("every task stopped", lambda: running_tasks() == [], 60, poll=0.2)
    assert len(ran_on(out)) < 12  # stopped mid-sweep; what finished is kept, the rest runs on the next call
