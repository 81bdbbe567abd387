"""Swarm commands: ``brnes env``, ``brnes agent``, ``brnes router``, ``brnes watch``, ``brnes swarm up``."""

from __future__ import annotations

import logging
import socket
import sys
import time
from pathlib import Path

from brnes.cli import display, live
from brnes.cli.options import RunOptions
from brnes.cli.sim import default_out
from brnes.daemons import security
from brnes.daemons.zconf import NetError, NetOptions, free_tcp_port, open_session
from brnes.experiments.launcher import LocalSwarm, net_args
from brnes.records.layout import RunLayout
from brnes.records.runfolder import RunFolderError, check_writable, read_run
from brnes.seeding import draw_seed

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


def run_env(options: RunOptions, seed: int | None, out: Path | None, net: NetOptions, *, resume: bool = False, **timing: float | int | None) -> int:
    """``brnes env``: the environment daemon in this process (``resume``: go on with the run in ``out``)."""
    from brnes.daemons.environment import EnvironmentDaemon, EnvSettings

    if resume:
        assert out is not None
        config = read_run(out).config  # the run's own config, seed included
    else:
        if seed is None:
            seed = draw_seed()
            log.info("seed %d (pass --seed %d to repeat this run)", seed, seed)
        config = RunOptions(**{**options.__dict__, "seed": seed}).to_config()
    guests = int(timing.get("guests") or EnvSettings.guests)
    net = security.secured(net, security.ENV, config.grid.agents + guests)
    settings = EnvSettings(config=config, net=net, out=out or default_out("swarm", config.seed), command=sys.argv, resume=resume,
                           **{k: v for k, v in timing.items() if v is not None})  # type: ignore[arg-type]  # fmt: skip
    if settings.min_agents is not None and not 1 <= settings.min_agents <= config.grid.agents:
        raise NetError(f"--min-agents: must be in [1, {config.grid.agents}], got {settings.min_agents}")
    return EnvironmentDaemon(settings).run()


def run_agent(agent: int, net: NetOptions, checkpoint_dir: Path | None, join_timeout: float) -> int:
    """``brnes agent``: one agent daemon in this process."""
    from brnes.daemons.agent import AgentDaemon, AgentSettings

    if agent < 0:
        raise NetError(f"--id: must be an integer >= 0, got {agent}")
    if checkpoint_dir is not None:
        check_writable(checkpoint_dir, "--checkpoint-dir")  # before joining: a checkpoint that cannot be written loses learning
    net = security.secured(net, security.agent_name(agent))
    settings = AgentSettings(agent=agent, net=net, checkpoint_dir=checkpoint_dir, join_timeout=join_timeout)
    return AgentDaemon(settings).run()


def _secured_guest(net: NetOptions, agent: int | None) -> NetOptions:
    """A guest of a secured swarm holds the id its certificate names: it must say which."""
    if net.creds is None:
        return net
    if agent is None:
        raise NetError("--id: in a secured swarm a guest's id is the K of its certificate agent-K (see brnes creds --id K): pass --id K")
    return security.secured(net, security.agent_name(agent))


def run_rogue(strategy: str, target: int, agent: int | None, out: Path | None, net: NetOptions, join_timeout: float) -> int:
    """``brnes rogue``: a Byzantine advisor process that joins a running swarm."""
    from brnes.daemons.rogue import ROGUE_STRATEGIES, RogueDaemon, RogueSettings

    if strategy not in ROGUE_STRATEGIES:
        raise NetError(f"--strategy: must be one of {', '.join(ROGUE_STRATEGIES)}, got {strategy!r}")
    if strategy == "spoof" and target < 0:
        raise NetError("--target: the spoof strategy needs the id of the agent to shadow")
    net = _secured_guest(net, agent)
    daemon = RogueDaemon(RogueSettings(net=net, strategy=strategy, target=target, agent=agent, out=out, join_timeout=join_timeout))
    try:
        return daemon.run()
    except KeyboardInterrupt:
        log.info("rogue leaving")
        return 130
    finally:
        daemon.write_record()


def run_spy(target: int, out: Path | None, agent: int | None, queries: int, net: NetOptions, join_timeout: float) -> int:
    """``brnes spy``: an inference attacker that joins a running swarm; live success rate."""
    from brnes.daemons.spy import SpyDaemon, SpySettings

    out = out or Path("runs") / f"spy-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"
    net = _secured_guest(net, agent)

    def show(episode: int, e: object, rate: float) -> None:
        hits, preds = getattr(e, "hits", 0), getattr(e, "predictions", 0)
        display.console.print(f"spy: episode {episode}: {hits}/{preds} predicted right; success rate so far {rate:.1%}", highlight=False)

    daemon = SpyDaemon(SpySettings(net=net, target=target, out=out, agent=agent, queries_per_step=queries, join_timeout=join_timeout), show)
    code = daemon.run()
    display.console.print(f"spy: success rate {daemon.success_rate:.1%} over {daemon.total.predictions} predictions; see {out}")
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
    from brnes.daemons.monitor import SwarmMonitor

    monitor = SwarmMonitor(security.secured(net, security.WATCH), join_timeout=join_timeout)
    try:
        live.watch(monitor, until=lambda: False)
    except KeyboardInterrupt:
        pass
    finally:
        monitor.close()
    return 0


def swarm_up(options: RunOptions, seed: int | None, out: Path | None, net: NetOptions, step_timeout: float, show: bool, *,
             secure: bool = False, resume: bool = False) -> int:  # fmt: skip
    """``brnes swarm up``: the environment and N agent processes on this machine, with a live view.

    ``resume``: go on with the run in ``out`` (the environment from its last complete episode,
    each agent from its checkpoint), with the run's own config.
    """
    if resume:
        if out is None:
            raise RunFolderError("--resume: needs --out, the run folder to go on with")
        run = read_run(out)
        if run.complete:
            raise RunFolderError(f"--resume: the run in {out} is complete; nothing to resume")
        config, seed = run.config, run.config.seed
        secure = RunLayout(out).creds.joinpath(security.CA_CERT).exists()
    else:
        if out is not None and RunLayout(out).config.exists():
            raise RunFolderError(f"--out: {out} already holds a run; choose another folder, or pass --resume to go on with it")
        if seed is None:
            seed = draw_seed()
            display.console.print(f"seed: [bold]{seed}[/] (pass --seed {seed} to repeat this run)", highlight=False)
        config = RunOptions(**{**options.__dict__, "seed": seed}).to_config()
        out = out or default_out("swarm", seed)
    layout = RunLayout(out)
    try:
        layout.logs.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RunFolderError(f"--out: cannot write to {out}: {e.strerror or e}") from e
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
    monitor = SwarmMonitor(security.secured(view, security.WATCH))
    try:
        live.watch(monitor, until=lambda: not swarm.running())
    finally:
        monitor.close()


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
        display.out.print(display.summary_table(f"brnes swarm: {run.summary.get('status')}", [
            ("episodes", str(run.summary.get("episodes"))), ("TG (s)", f"{run.summary.get('tg_seconds', 0):.2f}"),
            ("environment steps", f"{run.summary.get('env_steps', 0):,}"),
            ("deadline misses", str(sum(int(r["deadline_misses"]) for r in run.episodes))),
            ("run folder", str(out)), ("logs", str(logs)),
        ]))  # fmt: skip
    except RunFolderError as e:
        display.error(f"{e} (see {logs})")


def issue_creds(authority: Path, agent: int | None, name: str | None, out: Path | None, new: bool) -> int:
    """``brnes creds``: credentials for one participant, in a folder of their own to carry to its machine."""
    who = security.agent_name(agent) if agent is not None else security.check_name(str(name))
    if new:
        security.create_authority(authority)
    elif not (authority / security.CA_KEY).exists():
        raise security.CredentialError(f"{authority}: no authority here ({security.CA_KEY} missing); pass --new to create one")
    dest = out or Path(f"creds-{who}")
    creds = security.issue(authority, who, dest)
    display.console.print(f"credentials for [bold]{who}[/] in {dest}: {creds.cert.name}, {creds.key.name} (secret), {creds.ca.name}", highlight=False)
    if agent is not None:
        display.console.print(f"  brnes agent --id {agent} --creds {dest} --swarm <swarm> --connect tls/<environment host>:<port>", highlight=False)
    return 0
