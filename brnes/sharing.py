"""The sharing rules of BRNES and its baselines (paper Algorithms 1-3, docs/design.md section 3).

Compiled kernels on one agent's data: the simulator's loop calls them for every agent,
and a swarm daemon calls them for itself, so both follow one implementation.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from brnes._jit import kernel
from brnes.byzantine import answers_every_request, falsify_answer
from brnes.config import FRAMEWORK_RULES as FRAMEWORK_RULES  # the frameworks are defined with the config
from brnes.config import FrameworkRules as FrameworkRules
from brnes.config import RunConfig
from brnes.ldp import KIND_NONE, LdpParams, Mechanism, ldp_params, mechanism_named, perturb_value

# Codes of the aggregators inside compiled kernels (AggregationParams.method).
AGG_MEAN, AGG_MEDIAN, AGG_TRIMMED, AGG_CLIPPED = range(4)
AGGREGATOR_CODES = {"mean": AGG_MEAN, "median": AGG_MEDIAN, "trimmed-mean": AGG_TRIMMED, "clipped-mean": AGG_CLIPPED}

# What an advisor did with one request (see :func:`answer_request`).
REFUSED, ANSWERED, REPEATED, CAPPED = range(4)

# Codes of the ask and give rules inside compiled kernels (RuleParams.ask_rule, RuleParams.give_rule).
ASK_PAPER, ASK_ADHOC, ASK_NOVICE = range(3)
ASK_RULE_CODES = {"paper": ASK_PAPER, "adhoc": ASK_ADHOC, "novice": ASK_NOVICE}
GIVE_PAPER, GIVE_ADHOC_VISIT, GIVE_ADHOC_TD = range(3)
GIVE_RULE_CODES = {"paper": GIVE_PAPER, "adhoc-visit": GIVE_ADHOC_VISIT, "adhoc-td": GIVE_ADHOC_TD}


class RuleParams(NamedTuple):
    """The framework's rules: whether and whom agents ask, when (EHC, EGC), and how they merge advice."""

    shares: bool
    """Whether agents ask for advice at all."""
    zone: bool
    """Ask only agents inside the neighbour zone (else every other agent)."""
    radius: int
    """Neighbour-zone radius (:func:`zone_radius`)."""
    width: int
    """Grid width (cell ``(x, y)`` is state ``y * width + x``)."""
    trust_positions: bool
    """Believe the positions peers claim (a spoofer is then asked from anywhere)."""
    tau: int
    """Fewest visits to a state before asking about it."""
    tau_max: int
    """Most visits to a state before no longer asking about it."""
    kappa: float
    """Ask while the EHC is below this."""
    ask_total: float
    """Advice-seeking budget at the start of the run."""
    give_total: float
    """Advice-giving budget at the start of the run."""
    weighted: bool
    """Merge ``w Q + (1 - w) advice`` (else replace the row by the advice)."""
    weight: float
    """That ``w``."""
    ask_rule: int
    """When to ask (``ASK_*``)."""
    give_rule: int
    """When to answer (``GIVE_*``)."""
    ask_param: float
    """v_a of ``ASK_ADHOC``."""
    give_param: float
    """v_b of ``GIVE_ADHOC_*``."""
    novice_visits: int
    """``ASK_NOVICE`` asks while ``n_v`` is at most this."""
    ramp_visits: int
    """A weighted merge's ``w`` grows from 0 to ``weight`` over the advisee's first this many visits (0: fixed)."""


class TrustParams(NamedTuple):
    """An advisee's reputation of its advisors (:func:`judge`, :func:`trusted`)."""

    on: bool
    """Whether advisees keep one."""
    visits: int
    """An answer about a state is judged once the advisee's own visits to it reach this."""
    rate: float
    """Step of the moving average toward a judged answer's score."""
    prior: float
    """Reputation before any judgement."""
    threshold: float
    """Least reputation whose answers are merged."""
    scale: float
    """Mean distance (Q units) from the advisee's own row at which an answer's closeness reaches 0."""
    by_own: bool
    """Judge answers against the advisee's own table (:func:`judgement`)."""
    by_td: bool
    """Judge pairs of consecutive answers by their TD consistency with the step taken (:func:`td_judgement`)."""
    gamma: float
    """The discount of the TD judgement (the run's)."""


class AggregationParams(NamedTuple):
    """How an advisee combines the answers of one step (:func:`aggregate`)."""

    method: int
    """Aggregator code (``AGG_*``)."""
    trim: float
    """Fraction dropped at each end by ``trimmed-mean``."""
    clip_radius: float
    """How far from the advisee's own value ``clipped-mean`` lets an answer pull."""


class LedgerParams(NamedTuple):
    """An advisor's privacy ledger (:func:`answer_request`)."""

    on: bool
    """Whether advisors keep one (only with LDP: without it there is nothing to account for)."""
    epsilon: float
    """Cost of one fresh answer."""
    cap: float
    """Most epsilon spent on one requester (``inf``: no cap)."""


class SharingParams(NamedTuple):
    """Everything the sharing kernels need, resolved from a :class:`RunConfig`, by concern."""

    rules: RuleParams
    """The framework's rules."""
    privacy: LdpParams
    """The advisors' LDP mechanism."""
    aggregation: AggregationParams
    """The advisees' aggregator."""
    ledger: LedgerParams
    """The advisors' privacy ledger."""
    shift: float
    """The authors' falsification shift ``phi_G / 2`` (:func:`brnes.byzantine.falsify_row`)."""
    trust: TrustParams
    """The advisees' reputations of their advisors."""

    # Shortcuts for the daemons (plain Python; the kernels read the sub-tuples).
    @property
    def zone(self) -> bool:
        """``rules.zone``."""
        return self.rules.zone

    @property
    def width(self) -> int:
        """``rules.width``."""
        return self.rules.width

    @property
    def radius(self) -> int:
        """``rules.radius``."""
        return self.rules.radius

    @property
    def trust_positions(self) -> bool:
        """``rules.trust_positions``."""
        return self.rules.trust_positions

    @property
    def low(self) -> float:
        """``privacy.low``."""
        return self.privacy.low

    @property
    def high(self) -> float:
        """``privacy.high``."""
        return self.privacy.high

    @classmethod
    def of(cls, cfg: RunConfig) -> SharingParams:
        """Resolve from ``cfg``."""
        rules = FRAMEWORK_RULES[cfg.sharing.framework]
        g, s = cfg.grid, cfg.sharing
        mech = mechanism_of(cfg)
        return cls(
            rules=RuleParams(
                shares=rules.shares,
                zone=rules.zone and not s.ask_all,
                radius=zone_radius(g.height, g.width, g.agents),
                width=g.width,
                trust_positions=bool(s.trust_positions),
                tau=s.tau,
                tau_max=s.tau_max,
                kappa=float(s.kappa),
                ask_total=float(s.ask_budget),
                give_total=float(s.give_budget),
                weighted=rules.weighted,
                weight=float(s.weight),
                ask_rule=ASK_RULE_CODES[s.ask_rule],
                give_rule=GIVE_RULE_CODES[s.give_rule],
                ask_param=float(s.ask_param),
                give_param=float(s.give_param),
                novice_visits=int(s.novice_visits),
                ramp_visits=int(s.ramp_visits),
            ),
            privacy=ldp_params(mech, g.penalty_obstacle + g.penalty_wall, g.reward_goal + g.reward_freeway),
            aggregation=AggregationParams(
                method=AGGREGATOR_CODES[s.aggregate],
                trim=float(s.trim),
                clip_radius=float(s.clip_radius),
            ),
            # The ledger accounts for epsilon: without LDP there is nothing to account for.
            ledger=LedgerParams(
                on=bool(s.ledger and mech.kind != KIND_NONE),
                epsilon=float(s.epsilon),
                cap=math.inf if s.privacy_cap is None else float(s.privacy_cap),
            ),
            shift=float(g.reward_goal / 2.0),
            # Without sharing there are no advisors to judge.
            trust=TrustParams(
                on=bool(s.trust and rules.shares),
                visits=int(s.trust_visits),
                rate=float(s.trust_rate),
                prior=float(s.trust_prior),
                threshold=float(s.trust_threshold),
                scale=float(s.trust_scale),
                by_own=s.trust_by in ("own", "both"),
                by_td=s.trust_by in ("td", "both"),
                gamma=float(cfg.learning.gamma),
            ),
        )


def uses_coins(cfg: RunConfig) -> bool:
    """Whether the ask or give rule is a probability, so that each agent's row carries coins (:mod:`brnes.draws`)."""
    return cfg.sharing.ask_rule == "adhoc" or cfg.sharing.give_rule != "paper"


def mechanism_of(cfg: RunConfig) -> Mechanism:
    """The LDP mechanism of the run's framework (``none`` for the frameworks without LDP)."""
    if not FRAMEWORK_RULES[cfg.sharing.framework].private:
        return mechanism_named("none", 1.0)
    g, s = cfg.grid, cfg.sharing
    return mechanism_named(
        s.ldp,
        s.epsilon,
        n_values=4,
        domain=s.grr_domain,
        low=g.penalty_obstacle + g.penalty_wall,
        high=g.reward_goal + g.reward_freeway,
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
def ask_probability(visits: int, v_a: float) -> float:
    r"""Da Silva et al.'s (2017) ask probability: :math:`(1 + v_a)^{-\sqrt{n_v}}`; 1 for a new state."""
    return math.pow(1.0 + v_a, -math.sqrt(max(visits, 0)))


@kernel
def wants_advice(visits: int, budget: float, rules: RuleParams, coin: float) -> bool:
    """Whether an advisee with ``visits`` to its state and ``budget`` left asks, by the run's ask rule.

    ``paper``: iff ``0 < EHC < kappa``; ``adhoc``: iff ``coin <`` :func:`ask_probability`;
    ``novice``: iff ``n_v <= novice_visits`` (every visit of a new state). Never without budget.
    """
    if rules.ask_rule == ASK_ADHOC:
        return budget > 0 and coin < ask_probability(visits, rules.ask_param)
    if rules.ask_rule == ASK_NOVICE:
        return budget > 0 and visits <= rules.novice_visits
    c = harvest_confidence(visits, budget, rules.tau, rules.tau_max, rules.ask_total)
    return c > 0.0 and c < rules.kappa


@kernel
def giving_confidence(advisor_visits: int, advisee_visits: int, budget: float, total: float) -> float:
    r"""EGC (Algorithm 3): :math:`(1 - \frac{1}{\sqrt{n_a}}) \sqrt{B_a / B_a^{tot}}` if ``n_a > n_i``, else 0."""
    if advisor_visits <= advisee_visits or advisor_visits <= 0 or budget <= 0:
        return 0.0
    return (1.0 - 1.0 / math.sqrt(advisor_visits)) * math.sqrt(budget / total)


@kernel
def give_probability(q_row: np.ndarray, advisor_visits: int, rule: int, v_b: float) -> float:
    r"""Da Silva et al.'s give probabilities (their code's AdHocVisit and AdHocTD); 0 for a state never visited.

    ``adhoc-visit``: :math:`1 - (1 + v_b)^{-\log_2 n_a}`; ``adhoc-td``:
    :math:`1 - (1 + v_b)^{-\sqrt{n_a} |\max_a Q - \min_a Q|}`.
    """
    if advisor_visits <= 0:
        return 0.0
    if rule == GIVE_ADHOC_VISIT:
        return 1.0 - math.pow(1.0 + v_b, -math.log2(advisor_visits))
    spread = abs(float(np.max(q_row)) - float(np.min(q_row)))
    return 1.0 - math.pow(1.0 + v_b, -math.sqrt(advisor_visits) * spread)


@kernel
def gives_advice(
    q_row: np.ndarray, advisor_visits: int, advisee_visits: int, budget: float, rules: RuleParams, coin: float
) -> bool:
    """Whether an honest advisor answers, by the run's give rule: EGC > 0, or ``coin <`` :func:`give_probability`."""
    if rules.give_rule == GIVE_PAPER:
        return giving_confidence(advisor_visits, advisee_visits, budget, rules.give_total) > 0.0
    return budget > 0 and coin < give_probability(q_row, advisor_visits, rules.give_rule, rules.give_param)


@kernel
def in_zone(a: int, b: int, width: int, radius: int) -> bool:
    """Whether cell ``b`` lies in the square box of ``radius`` around cell ``a``."""
    return abs(b % width - a % width) <= radius and abs(b // width - a // width) <= radius


@kernel
def _noised(q_row: np.ndarray, slot: np.ndarray, ldp: LdpParams, out: np.ndarray) -> None:
    for k in range(q_row.size):
        out[k] = perturb_value(ldp.kind, q_row[k], slot[k], ldp.value_eps, ldp.keep, ldp.low, ldp.high)


@kernel
def answer_request(
    q_row: np.ndarray,
    version: int,
    advisor_visits: int,
    advisee_visits: int,
    budget: float,
    strategy: int,
    slot: np.ndarray,
    coin: float,
    p: SharingParams,
    spent: np.ndarray,
    memo_version: np.ndarray,
    memo_answer: np.ndarray,
    out: np.ndarray,
) -> int:
    """:func:`advise` behind the advisor's privacy ledger for one requester.

    ``spent[0]`` is the epsilon spent on this requester so far; ``memo_version[0]`` and
    ``memo_answer`` the version of the row (``version`` counts its changes) and the noisy
    answer last released for this state. A repeat for the same version gets that answer
    again and costs nothing, since it is post-processing of a release already paid for;
    a fresh answer costs ``epsilon`` (sequential composition) and is refused past the cap.
    Returns ``REFUSED`` (give rule: :func:`gives_advice`, with its ``coin``), ``CAPPED`` (ledger),
    ``ANSWERED`` or ``REPEATED``. Without the ledger every answer is fresh and free.
    """
    gives = gives_advice(q_row, advisor_visits, advisee_visits, budget, p.rules, coin)
    if not gives and not answers_every_request(strategy):
        return REFUSED
    status = ANSWERED
    if p.ledger.on:
        if memo_version[0] == version:
            out[:] = memo_answer
            status = REPEATED
        else:
            if spent[0] + p.ledger.epsilon > p.ledger.cap * (1.0 + 1e-12):
                return CAPPED
            _noised(q_row, slot, p.privacy, out)
            memo_answer[:] = out
            memo_version[0] = version
            spent[0] += p.ledger.epsilon
    else:
        _noised(q_row, slot, p.privacy, out)
    falsify_answer(strategy, q_row, slot, p.privacy, p.shift, out)
    return status


@kernel
def released(status: int) -> bool:
    """Whether an :func:`answer_request` status means an answer went out (``ANSWERED`` or ``REPEATED``)."""
    return status == ANSWERED or status == REPEATED


@kernel
def _sorted_column(answers: np.ndarray, count: int, k: int) -> np.ndarray:
    return np.sort(answers[:count, k].copy())


@kernel
def aggregate(answers: np.ndarray, count: int, own: np.ndarray, p: AggregationParams, out: np.ndarray) -> None:
    """Combine the first ``count`` rows of ``answers``, action by action, into ``out``.

    ``mean``: sum in arrival-independent order (the rows are sorted by advisor), over ``count``;
    ``median``: the middle value (mean of the two middle ones for an even count);
    ``trimmed-mean``: drop ``ceil(trim * count)`` values at each end, keeping at least one;
    ``clipped-mean``: the mean of the answers each clipped to ``own +- clip_radius``.
    """
    n = own.size
    for k in range(n):
        if p.method == AGG_MEAN:
            total = 0.0
            for c in range(count):
                total += answers[c, k]
            out[k] = total / count
        elif p.method == AGG_CLIPPED:
            total = 0.0
            for c in range(count):
                total += min(max(answers[c, k], own[k] - p.clip_radius), own[k] + p.clip_radius)
            out[k] = total / count
        else:
            col = _sorted_column(answers, count, k)
            if p.method == AGG_MEDIAN:
                drop = (count - 1) // 2
            else:
                drop = min(math.ceil(p.trim * count - 1e-9), (count - 1) // 2)
            total = 0.0
            for c in range(drop, count - drop):
                total += col[c]
            out[k] = total / (count - 2 * drop)


@kernel
def merge_weight(visits: int, p: RuleParams) -> float:
    """The advisee's own share ``w`` of a weighted merge at its ``visits``-th visit to the state.

    The paper's fixed ``weight``; with ``ramp_visits`` (this code's rule for a new state),
    ``weight * min(1, (n_v - 1) / ramp_visits)``: a row seen for the first time is only its
    random initial values, so the advice replaces it, and the own share grows as the advisee learns.
    """
    if p.ramp_visits <= 0:
        return p.weight
    return p.weight * min(1.0, max(visits - 1, 0) / p.ramp_visits)


@kernel
def merge_advice(row: np.ndarray, advice: np.ndarray, p: RuleParams, visits: int) -> None:
    """Merge the aggregated ``advice`` into ``row`` in place (Algorithm 1, lines 10-12).

    BRNES mixes, ``w * row + (1 - w) * advice`` (``w`` from :func:`merge_weight` at the advisee's
    ``visits``); the baselines replace the row by the advice.
    """
    w = merge_weight(visits, p)
    for k in range(row.size):
        row[k] = w * row[k] + (1.0 - w) * advice[k] if p.weighted else advice[k]


@kernel
def concordance(answer: np.ndarray, own: np.ndarray) -> float:
    """How far ``answer`` orders the actions as ``own`` does: the share of action pairs ranked alike, in [0, 1].

    A pair both rows tie counts as alike; a pair only one of them ties counts half. A row with
    its best and worst swapped (a ``mimic`` without LDP) scores at most 1/6 against the truth,
    a shuffled one (``paper``, ``liar``) about a half, an honest one near 1 once ``own`` is learned.
    """
    n = own.size
    alike = 0.0
    pairs = 0
    for a in range(n):
        for b in range(a + 1, n):
            da = answer[a] - answer[b]
            do = own[a] - own[b]
            if (da > 0.0 and do > 0.0) or (da < 0.0 and do < 0.0) or (da == 0.0 and do == 0.0):
                alike += 1.0
            elif da == 0.0 or do == 0.0:
                alike += 0.5
            pairs += 1
    return alike / pairs


@kernel
def closeness(answer: np.ndarray, own: np.ndarray, scale: float) -> float:
    """``max(0, 1 - mean |answer - own| / scale)``: 1 for the advisee's own values, 0 from ``scale`` away on average."""
    total = 0.0
    for k in range(own.size):
        total += abs(answer[k] - own[k])
    return max(0.0, 1.0 - total / own.size / scale)


@kernel
def judgement(answer: np.ndarray, own: np.ndarray, p: TrustParams) -> float:
    """The score of one answer against what the advisee learned alone, ``own``: :func:`concordance` x :func:`closeness`.

    Order and values both: a shifted row (``paper``, ``liar``: +-phi_G/2 on every value) is far
    in value even while ``own`` is too young to order the actions; a row with its best and worst
    swapped (``mimic``) is close in value but ordered the wrong way once ``own`` has learned.
    """
    return concordance(answer, own) * closeness(answer, own, p.scale)


@kernel
def judge(reputation: float, answer: np.ndarray, own: np.ndarray, p: TrustParams) -> float:
    """The advisor's reputation after one of its answers is judged (:func:`judgement`): a moving average of scores."""
    return (1.0 - p.rate) * reputation + p.rate * judgement(answer, own, p)


@kernel
def td_judgement(before: np.ndarray, action: int, reward: float, after: np.ndarray, p: TrustParams) -> float:
    """The score of two consecutive answers of one advisor by the Bellman equation of the step the advisee took.

    ``before`` answered about the state the advisee acted from (``action``, paid ``reward``),
    ``after`` about the state it reached (not the goal): an advisor whose values are its own,
    learned from this world, satisfies ``Q(s, a) = r + gamma max Q(s')`` up to its learning error,
    whatever the advisee knows; one that shifts each answer by +-phi_G/2 misses it by up to
    ``(1 + gamma) phi_G / 2``. ``max(0, 1 - |TD error| / scale)``.
    """
    best = after[0]
    for k in range(1, after.size):
        best = max(best, after[k])
    return max(0.0, 1.0 - abs(before[action] - (reward + p.gamma * best)) / p.scale)


@kernel
def judge_td(
    reputation: float, before: np.ndarray, action: int, reward: float, after: np.ndarray, p: TrustParams
) -> float:
    """The advisor's reputation after a pair of its answers is judged (:func:`td_judgement`)."""
    return (1.0 - p.rate) * reputation + p.rate * td_judgement(before, action, reward, after, p)


@kernel
def trusted(reputation: float, p: TrustParams) -> bool:
    """Whether an advisor of ``reputation`` has its answers merged."""
    return reputation >= p.threshold
