"""Errors with one discipline: a user's mistake is one red line naming the flag and exit code 1; a bug says so.

``main()`` runs in-process here (its output captured); the library calls that would start
processes or join a network are replaced by ones that raise what the library raises.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from brnes.cli import app as cli_app
from brnes.cli import bench as cli_bench
from brnes.cli import net as cli_net
from brnes.cli import sim as cli_sim
from brnes.cli import swarm as cli_swarm
from brnes.cli.app import main
from brnes.daemons.zconf import NetError
from brnes.errors import ConfigError, SettingsError
from brnes.records.checkpoint import CheckpointError
from brnes.records.runfolder import RunFolderError

ROOT = Path(__file__).resolve().parents[1]


def run_main(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, list[str], str]:
    """Exit code, non-blank stderr lines and stdout of ``brnes <args>``."""
    try:
        main(list(args))
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    out, err = capsys.readouterr()
    return code, [line for line in err.splitlines() if line.strip()], out


def raising(error: BaseException):  # type: ignore[no-untyped-def]
    def call(*args: object, **kwargs: object) -> int:
        raise error

    return call


@pytest.fixture(autouse=True)
def no_process_setup(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(cli_net, "setup_daemon_process", lambda name: None)
    monkeypatch.setattr(cli_net, "stop_like_ctrl_c", lambda: None)
    monkeypatch.delenv("BRNES_DEBUG", raising=False)


def one_error_line(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    code, lines, _ = run_main(capsys, *args)
    assert code == 1 and len(lines) == 1, lines
    assert lines[0].startswith("error: ") and "Traceback" not in lines[0]
    return lines[0]


# ---------------------------------------------------------------- library errors name the flag the user typed


@pytest.mark.parametrize(
    ("command", "call", "kind", "field", "flag"),
    [
        ("rogue --strategy spoof --target 42", "run_rogue", SettingsError, "target", "--target"),  # known after joining
        (
            "rogue --strategy liar",
            "run_rogue",
            SettingsError,
            "strategy",
            "--strategy",
        ),  # not the run config's --attack
        ("agent --id 3", "run_agent", NetError, "connect", "--connect"),
        ("agent --id 3", "run_agent", SettingsError, "agent", "--id"),
        ("agent --id 3", "run_agent", CheckpointError, "checkpoint_dir", "--checkpoint-dir"),
        ("env", "run_env", SettingsError, "min_agents", "--min-agents"),
        ("env", "run_env", RunFolderError, "out", "--out"),
        ("env", "run_env", NetError, "config_file", "--config"),
        ("spy --target 0", "run_spy", SettingsError, "queries_per_step", "--queries-per-step"),
        ("spy --target 0", "run_spy", SettingsError, "agent", "--id"),
        ("watch", "run_watch", NetError, None, None),
    ],
)
def test_a_library_error_is_one_line_naming_the_flag(capsys, monkeypatch, command, call, kind, field, flag):
    monkeypatch.setattr(cli_swarm, call, raising(kind("it went wrong [1, 5]", field=field)))
    expected = f"error: {flag}: it went wrong [1, 5]" if flag else "error: it went wrong [1, 5]"
    assert one_error_line(capsys, *command.split()) == expected


def test_a_config_field_is_named_by_the_run_option_that_sets_it(capsys, tmp_path):
    assert one_error_line(capsys, "sim", "--attackers", "2", "--out", str(tmp_path / "r")).startswith(
        "error: --attackers: must be"
    )
    assert one_error_line(capsys, "sim", "--attack", "nope", "--out", str(tmp_path / "r")).startswith(
        "error: --attack: must be"
    )
    assert not (tmp_path / "r").exists()


def test_a_field_no_flag_sets_is_named_as_the_field(capsys, monkeypatch):
    monkeypatch.setattr(cli_sim, "run_sim", raising(ConfigError("goal_x", "must be an integer in [0, 4]")))
    assert one_error_line(capsys, "sim") == "error: goal_x: must be an integer in [0, 4]"


def test_a_sweeps_own_run_folders_are_not_called_out(capsys, monkeypatch):
    # A worker's run folder is chosen by the sweep: its error names the folder, not --out.
    monkeypatch.setattr(
        cli_bench, "bench_paper", raising(RunFolderError("runs/paper/runs/x already holds a run", field="out"))
    )
    assert one_error_line(capsys, "bench", "paper") == "error: runs/paper/runs/x already holds a run"


def test_rich_markup_in_a_message_is_printed_as_is(capsys, monkeypatch):
    monkeypatch.setattr(cli_swarm, "run_watch", raising(NetError("[bold]not markup[/bold]")))
    assert one_error_line(capsys, "watch") == "error: [bold]not markup[/bold]"


# ---------------------------------------------------------------- the named cases, for real


def test_report_on_a_run_of_no_episodes_is_one_line_and_writes_nothing(capsys, tmp_path):
    code, _, _ = run_main(capsys, "sim", "--episodes", "0", "--seed", "1", "--out", str(tmp_path / "empty"))
    assert code == 0
    line = one_error_line(capsys, "report", str(tmp_path / "empty"), "--out", str(tmp_path / "rep"))
    assert "no complete run folder with an episode" in line and "have no episodes" in line
    assert not (tmp_path / "rep").exists() and not (tmp_path / "empty" / "table3.csv").exists()


def test_report_leaves_a_run_of_no_episodes_out_of_tables_and_figures(capsys, tmp_path):
    for seed, episodes in ((1, 0), (2, 6)):
        code, _, _ = run_main(
            capsys,
            "sim",
            "--episodes",
            str(episodes),
            "--seed",
            str(seed),
            "--out",
            str(tmp_path / "runs" / f"s{seed}"),
        )
        assert code == 0
    code, lines, out = run_main(capsys, "report", str(tmp_path / "runs"), "--out", str(tmp_path / "rep"))
    assert code == 0, lines
    report = (tmp_path / "rep" / "report.md").read_text()
    assert (
        "| small | 0% | brnes | eps=1 | 1 | 6 |" in report and "Left out: 1 complete run(s) with no episodes" in report
    )
    assert (tmp_path / "rep" / "fig6a_tg.png").exists() and "Table III analogue" in out


def test_report_passes_over_a_folder_that_only_looks_like_a_spys(capsys, tmp_path):
    assert run_main(capsys, "sim", "--episodes", "3", "--seed", "2", "--out", str(tmp_path / "runs" / "s2"))[0] == 0
    junk = tmp_path / "runs" / "not-a-spy"
    junk.mkdir()
    (junk / "config.json").write_text("{}")  # no swarm_config: not what a spy writes
    (junk / "spy.csv").write_text("episode,hits,predictions\n")
    code, lines, _ = run_main(capsys, "report", str(tmp_path / "runs"), "--out", str(tmp_path / "rep"))
    assert code == 0, lines
    assert "needs spy runs" in (tmp_path / "rep" / "report.md").read_text()


def test_bench_paper_into_a_file_is_one_line(capsys, tmp_path):
    (tmp_path / "a-file").write_text("")
    line = one_error_line(capsys, "bench", "paper", "--quick", "--out", str(tmp_path / "a-file"))
    assert line == f"error: --out: {tmp_path / 'a-file'} is a file, not a folder"


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["sim", "--bogus"], "--bogus"),
        (["sim", "--episodes", "many"], "--episodes"),
        (["agent"], "--id"),
        (["swarm", "down"], "down"),
        (["report"], "PATHS..."),  # the argument as the usage line names it
    ],
)
def test_a_parse_error_is_one_line_and_exit_code_1(capsys, args, named):
    line = one_error_line(capsys, *args)
    assert named in line and "--help" in line


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        # one wrong value among two checked together: only its flag is named
        ("env --join-timeout -1", "error: --join-timeout: must be > 0, got -1"),
        ("env --step-timeout 0 --join-timeout 5", "error: --step-timeout: must be > 0, got 0"),
        ("swarm up --step-timeout -2", "error: --step-timeout: must be > 0, got -2"),
        ("watch --join-timeout 0", "error: --join-timeout: must be > 0, got 0"),
        ("bench paper --episodes -1", "error: --episodes: must be >= 1, got -1"),
        ("bench paper --seeds 0 --episodes 5", "error: --seeds: must be >= 1, got 0"),
        ("rogue --target -1", "error: --target: must be an agent id >= 0, got -1"),  # no target: leave it out
        # a grid too small: the field that overflows, with the largest value that fits
        ("sim --agents 30", "error: --agents: 30 agents + 1 obstacle + 1 freeway + the goal = 33 must be fewer"),
        ("sim --obstacles 30", "error: --obstacles: 5 agents + 30 obstacles + 1 freeway + the goal = 37 must be"),
    ],
)
def test_an_error_names_the_one_flag_that_is_wrong(capsys, args, expected):
    line = one_error_line(capsys, *args.split())
    assert line.startswith(expected), line
    assert line.count("--") == 1, line  # no other flag named beside it


def test_no_arguments_shows_the_help(capsys):
    code, _, out = run_main(capsys)
    assert code == 0 and "Usage" in out and "sim" in out
    code, _, out = run_main(capsys, "swarm")
    assert code == 0 and "up" in out


# ---------------------------------------------------------------- bugs are not user errors


def test_an_unexpected_error_is_an_internal_error_with_its_traceback_in_a_file(capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(cli_sim, "run_sim", raising(ValueError("a bug, not a user's mistake")))
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)  # read TMPDIR again
    code, lines, _ = run_main(capsys, "sim")
    assert code == 1 and len(lines) == 1, lines
    match = re.fullmatch(r"internal error: ValueError: a bug, not a user's mistake \(traceback in (.+)\)", lines[0])
    assert match, lines
    log = Path(match.group(1))
    assert log.parent == tmp_path
    text = log.read_text()
    assert "Traceback (most recent call last)" in text and "a bug, not a user's mistake" in text and "'sim'" in text


def test_debug_shows_the_traceback(capsys, monkeypatch):
    monkeypatch.setattr(cli_sim, "run_sim", raising(KeyError("oops")))
    with pytest.raises(SystemExit) as e:
        main(["--debug", "sim"])
    err = capsys.readouterr().err
    assert (
        e.value.code == 1 and "Traceback (most recent call last)" in err and "internal error: KeyError: 'oops'" in err
    )


def test_a_value_error_during_a_sweep_is_a_bug_not_a_user_error(capsys, monkeypatch):
    monkeypatch.setattr(cli_bench, "bench_paper", raising(ValueError("an hour in, a real bug")))
    code, lines, _ = run_main(capsys, "bench", "paper", "--quick")
    assert code == 1 and lines[0].startswith("internal error: ValueError: an hour in, a real bug (traceback in ")


def test_the_command_is_found_past_root_options():
    assert cli_app.command_of(["--debug", "swarm", "up", "--scale", "small"]) == "swarm up"
    assert cli_app.command_of(["rogue", "--strategy", "spoof"]) == "rogue"
    assert cli_app.command_of(["--version"]) == ""


# ---------------------------------------------------------------- layers


def records_imports() -> dict[str, set[str]]:
    """For each module of records/, the records modules it imports anywhere in the file (function-local too)."""
    graph: dict[str, set[str]] = {}
    for path in sorted((ROOT / "records").glob("*.py")):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names.add(node.module)
            elif isinstance(node, ast.Import):
                names.update(a.name for a in node.names)
        graph[path.stem] = {n.removeprefix("brnes.records.") for n in names if n.startswith("brnes.records.")}
    return graph


def test_records_modules_import_each_other_without_a_cycle():
    graph = records_imports()
    assert "report" not in graph["figures"] and "figures" in graph["report"]
    done: set[str] = set()

    def visit(module: str, stack: tuple[str, ...]) -> None:
        assert module not in stack, f"import cycle: {' -> '.join((*stack, module))}"
        if module in done:
            return
        for dep in graph.get(module, set()):
            visit(dep, (*stack, module))
        done.add(module)

    for module in graph:
        visit(module, ())


def test_every_library_error_survives_pickling_as_itself():
    # A sweep's workers send errors to the parent by pickle: each must arrive as the same error.
    import pickle

    from brnes.daemons.zconf import NetError
    from brnes.errors import ConfigError, SettingsError
    from brnes.records.runfolder import RunFolderError

    for error in (
        ConfigError("fraction", "must be in [0, 1], got 2"),
        SettingsError("must be >= 1, got 0", field="workers"),
        NetError("cannot reach tcp/10.0.0.1:7447", field="connect"),
        RunFolderError("x already holds a run", field="out"),
    ):
        back = pickle.loads(pickle.dumps(error))
        assert type(back) is type(error) and (back.field, back.message, str(back)) == (
            error.field,
            error.message,
            str(error),
        )
