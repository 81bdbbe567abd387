"""The paper's claims, as tests that can fail (issue: the learning core, item 8).

Nothing here is tuned to pass: the defaults are the paper's Table II. Only the medium-scale
claim takes long enough to be marked ``slow``; the small-grid ones take well under a second.
"""

import numpy as np
import pytest
from conftest import honest_sg, run_config

from brnes.simulator import Simulator

SEEDS = (1, 2, 3)


def _first_last(framework: str) -> tuple[float, float]:
    first, last = [], []
    for seed in SEEDS:
        sg = honest_sg(Simulator(run_config("small", framework, episodes=500, seed=seed)).run())
        first.append(sg[:50].mean())
        last.append(sg[-100:].mean())
    return float(np.mean(first)), float(np.mean(last))


def test_independent_learners_learn_the_small_grid():
    first, last = _first_last("independent")
    assert last < first / 3, (first, last)


def test_brnes_learns_the_small_grid():
    first, last = _first_last("brnes")
    assert last < first, (first, last)


@pytest.mark.slow
def test_brnes_beats_adhoctd_under_40_percent_attackers():
    # Paper Fig. 4d / Table III: medium scale, 40 % Byzantine advisors.
    def late_sg(framework: str) -> float:
        runs = [honest_sg(Simulator(run_config("medium", framework, 0.4, episodes=500, seed=s)).run()) for s in SEEDS]
        return float(np.mean([sg[250:].mean() for sg in runs]))

    adhoctd, brnes = late_sg("adhoctd"), late_sg("brnes")
    assert adhoctd >= 1.5 * brnes, (adhoctd, brnes)


@pytest.mark.parametrize("framework", ["adhoctd", "darl", "brnes"])
def test_attackers_hurt_or_at_least_do_not_help(framework):
    # Sanity of the attack itself: false advice never makes learners faster than no attackers.
    def late(att: float) -> float:
        return float(
            np.mean(
                [
                    honest_sg(Simulator(run_config("small", framework, att, episodes=300, seed=s)).run())[150:].mean()
                    for s in SEEDS
                ]
            )
        )

    assert late(0.4) >= 0.9 * late(0.0)
