"""Zenoh's runtime layout is the user's: its default unless ``ZENOH_RUNTIME`` says otherwise (docs/performance.md).

Zenoh reads its runtime layout once per process, at the first session, so each case is a fresh
process that opens a session through ``open_session`` and lists its own threads by name.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest

PROBE = """
import json, os, time
from brnes.daemons.zconf import NetOptions, open_session
with open_session(NetOptions(swarm="probe", listen=("tcp/127.0.0.1:0",))) as session:
    time.sleep(0.3)  # let Zenoh start whatever threads it starts
    names = [open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")]
print(json.dumps({"threads": sorted(names), "runtime": os.environ.get("ZENOH_RUNTIME")}))
"""


def probe(env: dict[str, str]) -> dict[str, object]:
    done = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


def zenoh_threads(seen: dict[str, object]) -> list[str]:
    """The threads of Zenoh's runtimes (``app-0``, ``acc-0``, ``rx-1``, ...) among a process's threads.

    The others are Python's (named after the executable, ``python3`` in a venv) and numba's.
    """
    names = seen["threads"]
    assert isinstance(names, list)
    from brnes.cli.zygote import ZENOH_THREADS

    return sorted(n for n in names if re.fullmatch(ZENOH_THREADS, n))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads thread names from /proc")
def test_a_session_keeps_zenohs_own_layout_and_runs_on_one_thread_when_asked() -> None:
    from brnes.daemons.zconf import ONE_RUNTIME

    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    default = probe(env)
    assert default["runtime"] is None and {"app-0", "acc-0", "net-0"} <= set(zenoh_threads(default)), default

    one = probe({**env, "ZENOH_RUNTIME": ONE_RUNTIME})
    assert one["runtime"] == ONE_RUNTIME and zenoh_threads(one) == ["app-0"], one
