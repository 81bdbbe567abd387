"""The ``brnes`` command line: thin Typer composition over the library."""

from __future__ import annotations

import sys

import typer

from brnes import __version__
from brnes.cli import display
from brnes.cli import options as opt
from brnes.cli.options import OptionError, RunOptions
from brnes.errors import BrnesError

app = typer.Typer(
    name="brnes",
    help="BRNES: Byzantine-robust, private experience sharing among Q-learning agents.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"brnes {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit."),
) -> None:
    """BRNES: Byzantine-robust, private experience sharing among Q-learning agents."""


@app.command()
def sim(
    scale: opt.Scale = "small",
    height: opt.Height = None,
    width: opt.Width = None,
    agents: opt.Agents = None,
    obstacles: opt.Obstacles = None,
    framework: opt.FrameworkOpt = "brnes",
    attackers: opt.Attackers = 0.0,
    attack: opt.Attack = "paper",
    epsilon: opt.Epsilon = 1.0,
    weight: opt.Weight = 0.85,
    episodes: opt.Episodes = 1000,
    seed: opt.Seed = None,
    out: opt.Out = None,
) -> None:
    """Run every agent in this process (fast), and write a run folder."""
    from brnes.cli.sim import run_sim

    options = RunOptions(
        scale=scale, height=height, width=width, agents=agents, obstacles=obstacles, framework=framework,
        attackers=attackers, attack=attack, epsilon=epsilon, weight=weight, episodes=episodes,
    )  # fmt: skip
    options.to_config()  # reject bad options before a seed is drawn or a folder made
    raise typer.Exit(run_sim(options, seed, out))


def main(argv: list[str] | None = None) -> None:
    """Console entry point: errors become one red line on stderr and a non-zero exit, never a traceback."""
    try:
        # Outside standalone mode Typer returns the code of a ``typer.Exit`` instead of exiting.
        code = app(args=argv, prog_name="brnes", standalone_mode=False)
        if isinstance(code, int) and code:
            sys.exit(code)
    except (OptionError, BrnesError) as e:
        display.error(str(e))
        sys.exit(1)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort:
        display.error("aborted")
        sys.exit(130)
    except typer.TyperException as e:
        show = getattr(e, "show", None)
        if type(e).__name__ == "NoArgsIsHelpError" and callable(show):
            show()  # bare ``brnes``: the help, not an error
        else:
            display.error(e.format_message())
        sys.exit(e.exit_code)
    except KeyboardInterrupt:
        display.error("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
