"""Tabular Q-learning pieces (paper Algorithm 1; decay as in the authors' code)."""

from __future__ import annotations

import numpy as np
from numpy.random import Generator

from brnes._jit import kernel
from brnes.config import N_ACTIONS as N_ACTIONS  # defined with the config: a module that needs only it compiles nothing
from brnes.config import LearningConfig


def initial_q(cfg: LearningConfig, states: int, rng: Generator) -> np.ndarray:
    """A fresh ``(states, 4)`` Q-table, uniform in ``[q_init_low, q_init_high)``."""
    return rng.uniform(cfg.q_init_low, cfg.q_init_high, size=(states, N_ACTIONS))


def exploration(cfg: LearningConfig, episode: int) -> float:
    """Epsilon-greedy probability in ``episode`` (0-based): shrinks by ``explore_decay`` each episode."""
    return float(cfg.explore * (1.0 - cfg.explore_decay) ** episode)


@kernel
def choose_action(row: np.ndarray, explore_coin: float, action_uniform: float, explore: float) -> int:
    """Epsilon-greedy over ``row``: random ``floor(n * u)`` iff ``explore_coin < explore``; ties go low."""
    n = row.size
    if explore_coin < explore:
        return min(int(action_uniform * n), n - 1)
    best = 0
    for k in range(1, n):
        if row[k] > row[best]:
            best = k
    return best


@kernel
def td_update(
    q: np.ndarray,
    s: int,
    a: int,
    reward: float,
    s2: int,
    terminal: bool,
    alpha: float,
    gamma: float,
) -> None:
    """``Q(s,a) += alpha (r + gamma max Q(s') - Q(s,a))``; the target is just ``r`` into the goal."""
    target = reward
    if not terminal:
        best = q[s2, 0]
        for k in range(1, q.shape[1]):
            best = max(best, q[s2, k])
        target += gamma * best
    q[s, a] += alpha * (target - q[s, a])
