"""Where the test suite's CPU goes: every process's CPU, put to the test that started it, by kind and by test.

Runs ``pytest`` (the suite's own options, plus whatever follows ``--``) with a small plugin that
records each test's start, end and the worker's own CPU, while this process reads every process's
CPU from ``/proc`` every 0.2 s. A process belongs to the test whose temporary folder (pytest's
``tmp_path``: the test's name, cut at 30 characters) its command line or working directory names:
a swarm's processes name their run folder, a README block runs in a copy under its folder. What
names no test (a warm zygote mother, a Ray worker, the machine's own daemons) is counted apart.
Processes that live under 0.2 s are missed; processes alive before the run count from then.

Prints the wall time, the CPU of every process on the machine during the run by kind (forked
swarm children, mothers, new ``brnes`` interpreters by command, sweep workers, Ray, the pytest
workers: run it on an otherwise idle machine, since it cannot tell another job's processes from
the suite's), by test file, and the tests that cost most. It is how the README test's mothers were found
compiling every kernel anew in each copy (docs/performance.md), and later its sweeps' workers. A whole
suite takes 11-12 min here (13-23 on slower days).

    python benchmarks/suite_cpu.py [--top 30] [-- PYTEST ARGS, e.g. tests/test_launcher.py -m "not slow"]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = "suite_cpu_plugin"
SAMPLE_S = 0.2
TICK = os.sysconf("SC_CLK_TCK")
TMP_DIR = re.compile(r"/popen-(gw\d+)/([^/\s]+?)\d+(?:/|\s|$)|/pytest-\d+/(?!popen-gw)()([^/\s]+?)\d+(?:/|\s|$)")
"""A test's temporary folder in a path: ``popen-gwK/<name>K/`` under xdist, else ``pytest-N/<name>K/``."""


def read_proc(pid: str) -> tuple[int, float] | None:
    """``(start time, CPU seconds)`` of ``pid``, or None if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    return int(fields[19]), (int(fields[11]) + int(fields[12])) / TICK


def describe(pid: str) -> tuple[str, str]:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        return cmd, os.readlink(f"/proc/{pid}/cwd")
    except OSError:
        return "", ""


@dataclass
class Proc:
    """One process as the sampler saw it: its command line and working directory, its CPU then and at the start."""

    cmd: str
    cwd: str
    base: float
    seen: float
    """When it was first seen (``time.time()``): a test's parametrized cases share one folder name, not one time."""
    cpu: float = 0.0


class Sampler(threading.Thread):
    """Every process's CPU, read every ``SAMPLE_S``; a process alive at the start counts from then."""

    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.procs: dict[tuple[int, int], Proc] = {}
        self.stop = threading.Event()
        self.me = os.getpid()

    def run(self) -> None:
        first = True
        while not self.stop.is_set():
            self.scan(baseline=first)
            first = False
            self.stop.wait(SAMPLE_S)
        self.scan(baseline=False)

    def scan(self, *, baseline: bool) -> None:
        for pid in os.listdir("/proc"):
            if not pid.isdigit() or int(pid) == self.me:
                continue
            got = read_proc(pid)
            if got is None:
                continue
            start, cpu = got
            rec = self.procs.get((int(pid), start))
            if rec is None:
                rec = self.procs[(int(pid), start)] = Proc(*describe(pid), cpu if baseline else 0.0, time.time())
            elif not rec.cmd or "--mother" in rec.cmd:  # a zygote forked from a mother rewrites its command line
                rec.cmd = describe(pid)[0] or rec.cmd
            rec.cpu = cpu


KINDS = (
    (r"zygote --mother", "zygote mothers"),
    (r"brnes\.cli\.zygote --swarm", "swarm processes forked from a zygote"),
    (r"brnes\.cli\.app (\w+)|/bin/brnes (\w+)", "new interpreter: brnes {}"),
    (r"multiprocessing", "sweep workers and their fork server (multiprocessing)"),
    (r"\bray\b", "Ray"),
    (r"benchmarks/(\w+\.py)", "benchmark script {}"),
    (r"chrom", "Chromium"),
)
"""How a process's command line tells its kind, first match wins (``{}``: the pattern's group: a command, a script)."""


def kind(cmd: str, workers: set[int], pid: int) -> str:
    if pid in workers:
        return "pytest workers (their own CPU)"
    for pattern, label in KINDS:
        m = re.search(pattern, cmd)
        if m:
            return label.format(next((g for g in m.groups() if g), ""))
    return "other: " + (cmd.split(" ")[0].rsplit("/", 1)[-1] or "kernel threads")


def test_folder(text: str) -> tuple[str, str]:
    """The xdist worker and name of the innermost test folder in ``text`` (``("", "")`` if none).

    The innermost: a test that runs tests runs them inside its own folder.
    """
    found = [(m.group(1) or m.group(3) or "", m.group(2) or m.group(4)) for m in TMP_DIR.finditer(text)]
    return found[-1] if found else ("", "")


def distance(t: float, start: float, wall: float) -> float:
    """How far ``t`` is from a test's run (0 inside it)."""
    return max(start - t, t - start - wall, 0.0)


def costliest(cpu: dict[str, float]) -> list[tuple[str, float]]:
    return sorted(cpu.items(), key=lambda item: -item[1])


def attribute(
    procs: dict[tuple[int, int], Proc], tests: list[dict[str, Any]]
) -> tuple[dict[str, float], dict[str, float], float]:
    """CPU by kind of process, CPU by test (its worker's own and its processes'), and the CPU that named no test."""
    workers = {int(t["pid"]) for t in tests}
    by_name: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
    for t in tests:
        by_name[re.sub(r"[\W]", "_", str(t["id"]).split("::")[-1])[:30]].append(t)  # as pytest names tmp_path
    per_test: dict[str, float] = collections.defaultdict(float, {str(t["id"]): float(t["self"]) for t in tests})
    kinds: dict[str, float] = collections.defaultdict(float)
    unnamed = 0.0
    for (pid, _), rec in procs.items():
        cpu = rec.cpu - rec.base
        if cpu <= 0:
            continue
        kinds[kind(rec.cmd, workers, pid)] += cpu
        if pid in workers:
            continue
        worker, name = test_folder(rec.cmd)
        if not name:
            worker, name = test_folder(rec.cwd + "/")
        owners = [t for t in by_name.get(name, []) if t.get("worker", "") == worker] or by_name.get(name, [])
        if owners:
            owner = min(owners, key=lambda t: distance(rec.seen, float(t["start"]), float(t["wall"])))
            per_test[str(owner["id"])] += cpu
        else:
            unnamed += cpu
    return kinds, per_test, unnamed


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--top", type=int, default=30, help="how many of the costliest tests to list")
    ap.add_argument("pytest_args", nargs="*", help="after --: pytest's arguments (default: the whole suite)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="suite-cpu-") as records:
        # Never an empty entry: Python reads one as the working directory (and a README block's copy holds a brnes/).
        paths = [str(ROOT / "benchmarks"), *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(paths), "SUITE_CPU_RECORDS": records}
        sampler = Sampler()
        sampler.start()
        t0 = time.monotonic()
        command = [sys.executable, "-m", "pytest", "-p", PLUGIN, "-q", *args.pytest_args]
        code = subprocess.call(command, cwd=ROOT, env=env)
        wall = time.monotonic() - t0
        sampler.stop.set()
        sampler.join()
        lines = [line for f in Path(records).glob("*.jsonl") for line in f.read_text().splitlines()]
    tests: list[dict[str, Any]] = [json.loads(line) for line in lines]
    own = {str(t["id"]): float(t["self"]) for t in tests}
    kinds, per_test, unnamed = attribute(sampler.procs, tests)
    total = sum(kinds.values())
    print(f"\n{len(tests)} tests, exit code {code}, {wall:.0f} s of wall; {total:.0f} CPU s on this machine meanwhile")
    print("\nCPU s by kind of process:")
    for name, cpu in costliest(kinds):
        print(f"{cpu:9.1f}  {name}")
    by_file: dict[str, float] = collections.defaultdict(float)
    for test, cpu in per_test.items():
        by_file[test.split("::")[0]] += cpu
    print(f"\nCPU s by test file ({unnamed:.0f} s named no test):")
    for name, cpu in costliest(by_file):
        print(f"{cpu:9.1f}  {name}")
    print(f"\nthe {args.top} costliest tests, CPU s (the pytest worker's own in brackets):")
    for name, cpu in costliest(per_test)[: args.top]:
        print(f"{cpu:9.1f} [{own.get(name, 0.0):6.1f}]  {name}")
    return code


if __name__ == "__main__":
    sys.exit(main())
