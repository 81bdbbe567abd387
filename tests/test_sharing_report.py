"""The sharing report's rows, verdicts, targets and the large stage's spec, on runs made up by hand."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

from swarmkit import BRNES

from brnes.experiments.spec import read_spec
from brnes.records.sharing import CONTROL, best_rows, row_of, table_lines, tables, target_lines, verdict
from brnes.records.sweepreport import SweepRun, sweep_runs
from brnes.runoptions import RunOptions

ROOT = Path(__file__).resolve().parent.parent


def run(sg: float, seed: int, **options: object) -> SweepRun:
    cfg = RunOptions(scale="medium", episodes=10, seed=seed, **options).to_config()  # type: ignore[arg-type]
    return SweepRun(f"r{sg}-{seed}", "", {}, seed, cfg, sg, 0.0, 0.0, 0.0)


def test_rows_name_the_rules_the_mechanism_and_trust():
    assert row_of(RunOptions(framework="independent").to_config()) == CONTROL
    assert row_of(RunOptions(framework="darl").to_config()) == "darl (paper)"
    novice = RunOptions(framework="brnes", ldp="none", ask_rule="novice", trust=True).to_config()
    assert row_of(novice) == "novice none trust"
    private = RunOptions(framework="brnes", ldp="laplace", epsilon=4.0, ask_rule="adhoc", give_rule="adhoc-visit")
    assert row_of(private.to_config()) == "adhoc+adhoc-visit laplace e=4"
    wide = RunOptions(framework="brnes", ldp="none", ask_rule="novice", novice_visits=100, ask_all=True, trust=True)
    assert row_of(wide.to_config()) == "novice100-all none trust"
    strict = RunOptions(framework="brnes", ldp="piecewise", epsilon=4.0, ask_rule="novice", ask_all=True, trust=True)
    assert (
        row_of(RunOptions(**{**vars(strict), "trust_scale": 2.5}).to_config()) == "novice-all piecewise e=4 trust/2.5"
    )
    assert row_of(RunOptions(framework="adhoctd", ask_rule="novice", ask_all=True).to_config()) == "adhoctd novice none"
    eager = RunOptions(framework="brnes", ldp="none", ask_rule="adhoc", ask_param=0.15, give_rule="adhoc-visit")
    assert row_of(RunOptions(**{**vars(eager), "ask_all": True}).to_config()) == "adhoc0.15-all+adhoc-visit none"


def test_verdicts_need_the_intervals_apart():
    assert verdict((20.0, 1.0), (25.0, 2.0)) == "better"
    assert verdict((23.5, 1.0), (25.0, 2.0)) == "tie"
    assert verdict((30.0, 1.0), (25.0, 2.0)) == "worse"


def test_the_table_and_its_targets_say_met_or_not_with_the_figures():
    control = [run(v, s, framework="independent") for s, v in enumerate([25.0, 26.0, 24.0], 1)]
    good = [run(v, s, framework="brnes", ldp="none", ask_rule="novice") for s, v in enumerate([18.0, 19.0, 18.5], 1)]
    near = [run(v, s, framework="brnes", ldp="none", ask_rule="adhoc") for s, v in enumerate([22.0, 23.0, 22.5], 1)]
    [t] = tables(control + good + near)
    lines = table_lines(t)
    assert lines[2].startswith("| independent | 25.0 +- 2.5 |")
    assert "| novice none | 18.5 +- 1.2 better | 1 of 1 |" in lines
    assert "| adhoc none | 22.5 +- 1.2 tie | 0 of 1 |" in lines  # 23.7 reaches into the control's 22.5
    assert best_rows(t, 2) == ["novice none", "adhoc none"]
    [target] = [x for x in target_lines([t]) if "no LDP" in x]
    assert "met: `novice none` 18.5 +- 1.2 against 25.0 +- 2.5, 26.0 % fewer steps, verdict better" in target
    near_only = [
        run(v, s, framework="brnes", ldp="none", ask_rule="adhoc") for s, v in enumerate([22.0, 23.0, 22.5], 1)
    ]
    [t2] = tables(control + near_only)
    [target2] = [x for x in target_lines([t2]) if "no LDP" in x]
    assert "not met: `adhoc none`" in target2 and "10.0 % fewer steps" in target2


def sharing_benchmark():  # type: ignore[no-untyped-def]
    spec_path = ROOT / "benchmarks" / "sharing.py"
    module_spec = importlib.util.spec_from_file_location("sharing_benchmark", spec_path)
    assert module_spec is not None and module_spec.loader is not None
    bench = importlib.util.module_from_spec(module_spec)
    sys.modules["sharing_benchmark"] = bench
    module_spec.loader.exec_module(bench)
    return bench


def test_the_reputation_figures_tell_liars_from_honest_advisors_after_five_episodes():
    [head, after] = sharing_benchmark().reputations("liar", range(1, 2), (5,))
    assert head.startswith("40 % liar: honest advisees' reputation of honest | liar advisors")
    honest, liars = after.split(": ", 1)[1].split(" | ")
    assert liars.endswith("(0% trusted)") and float(liars.split()[0]) < 0.5 < float(honest.split()[0])


def test_the_large_stage_spec_runs_the_control_the_paper_and_the_best_rows(tmp_path):
    bench = sharing_benchmark()
    best = [
        RunOptions(framework="brnes", ldp="none", ask_rule="novice", trust=True).to_config(),
        RunOptions(
            framework="brnes", ldp="laplace", epsilon=16.0, ask_rule="adhoc", give_rule="adhoc-visit"
        ).to_config(),
        RunOptions(
            framework="brnes", ldp="none", ask_rule="novice", ask_all=True, give_budget=10**6, trust_scale=2.5
        ).to_config(),
    ]
    path = tmp_path / "sharing-large.toml"
    path.write_text(bench.large_spec(best, 5, 1000, "sharing-large"))
    spec = read_spec(path)
    cells = spec.cells()
    assert len(cells) == (4 + 3) * 5
    configs = {row_of(c.config) for c in cells}
    assert configs == {
        CONTROL,
        "adhoctd (paper)",
        "darl (paper)",
        "brnes (paper)",
        "novice none trust",
        "adhoc+adhoc-visit laplace e=16",
        "novice-all none",
    }
    assert all(c.config.grid.width == 30 and c.config.attack.fraction == 0 for c in cells)
    wide = [c.config.sharing for c in cells if row_of(c.config) == "novice-all none"]
    assert all(s.ask_all and s.give_budget == 10**6 and s.trust_scale == 2.5 for s in wide) and len(wide) == 5


def test_a_large_folder_of_another_medium_table_is_refused_naming_it_not_out(tmp_path):
    from brnes.experiments.sweep import prepare

    bench = sharing_benchmark()
    novice = RunOptions(framework="brnes", ldp="none", ask_rule="novice", trust=True).to_config()
    adhoc = RunOptions(framework="brnes", ldp="none", ask_rule="adhoc", give_rule="adhoc-visit").to_config()
    large = tmp_path / "sharing-large"
    held = bench.large_spec([novice], 2, 10, large.name)
    prepare(read_spec_text(tmp_path, held), large)  # a large stage of an earlier medium table
    assert bench.large_stage_mismatch(large, held) is None  # the same rows: resumed
    said = bench.large_stage_mismatch(large, bench.large_spec([adhoc], 2, 10, large.name))
    assert said is not None and said.startswith(f"{large} holds the large stage of another medium table")
    assert "--out" not in said and "move it away" in said


def read_spec_text(folder: Path, text: str):  # type: ignore[no-untyped-def]
    path = folder / "spec.toml"
    path.write_text(text)
    return read_spec(path)


def test_a_sweep_without_the_control_gets_its_table_and_says_what_it_lacks(tmp_path):
    """An exploration sweep of a few rows and no ``independent`` is reported (it was an internal error: min() of nothing)."""
    (tmp_path / "spec.toml").write_text(
        'name = "explore"\nreport = "sharing"\nseeds = 1\nepisodes = 2\n'
        'base = { framework = "brnes", ldp = "none", agents = 3 }\naxes = { ask_rule = ["adhoc", "novice"] }\n'
    )
    r = subprocess.run(
        [*BRNES, "sweep", "spec.toml", "--workers", "1"], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    report = (tmp_path / "runs" / "explore" / "sharing.md").read_text()
    assert "| adhoc none | " in report and "| novice none | " in report
    assert "No `independent` runs at 5x5, 3 agents: no verdicts, targets or best rows" in report
    [t] = tables(sweep_runs(tmp_path / "runs" / "explore"))
    assert best_rows(t) == []


def test_the_large_stage_takes_the_rows_named_for_it_once_whatever_their_rank(tmp_path):
    """``best_configurations(also=...)``: the medium table's best, then the rows designed for the large scale."""
    from brnes.records.sharing import best_configurations

    (tmp_path / "spec.toml").write_text(
        'name = "pick"\nreport = "sharing"\nseeds = 1\nepisodes = 2\nbase = { agents = 3, ldp = "none" }\n'
        '[[grid]]\nlabel = "c"\nbase = { framework = "independent" }\n'
        '[[grid]]\nlabel = "r"\nbase = { framework = "brnes" }\naxes = { ask_rule = ["adhoc", "novice"] }\n'
        '[[grid]]\nlabel = "x"\nbase = { framework = "brnes", ask_rule = "adhoc", ask_param = 0.2, ask_all = true }\n'
    )
    r = subprocess.run(
        [*BRNES, "sweep", "spec.toml", "--workers", "1"], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0, r.stderr
    root = tmp_path / "runs" / "pick"
    [t] = tables(sweep_runs(root))
    named = "adhoc0.2-all none"
    best = [row_of(c) for c in best_configurations(root, 1)]
    assert best[0] == best_rows(t, 1)[0] and len(best) == len(set(best)) <= 2 and named not in best
    wider = [row_of(c) for c in best_configurations(root, 1, also=(named, best[0], "no such row"))]
    assert wider == [*best, named]  # once, after the best, and a row the table lacks is skipped


def test_the_rows_named_for_the_large_stage_are_rows_of_the_sharing_preset():
    from brnes.experiments.spec import load_preset

    bench = sharing_benchmark()
    rows = {row_of(c.config) for c in load_preset("sharing").cells()}
    assert set(bench.LARGE_ROWS) <= rows
    assert row_of(bench.ADHOC_ALL_RUN.to_config()) == bench.ADHOC_ALL_LABEL in bench.LARGE_ROWS
