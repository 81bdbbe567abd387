"""Swarm commands: ``brnes env``, ``agent``, ``rogue``, ``spy``, ``router``, ``watch``, ``creds`` and ``swarm up``."""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import shlex
import socket
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from rich.markup import escape

from brnes.cli import display, live
from brnes.cli.options import RunOptions
from brnes.cli.sim import default_out, warm_up_kernels
from brnes.cli.web import live_dashboard, watch_with_dashboard
from brnes.config import RunConfig
from brnes.daemons import security
from brnes.daemons.zconf import NetError, NetOptions, check_can_listen, free_tcp_port, open_session, parse_endpoint
from brnes.errors import OptionError, SettingsError
from brnes.experiments.launcher import RECORD_COMMAND_ENV, LocalSwarm, NotUpError, net_args, warm_up_swarm
from brnes.records.checkpoint import CheckpointError, load_env_state
from brnes.records.layout import RunLayout
from brnes.records.runfolder import (
    RunFolderError,
    RunRecord,
    check_new_run,
    check_resumable,
    check_writable,
    clear_failed_start,
    read_run,
)
from brnes.records.runstats import ProgressLines, episode_figures
from brnes.seeding import draw_seed

if TYPE_CHECKING:  # the daemons load Zenoh and the kernels: imported by the command that runs one
    from brnes.daemons.agent import AgentSettings
    from brnes.daemons.environment import EnvSettings
    from brnes.daemons.rogue import RogueSettings
    from brnes.daemons.spy import SpySettings

log = logging.getLogger("brnes.cli")
DEFAULT_PORT = 7447
"""Where ``swarm up`` listens when it can (Zenoh's usual port), so other terminals find it."""
DEFAULT_STEP_TIMEOUT = 2.0
"""``--step-timeout``'s default (said in a resume command only when another was given)."""
CREDS_HINT = "if the swarm is secured, this participant needs its credentials: --creds <folder> (see brnes creds)"
R = TypeVar("R")


def port_is_free(port: int, host: str = "127.0.0.1") -> bool:
    """Whether ``host:port`` can be bound now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def env_settings(
    options: RunOptions,
    seed: int | None,
    out: Path | None,
    net: NetOptions,
    *,
    resume: bool = False,
    min_agents: int | None = None,
    step_timeout: float = 2.0,
    join_timeout: float = 120.0,
    guests: int = 4,
) -> EnvSettings:
    """The environment daemon's settings from ``brnes env``'s options (``resume``: the run's own config, in ``out``)."""
    from brnes.daemons.environment import EnvSettings

    drawn = not resume and seed is None
    if resume:
        if out is None:
            raise OptionError("--resume: needs --out, the run folder to go on with")
        config = check_resumable(out).config  # the run's own config, seed included
    else:
        config = RunOptions(**{**options.__dict__, "seed": draw_seed() if seed is None else seed}).to_config()
    if min_agents is not None and not 1 <= min_agents <= config.grid.agents:
        raise SettingsError(f"must be in [1, {config.grid.agents}], got {min_agents}", field="min_agents")
    if drawn:  # said once the options are known to be good
        log.info("seed %d (pass --seed %d to repeat this run)", config.seed, config.seed)
    net = security.secured(net, security.ENV, config.grid.agents + guests)
    return EnvSettings(
        config=config,
        net=net,
        out=out or default_out("swarm", config.seed),
        command=recorded_command(),
        resume=resume,
        min_agents=min_agents,
        step_timeout=step_timeout,
        join_timeout=join_timeout,
        guests=guests,
    )


def recorded_command() -> list[str]:
    """The command a run's ``config.json`` records: the one the user typed (``swarm up`` passes its own down)."""
    passed = os.environ.get(RECORD_COMMAND_ENV)
    if passed:
        try:
            command = json.loads(passed)
        except ValueError:
            command = None
        if isinstance(command, list) and all(isinstance(a, str) for a in command):
            return command
    return list(sys.argv)


def run_env(settings: EnvSettings) -> int:
    """``brnes env``: the environment daemon in this process, until its run ends; then its summary."""
    from brnes.daemons.environment import main

    code = main(settings)
    print_summary(settings.out, "brnes env", settings.step_timeout)
    if code == 130:
        _say_how_to_go_on(settings.out, _env_resume_command(settings))
    return code


def _env_resume_command(s: EnvSettings) -> str:
    """The exact ``brnes env`` command that goes on with this run (its config comes from the folder)."""
    args = ["brnes", "env", "--resume", "--out", str(s.out), *_net_flags(s.net)]
    if s.net.creds is not None:
        args += ["--creds", str(s.net.creds)]
    if s.min_agents is not None:
        args += ["--min-agents", str(s.min_agents)]
    if s.guests != 4:
        args += ["--guests", str(s.guests)]
    if s.step_timeout != DEFAULT_STEP_TIMEOUT:
        args += ["--step-timeout", f"{s.step_timeout:g}"]
    if s.join_timeout != 120.0:
        args += ["--join-timeout", f"{s.join_timeout:g}"]
    return shlex.join(args)


def _net_flags(net: NetOptions) -> list[str]:
    """The network options as typed again: ``--swarm`` (if not the default), endpoints, config file, multicast."""
    args = ["--swarm", net.swarm] if net.swarm != "default" else []
    for flag, endpoints in (("--connect", net.connect), ("--listen", net.listen)):
        args += [a for e in endpoints for a in (flag, e)]
    if net.config_file is not None:
        args += ["--config", str(net.config_file)]
    if net.multicast:
        args.append("--multicast")
    return args


def agent_settings(agent: int, net: NetOptions, checkpoint_dir: Path | None, join_timeout: float) -> AgentSettings:
    """One agent daemon's settings from ``brnes agent``'s options."""
    from brnes.daemons.agent import AgentSettings

    if agent < 0:
        raise SettingsError(f"must be an integer >= 0, got {agent}", field="agent")
    if checkpoint_dir is not None:
        # before joining: a checkpoint that cannot be written loses learning
        check_writable(checkpoint_dir, "checkpoint_dir")
    return AgentSettings(
        agent=agent,
        net=security.secured(net, security.agent_name(agent)),
        checkpoint_dir=checkpoint_dir,
        join_timeout=join_timeout,
    )


def run_agent(settings: AgentSettings) -> int:
    """``brnes agent``: one agent daemon in this process."""
    from brnes.daemons.agent import main

    return main(settings)


def _secured_guest(net: NetOptions, agent: int | None) -> NetOptions:
    """A guest of a secured swarm holds the id its certificate names: it must say which."""
    if net.creds is None:
        return net
    if agent is None:
        why = "in a secured swarm a guest's id is the K of its certificate agent-K (see brnes creds): give it"
        raise SettingsError(why, field="agent")
    return security.secured(net, security.agent_name(agent))


def rogue_settings(
    strategy: str, target: int, agent: int | None, out: Path | None, net: NetOptions, join_timeout: float
) -> RogueSettings:
    """A rogue daemon's settings from ``brnes rogue``'s options."""
    from brnes.daemons.rogue import ROGUE_STRATEGIES, RogueSettings

    if strategy not in ROGUE_STRATEGIES:
        raise SettingsError(f"must be one of {', '.join(ROGUE_STRATEGIES)}, got {strategy!r}", field="strategy")
    if strategy == "spoof" and target < 0:
        raise SettingsError("the spoof strategy needs the id of the agent to shadow", field="target")
    net = _secured_guest(net, agent)
    return RogueSettings(net=net, strategy=strategy, target=target, agent=agent, out=out, join_timeout=join_timeout)


def run_rogue(settings: RogueSettings) -> int:
    """``brnes rogue``: a Byzantine advisor process that joins a running swarm."""
    from brnes.daemons.rogue import main

    return _hint_creds(settings.net, lambda: main(settings))


def spy_settings(
    target: int, out: Path | None, agent: int | None, queries: int, net: NetOptions, join_timeout: float
) -> SpySettings:
    """A spy daemon's settings from ``brnes spy``'s options."""
    from brnes.daemons.spy import SpySettings

    out = out or Path("runs") / f"spy-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"
    return SpySettings(
        net=_secured_guest(net, agent),
        target=target,
        out=out,
        agent=agent,
        queries_per_step=queries,
        join_timeout=join_timeout,
    )


def run_spy(settings: SpySettings) -> int:
    """``brnes spy``: an inference attacker that joins a running swarm; live success rate."""
    from brnes.daemons.spy import main
    from brnes.records.guest import read_guest_summary

    so_far = [0, 0]  # hits, predictions

    def show(episode: int, e: object, rate: float) -> None:
        hits, preds = getattr(e, "hits", 0), getattr(e, "predictions", 0)
        so_far[0] += hits
        so_far[1] += preds
        line = f"spy: episode {episode}: {hits}/{preds} predicted right; so far {display.success_text(*so_far)}"
        display.console.print(line, highlight=False, soft_wrap=True)

    code = _hint_creds(settings.net, lambda: main(settings, show))
    summary = read_guest_summary(settings.out)
    rate = display.success_text(int(summary["hits"]), int(summary["predictions"]))
    display.console.print(f"spy: success rate {rate}; see {settings.out}", highlight=False, soft_wrap=True)
    return code


def run_router(net: NetOptions) -> int:
    """``brnes router``: a Zenoh router (a Python session in router mode) until Ctrl-C."""
    opts = NetOptions(**{**net.__dict__, "mode": "router"})
    with open_session(opts) as session:
        log.info("router %s listening on %s", session.info.zid(), ", ".join(net.listen) or "the default endpoint")
        try:
            while True:
                time.sleep(3600)
        except KeyboardInterrupt:
            log.info("router stopping")
    return 0


def run_watch(net: NetOptions, join_timeout: float, web: tuple[str, int] | None = None) -> int:
    """``brnes watch``: the live view of a running swarm, until it stops or Ctrl-C; ``web``: a dashboard there too."""
    from brnes.daemons.monitor import WatchSettings, main

    settings = WatchSettings(security.secured(net, security.WATCH), join_timeout)
    show = live.watch_to_end if web is None else watch_with_dashboard(*web)
    return _hint_creds(net, lambda: main(settings, show))


def _hint_creds(net: NetOptions, run: Callable[[], R]) -> R:
    """``run()``; a network failure of a participant without ``--creds`` also says that credentials may be missing.

    A secured swarm shows an outsider nothing: its TLS port refuses the link, or a plain link
    finds no environment. Either looks like a wrong endpoint, so both say what else it may be.
    """
    try:
        return run()
    except NetError as e:
        # Only the two faces of a secured swarm to an outsider: no link, or a link and no environment.
        if net.creds is not None or not (e.field == "connect" or e.message.startswith("no environment answered")):
            raise
        raise NetError(f"{e.message}; {CREDS_HINT}", field=e.field) from e


def swarm_up(
    options: RunOptions,
    seed: int | None,
    out: Path | None,
    net: NetOptions,
    step_timeout: float,
    show: bool,
    *,
    secure: bool = False,
    resume: bool = False,
    web: tuple[str, int] | None = None,
) -> int:
    """``brnes swarm up``: the environment and N agent processes on this machine, with a live view.

    ``web``: ``(host, port)`` of a dashboard served while the swarm runs.

    ``resume``: go on with the run in ``out`` (the environment from its last complete episode,
    each agent from its checkpoint), with the run's own config. Every check (the folder, the
    endpoints, the ports) comes before anything is written; a start that fails before the
    first episode leaves a folder the same command may take over.
    """
    if resume:
        if out is None:
            raise OptionError("--resume: needs --out, the run folder to go on with")
        config = check_resumable(out).config
        seed = config.seed
        secure = RunLayout(out).creds.joinpath(security.CA_CERT).exists()
    elif out is not None:
        check_new_run(out, "choose another folder, or pass --resume to go on with it")
    plan = _plan_endpoints(net, secure)
    if not resume:
        if seed is None:
            seed = draw_seed()
            display.console.print(f"seed: [bold]{seed}[/] (pass --seed {seed} to repeat this run)", highlight=False)
        config = RunOptions(**{**options.__dict__, "seed": seed}).to_config()
        out = out or default_out("swarm", seed)
        clear_failed_start(out)
    assert out is not None and seed is not None
    layout = RunLayout(out)
    check_writable(layout.logs, "out")
    if secure and not resume:
        security.issue_swarm(layout.creds, config.grid.agents)
    again = _resume_command(out, net, step_timeout, show)  # the network options as the user gave them
    if secure:
        net = dataclasses.replace(net, creds=layout.creds)
    for note in plan.notes:
        display.console.print(note, highlight=False, soft_wrap=True)
    agent_net = net_args(net, listen=False)
    # Clients of a secured swarm listen nowhere; otherwise agents listen too, so peers reach each other directly.
    agent_args = [] if secure else [*([] if LOOPBACK_ANY in agent_net else ["--listen", LOOPBACK_ANY]), *agent_net]

    def make_swarm(plan: EndpointPlan) -> LocalSwarm:
        return LocalSwarm(
            out,
            ["--resume"] if resume else [*options.to_args(), "--seed", str(seed)],
            swarm=net.swarm,
            endpoint=plan.endpoint,
            env_listen=plan.listen,
            step_timeout=step_timeout,
            env_args=net_args(dataclasses.replace(net, listen=()), listen=True),
            creds=net.creds,
            command=sys.argv,
            agent_args=agent_args,
            on_compile=lambda: display.console.print(COMPILING, highlight=False),
        )

    swarm = make_swarm(plan)
    if not swarm.warm:
        # Compiled here, with a word while it compiles, so every child loads the kernels from numba's cache.
        # (Warm, the zygote's mother loads them, or compiles them and says so through on_compile, before any child.)
        warm_up_kernels(warm_up_swarm)
    code, interrupted = 130, False
    try:
        swarm, plan = start_on_a_free_port(swarm, plan, make_swarm)
        with swarm:
            try:
                _print_how_to_join(swarm, config.grid.agents, plan)
                swarm.start_agents()
                _follow(swarm, config, show, web)
                code = swarm.wait()
            except KeyboardInterrupt:
                interrupted = True
                _say("interrupted", "stopping the swarm (a second Ctrl-C kills it at once)")
    except KeyboardInterrupt:  # while it started, or a second Ctrl-C while it stopped
        interrupted = True
    if layout.config.exists():  # (a stop before the environment wrote its folder: no summary, and no error)
        print_summary(out, "brnes swarm", step_timeout)
    if interrupted or code == 130:
        _say_how_to_go_on(out, again)
        return 130
    if code != 0:
        cause = swarm.error_of("env")
        display.error(f"the environment failed: {cause or 'no reason in its log'}; see {swarm.log('env')}")
        return 1
    return 0


COMPILING = "compiling kernels (first run only; kept in numba's cache) ..."
"""Said when the warm zygote compiles the kernels: the swarm waits for that, a minute or two."""
LOOPBACK_ANY = "tcp/127.0.0.1:0"
"""Where agents of an unsecured ``swarm up`` listen (any free port), so their peers on this machine reach them."""


@dataclasses.dataclass(frozen=True)
class EndpointPlan:
    """Where a ``swarm up`` environment listens, where its processes connect, and what to tell the user of it."""

    listen: list[str]
    endpoint: str
    """Where every process of the swarm (and the pasted commands) connect: the first listen endpoint, on loopback."""
    notes: list[str]
    """Lines for the user before the swarm starts (the default port was busy, another was taken)."""
    port: int | None = None
    """The port ``swarm up`` chose itself (no ``--listen``), which it may change; None: the user's endpoints."""


PORT_TRIES = 3
"""How many ports ``swarm up`` tries when the one it chose is taken by someone else before its environment binds it."""


def start_on_a_free_port(
    swarm: LocalSwarm, plan: EndpointPlan, make_swarm: Callable[[EndpointPlan], LocalSwarm]
) -> tuple[LocalSwarm, EndpointPlan]:
    """``swarm`` started; if its environment could not bind the port ``swarm up`` chose, on another (said so).

    The port is checked free when the swarm is planned, but the environment binds it a second or two
    later (after the mother and a secured swarm's credentials): another program, or a second swarm
    started in the same second, may take it in between. Then the port is busy now, and a new one is
    tried. A port the user gave (``--listen``) is never changed: its error goes up as it is.
    """
    for attempt in range(1, PORT_TRIES + 1):
        try:
            swarm.start()
            return swarm, plan
        except NotUpError:
            if plan.port is None or attempt == PORT_TRIES or port_is_free(plan.port):
                raise
        port = free_tcp_port()
        display.console.print(
            f"port {plan.port} was taken while the swarm started: it listens on port {port} instead",
            highlight=False,
            soft_wrap=True,
        )
        plan = _on_port(plan, port)
        swarm = make_swarm(plan)
    raise AssertionError("unreachable")  # the last attempt returned or raised


def _on_port(plan: EndpointPlan, port: int) -> EndpointPlan:
    endpoint = _with_port(plan.endpoint, port)
    return dataclasses.replace(plan, listen=[endpoint], endpoint=endpoint, port=port)


def _plan_endpoints(net: NetOptions, secure: bool) -> EndpointPlan:
    """The environment's endpoints, checked now (a taken port is an error before anything is written).

    With ``--listen``, exactly those (a port 0 made a concrete free port, so the commands to paste
    work); else ``tcp/127.0.0.1:7447``, or a free port if 7447 is taken, said so.
    """
    proto = "tls" if secure else "tcp"
    notes: list[str] = []
    if not net.listen:
        port = DEFAULT_PORT
        if not port_is_free(DEFAULT_PORT):
            port = free_tcp_port()
            notes.append(
                f"port {DEFAULT_PORT} is busy (another swarm, or another program): this swarm listens on port {port} "
                f"instead (choose one with --listen {proto}/127.0.0.1:PORT)"
            )
        endpoint = f"{proto}/127.0.0.1:{port}"
        return EndpointPlan([endpoint], endpoint, notes, port)
    listen = []
    for typed in net.listen:
        e = typed.replace("tcp/", "tls/", 1) if secure else typed
        if parse_endpoint(e, "listen").port == 0:
            e = _with_port(e, free_tcp_port())
        listen.append(e)
    check_can_listen(listen)
    usable = [e for e in listen if parse_endpoint(e, "listen").protocol == proto]
    if not usable:
        raise OptionError(f"--listen: a swarm on this machine needs a {proto}/ endpoint among its listen endpoints")
    return EndpointPlan(listen, _loopback_of(usable[0]), notes)


def _with_port(endpoint: str, port: int) -> str:
    """``endpoint`` with another port (its ``?metadata``/``#config`` suffix kept)."""
    cut = min((i for i in (endpoint.find("?"), endpoint.find("#")) if i >= 0), default=len(endpoint))
    return f"{endpoint[:cut].rsplit(':', 1)[0]}:{port}{endpoint[cut:]}"


def _loopback_of(endpoint: str) -> str:
    """Where a process on this machine connects to reach ``endpoint`` (a wildcard host is this machine's loopback)."""
    e = parse_endpoint(endpoint, "listen")
    host = {"0.0.0.0": "127.0.0.1", "::": "[::1]"}.get(e.host, f"[{e.host}]" if ":" in e.host else e.host)
    return f"{e.protocol}/{host}:{e.port}"


def _resume_command(out: Path, net: NetOptions, step_timeout: float, show: bool) -> str:
    """The exact command that goes on with this run (the network options as given; the rest comes from the folder)."""
    args = ["brnes", "swarm", "up", "--resume", "--out", str(out), *_net_flags(net)]
    if step_timeout != DEFAULT_STEP_TIMEOUT:
        args += ["--step-timeout", f"{step_timeout:g}"]
    if not show:
        args.append("--no-live")
    return shlex.join(args)


def _say(label: str, message: str) -> None:
    """One line on stderr, ``<label>: <message>``, in yellow: news for the user, not an error."""
    display.console.print(f"[bold yellow]{label}:[/] {escape(message)}", highlight=False, soft_wrap=True)


def _say_how_to_go_on(out: Path, again: str) -> None:
    """After a stop: how many episodes are on disk and the exact command to go on (or that there is nothing to)."""
    try:
        done = len({r["episode"] for r in read_run(out).episodes})
    except RunFolderError:
        done = 0
    if done:
        _say("interrupted", f"after {done} episodes, saved in {out}; to go on: {again}")
    else:
        _say("interrupted", f"before the first episode: nothing to resume; the same command starts anew in {out}")


def _follow(swarm: LocalSwarm, config: RunConfig, show: bool, web: tuple[str, int] | None) -> None:
    """The live view (``show``) or a line per tenth of the run, and the dashboard (``web``), until the env ends."""
    if not show and web is None:
        _print_progress(swarm, config)
        return
    from brnes.daemons.monitor import SwarmMonitor

    view = NetOptions(swarm=swarm.name, connect=(swarm.endpoint,), listen=("tcp/127.0.0.1:0",), creds=swarm.creds)
    with SwarmMonitor(security.secured(view, security.WATCH)) as monitor, ExitStack() as page:
        if web is not None:
            page.enter_context(live_dashboard(monitor, *web))
        if show:
            live.watch(monitor, until=lambda: not swarm.running())
        else:
            _print_progress(swarm, config)


def _print_progress(swarm: LocalSwarm, config: RunConfig, poll: float = 0.5) -> None:
    """Without the live view: a line per tenth of the run (as ``brnes sim`` prints without a terminal), until it ends.

    An episode counts once the environment's resume state says it is recorded whole (its rows may
    still be arriving in ``episodes.csv`` before that).
    """
    g = config.grid
    lines = ProgressLines(f"{config.sharing.framework} {g.height}x{g.width}", config.episodes)
    shown = _episodes_recorded(swarm.out)  # a resumed run's earlier episodes were shown by the first attempt
    while True:
        running = swarm.running()
        done = _episodes_recorded(swarm.out)
        if done > shown:
            figures = episode_figures(read_run(swarm.out).episodes)
            for f in figures:
                if shown <= f.episode < done:
                    line = lines.add(f.episode + 1, f)
                    if line is not None:
                        display.console.print(line, highlight=False, soft_wrap=True)
            shown = done
        if not running:
            return
        time.sleep(poll)


def _episodes_recorded(out: Path) -> int:
    """Episodes the environment has recorded whole (its resume state, written after each one's rows)."""
    try:
        state = load_env_state(out)
    except CheckpointError:
        return 0
    return int(state.get("episodes_done", 0))


def _print_how_to_join(swarm: LocalSwarm, guest: int, plan: EndpointPlan) -> None:
    """What to paste into another terminal to join, attack or watch this swarm."""
    name, endpoint = swarm.name, swarm.endpoint
    where = ", ".join(plan.listen)
    if any(parse_endpoint(e, "listen").host in ("0.0.0.0", "::") for e in plan.listen):
        where += " (from another machine, connect to this machine's address instead of 127.0.0.1)"
    if swarm.creds is not None:
        creds = swarm.creds
        display.console.print(
            f"secured swarm [bold]{name}[/] listening on [bold]{escape(where)}[/] (credentials in {creds}); "
            "from another terminal:\n"
            f"  brnes creds {creds} --id {guest} --out creds-{guest}   # then, here or on another machine:\n"
            f"  brnes rogue --strategy liar --id {guest} --creds creds-{guest} --swarm {name} --connect {endpoint}\n"
            f"  brnes watch --creds {creds} --swarm {name} --connect {endpoint}",
            highlight=False,
            soft_wrap=True,  # ready to paste: never broken across lines
        )
    else:
        display.console.print(
            f"swarm [bold]{name}[/] listening on [bold]{escape(where)}[/]; from another terminal:\n"
            f"  brnes rogue --strategy liar --swarm {name} --connect {endpoint}\n"
            f"  brnes spy --target 0 --swarm {name} --connect {endpoint}\n"
            f"  brnes watch --swarm {name} --connect {endpoint}",
            highlight=False,
            soft_wrap=True,  # ready to paste: never broken across lines
        )


def print_summary(out: Path, command: str, step_timeout: float) -> None:
    """A swarm run's summary table from its folder (as ``brnes sim``'s), or why there is none.

    With deadline misses, also what they change and what to raise.
    """
    logs = RunLayout(out).logs
    try:
        run = read_run(out)
    except RunFolderError as e:
        display.error(f"{e} (see {logs})")
        return
    rows, misses = summary_rows(run, logs if logs.is_dir() else None)
    display.out.print(display.summary_table(f"{command}: {run.summary.get('status')}", rows))
    if misses:
        _say(
            "deadline misses",
            f"{misses:,} times an agent's action came after the step's deadline ({step_timeout:g} s) "
            f"and it stayed put; so this run is no longer the one brnes sim --seed {run.config.seed} computes "
            "with the same options. For an exact run, raise --step-timeout (or load the machine less).",
        )


def summary_rows(run: RunRecord, logs: Path | None) -> tuple[list[tuple[str, str]], int]:
    """Figures of a swarm run's summary table (the simulator's, and the swarm's own), and its deadline misses."""
    summary, cfg = run.summary, run.config
    roles = summary.get("roles") or []
    byzantine = sum(1 for r in roles if r != "honest")
    misses = sum(int(r["deadline_misses"]) for r in run.episodes)
    rows = [
        ("framework", cfg.sharing.framework),
        ("Byzantine agents", f"{byzantine} of {cfg.grid.agents} ({cfg.attack.strategy})"),
        *display.sharing_rows(cfg),
        ("episodes", str(summary.get("episodes"))),
        ("TG (s)", f"{summary.get('tg_seconds', 0):.3f}"),
        ("environment steps", f"{summary.get('env_steps', 0):,}"),
        ("agent-steps", f"{summary.get('agent_steps', 0):,}"),
    ]
    figures = episode_figures(run.episodes)
    if figures:
        advice = {key: sum(int(r[key]) for r in run.episodes) for key in display.ADVICE}
        rows += display.learning_rows([f.sg for f in figures], [f.reward for f in figures], advice)
    rows += [
        ("deadline misses", f"{misses:,}"),
        ("guests joined", _guests(summary.get("guests") or {})),
        ("messages rejected / late", _messages(summary)),
        ("run folder", str(run.path)),
    ]
    if logs is not None:
        rows.append(("logs", str(logs)))
    return rows, misses


def _guests(guests: dict[str, Any]) -> str:
    """``"5 rogue liar, 6 spy of 0"``: who joined, as the environment recorded them."""
    said = []
    for k, g in sorted(guests.items(), key=lambda kv: int(kv[0])):
        what = f"{k} {g.get('kind', '?')}"
        if g.get("strategy"):
            what += f" {g['strategy']}"
        if int(g.get("target", -1)) >= 0:
            what += f" of {g['target']}"
        said.append(what)
    return ", ".join(said) or "none"


def _messages(summary: dict[str, Any]) -> str:
    """Messages the agents and the environment rejected (something wrong with them) / that came too late to use."""
    dropped, stale = summary.get("dropped_messages") or {}, summary.get("stale_messages") or {}
    rejected = sum(int(v) for v in (dropped.get("by_agents") or {}).values()) + sum(
        int(dropped.get(reason, 0)) for reason in ("malformed", "wrong_run", "spoofed", "replayed")
    )
    late = sum(int(v) for v in (stale.get("by_agents") or {}).values()) + int(stale.get("environment", 0))
    return f"{rejected:,} / {late:,}"
