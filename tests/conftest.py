"""Shared fixtures and helpers.

Test lanes: ``pytest`` runs everything; ``pytest -m "not slow"`` is the fast lane, which
leaves out the tests marked ``slow`` (real multi-process swarms and long learning runs) and
still runs a fast test of every module.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import pytest

from brnes.config import AttackConfig, RunConfig, SharingConfig, scale_grid

LONGEST_FIRST = ("test_sweep_ray.py", "test_readme.py", "test_adversaries.py", "test_long_jobs.py", "test_multihost.py")
"""The files of the longest tests (one to two minutes each, measured with ``benchmarks/suite_cpu.py``)."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """The longest tests first, then the other ``slow`` ones, then the rest (a stable sort: every worker's order).

    xdist's workers take tests from the front of the list and steal from each other's backs, so
    the suite ends with whatever ran last. In file order that was the Ray, namespace and browser
    tests (up to two minutes each, one worker alone while the other had nothing left); with the
    slow tests merely first, a README block running ``bench paper`` twice. Longest first, the last
    minutes are the many short tests, which both workers share to the end.
    """

    def rank(item: pytest.Item) -> int:
        if item.get_closest_marker("slow") is None:
            return 2
        return 0 if item.path.name in LONGEST_FIRST else 1

    items.sort(key=rank)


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
