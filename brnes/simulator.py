"""The in-process simulator: every agent in one process, stepped by one compiled loop.

One step, with the synchronous semantics of DESIGN.md section 3 (every advisor answers
from its Q-table, visit counts and budget as they stood when the round began):

1. *observe*: each active agent counts a visit to its state;
2. *advise*: agents whose EHC says so ask the agents in their zone; advisors that pass
   the EGC answer with their LDP-noised (or falsified) row; only when every answer of
   the round is computed does each advisee merge its mean answer; then budgets settle;
3. *act*: epsilon-greedy from the (possibly updated) row; the grid steps all at once;
4. *learn*: the Q-update of the action taken; then the obstacles move.

Each agent reads one row of its own uniform stream per step (:mod:`brnes.draws`), so a
swarm agent computing its part of the same step alone draws the same numbers. The loop
only composes the kernels of :mod:`brnes.sharing`, :mod:`brnes.qlearning` and
:mod:`brnes.grid`, which the swarm daemons call too.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from brnes import qlearning, sharing
from brnes._jit import kernel
from brnes.config import RunConfig
from brnes.draws import ACTION_UNIFORM, EXPLORE_COIN, HEADER, DrawLayout
from brnes.grid import GridParams, GridWorld, grid_step, place_obstacles
from brnes.ldp import Mechanism
from brnes.metrics import EpisodeMetrics, RunTotals
from brnes.seeding import StackedStreams, agent_generators, env_generators, run_generator
from brnes.sharing import ANSWERED, REPEATED, SharingParams, aggregate, answer_request, merge_advice, wants_advice

# Columns of the integer metric accumulator of the compiled loop.
M_STEPS, M_DQ_CHANGED, M_ASKED, M_GIVEN, M_RECEIVED, M_ADOPTED = range(6)
M_INT_COLUMNS = 6
# Columns of the float accumulator.
M_REWARD, M_DQ_SUM = range(2)


def choose_byzantine(cfg: RunConfig) -> np.ndarray:
    """Boolean mask of the Byzantine agents, drawn from the run-level stream."""
    n = cfg.grid.agents
    mask = np.zeros(n, dtype=np.bool_)
    k = cfg.attack.count(n)
    if k:
        mask[run_generator(cfg.seed).choice(n, size=k, replace=False)] = True
    return mask


def roles_of(cfg: RunConfig, byz: np.ndarray) -> list[str]:
    """Role label per agent: ``honest`` or ``byzantine-<strategy>``."""
    return ["byzantine-" + cfg.attack.strategy if b else "honest" for b in byz]


@dataclass
class LearnerState:
    """Everything the agents have learned, as arrays over agents (checkpointable)."""

    q: np.ndarray
    """Q-tables ``(N, S, 4)``."""
    visits: np.ndarray
    """Visit counts ``(N, S)``, over the whole run."""
    ask_budget: np.ndarray
    """Advice-seeking budget left ``(N,)``."""
    give_budget: np.ndarray
    """Advice-giving budget left ``(N,)``."""
    version: np.ndarray
    """How often each Q-row has changed ``(N, S)`` (the privacy ledger's row version)."""
    spent: np.ndarray
    """Epsilon each advisor spent on each requester ``(N, N)`` (privacy ledger)."""
    memo_version: np.ndarray
    """Row version of the last answer advisor j gave requester i about state s ``(N, N, S)``, -1 for none."""
    memo_answer: np.ndarray
    """That answer ``(N, N, S, 4)`` (only allocated with the ledger)."""


def ledger_arrays(agents: int, cells: int, ledger: bool) -> dict[str, np.ndarray]:
    """The privacy ledger's arrays (placeholders of size 1 when the run has no ledger)."""
    n, s = (agents, cells) if ledger else (1, 1)
    return {
        "spent": np.zeros((n, n)),
        "memo_version": np.full((n, n, s), -1, dtype=np.int64),
        "memo_answer": np.zeros((n, n, s, qlearning.N_ACTIONS)),
    }


@kernel
def run_steps(
    q: np.ndarray,
    visits: np.ndarray,
    ask_budget: np.ndarray,
    give_budget: np.ndarray,
    version: np.ndarray,
    spent: np.ndarray,
    memo_version: np.ndarray,
    memo_answer: np.ndarray,
    byz: np.ndarray,
    liar: np.ndarray,
    spoof: np.ndarray,
    positions: np.ndarray,
    done: np.ndarray,
    next_cell: np.ndarray,
    off_grid: np.ndarray,
    obstacle_mask: np.ndarray,
    freeway_cells: np.ndarray,
    freeway_used: np.ndarray,
    gp: GridParams,
    n_obstacles: int,
    agent_u: np.ndarray,
    agent_row: int,
    obstacle_u: np.ndarray,
    obstacle_row: int,
    max_steps: int,
    explore: float,
    alpha: float,
    gamma: float,
    sp: SharingParams,
    slot_width: int,
    m_int: np.ndarray,
    m_float: np.ndarray,
) -> int:
    """Run up to ``max_steps`` steps of the current episode; return how many ran.

    Stops early when every agent is done. Reads row ``agent_row + t`` of every agent's
    block and row ``obstacle_row + t`` of the obstacle block at step ``t``.
    """
    n, _, n_act = q.shape
    active = np.zeros(n, dtype=np.bool_)
    prev = np.zeros(n, dtype=np.int64)
    actions = np.full(n, -1, dtype=np.int64)
    rewards = np.zeros(n)
    reached = np.zeros(n, dtype=np.bool_)
    before = np.zeros((n, n_act))
    answers = np.zeros((n, n, n_act))
    merged = np.zeros(n_act)
    counts = np.zeros(n, dtype=np.int64)
    given = np.zeros(n, dtype=np.int64)
    answer = np.zeros(n_act)
    for t in range(max_steps):
        any_active = False
        for i in range(n):
            active[i] = not done[i]
            any_active = any_active or active[i]
        if not any_active:
            return t
        u = agent_u[:, agent_row + t, :]

        # 1. observe
        for i in range(n):
            if active[i]:
                s = positions[i]
                visits[i, s] += 1
                before[i, :] = q[i, s, :]

        # 2. advise: every answer from the round's starting tables, then merge, then settle
        if sp.shares:
            counts[:] = 0
            given[:] = 0
            for i in range(n):
                if not active[i]:
                    continue
                s = positions[i]
                n_i = visits[i, s]
                if not wants_advice(n_i, ask_budget[i], sp):
                    continue
                ask_budget[i] -= 1
                lo = HEADER + i * slot_width
                for j in range(n):
                    if j == i:
                        continue
                    if spoof[j]:
                        # A spoofer claims to stand next to whoever asks: believed only by agents that trust
                        # claims; agents that check them against the true state catch it and never ask it.
                        if not sp.trust_positions:
                            continue
                    elif sp.zone and not sharing.in_zone(s, positions[j], sp.width, sp.radius):
                        continue
                    m_int[i, M_ASKED] += 1
                    slot = u[j, lo : lo + slot_width]
                    # Without the ledger its arrays are placeholders of size 1: index 0.
                    lj, li, ls = (j, i, s) if sp.ledger else (0, 0, 0)
                    status = answer_request(q[j, s], version[j, s], visits[j, s], n_i, give_budget[j], byz[j], liar[j], slot, sp,
                                            spent[lj, li : li + 1], memo_version[lj, li, ls : ls + 1], memo_answer[lj, li, ls], answer)  # fmt: skip
                    if status == ANSWERED or status == REPEATED:
                        given[j] += 1
                        answers[i, counts[i], :] = answer
                        counts[i] += 1
            for i in range(n):
                if counts[i] > 0:
                    s = positions[i]
                    aggregate(answers[i], counts[i], q[i, s], sp, merged)
                    merge_advice(q[i, s], merged, sp)
                    version[i, s] += 1
                    m_int[i, M_RECEIVED] += counts[i]
                    m_int[i, M_ADOPTED] += 1
                give_budget[i] = max(0, give_budget[i] - given[i])
                m_int[i, M_GIVEN] += given[i]

        # 3. act
        for i in range(n):
            prev[i] = positions[i]
            actions[i] = -1
            if active[i]:
                actions[i] = qlearning.choose_action(q[i, positions[i]], u[i, EXPLORE_COIN], u[i, ACTION_UNIFORM], explore)
        grid_step(positions, actions, done, next_cell, off_grid, obstacle_mask, freeway_cells, freeway_used, gp, rewards, reached)

        # 4. learn
        for i in range(n):
            if not active[i]:
                continue
            s = prev[i]
            qlearning.td_update(q[i], s, actions[i], rewards[i], positions[i], reached[i], alpha, gamma)
            version[i, s] += 1
            for k in range(n_act):
                d = abs(q[i, s, k] - before[i, k])
                if d > 0.0:
                    m_float[i, M_DQ_SUM] += d
                    m_int[i, M_DQ_CHANGED] += 1
            m_float[i, M_REWARD] += rewards[i]
            m_int[i, M_STEPS] += 1
        place_obstacles(obstacle_u[obstacle_row + t], n_obstacles, gp.goal, freeway_cells, positions, obstacle_mask)
    return max_steps


class Simulator:
    """Runs a :class:`RunConfig` in one process; same seed, same result."""

    def __init__(self, config: RunConfig, *, chunk: int = 256) -> None:
        self.config = config
        g, lc, sc = config.grid, config.learning, config.sharing
        self.rules = sharing.FRAMEWORK_RULES[sc.framework]
        self.mechanism: Mechanism = sharing.mechanism_of(config)
        self.params = SharingParams.of(config)
        self.byzantine = choose_byzantine(config)
        self.liar = self.byzantine & (config.attack.strategy in ("liar", "spoof"))
        self.spoof = self.byzantine & (config.attack.strategy == "spoof")
        self.roles = roles_of(config, self.byzantine)
        self.layout = DrawLayout(agents=g.agents, n=qlearning.N_ACTIONS)

        n = g.agents
        step_rngs = []
        tables = []
        for i in range(n):
            init_rng, step_rng = agent_generators(config.seed, i)
            tables.append(qlearning.initial_q(lc, g.cells, init_rng))
            step_rngs.append(step_rng)
        self.state = LearnerState(
            q=np.stack(tables),
            visits=np.zeros((n, g.cells), dtype=np.int64),
            ask_budget=np.full(n, sc.ask_budget, dtype=np.int64),
            give_budget=np.full(n, sc.give_budget, dtype=np.int64),
            version=np.zeros((n, g.cells), dtype=np.int64),
            **ledger_arrays(n, g.cells, self.params.ledger),
        )
        self._streams = StackedStreams(step_rngs, self.layout.width, chunk=chunk)
        self.env = GridWorld(g, *env_generators(config.seed))
        self.episode = 0
        self.totals = RunTotals()
        self._explore = 0.0
        self._m_int = np.zeros((n, M_INT_COLUMNS), dtype=np.int64)
        self._m_float = np.zeros((n, 2))
        self._t0 = 0.0

    def begin_episode(self) -> None:
        """Reset the grid for the next episode and zero its metrics."""
        n = self.config.grid.agents
        self.env.reset()
        self._explore = qlearning.exploration(self.config.learning, self.episode)
        self._m_int = np.zeros((n, M_INT_COLUMNS), dtype=np.int64)
        self._m_float = np.zeros((n, 2))
        self._t0 = time.perf_counter()

    @property
    def episode_over(self) -> bool:
        """Every agent done, or the step cap reached."""
        return self.env.episode_over

    def advance(self, max_steps: int) -> int:
        """Run up to ``max_steps`` steps of the current episode; return how many ran."""
        cfg = self.config
        env, st, gs = self.env, self.state, self.env.state
        total = 0
        while total < max_steps and not env.episode_over:
            agent_u, agent_row = self._streams.block()
            obstacle_u, obstacle_row = env.obstacle_stream.block()
            room = min(agent_u.shape[1] - agent_row, obstacle_u.shape[0] - obstacle_row, cfg.grid.max_steps - env.steps, max_steps - total)
            ran = run_steps(
                st.q, st.visits, st.ask_budget, st.give_budget, st.version, st.spent, st.memo_version, st.memo_answer,
                self.byzantine, self.liar, self.spoof,
                gs.positions, gs.done, env.next_cell, env.off_grid, gs.obstacle_mask,
                gs.freeway_cells, gs.freeway_used, env.params, cfg.grid.obstacles,
                agent_u, agent_row, obstacle_u, obstacle_row, room,
                self._explore, cfg.learning.alpha, cfg.learning.gamma, self.params, self.layout.slot_width,
                self._m_int, self._m_float,
            )  # fmt: skip
            self._streams.advance(ran)
            env.obstacle_stream.advance(ran)
            env.steps += ran
            total += ran
            if ran < room:  # everyone reached the goal
                break
        return total

    def end_episode(self) -> EpisodeMetrics:
        """Close the current episode and return its metrics."""
        m = EpisodeMetrics.empty(self.episode, self.roles)
        mi, mf = self._m_int, self._m_float
        m.steps[:] = mi[:, M_STEPS]
        m.dq_changed[:] = mi[:, M_DQ_CHANGED]
        m.advice_asked[:] = mi[:, M_ASKED]
        m.advice_given[:] = mi[:, M_GIVEN]
        m.advice_received[:] = mi[:, M_RECEIVED]
        m.advice_adopted[:] = mi[:, M_ADOPTED]
        m.reward[:] = mf[:, M_REWARD]
        m.dq_sum[:] = mf[:, M_DQ_SUM]
        m.episode_steps = self.env.steps
        m.wall_s = time.perf_counter() - self._t0
        self.episode += 1
        self.totals.add(m)
        return m

    def run_episode(self) -> EpisodeMetrics:
        """Learn for one episode and return its metrics."""
        self.begin_episode()
        self.advance(self.config.grid.max_steps)
        return self.end_episode()

    def episodes(self, count: int) -> Iterator[EpisodeMetrics]:
        """Run ``count`` more episodes, yielding each one's metrics as it ends."""
        for _ in range(count):
            yield self.run_episode()

    def run(self, on_episode: Callable[[EpisodeMetrics], None] | None = None) -> list[EpisodeMetrics]:
        """Run the configured number of episodes (what remains of them)."""
        out = []
        for m in self.episodes(self.config.episodes - self.episode):
            out.append(m)
            if on_episode is not None:
                on_episode(m)
        return out
