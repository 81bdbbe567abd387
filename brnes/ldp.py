"""Local differential privacy mechanisms for Q-rows (paper section IV-B, Algorithm 3).

A mechanism is a small object with one verb, :meth:`randomise` (diffprivlib style). So
that the simulator and a swarm advisor draw noise from their own streams and agree bit
for bit, the map is also exposed with its uniforms explicit (:meth:`perturb`, one
uniform per value) and as the compiled kernel :func:`grr_value` the sharing code calls.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.random import Generator

from brnes._jit import kernel
from brnes.errors import ConfigError


@kernel
def grr_value(x: float, u: float, keep: float, low: float, high: float) -> float:
    """The paper's GRR of one value with one uniform ``u``.

    Kept iff ``u < keep``; else ``v = (u - keep) / (1 - keep)`` (uniform again) picks one of
    the authors' replacements: ``low + k < x`` or ``x + 1 + k < high + 1``, k = 0, 1, ...
    """
    if u < keep:
        return x
    below = max(math.ceil(x - low), 0)
    above = max(math.ceil(high - x), 0)
    total = below + above
    pick = math.floor((u - keep) / (1.0 - keep) * total)
    if pick >= total:  # guard against rounding at u -> 1
        pick = total - 1
    if pick < below:
        return low + pick
    return x + 1.0 + (pick - below)


@kernel
def _grr_array(x: np.ndarray, u: np.ndarray, keep: float, low: float, high: float) -> np.ndarray:
    out = np.empty(x.size)
    for i in range(x.size):
        out[i] = grr_value(x[i], u[i], keep, low, high)
    return out


class Mechanism(Protocol):
    """What callers need of an LDP mechanism."""

    name: str

    def perturb(self, values: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """Perturb ``values`` with one uniform in [0, 1) per value (same shape)."""
        ...

    def randomise(self, values: np.ndarray, rng: Generator) -> np.ndarray:
        """Perturb ``values`` with fresh draws from ``rng``."""
        ...


class NoPrivacy:
    """The identity: advice is shared as it is (AdhocTD)."""

    name = "none"
    keep_probability = 1.0

    def perturb(self, values: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """Return a copy of ``values``."""
        return np.array(values, dtype=float, copy=True)

    def randomise(self, values: np.ndarray, rng: Generator) -> np.ndarray:
        """Return a copy of ``values``; ``rng`` is not used."""
        return np.array(values, dtype=float, copy=True)


class PaperGRR:
    r"""The paper's Generalised Randomised Response on each value of a Q-row.

    Each of the ``n`` values of a row gets budget ``epsilon / n`` and is kept with
    probability

    .. math:: p = \frac{e^{\varepsilon/n}}{d + e^{\varepsilon/n} - 1},

    else replaced, as in the authors' code, by a uniform draw from the unit-step values
    ``{low + k : low + k < x}`` united with ``{x + 1 + k : x + 1 + k < high + 1}``
    (``low = phi_O + phi_W``, ``high = phi_G + phi_F``), which excludes ``x`` itself.
    The authors' code takes ``d = n = 4``.

    Labelled "paper" on purpose: for real-valued inputs this is *not* a sound
    epsilon-LDP mechanism, since the output equals the true value with probability p > 0
    while a neighbouring input never produces that value (DESIGN.md section 3).
    """

    name = "paper-grr"

    def __init__(self, epsilon: float, *, n_values: int = 4, domain: int = 4, low: float = -2.0, high: float = 10.5) -> None:
        if not (isinstance(epsilon, int | float) and math.isfinite(epsilon) and epsilon > 0):
            raise ConfigError("epsilon", f"must be a number > 0, got {epsilon}")
        if n_values < 1:
            raise ConfigError("n_values", f"must be >= 1, got {n_values}")
        if domain < 1:
            raise ConfigError("grr_domain", f"must be >= 1, got {domain}")
        if not high > low:
            raise ConfigError("high", f"must exceed low ({low}), got {high}")
        self.epsilon = float(epsilon)
        self.n_values = n_values
        self.domain = domain
        self.low = float(low)
        self.high = float(high)
        e = math.exp(self.epsilon / n_values)
        self.keep_probability = e / (domain + e - 1.0)

    def perturb(self, values: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """GRR of every value with its uniform."""
        x = np.asarray(values, dtype=float)
        u = np.asarray(uniforms, dtype=float)
        if u.shape != x.shape:
            raise ValueError(f"need one uniform per value: values {x.shape}, uniforms {u.shape}")
        flat = _grr_array(x.ravel(), u.ravel(), self.keep_probability, self.low, self.high)
        return flat.reshape(x.shape)

    def randomise(self, values: np.ndarray, rng: Generator) -> np.ndarray:
        """GRR with fresh uniforms from ``rng``."""
        x = np.asarray(values, dtype=float)
        return self.perturb(x, rng.random(x.shape))

    def in_domain(self, value: float, true_value: float) -> bool:
        """Whether ``value`` is an output this mechanism can give for input ``true_value``."""
        if value == true_value:
            return True
        k = value - self.low
        if self.low <= value < true_value and abs(k - round(k)) < 1e-9:
            return True
        k = value - (true_value + 1.0)
        return true_value + 1.0 <= value < self.high + 1.0 and abs(k - round(k)) < 1e-9
