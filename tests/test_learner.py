"""The one-agent Learner (what a swarm agent runs) reproduces the simulator exactly."""

import numpy as np
import pytest
from conftest import run_config

from brnes.byzantine import falsify_row, mimic_answer
from brnes.config import AttackConfig, RunConfig, SharingConfig
from brnes.errors import SettingsError
from brnes.grid import GridWorld
from brnes.learner import Learner
from brnes.seeding import UniformStream, agent_generators, env_generators
from brnes.sharing import SharingParams, mechanism_of
from brnes.simulator import Simulator


def figures_of(m, i):
    return (int(m.steps[i]), float(m.reward[i]), float(m.dq_sum[i]), int(m.advice_given[i]), int(m.advice_received[i]))


def run_learners(cfg, episodes):
    """Drive one Learner per agent as the swarm does, in one process, with no network."""
    world = GridWorld(cfg.grid, *env_generators(cfg.seed))
    agents = [Learner(cfg, i) for i in range(cfg.grid.agents)]
    return drive(cfg, world, agents, range(episodes))


def drive(cfg, world, agents, episodes):
    rows = []
    for episode in episodes:
        for a in agents:
            a.begin_episode(episode)
        world.reset()
        while not world.episode_over:
            cells, done = world.state.positions.copy(), world.state.done.copy()
            asking = [a.observe(world.steps, cells[a.agent], done[a.agent]) for a in agents]
            for a in agents:
                if not asking[a.agent]:
                    continue
                state, visits = a.request
                targets = [b for b in agents if b is not a and a.wants_to_ask(cells[b.agent])]
                answers = {b.agent: r for b in reversed(targets) if (r := b.answer(a.agent, state, visits)) is not None}
                a.merge(len(targets), answers)
            actions = np.array([a.act() for a in agents])
            positions, rewards, reached = world.step(actions)
            for a in agents:
                a.learn(rewards[a.agent], positions[a.agent], reached[a.agent])
        rows.append(
            [
                (a.metrics.steps, a.metrics.reward, a.metrics.dq_sum, a.metrics.advice_given, a.metrics.advice_received)
                for a in agents
            ]
        )
    return rows, np.stack([a.q for a in agents])


@pytest.mark.parametrize(
    ("framework", "strategy"), [("brnes", "paper"), ("brnes", "liar"), ("adhoctd", "paper"), ("darl", "liar")]
)
def test_learners_equal_the_simulator(framework, strategy):
    cfg = run_config("small", framework, 0.4, strategy, episodes=150, seed=3)
    sim = Simulator(cfg)
    expected = [[figures_of(m, i) for i in range(5)] for m in sim.run()]
    rows, q = run_learners(cfg, 150)
    assert rows == expected
    assert np.array_equal(q, sim.state.q)
    assert sum(r[4] for e in rows for r in e) > 0  # advice really flowed


@pytest.mark.parametrize(
    "sharing",
    [
        {"ldp": "piecewise", "aggregate": "median"},
        {"ldp": "duchi", "aggregate": "trimmed-mean"},
        {"ldp": "laplace", "aggregate": "clipped-mean", "ledger": True, "privacy_cap": 40.0},
        {"ldp": "paper-grr", "ledger": True},
    ],
)
def test_learners_equal_the_simulator_with_sound_ldp_robust_aggregation_and_the_ledger(sharing):
    base = run_config("small", "brnes", 0.4, "paper", episodes=120, seed=5)
    cfg = RunConfig(
        grid=base.grid, sharing=SharingConfig(framework="brnes", **sharing), attack=base.attack, episodes=120, seed=5
    )
    sim = Simulator(cfg)
    expected = [[figures_of(m, i) for i in range(5)] for m in sim.run()]
    rows, q = run_learners(cfg, 120)
    assert rows == expected
    assert np.array_equal(q, sim.state.q)
    assert sum(r[4] for e in rows for r in e) > 0


@pytest.mark.parametrize(
    ("framework", "sharing", "strategy"),
    [
        ("adhoctd", {"ask_rule": "adhoc", "give_rule": "adhoc-visit", "give_param": 0.4}, "paper"),
        ("brnes", {"ask_rule": "adhoc", "give_rule": "adhoc-td", "ldp": "laplace", "ledger": True}, "mimic"),
        ("adhoctd", {"ask_rule": "novice", "novice_visits": 20}, "liar"),
        ("adhoctd", {"ask_rule": "novice", "trust": True, "trust_visits": 25}, "liar"),
        ("brnes", {"ask_rule": "novice", "trust": True, "trust_visits": 25, "ldp": "piecewise"}, "turncoat"),
        ("darl", {"ask_rule": "adhoc", "give_rule": "adhoc-visit", "trust": True, "trust_visits": 10}, "mimic"),
        ("brnes", {"ldp": "none", "ask_rule": "novice", "trust": True, "trust_by": "td", "trust_prior": 0.0}, "paper"),
        (
            "brnes",
            {"ldp": "none", "ask_rule": "novice", "novice_visits": 10**6, "ask_all": True, "give_budget": 10**6},
            "liar",
        ),
        (
            "brnes",
            {"ask_rule": "novice", "trust": True, "ask_all": True, "give_budget": 400, "ask_budget": 300},
            "mimic",
        ),
    ],
)
def test_learners_equal_the_simulator_with_the_new_ask_give_and_trust_rules(framework, sharing, strategy):
    """Each new ask rule, give rule and the reputations, with attackers of each kind: a swarm's Learners == the simulator."""
    base = run_config("small", framework, 0.4, strategy, episodes=80, seed=11)
    cfg = RunConfig(
        grid=base.grid,
        sharing=SharingConfig(framework=framework, **sharing),
        attack=AttackConfig(fraction=0.4, strategy=strategy, turn_episode=10),
        episodes=80,
        seed=11,
    )
    sim = Simulator(cfg)
    expected = [[figures_of(m, i) for i in range(5)] for m in sim.run()]
    world = GridWorld(cfg.grid, *env_generators(cfg.seed))
    agents = [Learner(cfg, i) for i in range(cfg.grid.agents)]
    rows, q = drive(cfg, world, agents, range(80))
    assert rows == expected
    assert np.array_equal(q, sim.state.q)
    assert sum(r[4] for e in rows for r in e) > 0
    if cfg.sharing.trust:
        for a in agents:  # the same reputations, advisor by advisor
            for j, rep in a.trust.reputation.items():
                assert rep == sim.state.trust.reputation[a.agent, j]
        assert len({rep for a in agents for rep in a.trust.reputation.values()}) > 1  # they were judged


def test_a_learner_restored_from_its_checkpoint_continues_exactly():
    """Checkpoint every learner after 60 episodes, rebuild them from the checkpoints alone, go on: as if never stopped."""
    cfg = RunConfig(
        grid=run_config("small").grid,
        sharing=SharingConfig(framework="brnes", ldp="laplace", ledger=True),
        episodes=100,
        seed=9,
    )
    straight_rows, straight_q = run_learners(cfg, 100)

    world = GridWorld(cfg.grid, *env_generators(cfg.seed))
    agents = [Learner(cfg, i) for i in range(cfg.grid.agents)]
    first, _ = drive(cfg, world, agents, range(60))
    saved = [a.checkpoint() for a in agents]
    fresh = [Learner(cfg, i) for i in range(cfg.grid.agents)]
    for a, c in zip(fresh, saved, strict=True):
        a.restore(c)
    assert all(
        np.array_equal(a.q, c["q"]) and np.array_equal(a.visits, c["visits"]) for a, c in zip(fresh, saved, strict=True)
    )
    rest, q = drive(cfg, world, fresh, range(60, 100))
    assert first + rest == straight_rows
    assert np.array_equal(q, straight_q)


def test_a_learner_with_reputations_restored_from_its_checkpoint_continues_exactly():
    """The reputations, the answers waiting to be judged and the own table are part of the checkpoint."""
    cfg = RunConfig(
        grid=run_config("small").grid,
        sharing=SharingConfig(framework="brnes", ldp="none", ask_rule="novice", trust=True, trust_visits=5),
        attack=AttackConfig(fraction=0.4, strategy="turncoat", turn_episode=30),
        episodes=70,
        seed=4,
    )
    straight_rows, straight_q = run_learners(cfg, 70)
    world = GridWorld(cfg.grid, *env_generators(cfg.seed))
    agents = [Learner(cfg, i) for i in range(cfg.grid.agents)]
    first, _ = drive(cfg, world, agents, range(40))
    saved = [a.checkpoint() for a in agents]
    fresh = [Learner(cfg, i) for i in range(cfg.grid.agents)]
    for a, c in zip(fresh, saved, strict=True):
        a.restore(c)
    assert any(a.trust.reputation for a in fresh)
    rest, q = drive(cfg, world, fresh, range(40, 70))
    assert first + rest == straight_rows
    assert np.array_equal(q, straight_q)


def test_a_checkpoint_of_another_agent_or_shape_is_refused():
    cfg = run_config("small", episodes=5)
    c = Learner(cfg, 1).checkpoint()
    with pytest.raises(ValueError, match="agent 1's, not agent 2's"):
        Learner(cfg, 2).restore(c)
    c["q"] = c["q"][:10]
    with pytest.raises(ValueError, match="shape"):
        Learner(cfg, 1).restore(c)


def test_a_failed_restore_leaves_the_learner_as_it_was():
    cfg = run_config("small", episodes=5)
    learner = Learner(cfg, 1)
    learner.begin_episode(0)
    learner.observe(0, 3, False)
    c = learner.checkpoint()
    before = (learner.stream.state()["bit_generator"], learner.q.copy(), learner.ledger.state()["requesters"].copy())
    c["stream"] = {**c["stream"], "bit_generator": {"bit_generator": "MT19937", "state": {}}}
    with pytest.raises(ValueError, match="random streams"):
        learner.restore(c)
    assert learner.stream.state()["bit_generator"] == before[0] and np.array_equal(learner.q, before[1])
    assert np.array_equal(learner.ledger.state()["requesters"], before[2])


def guest_answers(learner: Learner, steps: int = 30) -> list[list[float] | None]:
    """What ``learner`` (a guest) answers to the agents' requests over ``steps`` steps at fixed cells, as lists."""
    out: list[list[float] | None] = []
    learner.begin_episode(0)
    for step in range(steps):
        learner.observe(step, step % 25, False)
        for advisee in range(learner.config.grid.agents):
            row = learner.answer(advisee, (step + advisee) % 25, 0)
            out.append(None if row is None else row.tolist())
    return out


@pytest.mark.parametrize("attack", ["paper", "mimic"])
def test_a_liar_guest_answers_liar_values_whatever_the_runs_attack(attack):
    """A guest with strategy liar sends the authors' falsification of its noised row, even in a ``--attack mimic`` run."""
    cfg = run_config("small", "brnes", 0.4, attack, episodes=5, seed=3)
    params = SharingParams.of(cfg)
    guest = Learner(cfg, cfg.grid.agents, guest=True, strategy="liar")
    assert guest.role == "rogue-liar" and guest.byzantine
    guest.begin_episode(0)
    guest.observe(0, 7, False)
    _, step_rng = agent_generators(cfg.seed, cfg.grid.agents)
    u = UniformStream(step_rng, guest.layout.width).row()
    mech = mechanism_of(cfg)
    for advisee in range(cfg.grid.agents):
        slot = u[guest.layout.slot_start(advisee) : guest.layout.slot_start(advisee) + guest.layout.slot_width]
        state = 7 if advisee == 0 else advisee
        expected = mech.perturb(guest.q[state], slot[:4])
        falsify_row(expected, float(slot[4]), params.shift)
        got = guest.answer(advisee, state, 10**6)  # a liar answers whatever the advisee knows
        assert got is not None and got.tolist() == expected.tolist()
        mimicked = np.zeros(4)
        mimic_answer(guest.q[state], slot, params.privacy, mimicked)
        assert got.tolist() != mimicked.tolist()


def test_only_a_guest_picks_its_strategy_and_a_guest_is_honest_by_default():
    cfg = run_config("small", "brnes", 0.4, "mimic", episodes=5)
    with pytest.raises(SettingsError, match="strategy"):
        Learner(cfg, 0, strategy="liar")
    with pytest.raises(SettingsError, match="strategy"):
        Learner(cfg, cfg.grid.agents, guest=True, strategy="honesty")
    assert Learner(cfg, cfg.grid.agents, guest=True).role == "honest"
    roles = {Learner(cfg, i).role for i in range(cfg.grid.agents)}
    assert roles == {"honest", "byzantine-mimic"}
