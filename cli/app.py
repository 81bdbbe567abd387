"""The ``brnes`` command line: thin Typer composition over the library.

Each command translates its options into one library call. Errors: a :class:`BrnesError`
(a user's mistake) is one red line naming the flag and exit code 1; a parse error too; anything
else is a bug, reported as one "internal error" line with the file its traceback went to
(``--debug`` shows the traceback instead).
"""

from __future__ import annotations

import atexit
import contextlib
import os
import sys
import tempfile
import threading
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption

from brnes import __version__
from brnes.cli import display, net
from brnes.cli import options as opt
from brnes.cli import web as web_opt
from brnes.cli.options import OFF, RunOptions
from brnes.daemons.lifecycle import die_with_parent
from brnes.daemons.zconf import NetOptions
from brnes.errors import BrnesError, OptionError

if TYPE_CHECKING:  # Typer vendors Click and exports no name for a parameter's type
    from typer._click.core import Context, Parameter


def _plain_params(params: list[Parameter]) -> list[Parameter]:
    """The parameters as help should show them: a flag without a type, an argument by its NAME.

    Typer's help gives every option a ``<type>`` column, flags too (``--resume <bool>``, though a
    flag takes no value), and names arguments in lower case. An empty metavar leaves a flag's
    type column blank; an argument's metavar is its name in capitals (``PATHS...`` when it takes
    several), which the arguments panel and Click's error hints ("Missing argument 'AUTHORITY'") show.
    """
    for param in params:
        if isinstance(param, TyperOption) and param.is_flag and not param.count:
            param.metavar = ""
        elif isinstance(param, TyperArgument) and param.metavar is None and param.name:
            param.metavar = param.name.upper() + ("..." if param.nargs != 1 else "")
    return params


def _usage_pieces(command: TyperCommand, ctx: Context) -> list[str]:
    """Click's usage line: ``[OPTIONS] AUTHORITY``, ``[OPTIONS] PATHS...``, ``[NAME]`` when optional.

    Typer's own wraps a required argument in braces (``{authority}``), which reads as literal text to type.
    """
    pieces = [command.options_metavar] if command.options_metavar else []
    for param in command.get_params(ctx):
        if isinstance(param, TyperArgument):
            name = param.metavar or str(param.name).upper()
            pieces.append(name if param.required else f"[{name}]")
        else:
            pieces.extend(param.get_usage_pieces(ctx))
    return pieces


class _Command(TyperCommand):
    """A command whose help shows flags as flags and arguments as ``NAME`` (:func:`_plain_params`)."""

    def get_params(self, ctx: Context) -> list[Parameter]:
        """Every parameter, the help option included, as help shows them."""
        return _plain_params(super().get_params(ctx))

    def collect_usage_pieces(self, ctx: Context) -> list[str]:
        """The usage line after the command's name."""
        return _usage_pieces(self, ctx)


class _Group(TyperGroup):
    """A group of commands, with the same help rendering as :class:`_Command`."""

    def get_params(self, ctx: Context) -> list[Parameter]:
        """Every parameter, the help option included, as help shows them."""
        return _plain_params(super().get_params(ctx))


app = typer.Typer(
    cls=_Group,
    name="brnes",
    help="BRNES: Byzantine-robust, private experience sharing among Q-learning agents.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@dataclass
class _Flags:
    """The root options a command's error handling needs after the command is gone."""

    debug: bool = False


FLAGS = _Flags()


def _version(value: bool) -> None:
    if value:
        typer.echo(f"brnes {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    debug: Annotated[
        bool,
        typer.Option(
            "--debug",
            envvar="BRNES_DEBUG",
            show_default=OFF,
            help="On an internal error, print its traceback (not only the file it went to).",
        ),
    ] = False,
) -> None:
    """BRNES: Byzantine-robust, private experience sharing among Q-learning agents."""
    FLAGS.debug = debug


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


swarm_app = typer.Typer(cls=_Group, help="Run a whole swarm on this machine.", no_args_is_help=True)
app.add_typer(swarm_app, name="swarm")
bench_app = typer.Typer(cls=_Group, help="Reproduce the paper's experiments.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
TIMING = "Timing options"
GUEST_ID = "the first free guest id"

JoinTimeout = Annotated[
    float, typer.Option("--join-timeout", help="How long to look for the environment, seconds.", rich_help_panel=TIMING)
]
StepTimeout = Annotated[
    float, typer.Option("--step-timeout", help="Per-step deadline, seconds.", rich_help_panel=TIMING)
]


@app.command()
@opt.with_run_options(episodes=1000)
@net.with_net_options(listen_at="0.0.0.0:7447")
def env(
    options: RunOptions,
    network: NetOptions,
    seed: opt.Seed = None,
    out: opt.Out = None,
    guests: Annotated[int, typer.Option("--guests", help="Slots kept for adversaries that join (rogues, spies).")] = 4,
    min_agents: Annotated[
        int | None,
        typer.Option("--min-agents", help="Start with this many agents.", show_default="all", rich_help_panel=TIMING),
    ] = None,
    step_timeout: StepTimeout = 2.0,
    join_timeout: Annotated[
        float, typer.Option("--join-timeout", help="How long to wait for agents, seconds.", rich_help_panel=TIMING)
    ] = 120.0,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Go on with the run in --out from its last complete episode "
            "(its own config; run options are ignored).",
            show_default=OFF,
        ),
    ] = False,
) -> None:
    """Run the environment daemon: it holds the run's config and steps the shared grid."""
    from brnes.cli.swarm import env_settings, run_env

    net.setup_daemon_process("env")
    _swarm_can_run(options)
    _positive(("--step-timeout", step_timeout), ("--join-timeout", join_timeout))
    if not 0 <= guests <= 1000:
        raise OptionError(f"--guests: must be an integer in [0, 1000], got {guests}")
    settings = env_settings(
        options,
        seed,
        out,
        network,
        resume=resume,
        min_agents=min_agents,
        step_timeout=step_timeout,
        join_timeout=join_timeout,
        guests=guests,
    )
    raise typer.Exit(run_env(settings))


@app.command()
@net.with_net_options()
def agent(
    network: NetOptions,
    agent_id: Annotated[int, typer.Option("--id", help="This agent's id, 0..N-1.")],
    checkpoint_dir: Annotated[
        Path | None,
        typer.Option(
            "--checkpoint-dir",
            help="Where to write checkpoints at every episode end.",
            show_default="none: no checkpoints",
        ),
    ] = None,
    join_timeout: JoinTimeout = 30.0,
) -> None:
    """Run one agent daemon; it learns the run's config from the environment."""
    from brnes.cli.swarm import agent_settings, run_agent

    net.setup_daemon_process(f"agent-{agent_id}")
    raise typer.Exit(run_agent(agent_settings(agent_id, network, checkpoint_dir, join_timeout)))


@app.command()
@net.with_net_options(swarm=False, creds=False, listen_at="0.0.0.0:7447")
def router(network: NetOptions) -> None:
    """Run a Zenoh router, for networks where peers cannot reach each other directly."""
    from brnes.cli.swarm import run_router

    net.setup_daemon_process("router")
    raise typer.Exit(run_router(network))


@app.command()
@net.with_net_options()
def watch(
    network: NetOptions,
    join_timeout: JoinTimeout = 15.0,
    web: web_opt.Web = False,
    port: web_opt.Port = web_opt.DEFAULT_PORT,
    host: web_opt.Host = web_opt.DEFAULT_HOST,
) -> None:
    """Attach the live view to a running swarm (and, with --web, a dashboard in the browser)."""
    from brnes.cli.swarm import run_watch

    _positive(("--join-timeout", join_timeout))
    raise typer.Exit(run_watch(network, join_timeout, web_opt.dashboard_at(web, host, port)))


@app.command()
@net.with_net_options()
def rogue(
    network: NetOptions,
    strategy: Annotated[
        str,
        typer.Option(
            "--strategy",
            help="paper: false advice after an honest EGC; liar: also claims high visit counts; "
            "spoof: a liar that fakes its position into --target's zone; mimic: false values shaped like LDP noise; "
            "turncoat: honest until the run's --turn-episode, then a liar.",
        ),
    ] = "liar",
    target: Annotated[
        int | None,
        typer.Option(
            "--target", help="The agent a spoof rogue shadows (and whose requests are tallied).", show_default="none"
        ),
    ] = None,
    rogue_id: Annotated[
        int | None, typer.Option("--id", help="A guest id N..N+guests-1.", show_default=GUEST_ID)
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Folder for rogue.json (its tally of the attack).", show_default="none")
    ] = None,
    join_timeout: JoinTimeout = 30.0,
) -> None:
    """Join a running swarm as a Byzantine advisor that answers with false Q-values."""
    from brnes.cli.swarm import rogue_settings, run_rogue

    net.setup_daemon_process("rogue")
    if target is not None and target < 0:
        raise OptionError(f"--target: must be an agent id >= 0, got {target}")
    settings = rogue_settings(strategy, -1 if target is None else target, rogue_id, out, network, join_timeout)
    raise typer.Exit(run_rogue(settings))


@app.command()
@net.with_net_options()
def spy(
    network: NetOptions,
    target: Annotated[
        int, typer.Option("--target", help="The agent whose Q-table to rebuild and whose actions to predict.")
    ],
    out: Annotated[
        Path | None, typer.Option("--out", help="Run folder of the spy.", show_default="runs/spy-<UTC time>")
    ] = None,
    spy_id: Annotated[int | None, typer.Option("--id", help="A guest id N..N+guests-1.", show_default=GUEST_ID)] = None,
    queries: Annotated[int, typer.Option("--queries-per-step", help="Requests sent to the target each step.")] = 8,
    join_timeout: JoinTimeout = 30.0,
) -> None:
    """Join a running swarm as an inference attacker: rebuild an agent's Q-table, predict its moves."""
    from brnes.cli.swarm import run_spy, spy_settings

    raise typer.Exit(run_spy(spy_settings(target, out, spy_id, queries, network, join_timeout)))


@swarm_app.command("up")
@opt.with_run_options(episodes=100)
@net.with_net_options(
    creds=False,
    connect_help="Also connect every process to this endpoint, e.g. a router.",
    listen_help="Where the environment listens instead, e.g. tcp/0.0.0.0:7447 so agents on other machines can join.",
    listen_shown="tcp/127.0.0.1:7447, or a free port if that is taken",
    loopback_listen=False,
)
def swarm_up(
    options: RunOptions,
    network: NetOptions,
    seed: opt.Seed = None,
    out: opt.Out = None,
    secure: Annotated[
        bool,
        typer.Option(
            "--secure",
            help="A new certificate authority and one certificate per participant in <out>/creds; "
            "mutual TLS and access control (each agent may publish only under its own id).",
            show_default=OFF,
            rich_help_panel=net.NET,
        ),
    ] = False,
    step_timeout: StepTimeout = 2.0,
    live: Annotated[bool, typer.Option("--live/--no-live", help="Show the live view.")] = True,
    web: web_opt.Web = False,
    port: web_opt.Port = web_opt.DEFAULT_PORT,
    host: web_opt.Host = web_opt.DEFAULT_HOST,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Go on with the interrupted run in --out (its own config; each agent from its checkpoint).",
            show_default=OFF,
        ),
    ] = False,
) -> None:
    """Spawn the environment and one process per agent on this machine, with a live view."""
    from brnes.cli.swarm import swarm_up as up

    net.stop_like_ctrl_c()
    _swarm_can_run(options)
    _positive(("--step-timeout", step_timeout))
    if secure and network.connect:
        raise OptionError("--connect: a secured swarm's environment is its router; every process connects to it alone")
    dashboard = web_opt.dashboard_at(web, host, port)
    raise typer.Exit(up(options, seed, out, network, step_timeout, live, secure=secure, resume=resume, web=dashboard))


@app.command("creds")
def creds_cmd(
    authority: Annotated[
        Path, typer.Argument(help="The swarm's authority folder (ca.pem, ca.key): <run>/creds of `swarm up --secure`.")
    ],
    agent_id: Annotated[
        int | None,
        typer.Option(
            "--id", help="Credentials for agent (or guest) id K: certificate name agent-K.", show_default="none"
        ),
    ] = None,
    name: Annotated[
        str | None, typer.Option("--name", help="Or for another participant: env or watch.", show_default="none")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="Folder to write them to, to copy to the other machine.", show_default="./creds-<name>"
        ),
    ] = None,
    new: Annotated[
        bool,
        typer.Option(
            "--new",
            help="Create the authority first (for a swarm started by hand with brnes env --creds).",
            show_default=OFF,
        ),
    ] = False,
) -> None:
    """Issue credentials for a participant of a secured swarm, e.g. an agent on another machine."""
    from brnes.cli.creds import issue_creds

    if (agent_id is None) == (name is None):
        raise OptionError("--id or --name: give exactly one (e.g. --id 3, or --name watch)")
    raise typer.Exit(issue_creds(authority, agent_id, name, out, new))


def _presets() -> list[str]:
    from brnes.experiments.spec import preset_names

    return preset_names()


@app.command("sweep")
@opt.with_base_options()
def sweep_cmd(
    base: dict[str, Any],
    spec: Annotated[
        Path | None,
        typer.Argument(
            help="The sweep's TOML file: base run options, axes (run options over lists), seeds, episodes.",
            show_default="none: --preset or --grid",
        ),
    ] = None,
    preset: Annotated[
        str | None,
        typer.Option("--preset", help=f"A spec shipped with brnes: {', '.join(_presets())}.", show_default="none"),
    ] = None,
    grid: Annotated[
        list[str] | None,
        typer.Option(
            "--grid",
            help="An axis: NAME=V1,V2,... over any run option (e.g. epsilon=0.1,0.5,1); repeat for more axes.",
            show_default="none",
        ),
    ] = None,
    seeds: Annotated[
        int | None, typer.Option("--seeds", help="Seeds 1..N of every cell.", show_default="the spec's, else 1")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Sweep folder (resumed if it holds this sweep).", show_default="runs/<spec name>"),
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Local worker processes.", show_default="every core")
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(
            "--ray",
            help="Run the cells as tasks on the Ray cluster whose head is at HOST:PORT (brnes[cluster]).",
            show_default="none: local processes",
        ),
    ] = None,
    retries: Annotated[
        int, typer.Option("--retries", help="With --ray: how often a task whose worker or node died is run again.")
    ] = 3,
) -> None:
    """Run any grid of runs (a TOML spec, a preset, or --grid axes) locally or on a Ray cluster; resumable."""
    from brnes.cli.sweep import sweep

    if retries < 0:
        raise OptionError(f"--retries: must be >= 0, got {retries}")
    raise typer.Exit(sweep(spec, preset, grid or [], seeds, base, out, workers, ray, retries))


@bench_app.command("paper")
def bench_paper(
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Sweep folder.", show_default="runs/paper, or runs/paper-quick with --quick"),
    ] = None,
    quick: Annotated[
        bool, typer.Option("--quick", help="100 episodes, 2 seeds, small and medium scales only.", show_default=OFF)
    ] = False,
    episodes: Annotated[
        int | None,
        typer.Option(
            "--episodes",
            help="Episodes per run (the inference stage's swarms: at most 200, or 30 with --quick).",
            show_default="1000; 100 with --quick",
        ),
    ] = None,
    seeds: Annotated[
        int | None, typer.Option("--seeds", help="Seeds per case.", show_default="5; 2 with --quick")
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Worker processes.", show_default="every core")
    ] = None,
) -> None:
    """Run the paper's grid (scales x Table III attacker fractions x frameworks x seeds, privacy sweep); resumable.

    The same as ``brnes sweep --preset paper`` (``paper-quick`` with ``--quick``).
    """
    from brnes.cli.bench import bench_paper as run

    if workers is not None and workers < 1:
        raise OptionError(f"--workers: must be >= 1, got {workers}")
    for flag, value in (("--episodes", episodes), ("--seeds", seeds)):
        if value is not None and value < 1:
            raise OptionError(f"{flag}: must be >= 1, got {value}")
    raise typer.Exit(run(out, quick, episodes, seeds, workers))


@app.command("report")
def report_cmd(
    paths: Annotated[list[Path], typer.Argument(help="Run folders or sweep folders (searched recursively).")],
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Where to write report.md and table3.csv.", show_default="the first path"),
    ] = None,
    serve: Annotated[
        bool,
        typer.Option(
            "--serve",
            help="Then serve the dashboard of the one run or sweep folder given (curves, table, the report).",
            show_default=OFF,
            rich_help_panel=web_opt.WEB,
        ),
    ] = False,
    port: web_opt.Port = web_opt.DEFAULT_PORT,
    host: web_opt.Host = web_opt.DEFAULT_HOST,
) -> None:
    """Rebuild the paper's tables from existing run folders alone (sim, sweep or swarm runs)."""
    from brnes.cli.bench import report

    if serve:
        if len(paths) != 1 or out is not None:
            raise OptionError("--serve: give exactly one folder (a run or a sweep) and no --out")
        raise typer.Exit(web_opt.serve_record(paths[0], host, port))
    raise typer.Exit(report(paths, out))


def _positive(*values: tuple[str, float]) -> None:
    """Each ``(flag, value)`` must be > 0; the error names the first flag that is not, and only it."""
    for flag, value in values:
        if not value > 0:  # NaN too
            raise OptionError(f"{flag}: must be > 0, got {value:g}")


def _swarm_can_run(options: RunOptions) -> None:
    if options.attack == "spoof":  # refused even with no attackers: the option says what is not there
        raise OptionError(
            "--attack spoof: is the simulator's model of a spoofer (it stands in every zone at once); "
            "in a swarm, add a real one: brnes rogue --strategy spoof --target K"
        )


def command_of(args: list[str]) -> str:
    """The command ``args`` name (``"sim"``, ``"swarm up"``; ``""`` for none), for naming flags in errors."""
    group = typer.main.get_command(app)
    names: list[str] = []
    for arg in args:
        if arg.startswith("-"):
            continue  # the root's options (--debug, --version) take no value
        commands = getattr(group, "commands", None)
        if not commands or arg not in commands:
            break
        names.append(arg)
        group = commands[arg]
    return " ".join(names)


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _internal_error(error: Exception, args: list[str]) -> NoReturn:
    """A bug: one line saying so and where its traceback went (or the traceback itself with ``--debug``)."""
    what = f"{type(error).__name__}: {_one_line(str(error))}"
    if FLAGS.debug:
        traceback.print_exception(error, file=sys.stderr)
        display.error(what, label="internal error")
        sys.exit(1)
    try:
        fd, name = tempfile.mkstemp(prefix="brnes-traceback-", suffix=".log")
        with os.fdopen(fd, "w") as f:
            f.write(f"brnes {__version__}; argv: {['brnes', *args]}\n")
            traceback.print_exception(error, file=f)
        where = f"traceback in {name}"
    except OSError as e:
        where = f"traceback not written: {e.strerror or e}; rerun with --debug to see it"
    display.error(f"{what} ({where})", label="internal error")
    sys.exit(1)


def main(argv: list[str] | None = None) -> None:
    """Console entry point: errors become one red line on stderr and exit code 1, never a traceback."""
    args = sys.argv[1:] if argv is None else list(argv)
    FLAGS.debug = False
    try:
        # Outside standalone mode Typer returns the code of a ``typer.Exit`` instead of exiting.
        code = app(args=args, prog_name="brnes", standalone_mode=False)
        if isinstance(code, int) and code:
            sys.exit(code)
    except BrnesError as e:
        if FLAGS.debug:
            traceback.print_exception(e, file=sys.stderr)
        display.error(_one_line(opt.user_message(e, command_of(args))))
        sys.exit(1)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except typer.Abort:
        display.error("aborted")
        sys.exit(130)
    except typer.TyperException as e:  # Click's usage errors: an unknown option, a bad value, a missing one
        show = getattr(e, "show", None)
        if type(e).__name__ == "NoArgsIsHelpError" and callable(show):
            if e.format_message().strip():  # with Rich, the help is already on stdout and the message is empty
                show()  # bare ``brnes`` or ``brnes swarm``: the help, not an error
            sys.exit(0)
        command = command_of(args)
        display.error(f"{_one_line(e.format_message())} (see brnes {command + ' ' if command else ''}--help)")
        sys.exit(1)
    except KeyboardInterrupt:  # a Ctrl-C that no command caught: still news, not an error
        display.error("stopped by Ctrl-C before it finished", label="interrupted")
        sys.exit(130)
    except Exception as e:
        _internal_error(e, args)


for _typer in (app, swarm_app, bench_app):
    for _info in _typer.registered_commands:
        if _info.cls is TyperCommand:  # Typer's default: every command's help as _Command renders it
            _info.cls = _Command


def run() -> NoReturn:
    """The ``brnes`` process: :func:`main`, then an exit without the interpreter's teardown.

    Freeing numba's and LLVM's objects at exit costs a process 0.3 to 0.8 s of CPU after its work is
    done (measured: an agent's last 0.8 s, with no system call, came after its session closed), and a
    swarm starts many processes. Everything the interpreter would still do that matters is done
    first, in its order: non-daemon threads joined (and what they registered, e.g. process pools'
    shutdown), ``atexit`` handlers (logging's flush, temporary folders), the standard streams flushed.
    In-process callers (tests, ``CliRunner``) call :func:`main`, which never does this.
    """
    die_with_parent()  # a child of a launcher (swarm up, a test, a sweep) stops when it is SIGKILLed
    try:
        main()
        code: int | str | None = 0
    except SystemExit as e:
        code = e.code
    if isinstance(code, str):  # sys.exit("message"): printed, exit code 1, as the interpreter does
        print(code, file=sys.stderr)
        code = 1
    status = 0 if code is None else code if isinstance(code, int) else 1
    try:
        threading._shutdown()  # type: ignore[attr-defined]  # the interpreter's first finalization step
        atexit._run_exitfuncs()
    except KeyboardInterrupt:  # a Ctrl-C while waiting for them: stop now, as stopped
        status = 130
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed pipe (``brnes ... | head``) is no error here
            stream.flush()
    os._exit(status)


if __name__ == "__main__":
    run()
