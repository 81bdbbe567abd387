"""The sharing rules of BRNES and its baselines (paper Algorithms 1-3, DESIGN.md section 3).

Compiled kernels on one agent's data: the simulator's loop calls them for every agent,
and a swarm daemon calls them for itself, so both follow one implementation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from brnes._jit import kernel
from brnes.byzantine import falsify_row
from brnes.config import RunConfig
from brnes.ldp import grr_value


@dataclass(frozen=True)
class FrameworkRules:
    """How a framework shares: whether at all, who is asked, noise, and how advice is used."""

    shares: bool
    """Whether agents ask for advice at all."""
    zone: bool
    """Ask only agents inside the neighbour zone (else every other agent)."""
    private: bool
    """Advisors perturb their answers with LDP."""
    weighted: bool
    """``Q = w Q + (1 - w) mean`` (else the row is replaced by the mean)."""


FRAMEWORK_RULES: dict[str, FrameworkRules] = {
    "brnes": FrameworkRules(shares=True, zone=True, private=True, weighted=True),
    "adhoctd": FrameworkRules(shares=True, zone=False, private=False, weighted=False),
    "darl": FrameworkRules(shares=True, zone=False, private=True, weighted=False),
    "independent": FrameworkRules(shares=False, zone=False, private=False, weighted=False),
}


class SharingParams(NamedTuple):
    """Everything the sharing kernels need, resolved from a :class:`RunConfig`."""

    shares: bool
    zone: bool
    radius: int
    width: int
    tau: int
    tau_max: int
    kappa: float
    ask_total: float
    give_total: float
    private: bool
    keep: float
    low: float
    high: float
    weighted: bool
    weight: float
    shift: float

    @classmethod
    def of(cls, cfg: RunConfig, keep: float) -> SharingParams:
        """Resolve from ``cfg``; ``keep`` is the LDP keep probability (1 without LDP)."""
        rules = FRAMEWORK_RULES[cfg.sharing.framework]
        g, s = cfg.grid, cfg.sharing
        return cls(
            shares=rules.shares,
            zone=rules.zone,
            radius=zone_radius(g.height, g.width, g.agents),
            width=g.width,
            tau=s.tau,
            tau_max=s.tau_max,
            kappa=float(s.kappa),
            ask_total=float(s.ask_budget),
            give_total=float(s.give_budget),
            private=rules.private and s.ldp != "none",
            keep=float(keep),
            low=float(g.penalty_obstacle + g.penalty_wall),
            high=float(g.reward_goal + g.reward_freeway),
            weighted=rules.weighted,
            weight=float(s.weight),
            shift=float(g.reward_goal / 2.0),
        )


def zone_radius(height: int, width: int, agents: int) -> int:
    """Neighbour-zone radius ``ceil(sqrt(H * W / |N|))`` (Algorithm 2; the authors' ``ceil``)."""
    return math.ceil(math.sqrt(height * width / agents))


@kernel
def harvest_confidence(visits: int, budget: float, tau: int, tau_max: int, total: float) -> float:
    r"""EHC (Algorithm 2): :math:`\frac{1}{\sqrt{n_v}} \sqrt{B / B^{tot}}` if ``tau <= n_v <= tau'``, else 0."""
    if visits < tau or visits > tau_max or visits <= 0 or budget <= 0:
        return 0.0
    return math.sqrt(budget / total) / math.sqrt(visits)


@kernel
def wants_advice(visits: int, budget: float, p: SharingParams) -> bool:
    """An advisee asks iff ``0 < EHC < kappa``."""
    c = harvest_confidence(visits, budget, p.tau, p.tau_max, p.ask_total)
    return c > 0.0 and c < p.kappa


@kernel
def giving_confidence(advisor_visits: int, advisee_visits: int, budget: float, total: float) -> float:
    r"""EGC (Algorithm 3): :math:`(1 - \frac{1}{\sqrt{n_a}}) \sqrt{B_a / B_a^{tot}}` if ``n_a > n_i``, else 0."""
    if advisor_visits <= advisee_visits or advisor_visits <= 0 or budget <= 0:
        return 0.0
    return (1.0 - 1.0 / math.sqrt(advisor_visits)) * math.sqrt(budget / total)


@kernel
def in_zone(a: int, b: int, width: int, radius: int) -> bool:
    """Whether cell ``b`` lies in the square box of ``radius`` around cell ``a``."""
    return abs(b % width - a % width) <= radius and abs(b // width - a // width) <= radius


@kernel
def advise(
    q_row: np.ndarray,
    advisor_visits: int,
    advisee_visits: int,
    budget: float,
    byzantine: bool,
    liar: bool,
    slot: np.ndarray,
    p: SharingParams,
    out: np.ndarray,
) -> bool:
    """An advisor's answer to one request (Algorithm 3, with the Byzantine variants).

    Returns whether it answers; if so ``out`` holds the answer: the row, LDP-perturbed
    with ``slot[:n]``, then falsified with ``slot[n]`` by a Byzantine advisor. A liar
    answers every request; everyone else only when the EGC is positive.
    """
    if not liar and giving_confidence(advisor_visits, advisee_visits, budget, p.give_total) <= 0.0:
        return False
    n = q_row.size
    for k in range(n):
        out[k] = grr_value(q_row[k], slot[k], p.keep, p.low, p.high) if p.private else q_row[k]
    if byzantine:
        falsify_row(out, slot[n], p.shift)
    return True


@kernel
def merge_advice(row: np.ndarray, advice_sum: np.ndarray, count: int, p: SharingParams) -> None:
    """Merge the mean of ``count`` answers into ``row`` in place (Algorithm 1, lines 10-12).

    BRNES mixes, ``w * row + (1 - w) * mean``; the baselines replace the row by the mean.
    """
    for k in range(row.size):
        mean = advice_sum[k] / count
        row[k] = p.weight * row[k] + (1.0 - p.weight) * mean if p.weighted else mean
