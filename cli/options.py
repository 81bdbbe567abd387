"""Options shared by every command that starts a run (``sim`` now; the swarm and benchmarks reuse them).

Values are checked by the library's config classes, and their errors are reported under
the option's name, so every command speaks of ``--attackers``, not of ``attack.fraction``.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated, Any

import typer

from brnes.config import AGGREGATORS, ATTACK_STRATEGIES, FRAMEWORKS, LDP_MECHANISMS, SCALES, AttackConfig, RunConfig, SharingConfig, scale_grid
from brnes.errors import ConfigError, OptionError

RUN = "Run options"

Scale = Annotated[str, typer.Option("--scale", help=f"Paper scale preset: {', '.join(SCALES)}.", rich_help_panel=RUN)]
Height = Annotated[int | None, typer.Option("--height", help="Grid rows (overrides the preset).", rich_help_panel=RUN)]
Width = Annotated[int | None, typer.Option("--width", help="Grid columns (overrides the preset).", rich_help_panel=RUN)]
Agents = Annotated[int | None, typer.Option("--agents", help="Number of agents (overrides the preset).", rich_help_panel=RUN)]
Obstacles = Annotated[int | None, typer.Option("--obstacles", help="Number of obstacles (overrides the preset).", rich_help_panel=RUN)]
FrameworkOpt = Annotated[str, typer.Option("--framework", help=f"Sharing framework: {', '.join(FRAMEWORKS)}.", rich_help_panel=RUN)]
Attackers = Annotated[float, typer.Option("--attackers", help="Fraction of Byzantine agents, in [0, 1].", rich_help_panel=RUN)]
Attack = Annotated[str, typer.Option("--attack", help=f"Byzantine strategy: {', '.join(ATTACK_STRATEGIES)}.", rich_help_panel=RUN)]
Epsilon = Annotated[float, typer.Option("--epsilon", help="LDP privacy budget per answer (> 0).", rich_help_panel=RUN)]
Ldp = Annotated[str, typer.Option("--ldp", help=f"LDP of brnes and darl answers: {', '.join(LDP_MECHANISMS)}.", rich_help_panel=RUN)]
Aggregate = Annotated[
    str, typer.Option("--aggregate", help=f"How an advisee combines answers, per action: {', '.join(AGGREGATORS)}.", rich_help_panel=RUN)
]
Trim = Annotated[float, typer.Option("--trim", help="trimmed-mean: fraction dropped at each end, in [0, 0.5].", rich_help_panel=RUN)]
ClipRadius = Annotated[
    float, typer.Option("--clip-radius", help="clipped-mean: how far an answer may pull from the own value (Q units).", rich_help_panel=RUN)
]
Ledger = Annotated[
    bool,
    typer.Option("--ledger/--no-ledger", help="Privacy ledger: epsilon per requester; repeated requests get the same answer.", rich_help_panel=RUN),
]
PrivacyCap = Annotated[
    float | None,
    typer.Option("--privacy-cap", help="Epsilon an advisor spends on one requester before refusing (implies --ledger).", rich_help_panel=RUN),
]
TrustPositions = Annotated[
    bool,
    typer.Option(
        "--trust-positions/--check-positions",
        help="Draw neighbour zones from the positions peers claim (the paper's rule; spoofable), or check claims against the environment's.",
        rich_help_panel=RUN,
    ),
]
Weight = Annotated[float, typer.Option("--weight", help="BRNES aggregation weight w, in [0, 1].", rich_help_panel=RUN)]
Episodes = Annotated[int, typer.Option("--episodes", help="Episodes to learn for (>= 0).", rich_help_panel=RUN)]
Seed = Annotated[int | None, typer.Option("--seed", help="Root seed; drawn and printed when absent.", rich_help_panel=RUN)]
Out = Annotated[Path | None, typer.Option("--out", help="Run folder (default: runs/<command>-<time>-s<seed>).", rich_help_panel=RUN)]

# Config field -> the option a user types, for error messages.
OPTION_OF_FIELD = {
    "scale": "--scale",
    "height": "--height",
    "width": "--width",
    "agents": "--agents",
    "obstacles": "--obstacles",
    "framework": "--framework",
    "fraction": "--attackers",
    "strategy": "--attack",
    "epsilon": "--epsilon",
    "ldp": "--ldp",
    "aggregate": "--aggregate",
    "trim": "--trim",
    "clip_radius": "--clip-radius",
    "ledger": "--ledger",
    "privacy_cap": "--privacy-cap",
    "trust_positions": "--trust-positions",
    "weight": "--weight",
    "episodes": "--episodes",
    "seed": "--seed",
}


@dataclass(frozen=True)
class RunOptions:
    """The run options as typed on the command line."""

    scale: str = "small"
    height: int | None = None
    width: int | None = None
    agents: int | None = None
    obstacles: int | None = None
    framework: str = "brnes"
    attackers: float = 0.0
    attack: str = "paper"
    epsilon: float = 1.0
    ldp: str = "paper-grr"
    aggregate: str = "mean"
    trim: float = 0.2
    clip_radius: float = 1.0
    ledger: bool = False
    privacy_cap: float | None = None
    trust_positions: bool = False
    weight: float = 0.85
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
                args.append(flag if value else {"ledger": "--no-ledger", "trust_positions": "--check-positions"}[f.name])
            else:
                args += [flag, repr(value) if isinstance(value, float) else str(value)]
        return args

    def to_config(self) -> RunConfig:
        """The resolved :class:`RunConfig`; an :class:`OptionError` names a bad option."""
        try:
            grid = scale_grid(self.scale, height=self.height, width=self.width, agents=self.agents, obstacles=self.obstacles)
            return RunConfig(
                grid=grid,
                sharing=SharingConfig(
                    framework=self.framework,  # type: ignore[arg-type]
                    weight=self.weight,
                    epsilon=self.epsilon,
                    ldp=self.ldp,  # type: ignore[arg-type]
                    aggregate=self.aggregate,  # type: ignore[arg-type]
                    trim=self.trim,
                    clip_radius=self.clip_radius,
                    ledger=self.ledger or self.privacy_cap is not None,
                    privacy_cap=self.privacy_cap,
                    trust_positions=self.trust_positions,
                ),
                attack=AttackConfig(fraction=self.attackers, strategy=self.attack),  # type: ignore[arg-type]
                episodes=self.episodes,
                seed=self.seed,
            )
        except ConfigError as e:
            option = OPTION_OF_FIELD.get(e.field, e.field)
            raise OptionError(f"{option}: {e.message}") from e


# The run options every run-starting command takes, in --help order: (name, annotation).
_RUN_PARAMETERS: list[tuple[str, Any]] = [
    ("scale", Scale),
    ("height", Height),
    ("width", Width),
    ("agents", Agents),
    ("obstacles", Obstacles),
    ("framework", FrameworkOpt),
    ("attackers", Attackers),
    ("attack", Attack),
    ("epsilon", Epsilon),
    ("ldp", Ldp),
    ("aggregate", Aggregate),
    ("trim", Trim),
    ("clip_radius", ClipRadius),
    ("ledger", Ledger),
    ("privacy_cap", PrivacyCap),
    ("trust_positions", TrustPositions),
    ("weight", Weight),
    ("episodes", Episodes),
]


def with_run_options(*, episodes: int = 1000) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Give a Typer command every run option; it receives them checked, as ``options: RunOptions``.

    Typer reads a command's options from its signature, so this writes them into the
    wrapper's signature once instead of repeating them in every command that starts a run.
    """
    defaults = {f.name: f.default for f in fields(RunOptions)} | {"episodes": episodes}

    def wrap(command: Callable[..., Any]) -> Callable[..., Any]:
        own = [p for p in inspect.signature(command).parameters.values() if p.name != "options"]
        added = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=defaults[name], annotation=ann) for name, ann in _RUN_PARAMETERS]

        @functools.wraps(command)
        def run(**kwargs: Any) -> Any:
            options = RunOptions(**{name: kwargs.pop(name) for name, _ in _RUN_PARAMETERS})
            options.to_config()  # reject bad options before a seed is drawn, a folder made or a process spawned
            return command(options=options, **kwargs)

        own_kw = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own]
        run.__signature__ = inspect.Signature(added + own_kw)  # type: ignore[attr-defined]
        run.__annotations__ = {p.name: p.annotation for p in added} | {k: v for k, v in command.__annotations__.items() if k != "options"}
        return run

    return wrap
