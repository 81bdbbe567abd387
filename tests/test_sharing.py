import math

import numpy as np
import pytest

from brnes.byzantine import HONEST, LIAR, falsify_row
from brnes.config import RunConfig, SharingConfig, scale_grid
from brnes.qlearning import choose_action, td_update
from brnes.sharing import (
    ANSWERED,
    CAPPED,
    REFUSED,
    REPEATED,
    SharingParams,
    aggregate,
    answer_request,
    ask_probability,
    closeness,
    concordance,
    give_probability,
    gives_advice,
    giving_confidence,
    harvest_confidence,
    in_zone,
    judge,
    judge_td,
    judgement,
    merge_advice,
    merge_weight,
    td_judgement,
    trusted,
    wants_advice,
    zone_radius,
)


def params(framework: str = "brnes", **sharing) -> SharingParams:
    return SharingParams.of(RunConfig(grid=scale_grid("medium"), sharing=SharingConfig(framework=framework, **sharing)))


def advise(q_row, advisor_visits, advisee_visits, budget, strategy, slot, p, out) -> bool:  # type: ignore[no-untyped-def]
    """An advisor's answer to one request outside any ledger: :func:`answer_request` with an entry that released nothing."""
    status = answer_request(
        q_row,
        0,
        advisor_visits,
        advisee_visits,
        budget,
        strategy,
        slot,
        0.0,
        p,
        np.zeros(1),
        np.full(1, -1, dtype=np.int64),
        np.zeros(q_row.size),
        out,
    )
    return bool(status == ANSWERED)


def falsify(row: np.ndarray, u: float, shift: float) -> np.ndarray:
    """A falsified copy of ``row``."""
    out = np.array(row, dtype=float, copy=True)
    falsify_row(out, float(u), float(shift))
    return out


def test_sharing_params_are_grouped_by_concern():
    p = params("brnes", ldp="laplace", ledger=True, aggregate="median")
    assert p.rules.zone and p.rules.weighted and p.zone == p.rules.zone and p.width == p.rules.width == 10
    assert p.privacy.kind != 0 and p.privacy.low == -2.0 and p.privacy.high == 10.5
    assert p.ledger.on and p.aggregation.method == 1 and p.shift == 5.0
    assert not params("adhoctd", ledger=True).ledger.on  # no LDP: nothing to account for


def test_ask_all_widens_brnes_zone_to_every_agent_and_changes_nothing_else():
    assert params("brnes").rules.zone and not params("brnes", ask_all=True).rules.zone
    assert params("brnes", ask_all=True).rules._replace(zone=True) == params("brnes").rules
    assert not params("adhoctd").rules.zone and params("adhoctd", ask_all=True).rules == params("adhoctd").rules
    budgets = params("brnes", ask_budget=7, give_budget=9).rules
    assert (budgets.ask_total, budgets.give_total) == (7.0, 9.0)


def test_harvest_confidence_hand_values():
    p = params()
    assert harvest_confidence(99, 100_000, 100, 100_000, 100_000.0) == 0.0  # below tau
    assert harvest_confidence(100, 100_000, 100, 100_000, 100_000.0) == pytest.approx(0.1)
    assert harvest_confidence(400, 25_000, 100, 100_000, 100_000.0) == pytest.approx(0.05 * 0.5)
    assert harvest_confidence(100_001, 100_000, 100, 100_000, 100_000.0) == 0.0  # above tau'
    assert not wants_advice(100, 100_000, p.rules, 0.0)  # EHC = kappa exactly: not below it
    assert wants_advice(101, 100_000, p.rules, 0.0)
    assert not wants_advice(5000, 0, p.rules, 0.0)  # no budget left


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
    merge_advice(row, np.array([2.0, 0.0, 0.0, 4.0]), params("brnes").rules, 1)
    assert row == pytest.approx([1.15, 1.7, 2.55, 4.0])
    row = np.array([1.0, 2.0, 3.0, 4.0])
    merge_advice(row, np.array([2.0, 0.0, 0.0, 4.0]), params("adhoctd").rules, 1)
    assert row == pytest.approx([2.0, 0.0, 0.0, 4.0])


def test_advise_follows_the_egc_and_liars_answer_everything():
    p = params("adhoctd")
    row, out, slot = np.array([0.1, 0.2, 0.3, 0.4]), np.zeros(4), np.zeros(5)
    assert advise(row, 10, 5, 100.0, HONEST, slot, p, out)
    assert np.array_equal(out, row)
    assert not advise(row, 5, 5, 100.0, HONEST, slot, p, out)
    assert not advise(row, 10, 5, 0.0, HONEST, slot, p, out)
    assert advise(row, 0, 5, 0.0, LIAR, slot, p, out)  # a liar, with nothing to back it


def test_advise_applies_ldp_with_the_slot():
    p = params("brnes")
    p = p._replace(privacy=p.privacy._replace(keep=0.3))
    row, out = np.array([0.5, 0.5, 0.5, 0.5]), np.zeros(4)
    slot = np.array([0.0, 0.29, 0.31, 0.99, 0.0])
    assert advise(row, 10, 5, 100.0, HONEST, slot, p, out)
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


# Five answers about one state; column k is action k. Hand-computed aggregates below.
ANSWERS = np.array(
    [
        [1.0, 0.0, 2.0, -1.0],
        [2.0, 0.0, 2.0, -1.0],
        [3.0, 10.0, 2.0, 1.0],
        [4.0, 0.0, 2.0, 1.0],
        [100.0, 0.0, 2.0, 9.0],  # a loud liar in column 0 and 3
    ]
)
OWN = np.array([2.0, 0.5, 0.0, 0.0])


@pytest.mark.parametrize(
    ("name", "count", "expected"),
    [
        ("mean", 5, [22.0, 2.0, 2.0, 1.8]),
        ("mean", 2, [1.5, 0.0, 2.0, -1.0]),
        ("median", 5, [3.0, 0.0, 2.0, 1.0]),
        ("median", 4, [2.5, 0.0, 2.0, 0.0]),  # even count: mean of the two middle values
        ("median", 1, [1.0, 0.0, 2.0, -1.0]),
        # trim 0.2 of 5 -> drop 1 at each end: mean of the middle three
        ("trimmed-mean", 5, [3.0, 0.0, 2.0, 1.0 / 3.0]),
        # trim 0.2 of 4 -> ceil(0.8) = 1 at each end
        ("trimmed-mean", 4, [2.5, 0.0, 2.0, 0.0]),
        # 2 answers: dropping one at each end would leave none, so keep both
        ("trimmed-mean", 2, [1.5, 0.0, 2.0, -1.0]),
        # clip radius 1 around OWN: col 0 -> [1, 2, 3, 3, 3], col 1 -> [0, 0, 1.5, 0, 0],
        # col 2 -> [1] * 5, col 3 -> [-1, -1, 1, 1, 1]
        ("clipped-mean", 5, [12.0 / 5, 1.5 / 5, 1.0, 0.2]),
    ],
)
def test_aggregators_on_hand_computed_examples(name, count, expected):
    out = np.zeros(4)
    aggregate(ANSWERS, count, OWN, params(aggregate=name, trim=0.2, clip_radius=1.0).aggregation, out)
    assert out == pytest.approx(expected)


def test_trimmed_mean_with_more_trim():
    out = np.zeros(4)
    # ceil(2.0) = 2 each end: the median
    aggregate(ANSWERS, 5, OWN, params(aggregate="trimmed-mean", trim=0.4).aggregation, out)
    assert out == pytest.approx([3.0, 0.0, 2.0, 1.0])


def test_one_liar_moves_the_mean_but_not_the_median():
    honest = np.array([[5.0, 1.0, 1.0, 1.0]] * 4)
    liar = np.array([[-1000.0, 1000.0, 1000.0, 1000.0]])
    rows = np.vstack([honest, liar])
    mean, median = np.zeros(4), np.zeros(4)
    aggregate(rows, 5, OWN, params(aggregate="mean").aggregation, mean)
    aggregate(rows, 5, OWN, params(aggregate="median").aggregation, median)
    assert mean[0] < -190 and median.tolist() == [5.0, 1.0, 1.0, 1.0]


def ledger_call(p, version, spent, memo_v, memo_a, slot):
    out = np.zeros(4)
    row = np.array([1.0, 2.0, 3.0, 4.0])
    status = answer_request(row, version, 10, 5, 100.0, HONEST, slot, 0.0, p, spent, memo_v, memo_a, out)
    return status, out


def test_the_ledger_memoizes_per_row_version_and_charges_fresh_answers():
    p = params(ldp="laplace", epsilon=1.0, ledger=True, privacy_cap=2.5)
    spent, memo_v, memo_a = np.zeros(1), np.full(1, -1, dtype=np.int64), np.zeros(4)
    rng = np.random.default_rng(3)
    s1, a1 = ledger_call(p, 7, spent, memo_v, memo_a, rng.random(5))
    assert s1 == ANSWERED and spent[0] == 1.0 and memo_v[0] == 7
    s2, a2 = ledger_call(p, 7, spent, memo_v, memo_a, rng.random(5))  # new noise offered, same version
    assert s2 == REPEATED and np.array_equal(a1, a2) and spent[0] == 1.0
    s3, a3 = ledger_call(p, 8, spent, memo_v, memo_a, rng.random(5))  # the row changed: a fresh answer
    assert s3 == ANSWERED and not np.array_equal(a1, a3) and spent[0] == 2.0
    s4, _ = ledger_call(p, 9, spent, memo_v, memo_a, rng.random(5))  # 2 + 1 > cap 2.5
    assert s4 == CAPPED and spent[0] == 2.0
    s5, a5 = ledger_call(p, 8, spent, memo_v, memo_a, rng.random(5))  # ... but what was released stays free
    assert s5 == REPEATED and np.array_equal(a5, a3)


def test_without_the_ledger_every_answer_is_fresh():
    p = params(ldp="laplace", epsilon=1.0)
    spent, memo_v, memo_a = np.zeros(1), np.full(1, -1, dtype=np.int64), np.zeros(4)
    rng = np.random.default_rng(3)
    outs = [ledger_call(p, 7, spent, memo_v, memo_a, rng.random(5)) for _ in range(3)]
    assert all(s == ANSWERED for s, _ in outs) and spent[0] == 0.0
    assert len({tuple(o) for _, o in outs}) == 3


def test_the_ledger_still_follows_the_egc():
    p = params(ldp="laplace", ledger=True)
    out = np.zeros(4)
    memo_v = np.full(1, -1)
    status = answer_request(
        np.ones(4), 0, 5, 5, 100.0, HONEST, np.zeros(5), 0.0, p, np.zeros(1), memo_v, np.zeros(4), out
    )
    assert status == REFUSED


def test_adhoc_ask_probability_hand_values():
    """Da Silva et al.'s P_ask = (1 + v_a)^(-sqrt(n)): 1 for a new state, 1.5^-2 = 0.444 at 4 visits (v_a = 0.5)."""
    assert ask_probability(0, 0.5) == 1.0
    assert ask_probability(4, 0.5) == pytest.approx(1.5**-2)
    assert ask_probability(100, 0.5) == pytest.approx(1.5**-10)
    rules = params("adhoctd", ask_rule="adhoc").rules
    assert wants_advice(4, 10.0, rules, 0.44) and not wants_advice(4, 10.0, rules, 0.45)
    assert not wants_advice(0, 0.0, rules, 0.0)  # no budget: never


def test_novice_asks_every_visit_of_a_new_state_and_never_after():
    rules = params("brnes", ask_rule="novice", novice_visits=3).rules
    assert [wants_advice(n, 10.0, rules, 0.99) for n in (1, 2, 3, 4, 100)] == [True, True, True, False, False]
    assert not wants_advice(1, 0.0, rules, 0.0)


def test_adhoc_give_probabilities_hand_values():
    """P_give = 1 - (1 + v_b)^(-log2 n) (AdHocVisit) and 1 - (1 + v_b)^(-sqrt(n) |max Q - min Q|) (AdHocTD)."""
    row = np.array([0.5, 2.5, 1.0, 1.5])  # spread 2
    assert give_probability(row, 8, 1, 0.4) == pytest.approx(1 - 1.4**-3)  # log2 8 = 3
    assert give_probability(row, 1, 1, 0.4) == 0.0  # log2 1 = 0
    assert give_probability(row, 4, 2, 1.5) == pytest.approx(1 - 2.5**-4)  # sqrt 4 * 2
    assert give_probability(np.ones(4), 100, 2, 1.5) == 0.0  # no spread: nothing learned to give
    assert give_probability(row, 0, 1, 0.4) == 0.0
    rules = params("adhoctd", give_rule="adhoc-visit", give_param=0.4).rules
    p8 = 1 - 1.4**-3
    assert gives_advice(row, 8, 100, 10.0, rules, p8 - 1e-9)  # no n_a > n_i condition: only the coin
    assert not gives_advice(row, 8, 100, 10.0, rules, p8 + 1e-9)
    assert not gives_advice(row, 8, 1, 0.0, rules, 0.0)  # no budget
    paper = params("adhoctd").rules
    assert gives_advice(row, 8, 7, 10.0, paper, 0.99) and not gives_advice(row, 8, 8, 10.0, paper, 0.0)


def test_concordance_counts_action_pairs_ranked_alike():
    own = np.array([4.0, 3.0, 2.0, 1.0])
    assert concordance(own * 2 + 1, own) == 1.0
    assert concordance(-own, own) == 0.0
    swapped = np.array([1.0, 3.0, 2.0, 4.0])  # best and worst swapped: only the (1, 2) pair stays
    assert concordance(swapped, own) == pytest.approx(1 / 6)
    assert concordance(np.array([4.0, 4.0, 2.0, 1.0]), own) == pytest.approx(5.5 / 6)  # one tie: half
    assert concordance(np.ones(4), np.ones(4)) == 1.0


def test_judgement_is_order_times_closeness_and_reputation_a_moving_average():
    p = params("brnes", trust=True, trust_rate=0.25, trust_scale=4.0, trust_prior=0.5, trust_threshold=0.3).trust
    own = np.array([4.0, 3.0, 2.0, 1.0])
    assert closeness(own + 1.0, own, 4.0) == 0.75
    assert closeness(own + 5.0, own, 4.0) == 0.0
    assert judgement(own + 1.0, own, p) == 0.75  # ordered alike, 1 away on average
    shifted = own[[1, 0, 2, 3]] - 2.0  # one pair out of order, 2 away: 5/6 * 1/2
    assert judgement(shifted, own, p) == pytest.approx(5 / 12)
    assert judge(0.5, own, own, p) == pytest.approx(0.75 * 0.5 + 0.25 * 1.0)
    assert judge(0.5, own + 10.0, own, p) == pytest.approx(0.375)
    assert trusted(0.3, p) and not trusted(0.2999, p)


def test_a_ramped_merge_replaces_a_new_row_and_mixes_more_of_the_own_as_it_is_learned():
    rules = params("brnes", weight=0.8, ramp_visits=4).rules
    assert [merge_weight(n, rules) for n in (1, 3, 5, 50)] == [0.0, 0.4, 0.8, 0.8]
    row = np.array([1.0, 1.0, 1.0, 1.0])
    merge_advice(row, np.array([3.0, 3.0, 3.0, 3.0]), rules, 1)
    assert row.tolist() == [3.0] * 4
    merge_advice(row, np.array([1.0, 1.0, 1.0, 1.0]), rules, 3)  # w = 0.4: 0.4 * 3 + 0.6 * 1
    assert row == pytest.approx([1.8] * 4)
    assert merge_weight(1, params("brnes", weight=0.8).rules) == 0.8  # no ramp: the paper's fixed w


def test_the_td_judgement_scores_two_answers_by_the_step_taken_between_them():
    """|Q(s, a) - (r + gamma max Q(s'))| against the scale: 0 error scores 1, a whole scale or more 0."""
    p = params("brnes", trust=True, trust_scale=5.0, trust_rate=0.5).trust  # gamma 0.8, the run's
    before, after = np.array([1.0, 6.5, 0.0, 2.0]), np.array([7.5, 0.0, 0.0, 1.0])
    assert td_judgement(before, 1, 0.5, after, p) == 1.0  # 0.5 + 0.8 * 7.5 = 6.5
    assert td_judgement(before, 0, 0.5, after, p) == 0.0  # 1 against 6.5: 5.5 away, past the scale
    assert td_judgement(before, 3, -0.5, after, p) == pytest.approx(1 - abs(2.0 - 5.5) / 5.0)
    shifted = before + 5.0  # a liar's +phi_G/2 on the first answer only: 5 away, scores 0
    assert td_judgement(shifted, 1, 0.5, after, p) == 0.0
    assert judge_td(0.4, before, 1, 0.5, after, p) == pytest.approx(0.5 * 0.4 + 0.5 * 1.0)
