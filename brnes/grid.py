"""The shared grid world (paper section III; DESIGN.md section 2).

Grid of H x W cells; cell ``(x, y)`` is state ``y * W + x``. Actions (:class:`Action`):
Left, Right, Up (y - 1), Down (y + 1).

Rewards per move: off the grid, the agent stays and gets phi_W; into an obstacle, it
stays and gets phi_O; into a freeway cell it has not yet entered this episode, phi_F;
onto the goal, phi_G and the agent is done (it stays there and acts no more); else 0.
Agents may share cells. Each episode the freeways are placed at random (never on the
goal) and agents start at random cells that are neither goal nor freeway; obstacles are
placed at random on cells free of goal, freeways and agents, at reset and after every
step. An episode ends when every agent is done or after ``step_cap_factor * W`` steps.

Two seeded generators drive it: ``layout`` for the episode layout, ``obstacles`` for the
per-step obstacle draws (one row of uniform keys per placement).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numpy.random import Generator

from brnes._jit import kernel
from brnes.config import GridConfig
from brnes.seeding import UniformStream

NO_ACTION = -1
"""Action of an agent that does not move this step (done, or it missed the deadline)."""


class Action(IntEnum):
    """The four moves."""

    LEFT = 0
    RIGHT = 1
    UP = 2
    DOWN = 3


DX = np.array([-1, 1, 0, 0], dtype=np.int64)
DY = np.array([0, 0, -1, 1], dtype=np.int64)


class GridParams(NamedTuple):
    """Constants of the dynamics, resolved once from a :class:`GridConfig`."""

    goal: int
    penalty_wall: float
    penalty_obstacle: float
    reward_freeway: float
    reward_goal: float


@dataclass
class GridState:
    """The mutable state of an episode (arrays the kernels update in place)."""

    positions: np.ndarray
    """State index of every agent."""
    done: np.ndarray
    """Agents that reached the goal this episode."""
    freeway_cells: np.ndarray
    """Cells of the freeways."""
    freeway_used: np.ndarray
    """``(N, F)``: agent ``i`` has collected freeway ``f`` this episode."""
    obstacle_mask: np.ndarray
    """``(S,)``: obstacle on the cell now."""


@kernel
def grid_step(
    positions: np.ndarray,
    actions: np.ndarray,
    done: np.ndarray,
    next_cell: np.ndarray,
    off_grid: np.ndarray,
    obstacle_mask: np.ndarray,
    freeway_cells: np.ndarray,
    freeway_used: np.ndarray,
    gp: GridParams,
    rewards: np.ndarray,
    reached: np.ndarray,
) -> None:
    """Apply every agent's action in place; write each agent's reward and goal flag.

    Agents move independently (they may share cells, obstacles stay put within a step),
    so updating them one by one is the same as updating them all at once.
    """
    for i in range(positions.size):
        rewards[i] = 0.0
        reached[i] = False
        a = actions[i]
        if done[i] or a < 0:
            continue
        here = positions[i]
        if off_grid[here, a]:
            rewards[i] = gp.penalty_wall
            continue
        there = next_cell[here, a]
        if obstacle_mask[there]:
            rewards[i] = gp.penalty_obstacle
            continue
        positions[i] = there
        r = 0.0
        for f in range(freeway_cells.size):
            if freeway_cells[f] == there and not freeway_used[i, f]:
                freeway_used[i, f] = True
                r += gp.reward_freeway
        if there == gp.goal:
            r = gp.reward_goal
            done[i] = True
            reached[i] = True
        rewards[i] = r


@kernel
def place_obstacles(keys: np.ndarray, count: int, goal: int, freeway_cells: np.ndarray, positions: np.ndarray, obstacle_mask: np.ndarray) -> None:
    """Re-place ``count`` obstacles on the allowed cells with the smallest ``keys``.

    One uniform key per cell gives a uniform random subset; ``keys`` is consumed (written).
    """
    obstacle_mask[:] = False
    if count == 0:
        return
    keys[goal] = 2.0
    for f in range(freeway_cells.size):
        keys[freeway_cells[f]] = 2.0
    for i in range(positions.size):
        keys[positions[i]] = 2.0
    for _ in range(count):
        best = 0
        for c in range(1, keys.size):
            if keys[c] < keys[best]:
                best = c
        obstacle_mask[best] = True
        keys[best] = 3.0


def transition_tables(cfg: GridConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(next_cell, off_grid)`` ``(S, 4)``: where each action leads (itself off the grid)."""
    cells = np.arange(cfg.cells)
    x, y = cells % cfg.width, cells // cfg.width
    nx, ny = x[:, None] + DX[None, :], y[:, None] + DY[None, :]
    off = (nx < 0) | (nx >= cfg.width) | (ny < 0) | (ny >= cfg.height)
    return np.where(off, cells[:, None], ny * cfg.width + nx), off


class GridWorld:
    """The environment state machine; the simulator, PettingZoo adapter and swarm share it."""

    def __init__(self, config: GridConfig, layout_rng: Generator, obstacle_rng: Generator) -> None:
        self.config = config
        self.layout_rng = layout_rng
        """Draws each episode's starts and freeways (its state is part of a resumable environment's)."""
        self.obstacle_stream = UniformStream(obstacle_rng, config.cells)
        self.params = GridParams(
            goal=config.goal_state,
            penalty_wall=float(config.penalty_wall),
            penalty_obstacle=float(config.penalty_obstacle),
            reward_freeway=float(config.reward_freeway),
            reward_goal=float(config.reward_goal),
        )
        self.next_cell, self.off_grid = transition_tables(config)
        n = config.agents
        self.state = GridState(
            positions=np.zeros(n, dtype=np.int64),
            done=np.zeros(n, dtype=np.bool_),
            freeway_cells=np.zeros(config.freeways, dtype=np.int64),
            freeway_used=np.zeros((n, config.freeways), dtype=np.bool_),
            obstacle_mask=np.zeros(config.cells, dtype=np.bool_),
        )
        self.steps = 0
        self.rewards = np.zeros(n)
        self.reached = np.zeros(n, dtype=np.bool_)

    def reset(self) -> np.ndarray:
        """Start an episode: place freeways, agents and obstacles; return the positions."""
        cfg = self.config
        rng = self.layout_rng
        st = self.state
        not_goal = np.delete(np.arange(cfg.cells), cfg.goal_state)
        st.freeway_cells = rng.choice(not_goal, size=cfg.freeways, replace=False).astype(np.int64)
        starts = np.setdiff1d(not_goal, st.freeway_cells, assume_unique=True)
        st.positions[:] = starts[rng.integers(0, starts.size, size=cfg.agents)]
        st.done[:] = False
        st.freeway_used[:] = False
        self.steps = 0
        self.replace_obstacles()
        return st.positions.copy()

    def replace_obstacles(self) -> None:
        """Draw a new obstacle layout from the obstacle stream."""
        st = self.state
        place_obstacles(self.obstacle_stream.row(), self.config.obstacles, self.params.goal, st.freeway_cells, st.positions, st.obstacle_mask)

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply every agent's action at once: ``(positions, rewards, reached)``.

        Done agents and ``NO_ACTION`` stay put with reward 0. The returned arrays are owned
        by the world and change at the next step: copy them to keep them.
        """
        st = self.state
        acts = np.asarray(actions, dtype=np.int64)
        grid_step(
            st.positions, acts, st.done, self.next_cell, self.off_grid, st.obstacle_mask,
            st.freeway_cells, st.freeway_used, self.params, self.rewards, self.reached,
        )  # fmt: skip
        self.steps += 1
        self.replace_obstacles()
        return st.positions, self.rewards, self.reached

    @property
    def episode_over(self) -> bool:
        """All agents done, or the step cap reached."""
        return bool(self.state.done.all()) or self.steps >= self.config.max_steps
