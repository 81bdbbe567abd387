import math

import pytest

from brnes.config import AttackConfig, GridConfig, LearningConfig, RunConfig, SharingConfig, scale_grid
from brnes.errors import ConfigError


def test_defaults_are_the_papers_table_ii():
    lc, sc, g = LearningConfig(), SharingConfig(), GridConfig()
    assert (lc.alpha, lc.explore, lc.gamma) == (0.1, 0.08, 0.8)
    assert (sc.ask_budget, sc.give_budget, sc.weight, sc.tau, sc.tau_max, sc.kappa, sc.epsilon) == (
        100_000,
        10_000,
        0.85,
        100,
        100_000,
        0.1,
        1.0,
    )
    assert (g.reward_goal, g.reward_freeway, g.penalty_obstacle, g.penalty_wall) == (10.0, 0.5, -1.5, -0.5)


@pytest.mark.parametrize(
    ("scale", "shape"),
    [("small", (5, 5, 5, 1)), ("medium", (10, 10, 10, 3)), ("large", (30, 30, 20, 5))],
)
def test_scales_are_the_papers(scale, shape):
    g = scale_grid(scale)
    assert (g.height, g.width, g.agents, g.obstacles, g.freeways) == (*shape, 1)
    assert g.goal == (g.width - 1, g.height - 1)
    assert g.max_steps == 100 * g.width


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: RunConfig(episodes=-1), "episodes"),
        (lambda: AttackConfig(fraction=1.01), "fraction"),
        (lambda: AttackConfig(fraction=-0.1), "fraction"),
        (lambda: AttackConfig(strategy="nope"), "strategy"),
        (lambda: SharingConfig(framework="nope"), "framework"),
        (lambda: SharingConfig(weight=1.5), "weight"),
        (lambda: SharingConfig(epsilon=0.0), "epsilon"),
        (lambda: SharingConfig(epsilon=-1.0), "epsilon"),
        (lambda: SharingConfig(epsilon=math.nan), "epsilon"),
        (lambda: GridConfig(height=3, width=3, agents=5, obstacles=2), "obstacles"),
        (lambda: GridConfig(agents=0), "agents"),
        (lambda: GridConfig(goal_x=10), "goal_x"),
        (lambda: GridConfig(reward_goal=0.1), "reward_goal"),
        (lambda: LearningConfig(alpha=0.0), "alpha"),
        (lambda: scale_grid("huge"), "scale"),
    ],
)
def test_bad_values_name_their_field(make, field):
    with pytest.raises(ConfigError) as info:
        make()
    assert info.value.field == field
    assert field in str(info.value)


def test_objects_must_be_fewer_than_cells():
    # |N| + |O| + |F| + |G| < H * W (paper section III): 5 + 18 + 1 + 1 = 25 is one too many.
    with pytest.raises(ConfigError):
        GridConfig(height=5, width=5, agents=5, obstacles=18)
    GridConfig(height=5, width=5, agents=5, obstacles=17)


@pytest.mark.parametrize(
    ("agents", "obstacles", "field", "says"),
    [
        # 30 agents + the freeway + the goal overflow 25 cells with no obstacle at all: the agents are to blame
        (30, 1, "agents", "30 agents + 1 obstacle + 1 freeway + the goal = 33 must be fewer than the 25 cells"),
        (23, 0, "agents", "at most 22 agents fit, even with no obstacles"),
        # 5 agents fit; 30 obstacles beside them do not
        (5, 30, "obstacles", "at most 17 obstacles fit beside 5 agents"),
        # either could give way: both remedies are said
        (20, 5, "obstacles", "at most 2 obstacles fit beside 20 agents (or at most 17 agents beside 5 obstacles)"),
    ],
)
def test_a_grid_too_small_blames_the_field_that_overflows(agents, obstacles, field, says):
    with pytest.raises(ConfigError) as info:
        GridConfig(height=5, width=5, agents=agents, obstacles=obstacles)
    assert info.value.field == field and says in info.value.message, info.value.message


def test_attacker_count_is_the_authors_ceil_without_float_error():
    assert [
        AttackConfig(fraction=f).count(n) for f, n in [(0.2, 5), (0.4, 5), (0.3, 10), (0.4, 10), (0.3, 20), (0.4, 20)]
    ] == [
        1,
        2,
        3,
        4,
        6,
        8,
    ]
    assert AttackConfig(fraction=0.0).count(10) == 0
    assert AttackConfig(fraction=1.0).count(7) == 7


def test_round_trip_through_dict():
    cfg = RunConfig(grid=scale_grid("medium"), attack=AttackConfig(fraction=0.4, strategy="liar"), episodes=7, seed=99)
    assert RunConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError):
        RunConfig.from_dict({**cfg.to_dict(), "bogus": 1})
    with pytest.raises(ConfigError):
        RunConfig.from_dict({**cfg.to_dict(), "grid": {"heigth": 3}})
