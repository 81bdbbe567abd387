import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from brnes.errors import ConfigError
from brnes.ldp import Duchi, Laplace, NoPrivacy, PaperGRR, Piecewise, mechanism_named

Z_999 = 3.2905  # two-sided 99.9 % normal quantile


@pytest.mark.parametrize(("epsilon", "domain"), [(0.1, 4), (1.0, 4), (5.0, 4), (1.0, 13)])
def test_keep_probability_matches_the_formula(epsilon, domain):
    mech = PaperGRR(epsilon, n_values=4, domain=domain)
    e = math.exp(epsilon / 4)
    p = e / (domain + e - 1)
    assert mech.keep_probability == pytest.approx(p)
    n = 100_000
    x = np.full(n, 0.37)  # not on the unit grid, so a replacement never equals x
    out = mech.randomise(x, np.random.default_rng(2024))
    kept = int(np.count_nonzero(out == 0.37))
    assert abs(kept - n * p) <= Z_999 * math.sqrt(n * p * (1 - p)), (kept, n * p)


def test_replacements_are_the_authors_unit_grid_uniformly():
    # x = 0.5 over [-2, 10.5]: below {-2, -1, 0}, above {1.5, ..., 10.5}: 13 values.
    mech = PaperGRR(1.0)
    out = mech.randomise(np.full(130_000, 0.5), np.random.default_rng(7))
    repl = out[out != 0.5]
    values, counts = np.unique(repl, return_counts=True)
    assert values.tolist() == [-2.0, -1.0, 0.0, *[1.5 + k for k in range(10)]]
    expected = repl.size / 13
    assert np.all(np.abs(counts - expected) <= Z_999 * math.sqrt(expected)), counts


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(min_value=-30, max_value=30, allow_nan=False),
    epsilon=st.floats(min_value=0.01, max_value=20),
    seed=st.integers(min_value=0, max_value=2**32 - 1),
)
def test_every_output_lies_in_the_domain(x, epsilon, seed):
    mech = PaperGRR(epsilon)
    out = mech.randomise(np.full(64, x), np.random.default_rng(seed))
    assert all(mech.in_domain(float(v), x) for v in out)


def test_same_seed_same_output():
    mech = PaperGRR(0.5)
    rows = np.random.default_rng(0).uniform(-2, 10, size=(50, 4))
    a = mech.randomise(rows, np.random.default_rng(11))
    b = mech.randomise(rows, np.random.default_rng(11))
    c = mech.randomise(rows, np.random.default_rng(12))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_perturb_is_randomise_with_explicit_uniforms():
    mech = PaperGRR(1.0)
    rows = np.random.default_rng(0).uniform(-2, 10, size=(10, 4))
    u = np.random.default_rng(5).random((10, 4))
    assert np.array_equal(mech.perturb(rows, u), mech.randomise(rows, np.random.default_rng(5)))
    with pytest.raises(ValueError, match="one uniform per value"):
        mech.perturb(rows, u[:, :2])


def test_no_privacy_is_the_identity():
    rows = np.arange(8.0).reshape(2, 4)
    assert np.array_equal(NoPrivacy().randomise(rows, np.random.default_rng(0)), rows)


@pytest.mark.parametrize("epsilon", [0.0, -1.0, math.inf, math.nan])
def test_bad_epsilon_is_rejected(epsilon):
    with pytest.raises(ConfigError, match="epsilon"):
        PaperGRR(epsilon)


# -- the sound mechanisms ---------------------------------------------------------------

SOUND = [Duchi, Piecewise, Laplace]
N_DRAWS = 400_000


def _histograms(mech, a: float, b: float, edges: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ya = mech.randomise(np.full(N_DRAWS, a), rng)
    yb = mech.randomise(np.full(N_DRAWS, b), rng)
    return np.histogram(ya, edges)[0], np.histogram(yb, edges)[0]


def _worst_log_ratio(ha: np.ndarray, hb: np.ndarray, min_count: int = 1000) -> tuple[float, float]:
    """Largest |log(ha / hb)| over bins with enough draws in both, and its 4-sigma sampling error there."""
    ok = (ha >= min_count) & (hb >= min_count)
    assert ok.sum() >= 2, "the bins are too thin to test"
    lr = np.abs(np.log(ha[ok] / hb[ok]))
    sigma = np.sqrt(1.0 / ha[ok] + 1.0 / hb[ok])
    k = int(np.argmax(lr - 4 * sigma))
    return float(lr[k]), float(4 * sigma[k])


@pytest.mark.parametrize("cls", SOUND)
@pytest.mark.parametrize("epsilon", [0.5, 2.0])
def test_likelihood_ratio_of_neighbouring_inputs_stays_within_e_to_the_epsilon(cls, epsilon):
    # One value per "row" so the value budget is epsilon itself. The worst neighbours for a
    # bounded range are its two ends; also a pair inside it.
    mech = cls(epsilon, n_values=1)
    mid, half = (mech.high + mech.low) / 2, (mech.high - mech.low) / 2
    if cls is Laplace:
        edges = np.linspace(mech.low - 2 * mech.scale, mech.high + 2 * mech.scale, 61)
    else:  # the bounded output range, +-C in unit scale
        h = math.exp(epsilon / (2 if cls is Piecewise else 1))
        c = (h + 1) / (h - 1) * half
        edges = np.linspace(mid - c - 1e-6, mid + c + 1e-6, 41)
    worst = 0.0
    for a, b in [(mech.low, mech.high), (0.3, 7.9), (-50.0, 50.0)]:  # the last pair is clipped to the ends
        ha, hb = _histograms(mech, a, b, edges, seed=17)
        lr, tol = _worst_log_ratio(ha, hb)
        # Tolerance: 4 standard errors of the binned log-ratio (binomial counts).
        assert lr <= epsilon + tol, (a, b, lr, epsilon, tol)
        worst = max(worst, lr)
    # ... and the bound is nearly reached: the mechanism spends its budget, it does not over-noise.
    assert worst >= 0.8 * epsilon, worst


def test_the_papers_grr_breaks_the_likelihood_ratio_bound():
    # Its true value is an output no neighbour ever gives: the ratio there is unbounded.
    mech = PaperGRR(2.0, n_values=1)
    out_a = mech.randomise(np.full(N_DRAWS, 0.37), np.random.default_rng(1))
    out_b = mech.randomise(np.full(N_DRAWS, 0.5), np.random.default_rng(2))
    assert np.count_nonzero(out_a == 0.37) > 50_000 and np.count_nonzero(out_b == 0.37) == 0
    assert not PaperGRR.sound and all(c.sound for c in SOUND)


@pytest.mark.parametrize("cls", SOUND)
@pytest.mark.parametrize("value", [-2.0, 0.0, 4.25, 10.5, 30.0])
def test_empirical_variance_and_mean_match_the_analytic_ones(cls, value):
    mech = cls(1.0)  # a row of 4 values: each gets 0.25
    y = mech.randomise(np.full(N_DRAWS, value), np.random.default_rng(23))
    var = mech.variance(value)
    # Sample variance: relative standard error ~ sqrt((kurtosis - 1) / n); 5 % is > 10 sigma here.
    assert y.var() == pytest.approx(var, rel=0.05), (y.var(), var)
    clipped = min(max(value, mech.low), mech.high)
    assert abs(y.mean() - clipped) <= 5 * math.sqrt(var / N_DRAWS)  # unbiased for the clipped value


@pytest.mark.parametrize("cls", SOUND)
def test_duchi_and_piecewise_outputs_lie_in_their_bounded_ranges(cls):
    mech = cls(1.0)
    y = mech.randomise(np.random.default_rng(0).uniform(-20, 30, size=(20_000, 4)), np.random.default_rng(1))
    if cls is Laplace:
        assert np.all(np.isfinite(y))
        return
    h = math.exp(mech.value_epsilon / (2 if cls is Piecewise else 1))
    c = (h + 1) / (h - 1) * (mech.high - mech.low) / 2
    mid = (mech.high + mech.low) / 2
    assert np.all(np.abs(y - mid) <= c + 1e-9)


@pytest.mark.parametrize("name", ["piecewise", "duchi", "laplace"])
def test_sound_mechanisms_are_reproducible_and_chosen_by_name(name):
    mech = mechanism_named(name, 0.5)
    rows = np.random.default_rng(0).uniform(-2, 10, size=(50, 4))
    assert mech.name == name
    assert np.array_equal(
        mech.randomise(rows, np.random.default_rng(4)), mech.randomise(rows, np.random.default_rng(4))
    )
    with pytest.raises(ConfigError, match="ldp"):
        mechanism_named("gaussian", 1.0)
