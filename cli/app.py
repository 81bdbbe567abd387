"""The ``brnes`` command line: thin Typer composition over the library."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from brnes import __version__
from brnes.cli import display, net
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
@opt.with_run_options(episodes=1000)
def sim(
    options: RunOptions,
    seed: opt.Seed = None,
    out: opt.Out = None,
) -> None:
    """Run every agent in this process (fast), and write a run folder."""
    from brnes.cli.sim import run_sim

    raise typer.Exit(run_sim(options, seed, out))


swarm_app = typer.Typer(help="Run a whole swarm on this machine.", no_args_is_help=True)
app.add_typer(swarm_app, name="swarm")
bench_app = typer.Typer(help="Reproduce the paper's experiments.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
TIMING = "Timing options"


@app.command()
@opt.with_run_options(episodes=1000)
def env(
    options: RunOptions,
    seed: opt.Seed = None,
    out: opt.Out = None,
    swarm: net.Swarm = "default",
    connect: net.Connect = None,
    listen: net.Listen = None,
    config: net.ZConfig = None,
    multicast: net.Multicast = False,
    creds: net.Creds = None,
    guests: Annotated[int, typer.Option("--guests", help="Slots kept for adversaries that join (rogues, spies).")] = 4,
    min_agents: Annotated[
        int | None, typer.Option("--min-agents", help="Start with this many agents (default: all).", rich_help_panel=TIMING)
    ] = None,
    step_timeout: Annotated[float, typer.Option("--step-timeout", help="Per-step deadline, seconds.", rich_help_panel=TIMING)] = 2.0,
    join_timeout: Annotated[float, typer.Option("--join-timeout", help="How long to wait for agents, seconds.", rich_help_panel=TIMING)] = 120.0,
    resume: Annotated[
        bool, typer.Option("--resume", help="Go on with the run in --out from its last complete episode (its own config; run options are ignored).")
    ] = False,
) -> None:
    """Run the environment daemon: it holds the run's config and steps the shared grid."""
    from brnes.cli.swarm import run_env

    net.setup_daemon_process("env")
    _swarm_can_run(options)
    nopts = net.net_options(swarm, connect, listen or [("tls" if creds else "tcp") + "/0.0.0.0:7447"], config, multicast, creds)
    if step_timeout <= 0 or join_timeout <= 0:
        raise OptionError("--step-timeout and --join-timeout: must be > 0")
    if not 0 <= guests <= 1000:
        raise OptionError(f"--guests: must be an integer in [0, 1000], got {guests}")
    if resume and out is None:
        raise OptionError("--resume: needs --out, the run folder to go on with")
    timing = {"min_agents": min_agents, "step_timeout": step_timeout, "join_timeout": join_timeout, "guests": guests}
    raise typer.Exit(run_env(options, seed, out, nopts, resume=resume, **timing))


@app.command()
def agent(
    agent_id: Annotated[int, typer.Option("--id", help="This agent's id, 0..N-1.")],
    swarm: net.Swarm = "default",
    connect: net.Connect = None,
    listen: net.Listen = None,
    config: net.ZConfig = None,
    multicast: net.Multicast = False,
    creds: net.Creds = None,
    checkpoint_dir: Annotated[Path | None, typer.Option("--checkpoint-dir", help="Where to write checkpoints at every episode end.")] = None,
    join_timeout: Annotated[float, typer.Option("--join-timeout", help="How long to look for the environment, seconds.")] = 30.0,
) -> None:
    """Run one agent daemon; it learns the run's config from the environment."""
    from brnes.cli.swarm import run_agent

    net.setup_daemon_process(f"agent-{agent_id}")
    nopts = net.net_options(swarm, connect, listen, config, multicast, creds)
    raise typer.Exit(run_agent(agent_id, nopts, checkpoint_dir, join_timeout))


@app.command()
def router(
    listen: net.Listen = None,
    connect: net.Connect = None,
    config: net.ZConfig = None,
    multicast: net.Multicast = False,
) -> None:
    """Run a Zenoh router, for networks where peers cannot reach each other directly."""
    from brnes.cli.swarm import run_router

    net.setup_daemon_process("router")
    raise typer.Exit(run_router(net.net_options("default", connect, listen or ["tcp/0.0.0.0:7447"], config, multicast)))


@app.command()
def watch(
    swarm: net.Swarm = "default",
    connect: net.Connect = None,
    listen: net.Listen = None,
    config: net.ZConfig = None,
    multicast: net.Multicast = False,
    creds: net.Creds = None,
    join_timeout: Annotated[float, typer.Option("--join-timeout", help="How long to look for the environment, seconds.")] = 15.0,
) -> None:
    """Attach the live view to a running swarm."""
    from brnes.cli.swarm import run_watch

    raise typer.Exit(run_watch(net.net_options(swarm, connect, listen, config, multicast, creds), join_timeout))


@app.command()
def rogue(
    strategy: Annotated[
        str,
        typer.Option(
            "--strategy",
            help="paper: false advice after an honest EGC; liar: also claims high visit counts; "
            "spoof: a liar that fakes its position into --target's zone; mimic: false values shaped like LDP noise.",
        ),
    ] = "liar",
    target: Annotated[int, typer.Option("--target", help="The agent a spoof rogue shadows (and whose requests are tallied).")] = -1,
    rogue_id: Annotated[int | None, typer.Option("--id", help="A guest id N..N+guests-1 (default: the first free one).")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="Folder for rogue.json (its tally of the attack).")] = None,
    swarm: net.Swarm = "default",
    connect: net.Connect = None,
    listen: net.Listen = None,
    config: net.ZConfig = None,
    multicast: net.Multicast = False,
    creds: net.Creds = None,
    join_timeout: Annotated[float, typer.Option("--join-timeout", help="How long to look for the environment, seconds.")] = 30.0,
) -> None:
    """Join a running swarm as a Byzantine advisor that answers with false Q-values."""
    from brnes.cli.swarm import run_rogue

    net.setup_daemon_process("rogue")
    nopts = net.net_options(swarm, connect, listen, config, multicast, creds)
    raise typer.Exit(run_rogue(strategy, target, rogue_id, out, nopts, join_timeout))


@app.command()
def spy(
    target: Annotated[int, typer.Option("--target", help="The agent whose Q-table to rebuild and whose actions to predict.")],
    out: Annotated[Path | None, typer.Option("--out", help="Run folder of the spy (default: runs/spy-<time>).")] = None,
    spy_id: Annotated[int | None, typer.Option("--id", help="A guest id N..N+guests-1 (default: the first free one).")] = None,
    queries: Annotated[int, typer.Option("--queries-per-step", help="Requests sent to the target each step.")] = 8,
    swarm: net.Swarm = "default",
    connect: net.Connect = None,
    listen: net.Listen = None,
    config: net.ZConfig = None,
    multicast: net.Multicast = False,
    creds: net.Creds = None,
    join_timeout: Annotated[float, typer.Option("--join-timeout", help="How long to look for the environment, seconds.")] = 30.0,
) -> None:
    """Join a running swarm as an inference attacker: rebuild an agent's Q-table, predict its moves."""
    from brnes.cli.swarm import run_spy

    nopts = net.net_options(swarm, connect, listen, config, multicast, creds)
    raise typer.Exit(run_spy(target, out, spy_id, queries, nopts, join_timeout))


@swarm_app.command("up")
@opt.with_run_options(episodes=100)
def swarm_up(
    options: RunOptions,
    seed: opt.Seed = None,
    out: opt.Out = None,
    swarm: net.Swarm = "default",
    connect: Annotated[
        list[str] | None, typer.Option("--connect", help="Also connect every process to this endpoint, e.g. a router.", rich_help_panel=net.NET)
    ] = None,
    listen: Annotated[
        list[str] | None,
        typer.Option("--listen", help="Also let the environment listen here, so agents on other machines can join.", rich_help_panel=net.NET),
    ] = None,
    config: net.ZConfig = None,
    multicast: net.Multicast = False,
    secure: Annotated[
        bool,
        typer.Option(
            "--secure",
            help="A new certificate authority and one certificate per participant in <out>/creds; "
            "mutual TLS and access control (each agent may publish only under its own id).",
            rich_help_panel=net.NET,
        ),
    ] = False,
    step_timeout: Annotated[float, typer.Option("--step-timeout", help="Per-step deadline, seconds.", rich_help_panel=TIMING)] = 2.0,
    live: Annotated[bool, typer.Option("--live/--no-live", help="Show the live view.")] = True,
    resume: Annotated[
        bool, typer.Option("--resume", help="Go on with the interrupted run in --out (its own config; each agent from its checkpoint).")
    ] = False,
) -> None:
    """Spawn the environment and one process per agent on this machine, with a live view."""
    from brnes.cli.swarm import swarm_up as up

    net.stop_like_ctrl_c()
    _swarm_can_run(options)
    nopts = net.net_options(swarm, connect, listen, config, multicast)  # checked before anything is spawned
    if step_timeout <= 0:
        raise OptionError(f"--step-timeout: must be > 0, got {step_timeout}")
    if secure and connect:
        raise OptionError("--connect: a secured swarm's environment is its router; every process connects to it alone")
    raise typer.Exit(up(options, seed, out, nopts, step_timeout, live, secure=secure, resume=resume))


@app.command("creds")
def creds_cmd(
    authority: Annotated[Path, typer.Argument(help="The swarm's authority folder (ca.pem, ca.key): <run>/creds of `swarm up --secure`.")],
    agent_id: Annotated[int | None, typer.Option("--id", help="Credentials for agent (or guest) id K: certificate name agent-K.")] = None,
    name: Annotated[str | None, typer.Option("--name", help="Or for another participant: env or watch.")] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Folder to write them to, to copy to the other machine (default: ./creds-<name>).")
    ] = None,
    new: Annotated[bool, typer.Option("--new", help="Create the authority first (for a swarm started by hand with brnes env --creds).")] = False,
) -> None:
    """Issue credentials for a participant of a secured swarm, e.g. an agent on another machine."""
    from brnes.cli.swarm import issue_creds

    if (agent_id is None) == (name is None):
        raise OptionError("--id or --name: give exactly one (e.g. --id 3, or --name watch)")
    raise typer.Exit(issue_creds(authority, agent_id, name, out, new))


@bench_app.command("paper")
def bench_paper(
    out: Annotated[Path | None, typer.Option("--out", help="Sweep folder (default runs/paper or runs/paper-quick).")] = None,
    quick: Annotated[bool, typer.Option("--quick", help="100 episodes, 2 seeds, small and medium scales only.")] = False,
    episodes: Annotated[int | None, typer.Option("--episodes", help="Episodes per run (default 1000; quick 100).")] = None,
    seeds: Annotated[int | None, typer.Option("--seeds", help="Seeds per case (default 5; quick 2).")] = None,
    workers: Annotated[int | None, typer.Option("--workers", help="Worker processes (default: every core).")] = None,
) -> None:
    """Run the paper's grid (scales x Table III attacker fractions x frameworks x seeds, and the privacy sweep); resumable."""
    from brnes.cli.bench import bench_paper as run

    if workers is not None and workers < 1:
        raise OptionError(f"--workers: must be >= 1, got {workers}")
    try:
        raise typer.Exit(run(out, quick, episodes, seeds, workers))
    except ValueError as e:
        raise OptionError(str(e)) from e


@app.command("report")
def report_cmd(
    paths: Annotated[list[Path], typer.Argument(help="Run folders or sweep folders (searched recursively).")],
    out: Annotated[Path | None, typer.Option("--out", help="Where to write report.md and table3.csv (default: the first path).")] = None,
) -> None:
    """Rebuild the paper's tables from existing run folders alone (sim, sweep or swarm runs)."""
    from brnes.cli.bench import report

    raise typer.Exit(report(paths, out))


def _swarm_can_run(options: RunOptions) -> None:
    if options.attack == "spoof" and options.attackers > 0:
        raise OptionError(
            "--attack spoof: is the simulator's model of a spoofer (it stands in every zone at once); "
            "in a swarm, add a real one: brnes rogue --strategy spoof --target K"
        )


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
