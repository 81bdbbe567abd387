"""Swarm commands: ``brnes env``, ``agent``, ``rogue``, ``spy``, ``router``, ``watch``, ``creds`` and ``swarm up``."""

from __future__ import annotations

import logging
import socket
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from brnes.cli import display, live
from brnes.cli.options import RunOptions
from brnes.cli.sim import default_out
from brnes.daemons import security
from brnes.daemons.zconf import NetOptions, free_tcp_port, open_session
from brnes.errors import OptionError, SettingsError
from brnes.experiments.launcher import LocalSwarm, net_args
from brnes.records.layout import RunLayout
from brnes.records.runfolder import RunFolderError, check_writable, read_run
from brnes.seeding import draw_seed

if TYPE_CHECKING:  # the daemons load Zenoh and the kernels: imported by the command that runs one
    from brnes.daemons.agent import AgentSettings
    from brnes.daemons.environment import EnvSettings
    from brnes.daemons.rogue import RogueSettings
    from brnes.daemons.spy import SpySettings

log = logging.getLogger("brnes.cli")
DEFAULT_PORT = 7447
"""Where ``swarm up`` listens when it can (Zenoh's usual port), so other terminals find it."""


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
        config = read_run(out).config  # the run's own config, seed included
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
        command=sys.argv,
        resume=resume,
        min_agents=min_agents,
        step_timeout=step_timeout,
        join_timeout=join_timeout,
        guests=guests,
    )


def run_env(settings: EnvSettings) -> int:
    """``brnes env``: the environment daemon in this process, until its run ends."""
    from brnes.daemons.environment import main

    return main(settings)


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

    return main(settings)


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

    code = main(settings, show)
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


def run_watch(net: NetOptions, join_timeout: float) -> int:
    """``brnes watch``: the live view of a running swarm, until it stops or Ctrl-C."""
    from brnes.daemons.monitor import WatchSettings, main

    settings = WatchSettings(security.secured(net, security.WATCH), join_timeout)
    return main(settings, live.watch_to_end)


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
) -> int:
    """``brnes swarm up``: the environment and N agent processes on this machine, with a live view.

    ``resume``: go on with the run in ``out`` (the environment from its last complete episode,
    each agent from its checkpoint), with the run's own config.
    """
    if resume:
        if out is None:
            raise OptionError("--resume: needs --out, the run folder to go on with")
        run = read_run(out)
        if run.complete:
            raise RunFolderError(f"the run in {out} is complete; nothing to resume", field="resume")
        config, seed = run.config, run.config.seed
        secure = RunLayout(out).creds.joinpath(security.CA_CERT).exists()
    else:
        if out is not None and RunLayout(out).config.exists():
            raise RunFolderError(
                f"{out} already holds a run; choose another folder, or pass --resume to go on with it", field="out"
            )
        if seed is None:
            seed = draw_seed()
            display.console.print(f"seed: [bold]{seed}[/] (pass --seed {seed} to repeat this run)", highlight=False)
        config = RunOptions(**{**options.__dict__, "seed": seed}).to_config()
        out = out or default_out("swarm", seed)
    layout = RunLayout(out)
    try:
        layout.logs.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunFolderError(f"cannot write to {out}: {e.strerror or e}", field="out") from e
    port = DEFAULT_PORT if port_is_free(DEFAULT_PORT) else free_tcp_port()
    endpoint = f"{'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    if secure and not resume:
        security.issue_swarm(layout.creds, config.grid.agents)
    if secure:
        tls = tuple(e.replace("tcp/", "tls/", 1) for e in net.listen)
        net = NetOptions(**{**net.__dict__, "listen": tls, "creds": layout.creds})
    swarm = LocalSwarm(
        out,
        ["--resume"] if resume else [*options.to_args(), "--seed", str(seed)],
        swarm=net.swarm,
        endpoint=endpoint,
        step_timeout=step_timeout,
        env_args=net_args(net, listen=True),
        creds=net.creds,
        # Clients of a secured swarm listen nowhere; otherwise agents listen too, so peers reach each other directly.
        agent_args=[] if secure else ["--listen", "tcp/127.0.0.1:0", *net_args(net, listen=False)],
    )
    code = 130
    try:
        with swarm:
            try:
                _print_how_to_join(swarm, config.grid.agents)
                swarm.start_agents()
                if show:
                    _watch(swarm)
                code = swarm.wait()
            except KeyboardInterrupt:
                display.error("interrupted: stopping the swarm")
    except KeyboardInterrupt:  # while it started, or a second Ctrl-C while it stopped
        display.error("interrupted")
    _print_summary(out)
    return code if code in (0, 130) else 1


def _watch(swarm: LocalSwarm) -> None:
    """The live view, until the environment ends."""
    from brnes.daemons.monitor import SwarmMonitor

    view = NetOptions(swarm=swarm.name, connect=(swarm.endpoint,), listen=("tcp/127.0.0.1:0",), creds=swarm.creds)
    with SwarmMonitor(security.secured(view, security.WATCH)) as monitor:
        live.watch(monitor, until=lambda: not swarm.running())


def _print_how_to_join(swarm: LocalSwarm, guest: int) -> None:
    """What to paste into another terminal to join, attack or watch this swarm."""
    name, endpoint = swarm.name, swarm.endpoint
    if swarm.creds is not None:
        creds = swarm.creds
        display.console.print(
            f"secured swarm [bold]{name}[/] on [bold]{endpoint}[/] (credentials in {creds}); from another terminal:\n"
            f"  brnes creds {creds} --id {guest} --out creds-{guest}   # then, here or on another machine:\n"
            f"  brnes rogue --strategy liar --id {guest} --creds creds-{guest} --swarm {name} --connect {endpoint}\n"
            f"  brnes watch --creds {creds} --swarm {name} --connect {endpoint}",
            highlight=False,
        )
    else:
        display.console.print(
            f"swarm [bold]{name}[/] on [bold]{endpoint}[/]; from another terminal:\n"
            f"  brnes rogue --strategy liar --swarm {name} --connect {endpoint}\n"
            f"  brnes spy --target 0 --swarm {name} --connect {endpoint}\n"
            f"  brnes watch --swarm {name} --connect {endpoint}",
            highlight=False,
        )


def _print_summary(out: Path) -> None:
    """The run's summary table (or why there is none)."""
    logs = RunLayout(out).logs
    try:
        run = read_run(out)
        display.out.print(
            display.summary_table(
                f"brnes swarm: {run.summary.get('status')}",
                [
                    ("episodes", str(run.summary.get("episodes"))),
                    ("TG (s)", f"{run.summary.get('tg_seconds', 0):.2f}"),
                    ("environment steps", f"{run.summary.get('env_steps', 0):,}"),
                    ("deadline misses", str(sum(int(r["deadline_misses"]) for r in run.episodes))),
                    ("run folder", str(out)),
                    ("logs", str(logs)),
                ],
            )
        )
    except RunFolderError as e:
        display.error(f"{e} (see {logs})")


def issue_creds(authority: Path, agent: int | None, name: str | None, out: Path | None, new: bool) -> int:
    """``brnes creds``: credentials for one participant, in a folder of their own to carry to its machine."""
    who = security.agent_name(agent) if agent is not None else security.check_name(str(name))
    if new:
        security.create_authority(authority)
    elif not (authority / security.CA_KEY).exists():
        raise security.CredentialError(
            f"{authority}: no authority here ({security.CA_KEY} missing); pass --new to create one"
        )
    dest = out or Path(f"creds-{who}")
    creds = security.issue(authority, who, dest)
    display.console.print(
        f"credentials for [bold]{who}[/] in {dest}: {creds.cert.name}, {creds.key.name} (secret), {creds.ca.name}",
        highlight=False,
    )
    if agent is not None:  # the id says which: agents are 0..N-1 of an N-agent swarm, guests N..N+guests-1
        join = f"--id {agent} --creds {dest} --swarm <swarm> --connect tls/<environment host>:<port>"
        display.console.print(
            f"  as an agent (ids 0..N-1 of an N-agent swarm):\n    brnes agent {join}\n"
            f"  as a guest (ids N..N+guests-1), e.g. a rogue:\n    brnes rogue {join}",
            highlight=False,
            soft_wrap=True,  # commands to paste: never broken across lines
        )
    return 0
