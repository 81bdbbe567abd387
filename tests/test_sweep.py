"""``brnes sweep``: specs (TOML, presets, the command line), their errors, local runs, resuming, the sweep's report."""

from __future__ import annotations

import csv
import json
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import simulated
from swarmkit import BRNES, episode_rows

from brnes.experiments.spec import SpecError, load_preset, preset_names, read_spec, spec_from_dict
from brnes.experiments.sweep import PRIVACY_EPSILONS, paper_specs, prepare, run_sweep
from brnes.records.report import mean_ci
from brnes.records.runfolder import read_run
from brnes.records.runstats import RunFigures
from brnes.runoptions import RunOptions

SPEC = """
name = "tiny"
seeds = 2
episodes = 8

[base]
scale = "small"
attackers = 0.4

[axes]
framework = ["brnes", "adhoctd"]
epsilon = [0.5, 1]
"""


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_toml_spec_expands_into_its_grid_of_run_configs(tmp_path):
    spec = read_spec(write(tmp_path, SPEC))
    cells = spec.cells()
    assert len(cells) == 2 * 2 * 2
    assert [c.name for c in cells[:3]] == [
        "framework=brnes_epsilon=0.5_seed=1",
        "framework=brnes_epsilon=0.5_seed=2",
        "framework=brnes_epsilon=1_seed=1",
    ]
    c = cells[-1]
    assert c.axes == (("framework", "adhoctd"), ("epsilon", 1.0))
    assert (
        c.config
        == RunOptions(scale="small", attackers=0.4, framework="adhoctd", epsilon=1.0, episodes=8, seed=2).to_config()
    )


def test_every_run_option_can_be_an_axis_or_a_base_value():
    spec = spec_from_dict(
        {
            "base": {"scale": "medium", "clip-radius": 0.5, "privacy_cap": 4, "trust-positions": True},
            "axes": {"attack": ["liar", "mimic"], "ldp": ["piecewise"], "aggregate": ["median", "clipped-mean"]},
            "episodes": 3,
        },
        "x",
    )
    cfg = spec.cells()[-1].config
    assert (cfg.grid.height, cfg.attack.strategy, cfg.sharing.ldp, cfg.sharing.aggregate) == (
        10,
        "mimic",
        "piecewise",
        "clipped-mean",
    )
    assert (cfg.sharing.clip_radius, cfg.sharing.privacy_cap, cfg.sharing.ledger, cfg.sharing.trust_positions) == (
        0.5,
        4.0,
        True,
        True,
    )


@pytest.mark.parametrize(
    ("data", "field", "says"),
    [
        ({"axes": {"epsilonn": [1]}}, "axes.epsilonn", "not a run option"),
        ({"axes": {"epsilon": [0, 1]}}, "axes.epsilon", "the run with epsilon = 0"),
        ({"axes": {"epsilon": ["high"]}}, "axes.epsilon", "must be a number"),
        ({"axes": {"framework": ["brnes", "nope"]}}, "axes.framework", "must be one of"),
        ({"axes": {"epsilon": 0.5}}, "axes.epsilon", "a list of one or more values"),
        ({"axes": {"epsilon": [0.5, 0.5]}}, "axes.epsilon", "listed twice"),
        ({"base": {"attackers": 2}}, "base.attackers", "in [0, 1]"),
        ({"base": {"agents": 40}}, "base.agents", "at most 22 agents fit"),
        ({"base": {"seed": 3}}, "base.seed", "seeds"),
        ({"seeds": 0}, "seeds", ">= 1"),
        ({"epsilon": 1}, "epsilon", "a run option goes in base or axes"),
        ({"report": "slides"}, "report", "one of paper, defences, sharing"),
        ({"grid": [{"axes": {"epsilon": [1]}}, {"axes": {"epsilon": [1]}}]}, "grid[1].label", "distinct labels"),
    ],
)
def test_a_wrong_spec_is_an_error_naming_its_key(data, field, says):
    with pytest.raises(SpecError) as e:
        spec_from_dict(data, "x")
    assert e.value.field == field and says in e.value.message, (e.value.field, e.value.message)


def test_the_presets_are_the_papers_grid_and_the_defences_table():
    assert set(preset_names()) >= {"paper", "paper-quick", "defences", "defences-quick"}
    paper = load_preset("paper")
    cells = paper.cells()
    assert len(cells) == 3 * 3 * 4 * 5 + 4 * 5 == len(paper_specs())
    privacy = [c.config.sharing for c in cells if c.group == "privacy"]
    assert sorted({(s.ldp, s.epsilon) for s in privacy}) == sorted(
        [("paper-grr", e) for e in PRIVACY_EPSILONS if e != 1.0] + [("none", 1.0)]
    )
    assert len(load_preset("paper-quick").cells()) == 2 * 3 * 4 * 2 + 4 * 2
    assert len(load_preset("defences").cells()) == (3 + 5 * 4) * 5 * 5  # rows x columns x seeds
    assert len(load_preset("defences-quick").cells()) == 5 * 5 * 3


def sweep(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*BRNES, "sweep", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["--grid", "epsilonn=1,2"], "--grid epsilonn: not a run option"),
        (["--grid", "epsilon=0,1"], "--grid epsilon: must be a number > 0, got 0.0 (the run with epsilon = 0)"),
        (["--grid", "agents=3,x"], "--grid agents: must be a whole number, got 'x'"),
        (["--grid", "epsilon"], "--grid: expected NAME=VALUE,VALUE,..."),
        (["--grid", "epsilon=1", "--attackers", "3"], "--attackers: must be a number in [0, 1], got 3.0"),
        (["--grid", "epsilon=1", "--epsilon", "2"], "--grid epsilon: is both an axis and a base value"),
        ([], "--grid: give a SPEC file, a --preset, or at least one --grid"),
        (["--preset", "nope"], "--preset: no such preset 'nope'"),
        (["bad.toml"], "bad.toml: axes.framework: must be one of"),
        (["missing.toml"], "SPEC: cannot read missing.toml"),
        (["--preset", "paper", "--scale", "large"], "--scale: grid small sets scale itself"),
    ],
)
def test_a_wrong_sweep_is_one_line_naming_the_flag_or_the_key_and_runs_nothing(tmp_path, args, line):
    write(tmp_path, '[axes]\nframework = ["brnes", "bogus"]\n', "bad.toml")
    r = sweep(*args, "--out", "out", cwd=tmp_path)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 1 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert lines[0].startswith(f"error: {line}"), lines[0]
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    cwd = tmp_path_factory.mktemp("tiny")
    write(cwd, SPEC)
    return cwd, sweep("spec.toml", "--workers", "2", cwd=cwd)


def test_a_sweep_says_its_size_and_time_then_writes_ordinary_run_folders(tiny):
    cwd, r = tiny
    assert r.returncode == 0, r.stderr
    first = r.stderr.splitlines()[0]
    assert first.startswith("sweep tiny: 8 runs (2 framework x 2 epsilon x 2 seeds), 0 already done, into runs/tiny; ")
    assert "expected about" in first and "on 2 local workers" in first
    assert "ran 8 runs" in r.stderr
    out = cwd / "runs" / "tiny"
    for cell in read_spec(cwd / "spec.toml").cells():
        run = read_run(out / "runs" / cell.name)
        assert run.complete and run.config == cell.config and run.meta["axes"] == dict(cell.axes)
        assert episode_rows(run.path) == simulated(cell.config).rows  # what brnes sim computes, bit for bit
        assert np.array_equal(run.qtables()["q"], simulated(cell.config).q)


def test_a_sweep_resumes_only_what_is_missing_and_refuses_another_spec(tiny, tmp_path):
    cwd, _ = tiny
    shutil.copytree(cwd, tmp_path, dirs_exist_ok=True)  # a copy: this test changes it
    out = tmp_path / "runs" / "tiny"
    shutil.rmtree(out / "runs" / "framework=adhoctd_epsilon=1_seed=2")  # lost
    (out / "runs" / "framework=brnes_epsilon=0.5_seed=1" / "summary.json").write_text(
        '{"status": "running"}'
    )  # cut short
    r = sweep("spec.toml", "--workers", "2", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "8 runs (2 framework x 2 epsilon x 2 seeds), 6 already done" in r.stderr and "ran 2 runs" in r.stderr

    before = (out / "sweep.json").read_bytes()
    r = sweep("spec.toml", "--episodes", "9", "--seeds", "3", cwd=tmp_path)
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert r.returncode == 1 and len(lines) == 1, r.stderr
    assert "holds a sweep run with --seeds [1, 2], --episodes 8, not --seeds [1, 2, 3], --episodes 9" in lines[0]
    write(tmp_path, SPEC.replace("[0.5, 1]", "[0.5, 2]"))
    r = sweep("spec.toml", cwd=tmp_path)
    assert (
        r.returncode == 1 and "spec.toml: axes.epsilon [0.5, 1.0], not spec.toml: axes.epsilon [0.5, 2.0]" in r.stderr
    )
    assert (out / "sweep.json").read_bytes() == before  # nothing rewritten


def test_the_sweep_report_is_recomputed_from_the_run_folders(tiny, tmp_path):
    cwd, _ = tiny
    out = cwd / "runs" / "tiny"
    r = subprocess.run(
        [*BRNES, "report", str(out), "--out", str(tmp_path)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    with (tmp_path / "sweep.csv").open() as f:
        rows = {(x["framework"], x["epsilon"]): x for x in csv.DictReader(f)}
    assert len(rows) == 4
    # independently: each run's honest mean SG over its episodes, then the mean and interval over seeds
    per_seed = []
    for seed in (1, 2):
        with (out / "runs" / f"framework=adhoctd_epsilon=0.5_seed={seed}" / "episodes.csv").open() as f:
            by_episode: dict[str, list[float]] = {}
            for row in csv.DictReader(f):
                if row["role"] == "honest":
                    by_episode.setdefault(row["episode"], []).append(float(row["steps"]))
        per_seed.append(sum(sum(v) / len(v) for v in by_episode.values()) / len(by_episode))
    m, ci = mean_ci(per_seed)
    assert float(rows[("adhoctd", "0.5")]["honest_sg"]) == pytest.approx(m)
    assert float(rows[("adhoctd", "0.5")]["honest_sg_ci95"]) == pytest.approx(ci)
    text = (tmp_path / "sweep.md").read_text()
    assert "| framework | epsilon | seeds | honest SG | reward | TG (s) | env steps |" in text
    assert text.count("| 2 |") == 4 and "| adhoctd | 0.5 | 2 |" in text
    for axis in ("framework", "epsilon"):  # a figure per axis, each a PNG
        assert (tmp_path / f"sweep_{axis}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"![sweep_{axis}](sweep_{axis}.png)" in text
    assert RunFigures.of(read_run(out / "runs" / "framework=adhoctd_epsilon=0.5_seed=1")).episodes == 8


def test_a_sweeps_runs_are_read_once_per_process_until_a_run_changes(tiny, tmp_path, monkeypatch):
    from brnes.records import sweepreport

    cwd, _ = tiny
    shutil.copytree(cwd / "runs" / "tiny", tmp_path / "tiny")  # a copy: this test changes it
    root = tmp_path / "tiny"
    reads: list[Path] = []
    real = sweepreport.read_run
    monkeypatch.setattr(sweepreport, "read_run", lambda path: reads.append(path) or real(path))
    first = sweepreport.sweep_runs(root)
    assert len(first) == 8 and len(reads) == 8
    assert sweepreport.sweep_runs(root) == first and len(reads) == 8  # the same files: not read again
    cut = root / "runs" / "framework=brnes_epsilon=0.5_seed=1" / "summary.json"
    cut.write_text('{"status": "running"}')  # a run cut short (a resumed sweep reruns it)
    again = sweepreport.sweep_runs(root)
    assert len(reads) == 16 and [r.name for r in again] == [r.name for r in first if cut.parent.name != r.name]


def test_a_command_line_sweep_takes_run_options_as_its_base(tmp_path):
    r = sweep(
        *("--grid", "attack=liar,mimic", "--attackers", "0.4", "--agents", "4", "--episodes", "3", "--seeds", "1"),
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    assert "sweep: 2 runs (2 attack x 1 seed)" in r.stderr
    manifest = json.loads((tmp_path / "runs" / "sweep" / "sweep.json").read_text())
    assert manifest["runs"] == ["attack=liar_seed=1", "attack=mimic_seed=1"]
    cfg = read_run(tmp_path / "runs" / "sweep" / "runs" / "attack=mimic_seed=1").config
    assert (cfg.grid.agents, cfg.attack.fraction, cfg.attack.strategy, cfg.episodes) == (4, 0.4, "mimic", 3)


def test_run_sweep_writes_folders_as_results_come_and_stops_on_an_interrupt(tmp_path):
    spec = spec_from_dict({"episodes": 4, "seeds": 3, "base": {"scale": "small"}, "axes": {"weight": [0.5, 0.9]}}, "w")
    seen: list[str] = []

    def stop_after_two(result: dict[str, object]) -> None:
        seen.append(str(result["name"]))
        if len(seen) == 2:
            signal.raise_signal(signal.SIGINT)  # a Ctrl-C while the rest still run

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, tmp_path, workers=2, on_done=stop_after_two)
    cells, todo = prepare(spec, tmp_path)
    assert all(read_run(tmp_path / "runs" / name).complete for name in seen)
    assert len(todo) == len(cells) - len(seen) and not {c.name for c in todo} & set(seen)
