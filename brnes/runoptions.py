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
from types import UnionType
from typing import Any, Literal, get_args, get_origin, get_type_hints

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

_SHARING, _ATTACK, _RUN = SharingConfig(), AttackConfig(), RunConfig()


@dataclass(frozen=True)
class RunOptions:
    """The run options as typed on the command line; every default is the config's own (one place to change it)."""

    scale: str = "small"
    height: int | None = None
    width: int | None = None
    agents: int | None = None
    obstacles: int | None = None
    framework: Framework = _SHARING.framework
    attackers: float = _ATTACK.fraction
    attack: AttackStrategy = _ATTACK.strategy
    epsilon: float = _SHARING.epsilon
    ldp: LdpName = _SHARING.ldp
    aggregate: Aggregator = _SHARING.aggregate
    trim: float = _SHARING.trim
    clip_radius: float = _SHARING.clip_radius
    ledger: bool = _SHARING.ledger
    privacy_cap: float | None = _SHARING.privacy_cap
    trust_positions: bool = _SHARING.trust_positions
    ask_all: bool = _SHARING.ask_all
    ask_budget: int = _SHARING.ask_budget
    give_budget: int = _SHARING.give_budget
    weight: float = _SHARING.weight
    ask_rule: AskRule = _SHARING.ask_rule
    give_rule: GiveRule = _SHARING.give_rule
    ask_param: float = _SHARING.ask_param
    give_param: float = _SHARING.give_param
    novice_visits: int = _SHARING.novice_visits
    ramp_visits: int = _SHARING.ramp_visits
    trust: bool = _SHARING.trust
    trust_visits: int = _SHARING.trust_visits
    trust_rate: float = _SHARING.trust_rate
    trust_prior: float = _SHARING.trust_prior
    trust_threshold: float = _SHARING.trust_threshold
    trust_scale: float = _SHARING.trust_scale
    trust_by: TrustBy = _SHARING.trust_by
    turn_episode: int = _ATTACK.turn_episode
    episodes: int = _RUN.episodes
    seed: int = _RUN.seed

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
                **{name: getattr(self, name) for name in SHARING_OPTIONS},
                ledger=self.ledger or self.privacy_cap is not None,  # a cap needs the ledger that counts it
            ),
            attack=AttackConfig(fraction=self.attackers, strategy=self.attack, turn_episode=self.turn_episode),
            episodes=self.episodes,
            seed=self.seed,
        )


OPTION_NAMES: tuple[str, ...] = tuple(f.name for f in fields(RunOptions) if f.name != "seed")
"""Every run option a sweep may set or vary (the seed is the sweep's own ``seeds``)."""

SHARING_OPTIONS: tuple[str, ...] = tuple(
    f.name for f in fields(SharingConfig) if f.name in OPTION_NAMES and f.name != "ledger"
)
"""Run options that are the :class:`~brnes.config.SharingConfig` field of the same name, as they are."""


def _kind_of(hint: Any) -> type:
    """``int`` for ``int | None``, ``str`` for a ``Literal`` of names: the kind a typed value is read as."""
    kinds = [k for k in get_args(hint) if k is not type(None)] if isinstance(hint, UnionType) else [hint]
    kind = kinds[0]
    if get_origin(kind) is Literal:
        return type(get_args(kind)[0])
    assert isinstance(kind, type), f"run option of an unreadable type {hint!r}"
    return kind


OPTION_KINDS: dict[str, type] = {
    name: _kind_of(hint) for name, hint in get_type_hints(RunOptions).items() if name in OPTION_NAMES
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
