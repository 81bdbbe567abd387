"""``brnes sim`` as users run it: a real process, real files."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from swarmkit import BRNES

from brnes.config import RunConfig
from brnes.metrics import EPISODE_COLUMNS
from brnes.records.runfolder import read_run
from brnes.simulator import Simulator


def brnes(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*BRNES, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_sim_writes_a_complete_run_folder(tmp_path):
    r = brnes(
        "sim",
        "--scale",
        "small",
        "--framework",
        "brnes",
        "--attackers",
        "0.4",
        "--episodes",
        "30",
        "--seed",
        "7",
        "--out",
        "run",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    run = read_run(tmp_path / "run")
    assert run.complete
    assert run.meta["seed"] == 7 and run.meta["command"][-2:] == ["--out", "run"]
    assert {"numpy", "numba", "python", "brnes"} <= set(run.meta["versions"])
    cfg = run.config
    assert (cfg.grid.height, cfg.grid.agents, cfg.attack.fraction, cfg.episodes) == (5, 5, 0.4, 30)
    assert list(run.episodes[0]) == list(EPISODE_COLUMNS)
    assert len(run.episodes) == 30 * 5
    q = run.qtables()
    assert q["q"].shape == (5, 25, 4) and q["roles"].tolist().count("byzantine-paper") == 2
    with np.load(tmp_path / "run" / "heatmaps.npz") as h:
        assert h["visits"].shape == (5, 5, 5) and h["visits"].sum() == q["visits"].sum() > 0
    assert run.summary["episodes"] == 30 and run.summary["env_steps"] > 0 and run.summary["tg_seconds"] > 0
    assert "TG (s)" in r.stdout


def test_a_run_folder_is_enough_to_reproduce_the_run(tmp_path):
    r = brnes(
        "sim",
        "--scale",
        "small",
        "--framework",
        "darl",
        "--attackers",
        "0.2",
        "--episodes",
        "25",
        "--seed",
        "11",
        "--out",
        "run",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    run = read_run(tmp_path / "run")
    sim = Simulator(RunConfig.from_dict(run.meta["config"]))
    again = [row for m in sim.run() for row in m.rows()]
    assert [(int(r["steps"]), float(r["reward"]), int(r["advice_given"])) for r in run.episodes] == [
        (r["steps"], r["reward"], r["advice_given"]) for r in again
    ]
    assert np.array_equal(run.qtables()["q"], sim.state.q)


def test_seed_is_drawn_and_printed_when_absent(tmp_path):
    r = brnes("sim", "--episodes", "3", "--out", "run", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    seed = read_run(tmp_path / "run").meta["seed"]
    assert f"--seed {seed}" in r.stderr


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--episodes", "-5"], "--episodes"),
        (["--attackers", "1.5"], "--attackers"),
        (["--attackers", "-0.1"], "--attackers"),
        (["--obstacles", "30"], "--obstacles"),
        (["--agents", "30"], "--agents"),  # the agents alone overflow the 5x5 grid: not --obstacles
        (["--height", "2", "--width", "2"], "--agents"),  # 5 agents cannot fit in 4 cells, whatever the obstacles
        (["--framework", "nope"], "--framework"),
        (["--weight", "1.2"], "--weight"),
        (["--epsilon", "0"], "--epsilon"),
        (["--epsilon", "-1"], "--epsilon"),
        (["--attack", "nope"], "--attack"),
        (["--scale", "huge"], "--scale"),
        (["--episodes", "many"], "--episodes"),
    ],
)
def test_bad_input_is_one_clear_line_and_no_folder(tmp_path, args, option):
    r = brnes("sim", *args, "--out", "run", cwd=tmp_path)
    assert r.returncode == 1  # a parse error ("many") too, as the README promises
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert option in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists()


def test_allowed_values_are_named(tmp_path):
    assert "brnes, adhoctd, darl, independent" in brnes("sim", "--framework", "x", cwd=tmp_path).stderr
    assert "[0, 1]" in brnes("sim", "--attackers", "2", cwd=tmp_path).stderr
    assert "> 0" in brnes("sim", "--epsilon", "0", cwd=tmp_path).stderr


def test_an_existing_run_is_never_overwritten(tmp_path):
    assert brnes("sim", "--episodes", "2", "--seed", "1", "--out", "run", cwd=tmp_path).returncode == 0
    before = (tmp_path / "run" / "episodes.csv").read_bytes()
    r = brnes("sim", "--episodes", "2", "--seed", "2", "--out", "run", cwd=tmp_path)
    assert r.returncode == 1 and "already holds a run" in r.stderr
    assert (tmp_path / "run" / "episodes.csv").read_bytes() == before


def test_unwritable_out_fails_at_start(tmp_path):
    (tmp_path / "a-file").write_text("not a folder")
    r = brnes("sim", "--episodes", "2", "--out", str(tmp_path / "a-file" / "run"), cwd=tmp_path)
    assert r.returncode == 1 and "cannot write" in r.stderr and "Traceback" not in r.stderr


def _long_large_sim(tmp_path: Path, **popen: Any) -> subprocess.Popen[str]:
    """``brnes sim`` at the large scale for far more episodes than a test waits for, into ``tmp_path/run``."""
    return subprocess.Popen(
        [*BRNES, "sim", "--scale", "large", "--episodes", "100000", "--seed", "3", "--out", "run"],
        cwd=tmp_path,
        stderr=subprocess.PIPE,
        text=True,
        **popen,
    )


def _wait_for_episodes(csv_path: Path, episodes: int, timeout: float) -> None:
    """Until ``episodes.csv`` holds ``episodes`` whole episodes of the large scale's 20 agents (or ``timeout``)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and (not csv_path.exists() or csv_path.read_text().count("\n") < episodes * 20):
        time.sleep(0.1)


def test_ctrl_c_keeps_what_was_learned(tmp_path):
    proc = _long_large_sim(tmp_path, stdout=subprocess.PIPE)
    _wait_for_episodes(tmp_path / "run" / "episodes.csv", 3, timeout=60)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    run = read_run(tmp_path / "run")
    assert run.summary["status"] == "interrupted" and not run.complete
    episodes = {int(r["episode"]) for r in run.episodes}
    assert len(episodes) == run.summary["episodes"] >= 2
    with (tmp_path / "run" / "episodes.csv").open() as f:
        assert all(len(row) == len(EPISODE_COLUMNS) for row in csv.reader(f))
    assert run.qtables()["q"].shape == (20, 900, 4)
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "interrupted"


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_sim_started_in_the_background_still_stops_on_a_signal(tmp_path, signum):
    # `brnes sim ... &` in a script starts it with SIGINT ignored (a shell does that for background jobs); it used
    # to run on through `kill -INT`, and SIGTERM killed it with nothing saved. Both now stop it as Ctrl-C does.
    proc = _long_large_sim(
        tmp_path, stdout=subprocess.DEVNULL, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)
    )
    _wait_for_episodes(tmp_path / "run" / "episodes.csv", 3, timeout=120)
    proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise AssertionError(f"brnes sim went on after signal {signum}") from None
    assert proc.returncode == 130, err
    assert read_run(tmp_path / "run").summary["status"] == "interrupted"


def test_version_and_help(tmp_path):
    assert brnes("--version", cwd=tmp_path).stdout.startswith("brnes ")
    help_text = brnes("sim", "--help", cwd=tmp_path).stdout
    for option in (
        "--scale",
        "--height",
        "--width",
        "--agents",
        "--obstacles",
        "--framework",
        "--attackers",
        "--attack",
        "--epsilon",
        "--weight",
        "--episodes",
        "--seed",
        "--out",
    ):
        assert option in help_text


NUMBA_CHECK = """
import atexit, sys
atexit.register(lambda: print("numba imported" if "numba" in sys.modules else "numba not imported", file=sys.stderr))
sys.argv = ["brnes", *sys.argv[1:]]
from brnes.cli.app import run  # the console script's entry point: it runs atexit's handlers before its exit
run()
"""


@pytest.mark.parametrize(
    ("args", "code"),
    [
        (["--help"], 0),
        (["sim", "--help"], 0),
        (["sim", "--attackers", "1.5"], 1),  # a mistake is said before anything compiles
        (["swarm", "up", "--attackers", "1.5", "--no-live"], 1),
        (["env", "--attackers", "1.5"], 1),
        (["report", "run"], 0),
        (["creds", "ca", "--new", "--id", "0"], 0),
    ],
)
def test_a_command_that_runs_no_kernel_does_not_import_numba(tmp_path, args, code):
    """numba and the kernels cost a second of CPU to import: help, mistakes, reports and credentials do without them."""
    if args[0] == "report":
        assert brnes("sim", "--episodes", "1", "--seed", "1", "--out", "run", cwd=tmp_path).returncode == 0
    done = subprocess.run(
        [sys.executable, "-P", "-c", NUMBA_CHECK, *args], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == code, done.stderr[-2000:]
    assert done.stderr.strip().endswith("numba not imported"), done.stderr[-2000:]


def test_the_core_imports_no_network_terminal_or_cli_code():
    code = "import sys, brnes, brnes.simulator, brnes.pettingzoo_env;print(sorted(m for m in ('zenoh', 'typer', 'rich', 'msgpack') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_run_options_round_trip_through_the_arguments_swarm_up_passes_on():
    from brnes.cli.options import RunOptions

    opts = RunOptions(
        scale="medium",
        agents=7,
        framework="darl",
        attackers=0.3,
        attack="mimic",
        epsilon=0.5,
        ldp="duchi",
        aggregate="clipped-mean",
        clip_radius=2.5,
        trim=0.1,
        ledger=True,
        privacy_cap=12.0,
        trust_positions=True,
        weight=0.7,
        episodes=33,
    )
    captured = {}

    import typer

    from brnes.cli.options import with_run_options

    probe = typer.Typer()

    @probe.command()
    @with_run_options()
    def show(options: RunOptions) -> None:
        captured["options"] = options

    probe(args=opts.to_args(), standalone_mode=False)
    assert captured["options"] == opts


def test_a_swarm_refuses_the_simulators_spoof_model(tmp_path):
    r = brnes("env", "--attack", "spoof", "--attackers", "0.2", "--out", str(tmp_path / "x"), cwd=tmp_path)
    assert r.returncode == 1 and "brnes rogue --strategy spoof" in r.stderr


@pytest.mark.parametrize(
    ("args", "said"),
    [
        (
            ("--attackers", "0.4", "--episodes", "2"),
            "--attackers 0.4 with --framework independent: independent agents share no advice, so the 2 "
            "Byzantine agents of 5 give no false advice; they only learn alone and are left out of the honest figures",
        ),
        (
            ("--trust", "--ask-rule", "adhoc", "--ask-param", "0.2", "--episodes", "1"),
            "--ask-rule adhoc, --ask-param 0.2, --trust with --framework independent: independent agents "
            "neither ask nor answer, so these options change nothing",
        ),
    ],
    ids=["attackers", "sharing-options"],
)
def test_options_that_change_nothing_under_independent_are_said_and_the_run_goes_on(tmp_path, args, said):
    r = brnes("sim", "--framework", "independent", *args, "--out", "run", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    (warning,) = [ln for ln in r.stderr.splitlines() if ln.startswith("warning:")]
    assert warning == f"warning: {said}"
    assert read_run(tmp_path / "run").complete
    r = brnes("sim", "--framework", "brnes", *args, "--out", "other", cwd=tmp_path)
    assert r.returncode == 0 and "warning:" not in r.stderr


@pytest.mark.parametrize(
    ("args", "rows"),
    [
        (
            ["--ldp", "piecewise", "--epsilon", "4", "--aggregate", "median", "--weight", "0.7"],
            {"LDP": "piecewise, epsilon 4 per answer", "aggregator": "median", "weight w": "0.7"},
        ),
        (
            ["--framework", "darl", "--aggregate", "trimmed-mean", "--trim", "0.1", "--privacy-cap", "3"],
            {
                "LDP": "paper-grr, epsilon 1 per answer",
                "aggregator": "trimmed-mean, trim 0.1",
                "weight w": "- (darl replaces the row by the advice)",
                "privacy ledger": "cap 3 per requester",
            },
        ),
        (
            ["--framework", "independent"],
            {"LDP": "- (independent shares no advice)", "aggregator": "- (independent shares no advice)"},
        ),
    ],
)
def test_the_sim_summary_shows_how_advice_was_shared(tmp_path, args, rows):
    r = brnes("sim", *args, "--episodes", "1", "--seed", "2", "--out", "run", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    shown = {}
    for line in r.stdout.splitlines():
        cells = [c.strip() for c in line.strip("│┃ ").split("│")]
        if len(cells) == 2:
            shown[cells[0]] = cells[1]
    for figure, value in rows.items():
        assert shown.get(figure) == value, (figure, shown)
