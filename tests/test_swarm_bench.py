"""benchmarks/swarm.py runs end to end: real swarms, their floors, the table with every row (no timing thresholds)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_the_swarm_benchmark_prints_every_row_and_target(tmp_path: Path) -> None:
    # The quick form on smaller grids (step caps of 500 and 600): both swarms, both floors, one repeat.
    out = tmp_path / "bench"
    args = ["--quick", "--medium-episodes", "2", "--medium-size", "5", "--large-size", "6", "--floor-steps", "200"]
    args += ["--out", str(out)]
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "swarm.py"), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=360,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    text = done.stdout
    assert "expected about" in text.splitlines()[0]
    for row in (
        "medium (10 agents, 5x5) swarm",
        "medium floor",
        "medium swarm / floor",
        "large (20 agents, 6x6) swarm",
        "large floor",
        "large swarm / floor",
    ):
        assert any(line.startswith(row) for line in text.splitlines()), (row, text)
    for head in ("env steps/s", "agent-steps/s", "ep. overhead ms med", "env CPU ms/step", "agent CPU ms/step"):
        assert head in text
    assert "medium floor, per env step: 1 tick of" in text
    assert "large floor, per env step: 1 tick of" in text
    for name in ("medium", "large"):  # what bounds each: its CPU per step on these cores, beside the floor's
        assert any(
            line.startswith(f"{name}: CPU per env step: environment ") and " allows " in line
            for line in text.splitlines()
        )
        # and what bounds its gap between episodes: the two rounds, and the CPU spent in a gap against the cores
        gap = next(line for line in text.splitlines() if line.startswith(f"{name}: gap between episodes, median of 1:"))
        assert re.search(r" ms on \d+ cores with every core busy", gap) and "start tick to step 0 (readies)" in gap, gap
    for target in ("env steps/s:", "of its floor:", "medium per-episode overhead", "large per-episode overhead"):
        assert sum(target in line and ("met" in line) for line in text.splitlines()) >= 1, (target, text)
    results = json.loads((out / "results.json").read_text())
    assert set(results) == {"medium", "large"}
    for r in results.values():
        assert r["runs"]["swarm"][0]["ended"] == "completed"
        assert r["runs"]["floor"][0]["ended"] == "completed"
        assert r["runs"]["swarm"][0]["episodes_seen"] == 2
        (g,) = r["runs"]["swarm"][0]["gaps"]  # the one gap, split at the start tick into its two rounds
        assert g["reports_ms"] > 0 and g["ready_ms"] > 0 and g["cpu_ms"] >= 0
        assert abs(g["reports_ms"] + g["ready_ms"] - g["wall_ms"]) < 0.01
        # every floor agent answered and was answered: the floor exchanged what it claims
        floor = r["runs"]["floor"][0]
        assert len(floor["agents"]) == (10 if r is results["medium"] else 20)
        assert all(a["answered"] == a["gets"] for a in floor["agents"])


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_the_startup_benchmark_runs_both_ways_and_finds_the_same_episodes() -> None:
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "startup.py"), "--quick"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=360,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    lines = done.stdout.splitlines()
    assert "expected about" in lines[0]
    row = next(line.split() for line in lines if line.startswith("small "))
    assert len(row) == 7 and all(float(v) > 0 for v in row[1:]), row  # wall and CPU, warm and cold, and the ratios
    for label in ("forks of one warm mother", "a new interpreter each"):  # swarms in a row, both ways
        figures = next(line for line in lines if line.startswith(label))[len(label) :].split()
        assert len(figures) == 4 and all(float(v) > 0 for v in figures), figures
    assert lines[-1].startswith("the same episodes, warm or cold (checked per scale), with or without the mother")


@pytest.mark.slow
def test_the_suite_cpu_benchmark_puts_a_swarms_processes_to_the_test_that_started_it(tmp_path):
    test = "tests/test_launcher.py::test_a_warm_swarms_children_are_forks_of_its_zygote_each_in_a_group_of_its_own"
    r = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "suite_cpu.py"), "--top", "3", "--", test],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "PYTEST_ADDOPTS": f"--basetemp={tmp_path / 'inner'} -p no:cacheprovider"},
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    kinds = r.stdout.split("CPU s by kind of process:")[1].split("\n\n")[0]
    forked = [line for line in kinds.splitlines() if "swarm processes forked from a zygote" in line]
    assert forked and float(forked[0].split()[0]) > 0, r.stdout
    costliest = r.stdout.split("costliest tests, CPU s")[1].splitlines()
    ours = [line.replace("[", " ").replace("]", " ").split() for line in costliest if test in line]
    # The swarm's CPU (its zygote and six forks) is the test's, beyond what the pytest worker itself spent.
    assert ours and float(ours[0][0]) > float(ours[0][1]) + 0.1, r.stdout
