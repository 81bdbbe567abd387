import dataclasses
import json
import random

import numpy as np
import pytest
from conftest import run_config

from brnes.config import RunConfig, SharingConfig
from brnes.seeding import StackedStreams, UniformStream, agent_generators
from brnes.simulator import Simulator

FRAMEWORKS = ["brnes", "adhoctd", "darl", "independent"]


def fingerprint(sim: Simulator, episodes: int) -> tuple[list[list[dict]], np.ndarray, np.ndarray]:
    rows = [[{k: v for k, v in r.items() if k != "wall_s"} for r in m.rows()] for m in sim.episodes(episodes)]
    return rows, sim.state.q.copy(), sim.state.visits.copy()


@pytest.mark.parametrize("framework", FRAMEWORKS)
@pytest.mark.parametrize("strategy", ["paper", "liar"])
def test_same_seed_same_result_bit_for_bit(framework, strategy):
    cfg = run_config("small", framework, 0.4, strategy, episodes=60, seed=5)
    a_rows, a_q, a_v = fingerprint(Simulator(cfg), 60)
    b_rows, b_q, b_v = fingerprint(Simulator(cfg), 60)
    assert a_rows == b_rows
    assert np.array_equal(a_q, b_q) and np.array_equal(a_v, b_v)
    c_rows, c_q, _ = fingerprint(Simulator(dataclasses.replace(cfg, seed=6)), 60)
    assert c_rows != a_rows and not np.array_equal(c_q, a_q)


def test_chunk_size_never_changes_a_result():
    cfg = run_config("small", "brnes", 0.4, episodes=30, seed=2)
    assert fingerprint(Simulator(cfg, chunk=1), 30)[0] == fingerprint(Simulator(cfg, chunk=997), 30)[0]


def test_stacked_streams_are_each_agents_own_stream():
    rngs = [agent_generators(9, i)[1] for i in range(3)]
    stacked = StackedStreams(rngs, width=7, chunk=4)
    rows = []
    for _ in range(10):
        buf, i = stacked.block()
        rows.append(buf[:, i].copy())
        stacked.advance(1)
    alone = UniformStream(agent_generators(9, 1)[1], width=7, chunk=3)
    assert all(np.array_equal(rows[t][1], alone.row()) for t in range(10))


def test_a_stream_resumes_from_its_state_at_every_row_of_a_block_and_across_blocks():
    # The state holds no rows: they are drawn again from the generator's state before their block.
    for read in range(0, 8):
        stream = UniformStream(agent_generators(5, 2)[1], width=3, chunk=3)
        for _ in range(read):
            stream.row()
        state = json.loads(json.dumps(stream.state()))  # as a checkpoint's meta carries it
        again = UniformStream(agent_generators(5, 0)[1], width=3, chunk=3)
        again.restore(state)
        assert all(np.array_equal(again.row(), stream.row()) for _ in range(7)), read


def test_a_stream_state_that_does_not_fit_is_refused_and_changes_nothing():
    stream = UniformStream(agent_generators(5, 2)[1], width=3, chunk=3)
    stream.row()
    before = stream.state()
    for bad in ({**before, "read": 4}, {**before, "rows": 9, "read": 0}, {**before, "bit_generator": {"x": 1}}):
        with pytest.raises((ValueError, TypeError, KeyError)):
            stream.restore(bad)
        assert stream.state() == before


def test_the_global_rngs_are_never_used():
    np.random.seed(123)
    random.seed(123)
    np_state, py_state = np.random.get_state()[1].copy(), random.getstate()
    Simulator(run_config("small", "brnes", 0.4, episodes=20)).run()
    assert np.array_equal(np.random.get_state()[1], np_state) and random.getstate() == py_state


def test_byzantine_agents_are_the_configured_fraction():
    sim = Simulator(run_config("medium", "brnes", 0.3, "liar"))
    assert int(sim.byzantine.sum()) == 3 and sim.roles.count("byzantine-liar") == 3
    assert not Simulator(run_config("medium", "brnes", 0.0)).byzantine.any()


def test_independent_learners_share_nothing():
    history = Simulator(run_config("small", "independent", 0.4, episodes=80)).run()
    assert all(m.advice_asked.sum() == m.advice_given.sum() == m.advice_received.sum() == 0 for m in history)


def test_metrics_are_consistent():
    sim = Simulator(run_config("small", "adhoctd", 0.4, episodes=200, seed=3))
    history = sim.run()
    cap = sim.config.grid.max_steps
    for m in history:
        assert m.steps.max() == m.episode_steps <= cap
        assert m.advice_received.sum() == m.advice_given.sum() <= m.advice_asked.sum()
        assert np.all(m.advice_adopted <= m.advice_received)
    assert sum(m.advice_received.sum() for m in history) > 0
    assert sim.totals.env_steps == sum(m.episode_steps for m in history)
    assert sim.totals.agent_steps == sum(int(m.steps.sum()) for m in history)
    given = sum(m.advice_given for m in history)
    honest = ~sim.byzantine
    assert np.array_equal(sim.state.give_budget[honest], 10_000 - given[honest])


def _crafted(framework: str, cell: int = 6, far: int = 18) -> tuple[Simulator, np.ndarray]:
    """Three agents; 0 and 1 share ``cell``, agent 2 sits on ``far``; exploration off."""
    sim = Simulator(run_config("small", framework, 0.0, agents=3, obstacles=0, seed=4))
    sim.begin_episode()
    gs, st = sim.env.state, sim.state
    gs.positions[:] = [cell, cell, far]
    gs.freeway_cells[:] = [12]
    st.visits[:, cell] = [200, 150, 300]  # 1 knows least, then 0, then 2
    sim._explore = 0.0
    return sim, st.q.copy()


def _untouched(row: np.ndarray, expect: np.ndarray) -> bool:
    """The row equals ``expect`` except at the greedy action, which the Q-update moved."""
    a = int(np.argmax(expect))
    return bool(np.allclose(np.delete(row, a), np.delete(expect, a)))


def test_advice_is_synchronous():
    # Agent 0 asks agent 2 and agent 1 asks agents 0 and 2 about cell 6, in one step. Agent
    # 1 must get agent 0's row as it was *before* agent 0 merged agent 2's advice.
    sim, before = _crafted("adhoctd")
    sim.advance(1)
    q = sim.state.q
    assert _untouched(q[0, 6], before[2, 6])
    assert _untouched(q[1, 6], (before[0, 6] + before[2, 6]) / 2)
    assert not _untouched(q[1, 6], before[2, 6])  # what a sequential loop would give


def test_brnes_mixes_the_zones_advice_with_w():
    # Radius ceil(sqrt(25 / 3)) = 3: cell 18 (3, 3) is in the zone of cell 6 (1, 1). GRR noise
    # keeps or replaces values, so compare only where every answer kept its value.
    sim, before = _crafted("brnes")
    sim.advance(1)
    m = sim.end_episode()
    assert m.advice_asked[1] == 2 and m.advice_received[1] == 2 and m.advice_adopted[1] == 1
    q, w = sim.state.q, 0.85
    mixed = w * before[1, 6] + (1 - w) * (before[0, 6] + before[2, 6]) / 2
    assert np.any(np.isclose(q[1, 6], mixed))


def test_brnes_asks_nobody_outside_the_zone():
    # Cell 23 (3, 4) is 4 rows from cell 0 (0, 0): outside the zone, so agent 2 is not asked.
    sim, _ = _crafted("brnes", cell=0, far=23)
    sim.advance(1)
    m = sim.end_episode()
    assert m.advice_asked.tolist()[:2] == [1, 1]  # each asks only the other one on its cell
    assert m.advice_given[2] == 0 and m.advice_received[0] == 0  # agent 1 knows less than 0


def test_interrupting_and_continuing_is_the_same_run():
    cfg = run_config("small", "brnes", 0.4, episodes=40, seed=8)
    one = Simulator(cfg)
    whole = [m.rows() for m in one.episodes(40)]
    two = Simulator(cfg)
    parts = [m.rows() for m in two.episodes(15)] + [m.rows() for m in two.episodes(25)]
    strip = lambda rows: [[{k: v for k, v in r.items() if k != "wall_s"} for r in e] for e in rows]  # noqa: E731
    assert strip(whole) == strip(parts)


def test_the_privacy_ledger_caps_epsilon_per_requester_and_repeats_are_free():
    base = run_config("small", "brnes", 0.0, episodes=200, seed=2)

    def run(**sharing):
        cfg = RunConfig(grid=base.grid, sharing=SharingConfig(**sharing), episodes=200, seed=2)
        sim = Simulator(cfg)
        history = sim.run()
        return sim, sum(int(m.advice_received.sum()) for m in history)

    free, received_free = run()
    capped, received_capped = run(ledger=True, privacy_cap=3.0)
    ledger, received_ledger = run(ledger=True)
    assert received_free > 0
    assert capped.state.spent.max() <= 3.0 and capped.state.spent.max() == 3.0  # the cap was reached, not passed
    assert received_capped < received_free
    # Without a cap, every fresh answer costs epsilon = 1: what was spent counts the fresh answers; the rest were repeats.
    fresh = int(ledger.state.spent.sum())
    assert 0 < fresh <= received_ledger
    assert free.state.spent.sum() == 0.0  # no ledger, no accounting
