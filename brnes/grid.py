"""The shared grid world (paper section III; docs/design.md section 2).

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
per-step obstacle draws (one row of uniform keys per placement). A swarm's world may also
hold bodies for guests (adversaries that join), placed from a third generator of their
own and kept apart from the agents' draws (:class:`GridWorld`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numpy.random import Generator

from brnes._jit import kernel
from brnes.config import GridConfig
from brnes.errors import SettingsError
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
    obstacles: int
    """Obstacles placed after every step."""


class WorldArrays(NamedTuple):
    """The arrays :func:`move_bodies` moves a set of bodies with (``GridWorld.arrays``)."""

    positions: np.ndarray
    """State index of every body."""
    done: np.ndarray
    """Bodies done this episode (reached the goal, or none this episode)."""
    next_cell: np.ndarray
    """``(S, 4)``: where each action leads."""
    off_grid: np.ndarray
    """``(S, 4)``: whether it leads off the grid."""
    obstacle_mask: np.ndarray
    """``(S,)``: obstacle on the cell now."""
    freeway_cells: np.ndarray
    """Cells of the freeways."""
    freeway_used: np.ndarray
    """``(bodies, F)``: body ``i`` has collected freeway ``f`` this episode."""


@dataclass
class GridState:
    """The mutable state of an episode (arrays the kernels update in place): the agents' bodies and the grid."""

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
def move_bodies(
    world: WorldArrays,
    actions: np.ndarray,
    gp: GridParams,
    rewards: np.ndarray,
    reached: np.ndarray,
) -> None:
    """Apply every body's action in place; write each body's reward and goal flag.

    Bodies move independently (they may share cells, obstacles stay put within a step),
    so updating them one by one is the same as updating them all at once.
    """
    positions, done, next_cell, off_grid, obstacle_mask, freeway_cells, freeway_used = world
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
def place_obstacles(
    keys: np.ndarray,
    count: int,
    goal: int,
    freeway_cells: np.ndarray,
    positions: np.ndarray,
    obstacle_mask: np.ndarray,
) -> None:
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
    """The environment state machine; the simulator, PettingZoo adapter and swarm share it.

    Bodies are the ``N`` agents, then ``guests`` bodies for adversaries that join a swarm
    (ids ``N .. N + guests - 1``, slot ``k`` is body ``N + k``). Guests are kept apart from
    the agents so that they never shift the agents' draws: they start at random free cells
    (neither goal nor freeway) from ``guest_rng``, a stream of their own; they move first
    in a step, by the same rules and on the same obstacles as the agents; obstacles avoid
    only the agents. Without guests the world is the agents' alone.
    """

    def __init__(
        self,
        config: GridConfig,
        layout_rng: Generator,
        obstacle_rng: Generator,
        *,
        guests: int = 0,
        guest_rng: Generator | None = None,
    ) -> None:
        if guests < 0:
            raise SettingsError(f"must be >= 0, got {guests}", field="guests")
        if guests and guest_rng is None:
            raise SettingsError("guest bodies need a guest_rng to place them", field="guests")
        self.config = config
        self.layout_rng = layout_rng
        """Draws each episode's starts and freeways (its state is part of a resumable environment's)."""
        self.guest_rng = guest_rng
        """Draws the guests' starts (its state is part of a resumable environment's too)."""
        self.obstacle_stream = UniformStream(obstacle_rng, config.cells)
        self.params = GridParams(
            goal=config.goal_state,
            penalty_wall=float(config.penalty_wall),
            penalty_obstacle=float(config.penalty_obstacle),
            reward_freeway=float(config.reward_freeway),
            reward_goal=float(config.reward_goal),
            obstacles=config.obstacles,
        )
        self.next_cell, self.off_grid = transition_tables(config)
        n = config.agents
        self.agents = n
        self.guests = guests
        bodies = n + guests
        # One array over all bodies; the agents' part is what the agents' kernels see.
        self._positions = np.zeros(bodies, dtype=np.int64)
        self._done = np.ones(bodies, dtype=np.bool_)
        self._done[:n] = False
        self._freeway_used = np.zeros((bodies, config.freeways), dtype=np.bool_)
        self.state = GridState(
            positions=self._positions[:n],
            done=self._done[:n],
            freeway_cells=np.zeros(config.freeways, dtype=np.int64),
            freeway_used=self._freeway_used[:n],
            obstacle_mask=np.zeros(config.cells, dtype=np.bool_),
        )
        self.steps = 0
        self.rewards = np.zeros(bodies)
        self.reached = np.zeros(bodies, dtype=np.bool_)

    @property
    def body_positions(self) -> np.ndarray:
        """Cell of every body, agents then guests (a view: copy it to keep it)."""
        return self._positions

    @property
    def body_done(self) -> np.ndarray:
        """Done flag of every body, agents then guests (a guest slot without a player is done)."""
        return self._done

    def arrays(self, guests: bool = False) -> WorldArrays:
        """The agents' (else the guests') bodies and the grid, as :func:`move_bodies` takes them."""
        part = slice(self.agents, None) if guests else slice(0, self.agents)
        st = self.state
        return WorldArrays(
            self._positions[part],
            self._done[part],
            self.next_cell,
            self.off_grid,
            st.obstacle_mask,
            st.freeway_cells,
            self._freeway_used[part],
        )

    def reset(self, *, guests: Iterable[int] = (), absent: Iterable[int] = ()) -> np.ndarray:
        """Start an episode; return every body's cell (a copy).

        Places freeways, agents and obstacles, then the bodies of the guest slots in
        ``guests`` (the other slots have none); the agents in ``absent`` have no body this
        episode (they count as done).
        """
        cfg = self.config
        rng = self.layout_rng
        st = self.state
        not_goal = np.delete(np.arange(cfg.cells), cfg.goal_state)
        st.freeway_cells = rng.choice(not_goal, size=cfg.freeways, replace=False).astype(np.int64)
        starts = np.setdiff1d(not_goal, st.freeway_cells, assume_unique=True)
        st.positions[:] = starts[rng.integers(0, starts.size, size=cfg.agents)]
        st.done[:] = False
        self._freeway_used[:] = False
        self.steps = 0
        self.replace_obstacles()
        for agent in absent:
            self.remove(agent)
        self._done[self.agents :] = True
        slots = list(guests)
        if slots:
            if self.guest_rng is None:
                raise SettingsError("this world has no guest bodies", field="guests")
            free = np.setdiff1d(not_goal, st.freeway_cells)
            for k in slots:
                if not 0 <= k < self.guests:
                    raise SettingsError(f"guest slot {k} is outside 0..{self.guests - 1}", field="guests")
                self._positions[self.agents + k] = free[self.guest_rng.integers(0, free.size)]
                self._done[self.agents + k] = False
        return self._positions.copy()

    def remove(self, body: int) -> None:
        """Take ``body`` (an agent, or ``N + k`` for guest slot ``k``) off the grid for the rest of the episode."""
        self._done[body] = True

    def replace_obstacles(self) -> None:
        """Draw a new obstacle layout from the obstacle stream (avoiding goal, freeways and agents)."""
        st = self.state
        place_obstacles(
            self.obstacle_stream.row(),
            self.config.obstacles,
            self.params.goal,
            st.freeway_cells,
            st.positions,
            st.obstacle_mask,
        )

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply every body's action at once (agents, then guests): ``(positions, rewards, reached)`` of every body.

        Done bodies and ``NO_ACTION`` stay put with reward 0. The guests move first, on the
        obstacles the agents see; then the agents; then the obstacles are re-placed. The
        returned arrays are owned by the world and change at the next step: copy them to keep them.
        """
        acts = np.asarray(actions, dtype=np.int64)
        if acts.shape != self._positions.shape:
            raise ValueError(f"need one action per body ({self._positions.size}), got shape {acts.shape}")
        n = self.agents
        if self.guests:
            move_bodies(self.arrays(guests=True), acts[n:], self.params, self.rewards[n:], self.reached[n:])
        move_bodies(self.arrays(), acts[:n], self.params, self.rewards[:n], self.reached[:n])
        self.steps += 1
        self.replace_obstacles()
        return self._positions, self.rewards, self.reached

    @property
    def episode_over(self) -> bool:
        """All agents done, or the step cap reached (guests do not hold an episode open)."""
        return bool(self.state.done.all()) or self.steps >= self.config.max_steps
