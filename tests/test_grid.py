import numpy as np
import pytest

from brnes.config import GridConfig
from brnes.grid import NO_ACTION, Action, GridWorld
from brnes.seeding import env_generators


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
