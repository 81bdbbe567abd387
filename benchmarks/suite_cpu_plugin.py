"""A pytest plugin for ``benchmarks/suite_cpu.py``: one JSON line per test (its id, start, wall, the worker's CPU).

Written to ``$SUITE_CPU_RECORDS/<worker pid>.jsonl``; the benchmark puts the CPU of every other
process to the test whose temporary folder it names.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Generator
from pathlib import Path
from typing import Any

import pytest


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: Any) -> Generator[None, None, None]:
    start, cpu = time.time(), time.process_time()
    yield
    record = {"id": item.nodeid, "start": start, "wall": time.time() - start, "self": time.process_time() - cpu}
    record["pid"] = os.getpid()
    record["worker"] = os.environ.get("PYTEST_XDIST_WORKER", "")  # "gw0": the popen-gw0 of its temporary folders
    with (Path(os.environ["SUITE_CPU_RECORDS"]) / f"{os.getpid()}.jsonl").open("a") as f:
        f.write(json.dumps(record) + "\n")
