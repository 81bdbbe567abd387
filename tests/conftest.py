"""Shared fixtures and helpers.

Test lanes: ``pytest`` runs everything; ``pytest -m "not slow"`` is the fast lane, which
leaves out the tests marked ``slow`` (real multi-process swarms and long learning runs) and
still runs a fast test of every module.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pytest

from brnes.config import AttackConfig, RunConfig, SharingConfig, scale_grid

LONGEST_FIRST = ("test_sweep_ray.py", "test_readme.py", "test_adversaries.py", "test_long_jobs.py", "test_multihost.py")
"""The files of the longest tests (one to two minutes each, measured with ``benchmarks/suite_cpu.py``), in this order."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Each xdist worker's share in one run of the list, its longest tests first (the same order on every worker).

    xdist's ``worksteal`` hands the collected list out in contiguous shares (two workers: the first
    half and the second), then an idle worker steals from the back of another's share. With the
    longest tests merely first in the list, they were all in the first worker's share: the Ray test,
    last of them, began nine minutes in, while the other worker had run short tests from the start
    (12:17 for the whole suite). So the longest tests are dealt out in turn, one to each share, then
    the other slow ones, then the rest fill the shares to the sizes xdist will cut: every worker
    starts on long tests, and what is stolen at the end are short ones.
    """

    def rank(item: pytest.Item) -> tuple[int, int]:
        if item.get_closest_marker("slow") is None:
            return (2, 0)
        if item.path.name in LONGEST_FIRST:
            return (0, LONGEST_FIRST.index(item.path.name))
        return (1, 0)

    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    ranked = sorted(items, key=rank)
    items[:] = [item for share in _shares(ranked, lambda item: rank(item)[0] < 2, workers) for item in share]


def _shares(ranked: list[pytest.Item], slow: Callable[[pytest.Item], bool], workers: int) -> list[list[pytest.Item]]:
    """``ranked`` dealt into ``workers`` shares of the sizes xdist's first split gives them, each in ``ranked``'s order.

    The ``slow`` ones go to the shares in turn; the rest fill each share in order.
    """
    sizes, left = [], len(ranked)
    for k in range(workers):  # as WorkStealingScheduling.check_schedule splits the list among idle workers
        sizes.append(left // (workers - k))
        left -= sizes[-1]
    shares: list[list[pytest.Item]] = [[] for _ in sizes]
    turn = 0
    for item in ranked:
        while len(shares[turn]) >= sizes[turn]:  # (the sizes add up to the list: some share always has room)
            turn = (turn + 1) % workers
        shares[turn].append(item)
        if slow(item):
            turn = (turn + 1) % workers
    return shares


def run_config(
    scale: str = "small", framework: str = "brnes", attackers: float = 0.0, strategy: str = "paper", **kw: object
) -> RunConfig:
    episodes = int(kw.pop("episodes", 50))  # type: ignore[call-overload]
    seed = int(kw.pop("seed", 1))  # type: ignore[call-overload]
    return RunConfig(
        grid=scale_grid(scale, **kw),
        sharing=SharingConfig(framework=framework),  # type: ignore[arg-type]
        attack=AttackConfig(fraction=attackers, strategy=strategy),  # type: ignore[arg-type]
        episodes=episodes,
        seed=seed,
    )


def honest_sg(history: list) -> np.ndarray:  # type: ignore[type-arg]
    return np.array([m.honest_mean(m.steps.astype(float)) for m in history])


@dataclass(frozen=True)
class Simulated:
    """What the simulator makes of one config: ``episodes.csv``'s rows (without ``wall_s``) and the final Q-tables."""

    rows: list[dict[str, str]]
    q: np.ndarray


@functools.cache
def simulated(cfg: RunConfig) -> Simulated:
    """The simulator's run of ``cfg``, computed once per config for the whole session (callers must not mutate it)."""
    from swarmkit import sim_rows

    from brnes.simulator import Simulator

    sim = Simulator(cfg)
    sim.run()
    return Simulated(sim_rows(cfg), sim.state.q.copy())


@pytest.fixture(scope="session")
def kernels_cached() -> None:
    """The agents' kernels in numba's cache, as after any first run: a daemon started now says nothing of compiling.

    (A cold cache adds a "compiling kernels" log line to a daemon's stderr, which a test of its exact output would see.)
    """
    from brnes.daemons.agent import warm_up

    warm_up()
