"""Every random stream of a run, derived from its root seed (Gymnasium ``utils/seeding``).

The tree of ``SeedSequence`` spawn keys is fixed, so a process that holds only the run
config (a swarm agent on another machine) derives exactly the streams the simulator uses:

* ``(0, i)``: agent ``i``; its children are ``init`` (Q-table) and ``step`` (per-step draws);
* ``(1,)``: the environment; children ``layout`` (episode starts) and ``obstacles``;
* ``(2,)``: run-level draws (which agents are Byzantine);
* ``(3,)``: bodies of adversaries that join a swarm (guests); ``(0, i, 1)``: agent ``i``'s
  noise for answering them;
* ``(4, i)``: the false values of guest ``i`` when its strategy is ``mimic``.

Per-step consumers read fixed-size rows from a :class:`UniformStream`; because
``Generator.random`` fills doubles strictly in order, reading in chunks gives the same
numbers as reading row by row, so the chunk size never changes a result.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.random import PCG64, Generator, SeedSequence

AGENT_KEY = 0
ENV_KEY = 1
RUN_KEY = 2
GUEST_KEY = 3
ROGUE_KEY = 4


def _generator(seq: SeedSequence) -> Generator:
    return Generator(PCG64(seq))


def agent_generators(seed: int, agent: int) -> tuple[Generator, Generator]:
    """``(init, step)`` generators of agent ``agent``."""
    init, step = SeedSequence(seed, spawn_key=(AGENT_KEY, agent)).spawn(2)
    return _generator(init), _generator(step)


def env_generators(seed: int) -> tuple[Generator, Generator]:
    """``(layout, obstacles)`` generators of the environment."""
    layout, obstacles = SeedSequence(seed, spawn_key=(ENV_KEY,)).spawn(2)
    return _generator(layout), _generator(obstacles)


def run_generator(seed: int) -> Generator:
    """Generator for run-level choices (the Byzantine set)."""
    return _generator(SeedSequence(seed, spawn_key=(RUN_KEY,)))


def guest_generator(seed: int) -> Generator:
    """Generator for the bodies of adversaries that join a swarm (apart from every agent's stream)."""
    return _generator(SeedSequence(seed, spawn_key=(GUEST_KEY,)))


def guest_noise_generator(seed: int, agent: int) -> Generator:
    """Agent ``agent``'s generator for answering requests from adversaries (ids past the run's agents).

    Keeping it apart leaves the agent's per-step stream, and so its learning, unchanged by them.
    """
    return _generator(SeedSequence(seed, spawn_key=(AGENT_KEY, agent, 1)))


def rogue_generator(seed: int, agent: int) -> Generator:
    """Guest ``agent``'s generator for its false values (a ``mimic``), apart from its per-step stream."""
    return _generator(SeedSequence(seed, spawn_key=(ROGUE_KEY, agent)))


def draw_seed() -> int:
    """A fresh root seed from OS entropy, for runs started without ``--seed``."""
    return int(SeedSequence().generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


class UniformStream:
    """Rows of ``width`` uniforms in [0, 1) from one generator, drawn ``chunk`` rows at a time.

    Read one row with :meth:`row`, or let a compiled loop read many: :meth:`block` gives
    the buffer and the first unread row, :meth:`advance` marks rows as read.
    """

    def __init__(self, rng: Generator, width: int, chunk: int = 256) -> None:
        self._rng = rng
        self._width = width
        self._chunk = max(1, chunk)
        self._buf = np.empty((0, width))
        self._next = 0
        self._drawn_from: Mapping[str, Any] = rng.bit_generator.state
        """The generator's state before the buffer was drawn: the buffer is redrawn from it, never stored."""

    def block(self) -> tuple[np.ndarray, int]:
        """``(buffer, first unread row)``, refilled first if every row was read."""
        if self._next >= self._buf.shape[0]:
            self._drawn_from = self._rng.bit_generator.state
            self._buf = self._rng.random((self._chunk, self._width))
            self._next = 0
        return self._buf, self._next

    def advance(self, rows: int) -> None:
        """Mark ``rows`` more rows as read."""
        self._next += rows

    def row(self) -> np.ndarray:
        """The next row (a view into the buffer)."""
        buf, i = self.block()
        self._next += 1
        row: np.ndarray = buf[i]
        return row

    def state(self) -> dict[str, Any]:
        """Plain state to resume exactly: the generator's state before the buffer, its rows, and how many were read.

        The unread rows themselves are not kept: a checkpoint holding them was mostly random floats
        (208 KB an agent of the large scale, 1.8 MB for the environment's obstacle noise), written
        by every process between two episodes. Drawing the same rows again from the same state costs
        microseconds, once, on a resume.
        """
        return {"bit_generator": dict(self._drawn_from), "rows": int(self._buf.shape[0]), "read": int(self._next)}

    def restore(self, state: dict[str, Any]) -> None:
        """Resume from :meth:`state`; ``ValueError`` (and this stream unchanged) if it does not fit."""
        rows, read = int(state["rows"]), int(state["read"])
        if not 0 <= read <= rows <= self._chunk:
            raise ValueError(f"a stream of {rows} rows with {read} read, in blocks of {self._chunk}")
        rng = Generator(type(self._rng.bit_generator)(0))
        rng.bit_generator.state = state["bit_generator"]  # raises for another generator's state
        drawn_from = rng.bit_generator.state
        buf = rng.random((rows, self._width))
        self._rng.bit_generator.state = rng.bit_generator.state
        self._drawn_from, self._buf, self._next = drawn_from, buf, read


class StackedStreams:
    """One stream per agent, read as a stacked ``(N, rows, width)`` buffer.

    The simulator's loop reads every agent's row of a step at once; agent ``i``'s rows are
    exactly what a swarm agent reading its own :class:`UniformStream` row by row sees.
    """

    def __init__(self, rngs: list[Generator], width: int, chunk: int = 256) -> None:
        self._rngs = rngs
        self._width = width
        self._chunk = max(1, chunk)
        self._buf = np.empty((len(rngs), 0, width))
        self._next = 0

    def block(self) -> tuple[np.ndarray, int]:
        """``(buffer (N, rows, width), first unread row)``, refilled first if all were read."""
        if self._next >= self._buf.shape[1]:
            buf = np.empty((len(self._rngs), self._chunk, self._width))
            for i, g in enumerate(self._rngs):
                g.random(out=buf[i])
            self._buf = buf
            self._next = 0
        return self._buf, self._next

    def advance(self, rows: int) -> None:
        """Mark ``rows`` more rows as read."""
        self._next += rows
