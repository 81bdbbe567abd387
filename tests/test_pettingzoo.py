import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test, parallel_seed_test

from brnes.config import scale_grid
from brnes.pettingzoo_env import BrnesGridEnv


@pytest.mark.parametrize("scale", ["small", "medium"])
def test_pettingzoo_parallel_api(scale):
    parallel_api_test(BrnesGridEnv(scale_grid(scale)), num_cycles=2000)


def test_pettingzoo_parallel_seed():
    parallel_seed_test(lambda: BrnesGridEnv(scale_grid("small")))


def test_agents_leave_on_goal_and_truncate_at_cap():
    env = BrnesGridEnv(scale_grid("small", agents=1, obstacles=0))
    env.reset(seed=0)
    steps = 0
    while env.agents:
        _, _, term, trunc, _ = env.step({"agent_0": 0})  # always Left: never the goal
        steps += 1
    assert trunc == {"agent_0": True} and term == {"agent_0": False}
    assert steps == 500
    assert "G" in env.render()
