"""The report's verdicts (issue 12, item 4) and the figures a reader understands without the code (item 5)."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import run_config

from brnes.byzantine import choose_byzantine
from brnes.experiments.sweep import PRIVACY_EPSILONS, RunSpec, run_sweep
from brnes.records.figures import CHANCE_PERCENT, SpyRecord, draw_all, draw_fig6b
from brnes.records.inference import INFERENCE_EPSILONS, honest_target
from brnes.records.report import (
    CONTRADICTED,
    INCONCLUSIVE,
    SUPPORTED,
    collect,
    compare,
    format_seconds,
    table3_rows,
    verdict,
    write_report,
)
from brnes.simulator import Simulator

# --- the verdict rule, on hand-made numbers ---------------------------------------------------


def test_a_margin_interval_above_zero_is_supported():
    v, mean, ci = verdict([3.0, 4.0, 5.0])
    assert v == SUPPORTED and mean == 4.0 and mean - ci > 0


def test_a_margin_interval_below_zero_is_contradicted():
    assert verdict([-3.0, -4.0, -5.0])[0] == CONTRADICTED


def test_a_margin_interval_holding_zero_or_one_seed_is_inconclusive():
    assert verdict([-1.0, 1.0, 2.0])[0] == INCONCLUSIVE  # mean 0.67, interval +- 3.8
    assert verdict([5.0])[0] == INCONCLUSIVE  # one seed: no interval
    assert verdict([])[0] == INCONCLUSIVE
    # Two seeds that agree in sign but vary: t = 12.71 makes the interval wide (the quick preset's case).
    assert verdict([10.0, 100.0])[0] == INCONCLUSIVE


def test_a_comparison_pairs_the_seeds_both_sides_have_and_knows_which_way_is_better():
    brnes = {1: 100.0, 2: 200.0, 3: 300.0}
    rival = {1: 120.0, 2: 220.0, 3: 330.0, 4: 0.0}  # seed 4 has no partner: left out
    fewer = compare("case", ("BRNES", brnes), ("AdhocTD", rival), lower_is_better=True)
    assert fewer.seeds == 3 and fewer.verdict == SUPPORTED and fewer.margin == pytest.approx(70 / 3)
    more = compare("case", ("BRNES", brnes), ("AdhocTD", rival), lower_is_better=False)  # e.g. a reward
    assert more.verdict == CONTRADICTED
    same = compare("case", ("a", brnes), ("b", dict(brnes)), lower_is_better=True)
    assert same.verdict == INCONCLUSIVE and same.note == "identical in every seed"


def test_tg_shows_three_significant_digits_in_ms_below_a_second():
    assert format_seconds(0.00581, 0.00312) == "5.81 ± 3.12 ms"
    assert format_seconds(0.303, 0.2) == "303 ± 200 ms"
    assert format_seconds(11.52, 0.75) == "11.5 ± 0.8 s"
    assert format_seconds(552.4, 40.0) == "552 ± 40 s"


# --- why the small scale's 20 % rows can equal its 0 % rows -------------------------------------


def test_a_run_with_attackers_is_the_run_without_them_until_an_attacker_first_answers():
    # The paper's attacker answers only after an honest EGC (it has visited the state more often than the
    # asker, who asks only past 100 visits); until then it is an honest learner, and the run is the 0 % run.
    never = 0
    for seed in (1, 2, 3, 4, 5):
        clean = Simulator(run_config("small", "adhoctd", 0.0, episodes=100, seed=seed)).run()
        cfg = run_config("small", "adhoctd", 0.2, episodes=100, seed=seed)
        attacked = Simulator(cfg).run()
        (byzantine,) = np.flatnonzero(choose_byzantine(cfg))  # ceil(0.2 * 5) = 1 attacker
        answered = [e for e, m in enumerate(attacked) if m.advice_given[byzantine] > 0]
        same = [
            np.array_equal(a.steps, b.steps)
            and np.array_equal(a.dq_mean, b.dq_mean)
            and a.reward.tolist() == b.reward.tolist()
            for a, b in zip(clean, attacked, strict=True)
        ]
        if not answered:
            never += 1
            assert all(same), seed  # an attacker that never answers changes nothing, down to the advice counts
            assert [m.advice_given.tolist() for m in clean] == [m.advice_given.tolist() for m in attacked]
        else:
            assert all(same[: answered[0]]) and not same[answered[0]], (seed, answered[0])
    assert never >= 2  # seeds 1, 2 and 3: in 100 episodes the attacker never answers a request


# --- the report on a real small sweep -----------------------------------------------------------


def small_specs() -> list[RunSpec]:
    specs = []
    for fw in ("adhoctd", "darl", "brnes", "independent"):
        for fraction in (0.0, 0.3, 0.4):
            for seed in (1, 2):
                name = f"medium-att{round(fraction * 100):02d}-{fw}-s{seed}"
                specs.append(RunSpec(name, "table3", run_config("medium", fw, fraction, episodes=6, seed=seed)))
    for seed in (1, 2):
        name = f"small-att20-adhoctd-s{seed}"
        specs.append(RunSpec(name, "table3", run_config("small", "adhoctd", 0.2, episodes=6, seed=seed)))
    return specs


@dataclass(frozen=True)
class Sweep:
    folder: Path
    report: str


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Sweep:
    folder = tmp_path_factory.mktemp("report-sweep")
    run_sweep(small_specs(), folder, workers=2)
    return Sweep(folder, write_report([folder], folder / "report").read_text())


CLAIMS = (
    "Under attackers BRNES reaches the goal faster than AdhocTD",
    "Under attackers BRNES reaches the goal faster than DA-RL",
    "With no attackers AdhocTD (no LDP noise) is the fastest",
    "With no attackers BRNES outperforms DA-RL",
    "BRNES does better with a larger epsilon (less privacy, more utility)",
    "Convergence is faster with a larger epsilon",
    "BRNES converges faster than AdhocTD and DA-RL",
    "The inference attack succeeds less as epsilon falls (more privacy)",
    "Without LDP the attacker's success rate is over 70 %",
)


def test_the_report_states_its_rule_and_caveat_and_covers_every_claim(sweep):
    text = sweep.report
    print(text)
    assert "**supported**: the whole interval is above 0" in text and "**inconclusive**: the interval holds 0" in text
    assert "**Caveat: few episodes, few seeds.** Some cases here have 6 episodes" in text and "2 seeds" in text
    assert "the wall time of the authors' Python loop" in text and "the learning loop only" in text
    for claim in CLAIMS:
        assert f"### {claim}\n" in text, claim
    assert "Not judged: no runs to judge by (needs the privacy sweep" in text  # no privacy runs in this sweep
    # Each judged case has a verdict from the three.
    rows = re.findall(r"^\| medium, 40% attackers \|.*$", text, re.M)
    assert len(rows) == 2 and all(re.search(r"\*\*(supported|contradicted|inconclusive)\*\*", r) for r in rows)


def test_the_report_shows_tg_with_significant_digits_and_the_papers_tg_for_what_it_is(sweep):
    text = sweep.report
    row = next(line for line in text.splitlines() if line.startswith("| small | 20% | adhoctd |"))
    assert re.search(r"\| \d+(\.\d+)? ± \d+(\.\d+)? ms \|", row) and "0.00 ± 0.00" not in text
    assert row.endswith("| 3,125.1 s |") and "paper TG, whole loop, 1000 episodes" in text


def test_the_headline_ratios_carry_the_verdict_of_their_case(sweep):
    text = sweep.report
    for rival, label in (("adhoctd", "AdhocTD"), ("darl", "DA-RL")):
        head = re.search(rf"- {rival} / brnes: .*this case's verdict: (\w+) by steps, (\w+) by TG", text)
        assert head, rival
        section = text.split(f"### Under attackers BRNES reaches the goal faster than {label}\n")[1].split("###")[0]
        row = next(line for line in section.splitlines() if line.startswith("| medium, 40% attackers |"))
        assert f"**{head.group(1)}**" in row and row.rstrip(" |").endswith(head.group(2))


def test_the_report_names_attackers_that_never_answered(sweep):
    assert "## Attackers that never answered" in sweep.report
    assert "small, 20% attackers, adhoctd: the attackers answered no request in 2 of 2 seeds (1, 2)" in sweep.report
    rows = table3_rows(collect([sweep.folder]))
    small = next(r for r in rows if (r.scale, r.attackers) == ("small", 0.2))
    assert small.attacker_answers == 0


# --- figures: what a reader needs, inspected on the Figure objects -----------------------------


def _texts(fig) -> str:  # type: ignore[no-untyped-def]
    parts = [fig._suptitle.get_text() if fig._suptitle else "", fig._supxlabel.get_text() if fig._supxlabel else ""]
    return " ".join(parts)


def test_every_figure_has_a_title_labelled_axes_a_legend_and_a_note(sweep):
    runs = collect([sweep.folder])
    figures = draw_all(runs, table3_rows(runs), [])
    assert set(figures) == {
        "fig4_sg_reward_medium.png",
        "fig4_sg_reward_small.png",
        "fig5_convergence.png",
        "fig6a_tg.png",
        "fig3_heatmap.png",
    }  # no privacy sweep here (fig4e), no spies (fig6b)
    for name, fig in figures.items():
        assert fig._suptitle is not None and fig._suptitle.get_text().startswith("Fig. "), name
        assert fig._supxlabel is not None and fig._supxlabel.get_text(), name  # the note: what lines/bands/bars are
        plotted = [ax for ax in fig.axes if ax.lines or ax.patches or ax.images]
        assert plotted, name
        for ax in plotted:
            column = ax.get_shared_x_axes().get_siblings(ax)  # a column's panels: titled once, at the top
            assert any(a.get_title() for a in column), name
            if not ax.images:  # an x axis shared down a column is labelled once, at the bottom
                assert ax.get_ylabel(), (name, ax.get_title())
                assert any(a.get_xlabel() for a in ax.get_shared_x_axes().get_siblings(ax)), (name, ax.get_title())
        several = any(len([ln for ln in ax.lines if not ln.get_label().startswith("_")]) > 1 for ax in plotted)
        if several or name == "fig6a_tg.png":
            assert fig.legends or any(ax.get_legend() for ax in fig.axes), name


def test_fig4_has_one_reward_range_per_figure(sweep):
    runs = collect([sweep.folder])
    fig = draw_all(runs, table3_rows(runs), [])["fig4_sg_reward_medium.png"]
    reward = [ax for ax in fig.axes if ax.get_ylabel().startswith("reward")]
    assert len(reward) == 3 and len({ax.get_ylim() for ax in reward}) == 1
    assert [ax.get_title() for ax in fig.axes if ax.get_title()] == ["0% attackers", "30% attackers", "40% attackers"]
    assert "band: ±1 standard deviation over seeds" in _texts(fig)


def test_fig6a_is_tg_in_seconds_and_steps_with_whiskers_that_stay_on_the_axis_and_independent(sweep):
    runs = collect([sweep.folder])
    fig = draw_all(runs, table3_rows(runs), [])["fig6a_tg.png"]
    labels = {ax.get_ylabel() for ax in fig.axes}
    assert "TG (s), learning only" in labels and "TG in environment steps" in labels
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["AdhocTD", "DA-RL", "BRNES", "independent"]
    for ax in fig.axes:
        assert ax.get_yscale() == "linear" and ax.get_ylim()[0] == 0
        for collection in ax.collections:  # the whiskers
            for segment in collection.get_segments():
                assert min(y for _, y in segment) >= 0
    assert "95 % interval over seeds" in _texts(fig)


def test_fig3_compares_no_attackers_with_the_most_names_agents_marks_the_goal_and_has_a_colour_bar(sweep):
    runs = collect([sweep.folder])
    fig = draw_all(runs, table3_rows(runs), [])["fig3_heatmap.png"]
    panels = [ax for ax in fig.axes if ax.images]
    assert len(panels) == 20  # ten agents, at 0 % and at 40 %
    assert {ax.get_ylabel() for ax in panels if ax.get_ylabel()} == {"0% attackers", "40% attackers"}
    assert all(re.fullmatch(r"agent \d( \(Byzantine\))?", ax.get_title()) for ax in panels)
    assert sum("Byzantine" in ax.get_title() for ax in panels) == 4  # ceil(0.4 * 10) in the 40 % half
    assert all(ax.lines and ax.lines[0].get_label() == "goal" for ax in panels)
    colour_bars = [ax for ax in fig.axes if "visits" in ax.get_ylabel()]
    assert len(colour_bars) == 1
    assert "freeway" in _texts(fig) and "obstacles" in _texts(fig) and "goal (red star)" in _texts(fig)


def test_fig6b_has_every_epsilon_a_band_over_seeds_and_the_chance_line():
    spies = [
        SpyRecord(Path("."), eps, seed, "BRNES, small scale, 40% attackers", [10, 10, 10], [seed, 5, 3])
        for eps in INFERENCE_EPSILONS
        for seed in (1, 2)
    ]
    fig = draw_fig6b(spies)
    assert fig is not None
    (ax,) = fig.axes
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == [
        "non-LDP (2 seeds)",
        "eps=1 (2 seeds)",
        "eps=0.5 (2 seeds)",
        "eps=0.1 (2 seeds)",
        "eps=0.01 (2 seeds)",
        "chance (25 %)",
    ]
    chance = next(ln for ln in ax.lines if ln.get_label().startswith("chance"))
    assert set(chance.get_ydata()) == {CHANCE_PERCENT}
    assert len(ax.collections) == 5  # one band per setting
    assert "cumulative" in ax.get_ylabel() and "Cumulative success" in _texts(fig)
    assert ax.get_ylim() == (0, 100)


def test_the_inference_stage_covers_the_privacy_sweeps_epsilons_and_spies_on_honest_agents():
    assert set(INFERENCE_EPSILONS) == {*PRIVACY_EPSILONS, None}
    for seed in range(1, 6):
        mask = choose_byzantine(run_config("small", "brnes", 0.4, seed=seed))
        assert not mask[honest_target("small", seed)]
    assert choose_byzantine(run_config("small", "brnes", 0.4, seed=4))[
        0
    ]  # why not agent 0 always: seed 4's is Byzantine


def test_every_figure_is_written_as_a_png(sweep, tmp_path):
    report = write_report([sweep.folder], tmp_path).read_text()
    for name in ("fig4_sg_reward_medium", "fig4_sg_reward_small", "fig5_convergence", "fig6a_tg", "fig3_heatmap"):
        data = (tmp_path / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"![{name}]({name}.png)" in report
