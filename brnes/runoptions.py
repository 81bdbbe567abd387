"""The run options: a run's config as a flat set of named values, as ``brnes sim`` takes them and a sweep varies them.

:class:`RunOptions` holds one value per option (``--scale``, ``--attackers``, ``--epsilon`` ...)
and resolves them into a :class:`~brnes.config.RunConfig`. A sweep names its base values and
axes by these names (:data:`OPTION_NAMES`); :func:`parse_value` reads a value typed as text
(``--grid epsilon=0.1,0.5``) by the option's kind, and :data:`OPTION_OF_FIELD` names the option
behind a config field an error names (``fraction`` is ``attackers``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from brnes.config import (
    Aggregator,
    AskRule,
    AttackConfig,
    AttackStrategy,
    Framework,
    GiveRule,
    LdpName,
    RunConfig,
    SharingConfig,
    TrustBy,
    scale_grid,
)
from brnes.errors import SettingsError


@dataclass(frozen=True)
class RunOptions:
    """The run options as typed on the command line."""

    scale: str = "small"
    height: int | None = None
    width: int | None = None
    agents: int | None = None
    obstacles: int | None = None
    framework: Framework = "brnes"
    attackers: float = 0.0
    attack: AttackStrategy = "paper"
    epsilon: float = 1.0
    ldp: LdpName = "paper-grr"
    aggregate: Aggregator = "mean"
    trim: float = 0.2
    clip_radius: float = 1.0
    ledger: bool = False
    privacy_cap: float | None = None
    trust_positions: bool = False
    ask_all: bool = False
    ask_budget: int = 100_000
    give_budget: int = 10_000
    weight: float = 0.85
    ask_rule: AskRule = "paper"
    give_rule: GiveRule = "paper"
    ask_param: float = 0.5
    give_param: float = 1.5
    novice_visits: int = 30
    ramp_visits: int = 0
    trust: bool = False
    trust_visits: int = 15
    trust_rate: float = 0.2
    trust_prior: float = 0.5
    trust_threshold: float = 0.7
    trust_scale: float = 5.0
    trust_by: TrustBy = "td"
    turn_episode: int = 20
    episodes: int = 1000
    seed: int = 0

    def to_args(self) -> list[str]:
        """The same options as command-line arguments (for the processes ``swarm up`` spawns); not the seed."""
        args: list[str] = []
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "seed" or value is None:
                continue
            flag = "--" + f.name.replace("_", "-")
            if isinstance(value, bool):
                args.append(
                    flag
                    if value
                    else {
                        "ledger": "--no-ledger",
                        "trust_positions": "--check-positions",
                        "ask_all": "--ask-zone",
                        "trust": "--no-trust",
                    }[f.name]
                )
            else:
                args += [flag, repr(value) if isinstance(value, float) else str(value)]
        return args

    def to_config(self) -> RunConfig:
        """The resolved :class:`RunConfig`; a :class:`~brnes.errors.ConfigError` names the bad field."""
        grid = scale_grid(
            self.scale, height=self.height, width=self.width, agents=self.agents, obstacles=self.obstacles
        )
        return RunConfig(
            grid=grid,
            sharing=SharingConfig(
                framework=self.framework,
                weight=self.weight,
                epsilon=self.epsilon,
                ldp=self.ldp,
                aggregate=self.aggregate,
                trim=self.trim,
                clip_radius=self.clip_radius,
                ledger=self.ledger or self.privacy_cap is not None,
                privacy_cap=self.privacy_cap,
                trust_positions=self.trust_positions,
                ask_all=self.ask_all,
                ask_budget=self.ask_budget,
                give_budget=self.give_budget,
                ask_rule=self.ask_rule,
                give_rule=self.give_rule,
                ask_param=self.ask_param,
                give_param=self.give_param,
                novice_visits=self.novice_visits,
                ramp_visits=self.ramp_visits,
                trust=self.trust,
                trust_visits=self.trust_visits,
                trust_rate=self.trust_rate,
                trust_prior=self.trust_prior,
                trust_threshold=self.trust_threshold,
                trust_scale=self.trust_scale,
                trust_by=self.trust_by,
            ),
            attack=AttackConfig(fraction=self.attackers, strategy=self.attack, turn_episode=self.turn_episode),
            episodes=self.episodes,
            seed=self.seed,
        )


OPTION_NAMES: tuple[str, ...] = tuple(f.name for f in fields(RunOptions) if f.name != "seed")
"""Every run option a sweep may set or vary (the seed is the sweep's own ``seeds``)."""

OPTION_KINDS: dict[str, type] = {
    "scale": str,
    "height": int,
    "width": int,
    "agents": int,
    "obstacles": int,
    "framework": str,
    "attackers": float,
    "attack": str,
    "epsilon": float,
    "ldp": str,
    "aggregate": str,
    "trim": float,
    "clip_radius": float,
    "ledger": bool,
    "privacy_cap": float,
    "trust_positions": bool,
    "ask_all": bool,
    "ask_budget": int,
    "give_budget": int,
    "weight": float,
    "ask_rule": str,
    "give_rule": str,
    "ask_param": float,
    "give_param": float,
    "novice_visits": int,
    "ramp_visits": int,
    "trust": bool,
    "trust_visits": int,
    "trust_rate": float,
    "trust_prior": float,
    "trust_threshold": float,
    "trust_scale": float,
    "trust_by": str,
    "turn_episode": int,
    "episodes": int,
}
"""The kind of each option's value; ``height``, ``width``, ``agents``, ``obstacles`` and ``privacy_cap`` may be none."""

OPTIONAL = frozenset(name for name in OPTION_NAMES if getattr(RunOptions(), name) is None)
"""Options whose value may be none (``none`` when typed): a size taken from the scale, no privacy cap."""

OPTION_OF_FIELD: dict[str, str] = {"fraction": "attackers", "strategy": "attack"}
"""Config fields whose option has another name; every other field an error names is its option's name."""

_TRUE, _FALSE = ("true", "yes", "on", "1"), ("false", "no", "off", "0")


def option_name(name: str) -> str:
    """``clip-radius`` or ``clip_radius`` as the option's name (``clip_radius``); an unknown name raises.

    Raises :class:`~brnes.errors.SettingsError` naming ``name`` and listing the options.
    """
    key = name.strip().replace("-", "_")
    if key not in OPTION_KINDS:
        listed = ", ".join(n.replace("_", "-") for n in OPTION_NAMES)
        raise SettingsError(f"not a run option (they are: {listed})", field=name)
    return key


def parse_value(name: str, value: Any) -> Any:
    """``value`` (text typed on a command line, or a TOML value) as option ``name``'s kind; a bad one raises.

    Only the kind is checked here (a number for ``epsilon``, a whole number for ``agents``); the
    range is the config's to check. Raises :class:`~brnes.errors.SettingsError` naming ``name``.
    """
    kind = OPTION_KINDS[name]
    if isinstance(value, str):
        text = value.strip()
        if name in OPTIONAL and text.lower() == "none":
            return None
        try:
            if kind is bool:
                if text.lower() not in _TRUE + _FALSE:
                    raise ValueError(text)
                return text.lower() in _TRUE
            if kind is int:
                return int(text)
            if kind is float:
                number = float(text)
                if not math.isfinite(number):
                    raise ValueError(text)
                return number
        except ValueError:
            raise SettingsError(f"{_kind_text(kind)}, got {value!r}", field=name) from None
        return text
    ok = {
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, int | float) and not isinstance(value, bool),
        str: False,  # a string was handled above
    }[kind]
    if value is None and name in OPTIONAL:
        return None
    if not ok:
        raise SettingsError(f"{_kind_text(kind)}, got {value!r}", field=name)
    return float(value) if kind is float else value


def _kind_text(kind: type) -> str:
    return {
        bool: "must be true or false",
        int: "must be a whole number",
        float: "must be a number",
        str: "must be a word",
    }[kind]


def shown(value: Any) -> str:
    """An option's value as a run's name and a report show it: ``0.1``, ``1``, ``true``, ``none``, ``paper-grr``."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return format(value, ".12g")
    return str(value)
