import numpy as np
import pytest

from brnes.config import GridConfig
from brnes.errors import SettingsError
from brnes.grid import NO_ACTION, Action, GridWorld
from brnes.seeding import env_generators, guest_generator


def world(seed: int = 0, **kw: int) -> GridWorld:
    cfg = GridConfig(**{"height": 5, "width": 5, "agents": 3, "obstacles": 1, **kw})
    w = GridWorld(cfg, *env_generators(seed))
    w.reset()
    return w


def place(w: GridWorld, positions: list[int], freeway: int | None = None, obstacles: list[int] = ()) -> None:  # type: ignore[assignment]
    st = w.state
    st.positions[:] = positions
    st.done[:] = False
    st.freeway_used[:] = False
    if freeway is not None:
        st.freeway_cells[:] = [freeway]
    st.obstacle_mask[:] = False
    st.obstacle_mask[list(obstacles)] = True


def test_walls_block_and_penalise():
    w = world(agents=2)
    place(w, [0, 4], freeway=12, obstacles=[20])
    pos, rew, reached = w.step(np.array([Action.LEFT, Action.UP]))
    assert list(pos) == [0, 4]
    assert list(rew) == [-0.5, -0.5]
    assert not reached.any()


def test_obstacles_block_and_penalise():
    w = world(agents=1)
    place(w, [6], freeway=24 - 1, obstacles=[7])
    pos, rew, _ = w.step(np.array([Action.RIGHT]))
    assert pos[0] == 6 and rew[0] == -1.5


def test_free_move_pays_nothing_and_moves():
    w = world(agents=1)
    place(w, [6], freeway=0, obstacles=[20])
    for a, target in [(Action.RIGHT, 7), (Action.DOWN, 12), (Action.LEFT, 11), (Action.UP, 6)]:
        pos, rew, _ = w.step(np.array([a]))
        assert pos[0] == target and rew[0] == 0.0
        w.state.obstacle_mask[:] = False


def test_freeway_pays_once_per_agent_per_episode():
    w = world(agents=2)
    place(w, [5, 5], freeway=6, obstacles=[])
    rewards = []
    for a in [Action.RIGHT, Action.LEFT, Action.RIGHT]:
        w.state.obstacle_mask[:] = False
        _, rew, _ = w.step(np.array([a, a]))
        rewards.append(list(rew))
    assert rewards == [[0.5, 0.5], [0.0, 0.0], [0.0, 0.0]]


def test_goal_pays_and_the_agent_is_done_and_stays():
    w = world(agents=2)
    place(w, [23, 0], freeway=10, obstacles=[])
    _, rew, reached = w.step(np.array([Action.RIGHT, Action.RIGHT]))
    assert rew[0] == 10.0 and reached[0] and w.state.done[0]
    w.state.obstacle_mask[:] = False
    pos, rew, reached = w.step(np.array([Action.LEFT, Action.RIGHT]))
    assert pos[0] == 24 and rew[0] == 0.0 and not reached[0]
    assert pos[1] == 2


def test_no_action_stays_put_with_no_reward():
    w = world(agents=1)
    place(w, [6], freeway=0, obstacles=[])
    pos, rew, _ = w.step(np.array([NO_ACTION]))
    assert pos[0] == 6 and rew[0] == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_layout_rules_hold_every_step(seed):
    cfg = GridConfig(height=5, width=5, agents=5, obstacles=3)
    w = GridWorld(cfg, *env_generators(seed))
    rng = np.random.default_rng(seed)
    layouts = set()
    for _ in range(5):
        pos = w.reset()
        st = w.state
        assert cfg.goal_state not in pos
        assert not np.isin(pos, st.freeway_cells).any()
        while not w.episode_over:
            mask = st.obstacle_mask
            assert mask.sum() == cfg.obstacles
            assert not mask[cfg.goal_state] and not mask[st.freeway_cells].any() and not mask[st.positions].any()
            layouts.add(tuple(np.flatnonzero(mask)))
            w.step(rng.integers(0, 4, size=cfg.agents))
        assert w.steps <= cfg.max_steps
    assert len(layouts) > 20  # obstacles really move every step


def test_episode_ends_at_the_cap():
    w = world(agents=1, obstacles=0)
    while not w.episode_over:
        w.step(np.array([Action.LEFT]))  # never reaches the goal
    assert w.steps == 100 * 5


def test_same_seed_same_episode():
    def trace(seed: int) -> list[tuple[int, ...]]:
        w = world(seed)
        out = [tuple(w.reset())]
        for t in range(50):
            pos, _, _ = w.step(np.array([t % 4, (t + 1) % 4, (t + 2) % 4]))
            out.append((*pos, *np.flatnonzero(w.state.obstacle_mask)))
        return out

    assert trace(3) == trace(3)
    assert trace(3) != trace(4)


# -- guest bodies --------------------------------------------------------------------------


def guest_world(guests: int = 2, seed: int = 0, **kw: int) -> GridWorld:
    cfg = GridConfig(**{"height": 5, "width": 5, "agents": 3, "obstacles": 1, **kw})
    return GridWorld(cfg, *env_generators(seed), guests=guests, guest_rng=guest_generator(seed))


def test_guest_bodies_never_shift_the_agents_draws():
    """With guests playing, the agents' starts, obstacles and moves are exactly those of a world without guests."""
    plain, with_guests = guest_world(guests=0, seed=4), guest_world(seed=4)
    plain_trace, guest_trace = [], []
    rng = np.random.default_rng(1)
    for _ in range(3):
        plain_trace.append(tuple(plain.reset()))
        pos = with_guests.reset(guests=[0, 1])
        guest_trace.append(tuple(pos[:3]))
        assert pos.shape == (5,) and not with_guests.body_done.any()
        for _ in range(40):
            acts = rng.integers(0, 4, size=5)
            p1, r1, d1 = plain.step(acts[:3])
            p2, r2, d2 = with_guests.step(acts)
            plain_trace.append((*p1, *r1, *d1, *np.flatnonzero(plain.state.obstacle_mask)))
            guest_trace.append((*p2[:3], *r2[:3], *d2[:3], *np.flatnonzero(with_guests.state.obstacle_mask)))
    assert plain_trace == guest_trace


def test_guests_start_on_free_cells_from_their_own_stream():
    w = guest_world(guests=3, seed=2)
    pos = w.reset(guests=[0, 2])
    st = w.state
    free = np.setdiff1d(np.delete(np.arange(25), w.config.goal_state), st.freeway_cells)
    rng = guest_generator(2)
    assert pos[3] == free[rng.integers(0, free.size)] and pos[5] == free[rng.integers(0, free.size)]
    assert w.body_done.tolist() == [False, False, False, False, True, False]  # slot 1 has no player
    assert w.guest_rng is not None
    state = w.guest_rng.bit_generator.state
    assert state == rng.bit_generator.state  # the environment saves this to resume


def test_guests_move_first_by_the_same_rules_on_the_same_obstacles():
    w = guest_world(guests=2, obstacles=0)
    w.reset(guests=[0, 1])
    place(w, [0, 4, 12], freeway=6, obstacles=[7])
    w.body_positions[3:] = [6 - 1, 8]  # guest 0 left of the freeway, guest 1 right of the obstacle
    pos, rew, reached = w.step(np.array([NO_ACTION, NO_ACTION, NO_ACTION, Action.RIGHT, Action.LEFT]))
    assert pos[3:].tolist() == [6, 8] and rew[3:].tolist() == [0.5, -1.5]  # the freeway pays; the obstacle blocks
    assert w.state.freeway_used[:, 0].tolist() == [False] * 3  # the agents' freeway stays theirs to collect
    w.state.obstacle_mask[:] = False
    w.body_positions[3] = 23
    pos, rew, reached = w.step(np.array([NO_ACTION, NO_ACTION, NO_ACTION, Action.RIGHT, NO_ACTION]))
    assert reached[3] and rew[3] == 10.0 and w.body_done[3] and not w.episode_over  # guests do not end an episode


def test_obstacles_avoid_only_the_agents_and_a_removed_body_stays_put():
    w = guest_world(guests=1, obstacles=19)  # 25 cells: goal, freeway, 3 agents, 19 obstacles
    st = w.state
    under_guest = 0
    for _ in range(20):
        w.reset(guests=[0])
        assert not st.obstacle_mask[st.positions].any() and st.obstacle_mask.sum() == 19
        under_guest += int(st.obstacle_mask[w.body_positions[3]])
    assert under_guest > 0  # obstacles may fall on a guest: they avoid only the agents
    w.remove(3)
    here = int(w.body_positions[3])
    pos, rew, _ = w.step(np.array([NO_ACTION, NO_ACTION, NO_ACTION, Action.LEFT]))
    assert pos[3] == here and rew[3] == 0.0 and w.body_done[3]


def test_reset_takes_absent_agents_off_the_grid():
    w = guest_world(guests=1)
    w.reset(absent=[1])
    assert w.body_done.tolist() == [False, True, False, True]
    assert not w.episode_over


def test_guest_settings_are_checked():
    cfg = GridConfig(height=5, width=5, agents=3, obstacles=1)
    with pytest.raises(SettingsError, match="guests"):
        GridWorld(cfg, *env_generators(0), guests=2)
    with pytest.raises(SettingsError, match="guest slot 2"):
        guest_world(guests=2).reset(guests=[2])
    with pytest.raises(ValueError, match="one action per body"):
        guest_world(guests=2).step(np.zeros(3, dtype=np.int64))
