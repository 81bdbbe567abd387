"""The CLI as a translator, in-process (Typer's ``CliRunner``): options reach the one library call each command makes.

No process, no network: each command's one call (``run_sim``, ``run_env``, ...) is replaced by a
recorder, and the test asserts what it received. The settings builders the daemon commands use
are checked without starting a daemon. Help: every option of every command says what it does
and shows its default.
"""

from __future__ import annotations

import re
from dataclasses import fields
from pathlib import Path
from typing import Any

import pytest
import typer
from typer.testing import CliRunner

from brnes.cli import bench as cli_bench
from brnes.cli import creds as cli_creds
from brnes.cli import net as cli_net
from brnes.cli import sim as cli_sim
from brnes.cli import swarm as cli_swarm
from brnes.cli.app import app
from brnes.cli.options import RunOptions, flag_of, user_message
from brnes.daemons.zconf import NetOptions
from brnes.errors import BrnesError, OptionError, SettingsError

runner = CliRunner()


class Recorder:
    """Stands in for a command's library call: keeps the arguments, returns exit code 0."""

    def __init__(self) -> None:
        self.args: tuple[Any, ...] = ()
        self.kwargs: dict[str, Any] = {}
        self.calls = 0

    def __call__(self, *args: Any, **kwargs: Any) -> int:
        self.args, self.kwargs, self.calls = args, kwargs, self.calls + 1
        return 0


@pytest.fixture
def record(monkeypatch: pytest.MonkeyPatch):
    """``record(module, name)`` replaces ``module.name`` by a :class:`Recorder`; daemons' process setup is skipped."""
    monkeypatch.setattr(
        cli_net, "setup_daemon_process", lambda name: None
    )  # no logging setup or signal handlers in pytest
    monkeypatch.setattr(cli_net, "stop_like_ctrl_c", lambda: None)
    monkeypatch.delenv("BRNES_SWARM", raising=False)

    def replace(module: object, name: str) -> Recorder:
        rec = Recorder()
        monkeypatch.setattr(module, name, rec)
        return rec

    return replace


def invoke(line: str, *extra: str, env: dict[str, str] | None = None) -> Any:
    """``brnes <line> <extra>`` in-process; it must succeed."""
    result = runner.invoke(app, [*line.split(), *extra], env=env)
    assert result.exit_code == 0, (result.output, result.exception)
    return result


# ---------------------------------------------------------------- options reach the call


def test_sim_hands_its_options_to_run_sim(record):
    rec = record(cli_sim, "run_sim")
    invoke(
        "sim --scale medium --framework darl --attackers 0.3 --attack mimic --ldp duchi --privacy-cap 3 --check-positions"
        " --episodes 7 --seed 5 --out there"
    )
    options, seed, out = rec.args
    expected = RunOptions(
        scale="medium", framework="darl", attackers=0.3, attack="mimic", ldp="duchi", privacy_cap=3.0, episodes=7
    )
    assert options == expected and (seed, out) == (5, Path("there"))


def test_sim_defaults_reach_run_sim_unchanged(record):
    rec = record(cli_sim, "run_sim")
    invoke("sim")
    assert rec.args == (RunOptions(episodes=1000), None, None)


def test_env_hands_run_net_and_timing_options_to_run_env(record):
    rec = record(cli_swarm, "run_env")
    invoke(
        "env --agents 3 --episodes 4 --seed 2 --out o --swarm lab --connect tcp/10.0.0.1:7447 --multicast"
        " --guests 2 --min-agents 2 --step-timeout 0.5 --join-timeout 9"
    )
    (settings,) = rec.args
    assert settings.config == RunOptions(agents=3, episodes=4, seed=2).to_config() and settings.out == Path("o")
    listen = ("tcp/0.0.0.0:7447",)
    assert settings.net == NetOptions(swarm="lab", connect=("tcp/10.0.0.1:7447",), listen=listen, multicast=True)
    timing = (settings.min_agents, settings.step_timeout, settings.join_timeout, settings.guests, settings.resume)
    assert timing == (2, 0.5, 9.0, 2, False)


def test_env_listens_on_tls_when_given_credentials(record, monkeypatch, tmp_path):
    monkeypatch.setattr(cli_swarm.security, "secured", lambda net, *args: net)  # no credentials in tmp_path to load
    rec = record(cli_swarm, "run_env")
    invoke("env --creds", str(tmp_path))
    (settings,) = rec.args
    assert settings.net.listen == ("tls/0.0.0.0:7447",) and settings.net.creds == tmp_path


def network_of(rec: Recorder) -> NetOptions:
    """The network options a command handed on: an argument, or its settings' ``net``."""
    (network,) = [
        a if isinstance(a, NetOptions) else a.net for a in rec.args if isinstance(a, NetOptions) or hasattr(a, "net")
    ]
    return network


COMMAND_CALLS = {
    "env": "run_env",
    "swarm": "swarm_up",
    "agent": "run_agent",
    "watch": "run_watch",
    "rogue": "run_rogue",
    "spy": "run_spy",
}


@pytest.mark.parametrize("command", ["env", "swarm up", "agent --id 0", "watch", "rogue", "spy --target 0"])
def test_every_swarm_command_honours_brnes_swarm(record, command):
    rec = record(cli_swarm, COMMAND_CALLS[command.split()[0]])
    invoke(command, env={"BRNES_SWARM": "from-env"})
    assert network_of(rec).swarm == "from-env"
    invoke(command, "--swarm", "typed", env={"BRNES_SWARM": "from-env"})
    assert network_of(rec).swarm == "typed"


def test_agent_hands_its_id_checkpoints_and_a_loopback_listen_to_run_agent(record, tmp_path):
    rec = record(cli_swarm, "run_agent")
    invoke("agent --id 3 --connect tcp/127.0.0.1:7447 --join-timeout 4 --checkpoint-dir", str(tmp_path / "ck"))
    (settings,) = rec.args
    assert (settings.agent, settings.checkpoint_dir, settings.join_timeout) == (3, tmp_path / "ck", 4.0)
    assert (tmp_path / "ck").is_dir()  # checked writable before joining
    # a swarm on this machine: the agent must be reachable on loopback too
    assert settings.net == NetOptions(connect=("tcp/127.0.0.1:7447",), listen=("tcp/127.0.0.1:0",))


def test_router_takes_no_swarm_and_listens_on_the_zenoh_port(record):
    rec = record(cli_swarm, "run_router")
    invoke("router --config", __file__)
    assert rec.args == (NetOptions(listen=("tcp/0.0.0.0:7447",), config_file=Path(__file__)),)
    assert runner.invoke(app, ["router", "--swarm", "x"]).exit_code != 0


def test_watch_rogue_and_spy_hand_their_settings_on(record):
    watch = record(cli_swarm, "run_watch")
    invoke("watch --join-timeout 3 --listen tcp/0.0.0.0:0")
    assert watch.args == (NetOptions(listen=("tcp/0.0.0.0:0",)), 3.0, None)
    invoke("watch --web --port 9000 --host 0.0.0.0")
    assert watch.args[2] == ("0.0.0.0", 9000)  # the dashboard's address
    rogue = record(cli_swarm, "run_rogue")
    invoke("rogue --strategy spoof --target 2 --id 6 --out r")
    (settings,) = rogue.args
    assert (settings.strategy, settings.target, settings.agent, settings.out, settings.join_timeout) == (
        "spoof",
        2,
        6,
        Path("r"),
        30.0,
    )
    assert settings.net == NetOptions()
    spy = record(cli_swarm, "run_spy")
    invoke("spy --target 1 --queries-per-step 3 --out s")
    (settings,) = spy.args
    assert (settings.target, settings.out, settings.agent, settings.queries_per_step, settings.net) == (
        1,
        Path("s"),
        None,
        3,
        NetOptions(),
    )


def test_swarm_up_hands_its_options_to_swarm_up(record):
    rec = record(cli_swarm, "swarm_up")
    invoke(
        "swarm up --framework adhoctd --seed 9 --out u --listen tcp/0.0.0.0:7448 --no-live --step-timeout 1.5 --secure"
    )
    network = NetOptions(listen=("tcp/0.0.0.0:7448",))
    assert rec.args == (RunOptions(framework="adhoctd", episodes=100), 9, Path("u"), network, 1.5, False)
    assert rec.kwargs == {"secure": True, "resume": False, "web": None}
    assert runner.invoke(app, ["swarm", "up", "--creds", "x"]).exit_code != 0  # secured with --secure, not --creds


def test_creds_bench_and_report_hand_their_options_on(record, tmp_path):
    creds = record(cli_creds, "issue_creds")
    invoke("creds", str(tmp_path), *"--id 4 --out c --new".split())
    assert creds.args == (tmp_path, 4, None, Path("c"), True)
    bench = record(cli_bench, "bench_paper")
    invoke("bench paper --quick --seeds 3 --workers 2")
    assert bench.args == (None, True, None, 3, 2)
    report = record(cli_bench, "report")
    invoke("report a b --out r")
    assert report.args == ([Path("a"), Path("b")], Path("r"))


# ---------------------------------------------------------------- the settings the daemons get


def test_env_settings_carry_the_run_config_and_timing():
    settings = cli_swarm.env_settings(
        RunOptions(agents=3, episodes=4),
        11,
        Path("o"),
        NetOptions(swarm="lab"),
        min_agents=2,
        step_timeout=0.5,
        join_timeout=9.0,
        guests=1,
    )
    assert settings.config == RunOptions(agents=3, episodes=4, seed=11).to_config()
    assert (
        settings.out,
        settings.net,
        settings.min_agents,
        settings.step_timeout,
        settings.join_timeout,
        settings.guests,
    ) == (
        Path("o"),
        NetOptions(swarm="lab"),
        2,
        0.5,
        9.0,
        1,
    )


def test_agent_rogue_and_spy_settings(tmp_path):
    agent = cli_swarm.agent_settings(2, NetOptions(), tmp_path / "ck", 5.0)
    assert (agent.agent, agent.checkpoint_dir, agent.join_timeout) == (2, tmp_path / "ck", 5.0) and (
        tmp_path / "ck"
    ).is_dir()
    rogue = cli_swarm.rogue_settings("mimic", -1, None, None, NetOptions(), 3.0)
    assert (rogue.strategy, rogue.target, rogue.agent, rogue.out, rogue.join_timeout) == ("mimic", -1, None, None, 3.0)
    spy = cli_swarm.spy_settings(1, tmp_path, 7, 4, NetOptions(), 2.0)
    assert (spy.target, spy.out, spy.agent, spy.queries_per_step, spy.join_timeout) == (1, tmp_path, 7, 4, 2.0)


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: cli_swarm.env_settings(RunOptions(agents=3), 1, Path("o"), NetOptions(), min_agents=4), "min_agents"),
        (lambda: cli_swarm.agent_settings(-1, NetOptions(), None, 1.0), "agent"),
        (lambda: cli_swarm.rogue_settings("nope", -1, None, None, NetOptions(), 1.0), "strategy"),
        (lambda: cli_swarm.rogue_settings("spoof", -1, None, None, NetOptions(), 1.0), "target"),
        (lambda: cli_swarm.spy_settings(0, None, None, 1, NetOptions(creds=Path(".")), 1.0), "agent"),
    ],
)
def test_bad_settings_are_settings_errors_naming_their_field(build, field):
    with pytest.raises(SettingsError) as e:
        build()
    assert e.value.field == field and "--" not in e.value.message


def test_network_checks_name_their_option(tmp_path):
    for args, flag in (
        (["--swarm", "no spaces"], "--swarm"),
        (["--config", str(tmp_path)], "--config"),
        (["--creds", "nowhere"], "--creds"),
    ):
        result = runner.invoke(app, ["watch", *args])
        # The CLI's own checks raise an OptionError naming the flag; the library's name a field that maps to it.
        error = result.exception
        assert result.exit_code != 0 and isinstance(error, BrnesError), args
        assert flag in (str(error) if isinstance(error, OptionError) else user_message(error, "watch")), args


# ---------------------------------------------------------------- fields -> flags


SETTINGS_FIELDS = {
    # command: (settings class, the fields of it a user sets)
    "env": (
        "brnes.daemons.environment:EnvSettings",
        ("min_agents", "step_timeout", "join_timeout", "guests", "out", "resume"),
    ),
    "agent": ("brnes.daemons.agent:AgentSettings", ("agent", "checkpoint_dir", "join_timeout")),
    "rogue": ("brnes.daemons.rogue:RogueSettings", ("strategy", "target", "agent", "out", "join_timeout")),
    "spy": ("brnes.daemons.spy:SpySettings", ("target", "queries_per_step", "agent", "out", "join_timeout")),
}
NET_FIELDS = ("swarm", "connect", "listen", "config_file", "multicast", "creds")
CONFIG_FIELDS = (
    "scale",
    "height",
    "width",
    "agents",
    "obstacles",
    "framework",
    "fraction",
    "strategy",
    "epsilon",
    "ldp",
    "aggregate",
    "trim",
    "clip_radius",
    "ledger",
    "privacy_cap",
    "trust_positions",
    "weight",
    "episodes",
    "seed",
)


def command_flags(*path: str) -> set[str]:
    cmd: Any = typer.main.get_command(app)
    for name in path:
        cmd = cmd.commands[name]
    return {flag for p in cmd.params for flag in (*p.opts, *p.secondary_opts)}


def test_every_settings_and_config_field_maps_to_an_option_of_its_command():
    import importlib

    for command, (where, names) in SETTINGS_FIELDS.items():
        module, cls = where.split(":")
        known = {f.name for f in fields(getattr(importlib.import_module(module), cls))}
        assert set(names) <= known, (command, set(names) - known)  # the fields the daemons name are real ones
        for name in names:
            assert flag_of(name, command) in command_flags(command), (command, name)
    assert set(NET_FIELDS) <= {f.name for f in fields(NetOptions)}
    for command in ("env", "agent", "watch", "rogue", "spy"):
        for name in NET_FIELDS:
            assert flag_of(name, command) in command_flags(command), (command, name)
    for path in (("sim",), ("env",), ("swarm", "up")):
        for name in CONFIG_FIELDS:
            assert flag_of(name, " ".join(path)) in command_flags(*path), (path, name)
    assert flag_of("strategy", "sim") == "--attack" and flag_of("strategy", "rogue") == "--strategy"


# ---------------------------------------------------------------- help


def all_commands() -> list[tuple[str, Any]]:
    found: list[tuple[str, Any]] = []

    def walk(prefix: list[str], cmd: Any) -> None:
        found.append((" ".join(prefix), cmd))  # groups too: the root has options of its own (--debug)
        for name, sub in getattr(cmd, "commands", {}).items():
            walk([*prefix, name], sub)

    walk([], typer.main.get_command(app))
    return found


def option_row(help_text: str, flag: str) -> str:
    """The row of the help panel that starts with ``flag`` (the box drawing and padding stripped)."""
    rows = [line.strip("│ ") for line in help_text.splitlines()]
    matches = [r for r in rows if re.match(rf"(\* +)?{re.escape(flag)}(?![\w-])", r)]
    assert len(matches) == 1, (flag, matches)
    return matches[0]


def test_the_walk_finds_every_command():
    names = {name for name, _ in all_commands()}
    leaves = {
        "sim",
        "env",
        "agent",
        "router",
        "watch",
        "rogue",
        "spy",
        "swarm up",
        "creds",
        "bench paper",
        "report",
        "sweep",
    }
    assert names == leaves | {"", "swarm", "bench"}


@pytest.mark.parametrize(("name", "command"), all_commands(), ids=[name or "brnes" for name, _ in all_commands()])
def test_every_option_has_help_and_shows_its_default(name, command):
    # wide enough that no row wraps: each option's help, default and "required" stay on its own line
    result = runner.invoke(app, [*name.split(), "--help"], env={"COLUMNS": "1000", "TERMINAL_WIDTH": "1000"})
    assert result.exit_code == 0, result.output
    text = result.output
    for param in command.params:
        assert param.help, f"{name}: {param.name} has no help text"
        if param.param_type_name != "option":
            continue
        flag = param.opts[0]
        if flag in ("--help", "--version"):
            continue  # actions, not settings
        row = option_row(text, flag)
        assert param.help.split()[0] in row, (name, flag, row)
        if param.required:
            assert "[required]" in row, (name, flag, row)
            continue
        shown = re.search(r"\[default: (.+?)\]", row)
        assert shown, f"{name}: {flag} shows no default: {row!r}"
        if isinstance(param.show_default, str):
            assert shown.group(1) == f"({param.show_default})"
        elif param.is_bool_flag and param.secondary_opts:
            assert shown.group(1) == (param.opts[0] if param.default else param.secondary_opts[0]).lstrip("-")
        else:
            assert shown.group(1) == str(param.default), (name, flag, row)


def test_sim_help_describes_the_commands_own_options():
    text = runner.invoke(app, ["sim", "--help"], env={"COLUMNS": "1000"}).output
    assert "Root seed; drawn and printed when absent." in option_row(text, "--seed")
    assert "Run folder." in option_row(text, "--out")
    text = runner.invoke(app, ["env", "--help"], env={"COLUMNS": "1000"}).output
    assert "BRNES_SWARM" in option_row(text, "--swarm") and "Per-step deadline" in option_row(text, "--step-timeout")


@pytest.mark.parametrize(("name", "command"), all_commands(), ids=[name or "brnes" for name, _ in all_commands()])
def test_help_shows_flags_as_flags_and_arguments_by_name(name, command):
    text = runner.invoke(app, [*name.split(), "--help"], env={"COLUMNS": "1000"}).output
    assert "<bool>" not in text  # a flag takes no value: no type beside it
    for param in command.params:
        if getattr(param, "is_flag", False) and param.param_type_name == "option":
            row = option_row(text, param.opts[0])
            assert "<" not in row.split(param.help.split()[0])[0], row  # nothing between the flag and its help
    (usage,) = [line.strip() for line in text.splitlines() if "Usage:" in line]
    assert "{" not in usage and "}" not in usage, usage


def test_usage_lines_name_arguments_in_capitals():
    def usage(*args: str) -> str:
        text = runner.invoke(app, [*args, "--help"], env={"COLUMNS": "200"}).output
        (line,) = [ln.strip() for ln in text.splitlines() if "Usage:" in ln]
        return line

    assert usage("creds") == "Usage: brnes creds [OPTIONS] AUTHORITY"
    assert usage("report") == "Usage: brnes report [OPTIONS] PATHS..."
    assert usage("sim") == "Usage: brnes sim [OPTIONS]"
    assert usage("swarm") == "Usage: brnes swarm [OPTIONS] COMMAND [ARGS]..."


def test_rogue_target_shows_none_for_its_default_and_hands_on_no_target(record):
    text = runner.invoke(app, ["rogue", "--help"], env={"COLUMNS": "1000"}).output
    row = option_row(text, "--target")
    assert "[default: (none)]" in row and "-1" not in row
    rogue = record(cli_swarm, "run_rogue")
    invoke("rogue --strategy liar")
    (settings,) = rogue.args
    assert settings.target == -1  # RogueSettings' "no target"
