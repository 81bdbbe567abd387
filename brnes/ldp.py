"""Local differential privacy mechanisms for Q-rows (paper section IV-B, Algorithm 3, and sound ones).

A mechanism is a small object with one verb, :meth:`randomise` (diffprivlib style). So
that the simulator and a swarm advisor draw noise from their own streams and agree bit
for bit, the map is also exposed with its uniforms explicit (:meth:`perturb`, one
uniform per value) and as the compiled kernel :func:`perturb_value` the sharing code calls.

Every mechanism splits the row's budget evenly: each of the ``n`` values of a row gets
``epsilon / n``, so by sequential composition one answer (a row) costs ``epsilon``.

* ``paper-grr``: the paper's GRR as the authors coded it. Not sound for real values.
* ``duchi``, ``piecewise``, ``laplace``: sound epsilon-LDP for values clipped to the documented
  range ``[low, high] = [phi_O + phi_W, phi_G + phi_F]`` (``[-2, 10.5]`` by default): Duchi et al.
  (2018) one-dimensional mechanism, the Piecewise mechanism of Wang et al. (2019), and the
  Laplace mechanism with sensitivity ``high - low``. All three are unbiased for a value
  inside the range, so their analytic variance (:meth:`ValueMechanism.variance`) is their error.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import numpy as np
from numpy.random import Generator

from brnes._jit import kernel
from brnes.errors import ConfigError

# Codes of the mechanisms inside compiled kernels (LdpParams.kind).
KIND_NONE, KIND_PAPER_GRR, KIND_PIECEWISE, KIND_DUCHI, KIND_LAPLACE = range(5)
KIND_OF_NAME = {
    "none": KIND_NONE,
    "paper-grr": KIND_PAPER_GRR,
    "piecewise": KIND_PIECEWISE,
    "duchi": KIND_DUCHI,
    "laplace": KIND_LAPLACE,
}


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
def _to_unit(x: float, low: float, high: float) -> float:
    """Clip ``x`` to ``[low, high]`` and map it to ``[-1, 1]``."""
    c = min(max(x, low), high)
    return 2.0 * (c - low) / (high - low) - 1.0


@kernel
def _from_unit(t: float, low: float, high: float) -> float:
    return low + (t + 1.0) * (high - low) / 2.0


@kernel
def duchi_unit(t: float, u: float, eps: float) -> float:
    """Duchi et al.'s mechanism on ``t`` in [-1, 1]: ``+-C``, ``C = (e^eps + 1) / (e^eps - 1)``."""
    e = math.exp(eps)
    c = (e + 1.0) / (e - 1.0)
    p_plus = (e - 1.0) / (2.0 * e + 2.0) * t + 0.5
    return c if u < p_plus else -c


@kernel
def piecewise_unit(t: float, u: float, eps: float) -> float:
    """The Piecewise mechanism (Wang et al. 2019, Algorithm 2) on ``t`` in [-1, 1], from one uniform.

    With probability ``e^(eps/2) / (e^(eps/2) + 1)`` the output is uniform on the central
    piece ``[l(t), r(t)]``, else uniform on ``[-C, l(t)) U (r(t), C]``; the uniform that
    decided is rescaled to place the output (it is uniform again on its sub-interval).
    """
    h = math.exp(eps / 2.0)
    c = (h + 1.0) / (h - 1.0)
    left = (c + 1.0) / 2.0 * t - (c - 1.0) / 2.0
    right = left + c - 1.0
    centre = h / (h + 1.0)
    if u < centre:
        return left + (u / centre) * (c - 1.0)
    pos = (u - centre) / (1.0 - centre) * (c + 1.0)  # over the two tails, total length C + 1
    tail_left = left + c
    if pos < tail_left:
        return -c + pos
    return right + (pos - tail_left)


@kernel
def laplace_noise(u: float, scale: float) -> float:
    """Laplace(0, ``scale``) by the inverse CDF of one uniform."""
    v = u - 0.5
    tail = max(1.0 - 2.0 * abs(v), 1e-300)  # u == 0 exactly would be log(0)
    return -scale * math.copysign(1.0, v) * math.log(tail)


@kernel
def perturb_value(kind: int, x: float, u: float, eps: float, keep: float, low: float, high: float) -> float:
    """One value through mechanism ``kind`` with per-value budget ``eps`` and one uniform ``u``."""
    if kind == KIND_PAPER_GRR:
        return grr_value(x, u, keep, low, high)
    if kind == KIND_DUCHI:
        return _from_unit(duchi_unit(_to_unit(x, low, high), u, eps), low, high)
    if kind == KIND_PIECEWISE:
        return _from_unit(piecewise_unit(_to_unit(x, low, high), u, eps), low, high)
    if kind == KIND_LAPLACE:
        return min(max(x, low), high) + laplace_noise(u, (high - low) / eps)
    return x


@kernel
def _perturb_array(
    kind: int,
    x: np.ndarray,
    u: np.ndarray,
    eps: float,
    keep: float,
    low: float,
    high: float,
) -> np.ndarray:
    out = np.empty(x.size)
    for i in range(x.size):
        out[i] = perturb_value(kind, x[i], u[i], eps, keep, low, high)
    return out


class LdpParams(NamedTuple):
    """A mechanism as the compiled kernels see it (:func:`perturb_value`'s constants)."""

    kind: int
    """Its code (``KIND_*``)."""
    value_eps: float
    """Budget of one value, ``epsilon / n`` (``inf`` without LDP)."""
    keep: float
    """GRR's probability of keeping a value (1 without LDP, 0 for the sound mechanisms)."""
    low: float
    """Bottom of the documented value range ``phi_O + phi_W``."""
    high: float
    """Top of it, ``phi_G + phi_F``."""


class Mechanism(Protocol):
    """What callers need of an LDP mechanism."""

    name: str
    kind: int
    sound: bool

    def perturb(self, values: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """Perturb ``values`` with one uniform in [0, 1) per value (same shape)."""
        ...

    def randomise(self, values: np.ndarray, rng: Generator) -> np.ndarray:
        """Perturb ``values`` with fresh draws from ``rng``."""
        ...


class NoPrivacy:
    """The identity: advice is shared as it is (AdhocTD)."""

    name = "none"
    kind = KIND_NONE
    sound = False
    keep_probability = 1.0
    value_epsilon = math.inf

    def perturb(self, values: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """Return a copy of ``values``."""
        return np.array(values, dtype=float, copy=True)

    def randomise(self, values: np.ndarray, rng: Generator) -> np.ndarray:
        """Return a copy of ``values``; ``rng`` is not used."""
        return np.array(values, dtype=float, copy=True)


class ValueMechanism:
    """A mechanism applied to each value of a row with ``epsilon / n_values`` each."""

    name = ""
    kind = KIND_NONE
    sound = True

    def __init__(self, epsilon: float, *, n_values: int = 4, low: float = -2.0, high: float = 10.5) -> None:
        if not (isinstance(epsilon, int | float) and math.isfinite(epsilon) and epsilon > 0):
            raise ConfigError("epsilon", f"must be a number > 0, got {epsilon}")
        if n_values < 1:
            raise ConfigError("n_values", f"must be >= 1, got {n_values}")
        if not high > low:
            raise ConfigError("high", f"must exceed low ({low}), got {high}")
        self.epsilon = float(epsilon)
        self.n_values = n_values
        self.value_epsilon = self.epsilon / n_values
        self.low = float(low)
        self.high = float(high)
        self.keep_probability = 0.0

    def perturb(self, values: np.ndarray, uniforms: np.ndarray) -> np.ndarray:
        """Perturb every value with its uniform."""
        x = np.asarray(values, dtype=float)
        u = np.asarray(uniforms, dtype=float)
        if u.shape != x.shape:
            raise ValueError(f"need one uniform per value: values {x.shape}, uniforms {u.shape}")
        eps, keep = self.value_epsilon, self.keep_probability
        flat = _perturb_array(self.kind, x.ravel(), u.ravel(), eps, keep, self.low, self.high)
        return flat.reshape(x.shape)

    def randomise(self, values: np.ndarray, rng: Generator) -> np.ndarray:
        """Perturb with fresh uniforms from ``rng``."""
        x = np.asarray(values, dtype=float)
        return self.perturb(x, rng.random(x.shape))

    @property
    def _half_range(self) -> float:
        return (self.high - self.low) / 2.0

    def unit(self, value: float) -> float:
        """``value`` clipped and mapped to [-1, 1]."""
        return float(_to_unit(float(value), self.low, self.high))

    def variance(self, value: float) -> float:
        """Analytic variance of one perturbed value (in Q units)."""
        raise NotImplementedError


class Duchi(ValueMechanism):
    """Duchi, Jordan and Wainwright (2018), one-dimensional: output ``+-C`` scaled to the range; sound."""

    name = "duchi"
    kind = KIND_DUCHI

    def variance(self, value: float) -> float:
        """``(C^2 - t^2)`` in unit scale, ``C = (e^eps + 1) / (e^eps - 1)``."""
        e = math.exp(self.value_epsilon)
        c = (e + 1) / (e - 1)
        return (c * c - self.unit(value) ** 2) * self._half_range**2


class Piecewise(ValueMechanism):
    """The Piecewise mechanism (Wang et al., ICDE 2019); sound, lower variance than Duchi for larger epsilon."""

    name = "piecewise"
    kind = KIND_PIECEWISE

    def variance(self, value: float) -> float:
        """``t^2 / (e^(eps/2) - 1) + (e^(eps/2) + 3) / (3 (e^(eps/2) - 1)^2)`` in unit scale (their Lemma 2)."""
        h = math.exp(self.value_epsilon / 2)
        t = self.unit(value)
        return (t * t / (h - 1) + (h + 3) / (3 * (h - 1) ** 2)) * self._half_range**2


class Laplace(ValueMechanism):
    """Clip to ``[low, high]``, add Laplace noise of scale ``(high - low) / eps`` (sensitivity ``high - low``)."""

    name = "laplace"
    kind = KIND_LAPLACE

    @property
    def scale(self) -> float:
        """The Laplace scale ``b``."""
        return (self.high - self.low) / self.value_epsilon

    def variance(self, value: float) -> float:
        """``2 b^2``."""
        return 2 * self.scale**2


class PaperGRR(ValueMechanism):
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
    while a neighbouring input never produces that value (docs/design.md section 3).
    """

    name = "paper-grr"
    kind = KIND_PAPER_GRR
    sound = False

    def __init__(
        self,
        epsilon: float,
        *,
        n_values: int = 4,
        domain: int = 4,
        low: float = -2.0,
        high: float = 10.5,
    ) -> None:
        super().__init__(epsilon, n_values=n_values, low=low, high=high)
        if domain < 1:
            raise ConfigError("grr_domain", f"must be >= 1, got {domain}")
        self.domain = domain
        e = math.exp(self.value_epsilon)
        self.keep_probability = e / (domain + e - 1.0)

    def in_domain(self, value: float, true_value: float) -> bool:
        """Whether ``value`` is an output this mechanism can give for input ``true_value``."""
        if value == true_value:
            return True
        k = value - self.low
        if self.low <= value < true_value and abs(k - round(k)) < 1e-9:
            return True
        k = value - (true_value + 1.0)
        return true_value + 1.0 <= value < self.high + 1.0 and abs(k - round(k)) < 1e-9


SOUND_MECHANISMS: dict[str, type[ValueMechanism]] = {"duchi": Duchi, "piecewise": Piecewise, "laplace": Laplace}


def ldp_params(mech: Mechanism, low: float, high: float) -> LdpParams:
    """The kernels' view of ``mech`` over the value range ``[low, high]``."""
    return LdpParams(
        kind=mech.kind,
        value_eps=float(getattr(mech, "value_epsilon", math.inf)),
        keep=float(getattr(mech, "keep_probability", 1.0)),
        low=float(low),
        high=float(high),
    )


def mechanism_named(
    name: str,
    epsilon: float,
    *,
    n_values: int = 4,
    domain: int = 4,
    low: float = -2.0,
    high: float = 10.5,
) -> Mechanism:
    """The mechanism called ``name`` (one of ``KIND_OF_NAME``)."""
    if name == "none":
        return NoPrivacy()
    if name == "paper-grr":
        return PaperGRR(epsilon, n_values=n_values, domain=domain, low=low, high=high)
    if name in SOUND_MECHANISMS:
        return SOUND_MECHANISMS[name](epsilon, n_values=n_values, low=low, high=high)
    raise ConfigError("ldp", f"must be one of {', '.join(KIND_OF_NAME)}, got {name!r}")
