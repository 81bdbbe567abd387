"""An agent written from the documents alone (``examples/minimal_agent.py``) plays a real swarm run beside brnes agents.

The example uses zenoh, msgpack and numpy only. Here it is agent 4 of a small AdhocTD swarm whose environment
and agents 0-3 are ``brnes`` processes (the launcher), so the others ask it at every asking step. It never
asks itself, so every answer agents 0-3 give goes to one of them: when they received more answers than they
gave, the difference came from the minimal agent.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from swarmkit import Swarm, episode_rows

from brnes.records.events import ALIVE, NO_REPORT, read_events
from brnes.records.runfolder import read_run

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "minimal_agent.py"
MINIMAL = 4
"""The minimal agent's id; 0-3 are brnes agents."""
EPISODES = 10
RUN_ARGS = ["--scale", "small", "--framework", "adhoctd", "--episodes", str(EPISODES), "--seed", "1"]


def test_the_minimal_agent_imports_only_zenoh_msgpack_numpy_and_the_standard_library():
    tree = ast.parse(EXAMPLE.read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert imported - set(sys.stdlib_module_names) == {"zenoh", "msgpack", "numpy"}


@pytest.mark.slow
def test_the_minimal_agent_is_an_ordinary_member_whose_advice_the_others_receive(tmp_path):
    sw = Swarm(tmp_path, RUN_ARGS, step_timeout=5)
    log = tmp_path / "minimal.log"
    with log.open("wb") as out:
        cmd = [sys.executable, str(EXAMPLE), "--id", str(MINIMAL), "--swarm", sw.name, "--connect", sw.endpoint]
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60  # bounded: it is in within seconds, or it failed (its log says why)
        while not any(e["event"] == ALIVE and e.get("agent") == MINIMAL for e in read_events(sw.out / "events.jsonl")):
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.1)
        sw.launcher.start_agents(range(MINIMAL))
        assert sw.wait(timeout=600) == 0
        assert proc.wait(timeout=30) == 0, log.read_text()  # it left when the environment said stop
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=10)
        sw.close()

    run = read_run(sw.out)
    assert run.complete
    events = read_events(sw.out / "events.jsonl")
    assert any(e["event"] == ALIVE and e["agent"] == MINIMAL for e in events)
    assert not [e for e in events if e["event"] == NO_REPORT], events  # every member reported every episode
    rows = episode_rows(sw.out)
    mine = [r for r in rows if int(r["agent"]) == MINIMAL]
    assert sorted(int(r["episode"]) for r in mine) == list(range(EPISODES))  # a row in every episode
    assert all(r["role"] == "honest" for r in mine) and sum(int(r["steps"]) for r in mine) > 0
    # Its final tables were recorded like any agent's.
    assert MINIMAL in run.summary["tables_from"] and np.isfinite(run.qtables()["q"][MINIMAL]).all()

    # Its answers reached the others: they received more than they gave one another.
    given = sum(int(r["advice_given"]) for r in mine)
    others = [r for r in rows if int(r["agent"]) != MINIMAL]
    received = sum(int(r["advice_received"]) for r in others)
    given_by_others = sum(int(r["advice_given"]) for r in others)
    assert given > 0 and received > given_by_others, (given, received, given_by_others)
