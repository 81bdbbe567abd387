"""The grid world as a PettingZoo ``ParallelEnv`` (needs the ``pettingzoo`` extra).

Observation of an agent: its own cell index ``y * W + x`` (``Discrete(H * W)``), the state
of the tabular learners. Actions: ``Discrete(4)``, :class:`brnes.grid.Action`. An agent that
reaches the goal terminates and leaves ``agents``; at the step cap everyone left is
truncated. Rewards and dynamics are exactly :class:`brnes.grid.GridWorld`'s.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from numpy.random import SeedSequence
from pettingzoo import ParallelEnv

from brnes.config import GridConfig
from brnes.grid import NO_ACTION, GridWorld
from brnes.seeding import draw_seed, env_generators

Obs = dict[str, np.int64]
Infos = dict[str, dict[str, Any]]


def _root_of(seed: int) -> int:
    """A root seed for the world's generators from a PettingZoo ``reset(seed=...)``."""
    return int(SeedSequence(seed).generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


class BrnesGridEnv(ParallelEnv[str, np.int64, int]):  # type: ignore[misc]
    """PettingZoo adapter of :class:`~brnes.grid.GridWorld`."""

    metadata: ClassVar[dict[str, Any]] = {"name": "brnes_grid_v0", "render_modes": ["ansi"], "is_parallelizable": True}

    def __init__(self, config: GridConfig | None = None, render_mode: str | None = None) -> None:
        self.config = config or GridConfig(height=5, width=5, agents=5, obstacles=1)
        self.render_mode = render_mode
        self.possible_agents = [f"agent_{i}" for i in range(self.config.agents)]
        self.agents: list[str] = []
        self._obs_space = spaces.Discrete(self.config.cells)
        self._act_space = spaces.Discrete(4)
        self._world: GridWorld | None = None

    def observation_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(H * W)``: the agent's cell."""
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(4)``: Left, Right, Up, Down."""
        return self._act_space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Obs, Infos]:
        """Start an episode; a ``seed`` re-seeds the world's generators."""
        if seed is not None or self._world is None:
            root = draw_seed() if seed is None else _root_of(seed)
            self._world = GridWorld(self.config, *env_generators(root))
        positions = self._world.reset()
        self.agents = list(self.possible_agents)
        obs = {a: np.int64(positions[i]) for i, a in enumerate(self.possible_agents)}
        return obs, {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[Obs, dict[str, float], dict[str, bool], dict[str, bool], Infos]:
        """Apply every live agent's action at once."""
        world = self._world
        if world is None:
            raise RuntimeError("call reset() before step()")
        acting = list(self.agents)
        index = {a: i for i, a in enumerate(self.possible_agents)}
        acts = np.full(self.config.agents, NO_ACTION, dtype=np.int64)
        for a, act in actions.items():
            if a in index and a in acting:
                acts[index[a]] = int(act)
        positions, rewards, reached = world.step(acts)
        truncate = world.steps >= self.config.max_steps
        obs = {a: np.int64(positions[index[a]]) for a in acting}
        rew = {a: float(rewards[index[a]]) for a in acting}
        term = {a: bool(reached[index[a]]) for a in acting}
        trunc = {a: bool(truncate and not term[a]) for a in acting}
        infos: Infos = {a: {} for a in acting}
        self.agents = [a for a in acting if not (term[a] or trunc[a])]
        return obs, rew, term, trunc, infos

    def render(self) -> str | None:
        """ANSI picture: ``G`` goal, ``F`` freeway, ``#`` obstacle, digits agents."""
        if self._world is None:
            return None
        cfg, st = self.config, self._world.state
        cells = ["."] * cfg.cells
        cells[cfg.goal_state] = "G"
        for f in st.freeway_cells:
            cells[int(f)] = "F"
        for c in np.flatnonzero(st.obstacle_mask):
            cells[int(c)] = "#"
        for i, p in enumerate(st.positions):
            if not st.done[i]:
                cells[int(p)] = str(i % 10)
        return "\n".join("".join(cells[y * cfg.width : (y + 1) * cfg.width]) for y in range(cfg.height))

    def close(self) -> None:
        """Nothing to release."""
