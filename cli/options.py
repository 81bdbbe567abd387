"""Options shared by every command that starts a run (``sim`` now; the swarm and benchmarks reuse them).

Values are checked by the library's config classes, and their errors are reported under
the option's name, so every command speaks of ``--attackers``, not of ``attack.fraction``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import typer

from brnes.config import ATTACK_STRATEGIES, FRAMEWORKS, LDP_MECHANISMS, SCALES, AttackConfig, RunConfig, SharingConfig, scale_grid
from brnes.errors import ConfigError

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
    "weight": "--weight",
    "episodes": "--episodes",
    "seed": "--seed",
}


class OptionError(Exception):
    """A run option is invalid; the message names the option and the allowed values."""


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
    weight: float = 0.85
    episodes: int = 1000
    seed: int = 0

    def to_config(self) -> RunConfig:
        """The resolved :class:`RunConfig`; an :class:`OptionError` names a bad option."""
        try:
            grid = scale_grid(self.scale, height=self.height, width=self.width, agents=self.agents, obstacles=self.obstacles)
            return RunConfig(
                grid=grid,
                sharing=SharingConfig(framework=self.framework, weight=self.weight, epsilon=self.epsilon, ldp=self.ldp),  # type: ignore[arg-type]
                attack=AttackConfig(fraction=self.attackers, strategy=self.attack),  # type: ignore[arg-type]
                episodes=self.episodes,
                seed=self.seed,
            )
        except ConfigError as e:
            option = OPTION_OF_FIELD.get(e.field, e.field)
            raise OptionError(f"{option}: {e.message}") from e
