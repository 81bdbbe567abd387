"""Run configuration: frozen, keyword-only dataclasses validated on construction.

Every parameter of the paper's Table II is a field here with the paper's value as its
default; the choices the paper leaves open follow ``docs/design.md`` (sections 2-3). The CLI
builds these objects; the library never reads argv or the environment.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal, get_args

from brnes.errors import ConfigError

Framework = Literal["brnes", "adhoctd", "darl", "independent"]
LdpName = Literal["paper-grr", "piecewise", "duchi", "laplace", "none"]
Aggregator = Literal["mean", "median", "trimmed-mean", "clipped-mean"]
AttackStrategy = Literal["paper", "liar", "spoof", "mimic", "turncoat"]
AskRule = Literal["paper", "adhoc", "novice"]
GiveRule = Literal["paper", "adhoc-visit", "adhoc-td"]
TrustBy = Literal["own", "td", "both"]
Scale = Literal["small", "medium", "large"]

FRAMEWORKS: tuple[str, ...] = get_args(Framework)
LDP_MECHANISMS: tuple[str, ...] = get_args(LdpName)
AGGREGATORS: tuple[str, ...] = get_args(Aggregator)
ATTACK_STRATEGIES: tuple[str, ...] = get_args(AttackStrategy)
ASK_RULES: tuple[str, ...] = get_args(AskRule)
GIVE_RULES: tuple[str, ...] = get_args(GiveRule)
TRUST_BY: tuple[str, ...] = get_args(TrustBy)
SCALES: tuple[str, ...] = get_args(Scale)

N_ACTIONS = 4
"""The moves of the grid (`brnes.grid.Action`): a Q-row's width."""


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


def _count(n: int, thing: str) -> str:
    return f"{n} {thing}{'' if n == 1 else 's'}"


def _check(ok: bool, name: str, message: str) -> None:
    if not ok:
        raise ConfigError(name, message)


def _check_int(value: object, name: str, low: int, high: int | None = None) -> None:
    what = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"
    _check(isinstance(value, int) and not isinstance(value, bool), name, f"must be {what}")
    assert isinstance(value, int)
    _check(value >= low and (high is None or value <= high), name, f"must be {what}, got {value}")


def _check_real(value: object, name: str, low: float, high: float, *, low_open: bool = False) -> None:
    bracket = "(" if low_open else "["
    if math.isinf(high):
        allowed = f"a number {'>' if low_open else '>='} {low:g}"
    else:
        allowed = f"a number in {bracket}{low:g}, {high:g}]"
    _check(isinstance(value, int | float) and not isinstance(value, bool), name, f"must be {allowed}")
    assert isinstance(value, int | float)
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    _check(ok, name, f"must be {allowed}, got {value}")


@dataclass(frozen=True, kw_only=True)
class GridConfig:
    """The grid world (paper section V, docs/design.md section 2)."""

    height: int = 10
    """Rows H of the grid."""
    width: int = 10
    """Columns W of the grid; a state is ``y * W + x``."""
    agents: int = 10
    """Number of learning agents |N|."""
    obstacles: int = 3
    """Obstacles, re-placed at random every step."""
    freeways: int = 1
    """Freeway cells, placed at random each episode; each pays once per agent per episode."""
    goal_x: int | None = None
    """Goal column; ``None`` means ``W - 1``."""
    goal_y: int | None = None
    """Goal row; ``None`` means ``H - 1``."""
    reward_goal: float = 10.0
    """phi_G, paid on reaching the goal."""
    reward_freeway: float = 0.5
    """phi_F, paid on entering a freeway cell (once per agent and freeway per episode)."""
    penalty_obstacle: float = -1.5
    """phi_O, paid on a move into an obstacle (the agent stays)."""
    penalty_wall: float = -0.5
    """phi_W, paid on a move off the grid (the agent stays)."""
    step_cap_factor: int = 100
    """An episode ends after ``step_cap_factor * W`` steps (the paper's "grid size x 100")."""

    def __post_init__(self) -> None:
        _check_int(self.height, "height", 1, 10_000)
        _check_int(self.width, "width", 1, 10_000)
        _check(self.height * self.width >= 2, "height", "the grid needs at least 2 cells")
        _check_int(self.agents, "agents", 1, 10_000)
        _check_int(self.obstacles, "obstacles", 0)
        _check_int(self.freeways, "freeways", 0)
        gx, gy = self.goal
        _check_int(gx, "goal_x", 0, self.width - 1)
        _check_int(gy, "goal_y", 0, self.height - 1)
        self._check_fit()
        for name in ("reward_goal", "reward_freeway", "penalty_obstacle", "penalty_wall"):
            _check_real(getattr(self, name), name, -1e6, 1e6)
        _check(self.reward_goal > self.reward_freeway, "reward_goal", "must exceed reward_freeway (paper section III)")
        _check_int(self.step_cap_factor, "step_cap_factor", 1)

    def _check_fit(self) -> None:
        """Every body, obstacle, freeway and the goal need a cell of their own, with one cell to spare.

        The error names the field that overflows: ``agents`` when the agents alone (with the
        freeways and the goal) leave no cell free, else ``obstacles``; its message gives every
        term of the sum and the largest value of that field that fits.
        """
        objects = self.agents + self.obstacles + self.freeways + 1
        if objects < self.cells:
            return
        grid = f"the {self.cells} cells of a {self.height}x{self.width} grid"
        total = (
            f"{_count(self.agents, 'agent')} + {_count(self.obstacles, 'obstacle')} + "
            f"{_count(self.freeways, 'freeway')} + the goal = {objects} must be fewer than {grid}"
        )
        room = self.cells - 1 - self.freeways - 1  # cells left for agents and obstacles together
        if self.agents > room:
            fits = f"at most {_count(room, 'agent')} {'fits' if room == 1 else 'fit'}" if room >= 1 else "no agent fits"
            raise ConfigError("agents", f"{total}: {fits}, even with no obstacles")
        fewer = f"at most {_count(room - self.agents, 'obstacle')} fit beside {_count(self.agents, 'agent')}"
        other = f"at most {_count(room - self.obstacles, 'agent')} beside {_count(self.obstacles, 'obstacle')}"
        raise ConfigError("obstacles", f"{total}: {fewer}" + (f" (or {other})" if room > self.obstacles else ""))

    @property
    def cells(self) -> int:
        """Number of cells H*W (the size of the state space)."""
        return self.height * self.width

    @property
    def goal(self) -> tuple[int, int]:
        """Goal cell ``(x, y)``."""
        gx = self.width - 1 if self.goal_x is None else self.goal_x
        gy = self.height - 1 if self.goal_y is None else self.goal_y
        return gx, gy

    @property
    def goal_state(self) -> int:
        """State index of the goal cell."""
        gx, gy = self.goal
        return gy * self.width + gx

    @property
    def max_steps(self) -> int:
        """Step cap of one episode."""
        return self.step_cap_factor * self.width


@dataclass(frozen=True, kw_only=True)
class LearningConfig:
    """Tabular Q-learning (paper Table II; decay and initialisation from the authors' code)."""

    alpha: float = 0.1
    """Learning rate alpha."""
    gamma: float = 0.8
    """Discount factor gamma."""
    explore: float = 0.08
    """Exploration probability of epsilon-greedy at episode 0."""
    explore_decay: float = 0.1
    """Fraction by which exploration shrinks after every episode."""
    q_init_low: float = 0.0
    """Q-values start uniform in ``[q_init_low, q_init_high)``."""
    q_init_high: float = 1.0
    """Upper end of the initial Q-value range."""

    def __post_init__(self) -> None:
        _check_real(self.alpha, "alpha", 0.0, 1.0, low_open=True)
        _check_real(self.gamma, "gamma", 0.0, 1.0)
        _check_real(self.explore, "explore", 0.0, 1.0)
        _check_real(self.explore_decay, "explore_decay", 0.0, 1.0)
        _check_real(self.q_init_low, "q_init_low", -1e6, 1e6)
        _check_real(self.q_init_high, "q_init_high", -1e6, 1e6)
        _check(self.q_init_high >= self.q_init_low, "q_init_high", "must be >= q_init_low")


@dataclass(frozen=True, kw_only=True)
class SharingConfig:
    """Experience sharing: framework, EHC/EGC thresholds, budgets, LDP, aggregation."""

    framework: Framework = "brnes"
    """One of ``brnes``, ``adhoctd``, ``darl``, ``independent`` (docs/design.md section 3)."""
    tau: int = 100
    """tau: an advisee asks only about states it has visited at least this often."""
    tau_max: int = 100_000
    """tau': ... and at most this often."""
    kappa: float = 0.1
    """kappa: an advisee asks iff 0 < EHC < kappa."""
    ask_budget: int = 100_000
    """B_tot of an advisee (one unit per asking step)."""
    give_budget: int = 10_000
    """B_tot of an advisor (one unit per answer)."""
    weight: float = 0.85
    """w: ``Q(s) = w * Q(s) + (1 - w) * mean advice`` (BRNES only)."""
    epsilon: float = 1.0
    """Privacy budget epsilon of one answer (a Q-row), split evenly over its values."""
    grr_domain: int = 4
    """d in the GRR keep probability ``e^(eps/n) / (d + e^(eps/n) - 1)``; the authors' code uses d = n = 4."""
    ldp: LdpName = "paper-grr"
    """LDP of the frameworks that use it (``brnes``, ``darl``): the paper's GRR (not sound), the sound
    ``piecewise``, ``duchi`` or ``laplace`` (values clipped to ``[phi_O + phi_W, phi_G + phi_F]``), or ``none``."""
    aggregate: Aggregator = "mean"
    """How an advisee combines the answers of a step, per action: the paper's ``mean``, ``median``,
    ``trimmed-mean`` (drops ``trim`` of the answers at each end) or ``clipped-mean`` (each answer
    clipped to within ``clip_radius`` of the advisee's own value)."""
    trim: float = 0.2
    """Fraction of the answers a trimmed mean drops at each end (rounded up, always keeping one)."""
    clip_radius: float = 1.0
    """How far (in Q units) a clipped-mean answer may pull from the advisee's own value."""
    ledger: bool = False
    """Privacy ledger of every advisor: epsilon spent per requester, and a repeated request for the
    same state and the same Q-row version gets the same noisy answer (free: post-processing)."""
    privacy_cap: float | None = None
    """With the ledger: total epsilon an advisor spends on one requester before it refuses (``None``: no cap)."""
    trust_positions: bool = False
    """Draw neighbour zones from the positions peers claim (the paper's rule, open to spoofing) instead of
    checking every claim against the environment's authoritative state and ignoring peers that lie."""
    ask_all: bool = False
    """Ask every other agent, not only those in BRNES's neighbour zone (AdhocTD and DA-RL ask everyone anyway)."""
    ask_rule: AskRule = "paper"
    """When an advisee asks (docs/sharing.md): the paper's EHC (``tau <= n_v``, ``0 < EHC < kappa``); ``adhoc``,
    Da Silva et al.'s probability ``(1 + v_a)^(-sqrt(n_v))``; ``novice``, every visit while ``n_v <= novice_visits``."""
    give_rule: GiveRule = "paper"
    """When an advisor answers: the paper's EGC (``n_a > n_i``); ``adhoc-visit``, Da Silva et al.'s probability
    ``1 - (1 + v_b)^(-log2 n_a)``; ``adhoc-td``, their ``1 - (1 + v_b)^(-sqrt(n_a) |max Q - min Q|)``."""
    ask_param: float = 0.5
    """v_a of the ``adhoc`` ask rule (the authors' 0.5)."""
    give_param: float = 1.5
    """v_b of the ``adhoc-visit`` and ``adhoc-td`` give rules (the authors' 1.5 for AdHocTD, 0.4 for AdHocVisit)."""
    novice_visits: int = 30
    """The ``novice`` ask rule asks about a state while the advisee has visited it at most this often."""
    ramp_visits: int = 0
    """BRNES's merge weight w grows from 0 to ``weight`` over the advisee's first this many visits to a state,
    ``w = weight * min(1, (n_v - 1) / ramp_visits)`` (0: the paper's fixed w)."""
    trust: bool = False
    """Reputation of every advisor, learned by each advisee: answers of advisors whose reputation is below
    ``trust_threshold`` are left out of the merge (still asked, and still judged)."""
    trust_visits: int = 15
    """An answer about a state is judged when the advisee's own visits to it reach this (``n_v >= trust_visits``)."""
    trust_rate: float = 0.2
    """How far one judged answer moves the reputation toward its score (an exponential moving average)."""
    trust_prior: float = 0.5
    """Reputation of an advisor before any of its answers is judged."""
    trust_threshold: float = 0.7
    """Least reputation whose answers are merged."""
    trust_by: TrustBy = "td"
    """What a reputation learns from: ``own``, answers against what the advisee later learned alone; ``td``, two
    consecutive answers of an advisor against the step the advisee took between them (their TD error); ``both``."""
    trust_scale: float = 5.0
    """Mean distance (Q units) of an answer from the advisee's own values at which its score reaches 0
    (the paper's attacker shifts every value by phi_G / 2 = 5)."""

    def __post_init__(self) -> None:
        _check(
            self.framework in FRAMEWORKS,
            "framework",
            f"must be one of {', '.join(FRAMEWORKS)}, got {self.framework!r}",
        )
        _check_int(self.tau, "tau", 0)
        _check_int(self.tau_max, "tau_max", self.tau)
        _check_real(self.kappa, "kappa", 0.0, math.inf)
        _check_int(self.ask_budget, "ask_budget", 1)
        _check_int(self.give_budget, "give_budget", 1)
        _check_real(self.weight, "weight", 0.0, 1.0)
        _check_real(self.epsilon, "epsilon", 0.0, math.inf, low_open=True)
        _check_int(self.grr_domain, "grr_domain", 1)
        _check(self.ldp in LDP_MECHANISMS, "ldp", f"must be one of {', '.join(LDP_MECHANISMS)}, got {self.ldp!r}")
        choices = ", ".join(AGGREGATORS)
        _check(self.aggregate in AGGREGATORS, "aggregate", f"must be one of {choices}, got {self.aggregate!r}")
        _check_real(self.trim, "trim", 0.0, 0.5)
        _check_real(self.clip_radius, "clip_radius", 0.0, 1e6)
        _check(isinstance(self.ledger, bool), "ledger", "must be true or false")
        _check(isinstance(self.trust_positions, bool), "trust_positions", "must be true or false")
        _check(isinstance(self.ask_all, bool), "ask_all", "must be true or false")
        if self.privacy_cap is not None:
            _check_real(self.privacy_cap, "privacy_cap", 0.0, math.inf, low_open=True)
            _check(self.ledger, "privacy_cap", "needs the privacy ledger (ledger = true)")
        _check(self.ask_rule in ASK_RULES, "ask_rule", f"must be one of {', '.join(ASK_RULES)}, got {self.ask_rule!r}")
        _check(
            self.give_rule in GIVE_RULES, "give_rule", f"must be one of {', '.join(GIVE_RULES)}, got {self.give_rule!r}"
        )
        _check_real(self.ask_param, "ask_param", 0.0, 1e6, low_open=True)
        _check_real(self.give_param, "give_param", 0.0, 1e6, low_open=True)
        _check_int(self.novice_visits, "novice_visits", 1)
        _check_int(self.ramp_visits, "ramp_visits", 0)
        _check(isinstance(self.trust, bool), "trust", "must be true or false")
        _check_int(self.trust_visits, "trust_visits", 1)
        _check_real(self.trust_rate, "trust_rate", 0.0, 1.0, low_open=True)
        _check_real(self.trust_prior, "trust_prior", 0.0, 1.0)
        _check_real(self.trust_threshold, "trust_threshold", 0.0, 1.0)
        _check_real(self.trust_scale, "trust_scale", 0.0, 1e6, low_open=True)
        _check(self.trust_by in TRUST_BY, "trust_by", f"must be one of {', '.join(TRUST_BY)}, got {self.trust_by!r}")


@dataclass(frozen=True, kw_only=True)
class AttackConfig:
    """Byzantine advisors inside the simulator (docs/design.md section 3)."""

    fraction: float = 0.0
    """Fraction of agents that give false advice; ``ceil(fraction * N)`` of them, seeded."""
    strategy: AttackStrategy = "paper"
    """``paper``: honest EGC, then false values; ``liar``: also claims high visit counts; ``spoof``: a liar
    that claims to stand in every asking agent's zone (caught, and never asked, unless agents trust claimed
    positions); ``mimic``: honest EGC, then values shaped like the run's LDP mechanism's outputs that make
    the worst action look best (:func:`brnes.byzantine.mimic_answer`).
    ``spoof`` is simulator-only: in a swarm, run ``brnes rogue --strategy spoof``; ``turncoat``: honest until
    episode ``turn_episode``, then a liar."""
    turn_episode: int = 20
    """The first episode (0-based) in which a ``turncoat`` lies."""

    def __post_init__(self) -> None:
        _check_real(self.fraction, "fraction", 0.0, 1.0)
        _check_int(self.turn_episode, "turn_episode", 0)
        _check(
            self.strategy in ATTACK_STRATEGIES,
            "strategy",
            f"must be one of {', '.join(ATTACK_STRATEGIES)}, got {self.strategy!r}",
        )

    def count(self, agents: int) -> int:
        """Number of attackers among ``agents`` (the authors' ``ceil``, robust to float error)."""
        return min(agents, math.ceil(self.fraction * agents - 1e-9))


@dataclass(frozen=True, kw_only=True)
class RunConfig:
    """Everything that determines a run: with the seed, the result is fixed."""

    grid: GridConfig = field(default_factory=GridConfig)
    """The grid world."""
    learning: LearningConfig = field(default_factory=LearningConfig)
    """Q-learning parameters."""
    sharing: SharingConfig = field(default_factory=SharingConfig)
    """Experience-sharing framework and parameters."""
    attack: AttackConfig = field(default_factory=AttackConfig)
    """Byzantine advisors."""
    episodes: int = 1000
    """Number of episodes to learn for."""
    seed: int = 0
    """Root seed; every random stream of the run derives from it."""

    def __post_init__(self) -> None:
        _check_int(self.episodes, "episodes", 0, 10_000_000)
        _check_int(self.seed, "seed", 0, 2**63 - 1)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-ready) of every field."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error, missing ones take defaults."""
        parts: dict[str, type[Any]] = {
            "grid": GridConfig,
            "learning": LearningConfig,
            "sharing": SharingConfig,
            "attack": AttackConfig,
        }
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(sorted(unknown)[0], "unknown configuration key")
        kwargs: dict[str, Any] = {}
        for name, value in data.items():
            if name in parts:
                part = parts[name]
                sub_known = {f.name for f in fields(part)}
                bad = set(value) - sub_known
                if bad:
                    raise ConfigError(f"{name}.{sorted(bad)[0]}", "unknown configuration key")
                kwargs[name] = part(**value)
            else:
                kwargs[name] = value
        return cls(**kwargs)


# The paper's three scales (section V): grid, agents, obstacles; one freeway each.
SCALE_GRIDS: dict[str, dict[str, int]] = {
    "small": {"height": 5, "width": 5, "agents": 5, "obstacles": 1},
    "medium": {"height": 10, "width": 10, "agents": 10, "obstacles": 3},
    "large": {"height": 30, "width": 30, "agents": 20, "obstacles": 5},
}


def scale_grid(scale: str, **overrides: Any) -> GridConfig:
    """A :class:`GridConfig` for a paper scale, with explicit sizes overriding the preset."""
    if scale not in SCALE_GRIDS:
        raise ConfigError("scale", f"must be one of {', '.join(SCALES)}, got {scale!r}")
    values: dict[str, Any] = dict(SCALE_GRIDS[scale])
    values.update({k: v for k, v in overrides.items() if v is not None})
    return GridConfig(**values)
