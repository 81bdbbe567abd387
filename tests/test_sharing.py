import math

import numpy as np
import pytest

from brnes.byzantine import falsify
from brnes.config import RunConfig, SharingConfig, scale_grid
from brnes.qlearning import choose_action, td_update
from brnes.sharing import (
    SharingParams,
    advise,
    giving_confidence,
    harvest_confidence,
    in_zone,
    merge_advice,
    wants_advice,
    zone_radius,
)


def params(framework: str = "brnes", keep: float = 1.0) -> SharingParams:
    return SharingParams.of(RunConfig(grid=scale_grid("medium"), sharing=SharingConfig(framework=framework)), keep)


def test_harvest_confidence_hand_values():
    p = params()
    assert harvest_confidence(99, 100_000, 100, 100_000, 100_000.0) == 0.0  # below tau
    assert harvest_confidence(100, 100_000, 100, 100_000, 100_000.0) == pytest.approx(0.1)
    assert harvest_confidence(400, 25_000, 100, 100_000, 100_000.0) == pytest.approx(0.05 * 0.5)
    assert harvest_confidence(100_001, 100_000, 100, 100_000, 100_000.0) == 0.0  # above tau'
    assert not wants_advice(100, 100_000, p)  # EHC = kappa exactly: not below it
    assert wants_advice(101, 100_000, p)
    assert not wants_advice(5000, 0, p)  # no budget left


def test_giving_confidence_hand_values():
    assert giving_confidence(4, 3, 10_000, 10_000.0) == pytest.approx(0.5)
    assert giving_confidence(16, 3, 2_500, 10_000.0) == pytest.approx(0.75 * 0.5)
    assert giving_confidence(3, 3, 10_000, 10_000.0) == 0.0  # advisor must know more
    assert giving_confidence(1, 0, 10_000, 10_000.0) == 0.0  # 1 - 1/sqrt(1) = 0
    assert giving_confidence(9, 3, 0, 10_000.0) == 0.0


def test_zone_radius_of_the_papers_scales():
    assert [zone_radius(5, 5, 5), zone_radius(10, 10, 10), zone_radius(30, 30, 20)] == [3, 4, 7]


def test_zone_is_a_square_box():
    w, r = 10, 4
    a = 5 * w + 5
    assert in_zone(a, 1 * w + 9, w, r)
    assert in_zone(a, 9 * w + 1, w, r)
    assert not in_zone(a, 0 * w + 0, w, r)
    assert not in_zone(a, 5 * w + 0, w, r)


def test_merge_weighted_and_replace():
    row = np.array([1.0, 2.0, 3.0, 4.0])
    merge_advice(row, np.array([4.0, 0.0, 0.0, 8.0]), 2, params("brnes"))
    assert row == pytest.approx([1.15, 1.7, 2.55, 4.0])
    row = np.array([1.0, 2.0, 3.0, 4.0])
    merge_advice(row, np.array([4.0, 0.0, 0.0, 8.0]), 2, params("adhoctd"))
    assert row == pytest.approx([2.0, 0.0, 0.0, 4.0])


def test_advise_follows_the_egc_and_liars_answer_everything():
    p = params("adhoctd")
    row, out, slot = np.array([0.1, 0.2, 0.3, 0.4]), np.zeros(4), np.zeros(5)
    assert advise(row, 10, 5, 100.0, False, False, slot, p, out)
    assert np.array_equal(out, row)
    assert not advise(row, 5, 5, 100.0, False, False, slot, p, out)
    assert not advise(row, 10, 5, 0.0, False, False, slot, p, out)
    assert advise(row, 0, 5, 0.0, True, True, slot, p, out)  # a liar, with nothing to back it


def test_advise_applies_ldp_with_the_slot():
    keep = 0.3
    p = params("brnes", keep)
    row, out = np.array([0.5, 0.5, 0.5, 0.5]), np.zeros(4)
    slot = np.array([0.0, 0.29, 0.31, 0.99, 0.0])
    assert advise(row, 10, 5, 100.0, False, False, slot, p, out)
    assert out[:2].tolist() == [0.5, 0.5]  # kept: u < keep
    assert out[2] != 0.5 and out[3] != 0.5


def test_falsify_hand_example():
    row = np.array([1.0, 2.0, 3.0, 4.0])
    # code 0: identity shuffle, sign +; swap max and min; +5
    assert falsify(row, 0.0, 5.0).tolist() == [9.0, 7.0, 8.0, 6.0]
    # code 1: identity shuffle, sign -
    assert falsify(row, 1.5 / 48, 5.0).tolist() == [-1.0, -3.0, -2.0, -4.0]
    outcomes = {tuple(falsify(row, (k + 0.5) / 48, 5.0)) for k in range(48)}
    assert len(outcomes) == 48  # every shuffle and sign reachable
    assert all(sorted(o) in ([6.0, 7.0, 8.0, 9.0], [-4.0, -3.0, -2.0, -1.0]) for o in outcomes)


def test_epsilon_greedy_and_td_update():
    row = np.array([0.1, 0.9, 0.9, 0.2])
    assert choose_action(row, 0.5, 0.0, 0.1) == 1  # greedy, ties to the lowest index
    assert choose_action(row, 0.05, 0.8, 0.1) == 3  # explore: floor(4 * 0.8)
    q = np.zeros((3, 4))
    q[2] = [0.0, 2.0, 0.0, 0.0]
    td_update(q, 0, 1, -0.5, 2, False, 0.1, 0.8)
    assert q[0, 1] == pytest.approx(0.1 * (-0.5 + 0.8 * 2.0))
    td_update(q, 1, 0, 10.0, 2, True, 0.1, 0.8)
    assert q[1, 0] == pytest.approx(1.0)  # terminal: no bootstrap
    assert math.isclose(q[2, 1], 2.0)
