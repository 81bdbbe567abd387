import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from brnes.errors import ConfigError
from brnes.ldp import NoPrivacy, PaperGRR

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
