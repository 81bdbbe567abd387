"""Issue 17's rules as a real swarm: processes equal the simulator, and a live liar's reputation falls in the record."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import simulated
from swarmkit import Swarm, episode_rows, guest, why_rows_differ

from brnes.runoptions import RunOptions

# The medium table's best configurations (docs/sharing.md), at the small scale so that a swarm runs in seconds:
# the novice rule in BRNES's zone with trust, and the novice rule for 100 visits asking everyone (--ask-all),
# unrationed answers and a stricter TD judgement.
BEST = ["--framework", "brnes", "--ldp", "none", "--ask-rule", "novice", "--trust"]
ALL = [*BEST, "--novice-visits", "100", "--ask-all", "--give-budget", "1000000", "--trust-scale", "2.5"]
ALL_OPTIONS = {"novice_visits": 100, "ask_all": True, "give_budget": 1_000_000, "trust_scale": 2.5}
# The configuration that met issue 17's targets (docs/sharing.md): Da Silva et al.'s rules, asking longer
# (v_a = 0.2), everyone asked, neither asks nor answers rationed, trust with the stricter TD judgement.
ADHOC_ALL = [
    *("--framework", "brnes", "--ldp", "none", "--ask-rule", "adhoc", "--ask-param", "0.2", "--give-rule"),
    *("adhoc-visit", "--give-param", "0.4", "--ask-all", "--give-budget", "1000000", "--ask-budget", "10000000"),
    *("--trust", "--trust-scale", "2.5"),
]
ADHOC_ALL_OPTIONS = {
    "ask_rule": "adhoc",
    "ask_param": 0.2,
    "give_rule": "adhoc-visit",
    "give_param": 0.4,
    "ask_all": True,
    "give_budget": 1_000_000,
    "ask_budget": 10_000_000,
    "trust_scale": 2.5,
}


def events(run: Path) -> list[dict[str, object]]:
    return [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines() if line.strip()]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("rules", "options"),
    [
        (
            [*BEST, "--give-rule", "adhoc-visit", "--give-param", "0.4", "--attack", "turncoat"],
            {"give_rule": "adhoc-visit", "give_param": 0.4, "attack": "turncoat"},
        ),
        ([*ALL, "--attack", "liar"], {**ALL_OPTIONS, "attack": "liar"}),
        ([*ADHOC_ALL, "--attack", "mimic"], {**ADHOC_ALL_OPTIONS, "attack": "mimic"}),
        (
            [*BEST[:-3], "--ask-rule", "adhoc", "--give-rule", "adhoc-td", "--trust", "--attack", "paper"],
            {"ask_rule": "adhoc", "give_rule": "adhoc-td", "attack": "paper"},
        ),
    ],
    ids=["adhoc-visit-turncoat", "ask-all-liar", "adhoc-all-mimic", "adhoc-td-paper"],
)
def test_a_swarm_with_the_new_ask_give_and_trust_rules_equals_the_simulator(tmp_path, rules, options):
    """Coins (AdHocVisit's and AdHocTD's give rules, the adhoc ask rule), the novice ask rule, asking everyone,
    reputations, the paper's attackers, turncoats, liars or mimics: processes == simulator."""
    args = ["--scale", "small", *rules, "--attackers", "0.4", "--turn-episode", "8", "--episodes", "20", "--seed", "5"]
    sw = Swarm(tmp_path, args, step_timeout=10)
    try:
        for k in range(5):
            sw.agent(k)
        assert sw.wait(timeout=600) == 0, sw.log_tail()
    finally:
        sw.close()
    fixed: dict[str, object] = {"framework": "brnes", "ldp": "none", "ask_rule": "novice", "trust": True}
    run = {**fixed, "attackers": 0.4, "turn_episode": 8, "episodes": 20, "seed": 5, **options}
    cfg = RunOptions(scale="small", **run).to_config()  # type: ignore[arg-type]
    rows = episode_rows(sw.out)
    assert sum(int(r["deadline_misses"]) for r in rows) == 0
    assert sum(int(r["advice_received"]) for r in rows) > 0
    assert rows == simulated(cfg).rows, why_rows_differ(sw.out, simulated(cfg).rows)
    reputations = [e for e in events(sw.out) if e["event"] == "reputation"]
    assert {int(str(e["episode"])) for e in reputations} == set(range(20))  # every episode, in the run record


@pytest.mark.slow
@pytest.mark.parametrize(
    ("rules", "strict"),
    [(BEST, False), (ALL, True), (ADHOC_ALL, False)],
    ids=["novice-zone", "novice-all", "adhoc-all"],
)
def test_a_live_liar_rogues_reputation_falls_in_the_run_record(tmp_path, capsys, rules, strict):
    """A `brnes rogue --strategy liar` joins first; every honest agent's reputation of it falls below the threshold.

    With the default TD scale the honest peers stay trusted on average. The stricter ``--trust-scale 2.5`` of the
    novice-all configuration drops some honest peers too (docs/sharing.md: mean 0.76 after these 15 episodes), so
    there the honest peers' mean reputation is only checked to stay far above the liar's.
    """
    episodes = 15  # the liar is below the threshold from the first episode on (30 took twice the CPU)
    sw = Swarm(tmp_path, ["--scale", "small", *rules, "--episodes", str(episodes), "--seed", "4"], step_timeout=10)
    try:
        guest(sw, "rogue", "rogue", "--strategy", "liar")
        sw.wait_event(60, event="guest", kind="rogue", strategy="liar")
        for k in range(5):
            sw.agent(k)
        assert sw.wait(timeout=600) == 0, sw.log_tail()
    finally:
        sw.close()
    record = events(sw.out)
    rogue = next(int(str(e["agent"])) for e in record if e["event"] == "guest" and e.get("kind") == "rogue")
    by_episode: dict[int, list[float]] = {}
    honest_by_episode: dict[int, list[float]] = {}
    for e in record:
        if e["event"] != "reputation":
            continue
        of = e["of"]
        assert isinstance(of, dict)
        episode = int(str(e["episode"]))
        if str(rogue) in of:
            by_episode.setdefault(episode, []).append(float(of[str(rogue)]))
        honest_by_episode.setdefault(episode, []).extend(float(v) for k, v in of.items() if int(k) != rogue)
    assert by_episode, "no agent ever judged the rogue"
    last = max(by_episode)
    rogue_curve = {ep: float(np.mean(v)) for ep, v in sorted(by_episode.items())}
    with capsys.disabled():
        shown = ", ".join(f"{ep}: {r:.3f}" for ep, r in list(rogue_curve.items())[:: max(1, len(rogue_curve) // 8)])
        honest = float(np.mean(honest_by_episode[last]))
        print(f"\nthe liar rogue's mean reputation by episode: {shown}; honest peers' at the end {honest:.3f}")
    threshold, prior = RunOptions().trust_threshold, RunOptions().trust_prior
    assert max(by_episode[last]) < threshold  # every honest agent has dropped it
    assert rogue_curve[last] < prior  # ... its reputation fallen from the prior it started at
    if strict:
        assert np.mean(honest_by_episode[last]) > 3 * rogue_curve[last]  # ... far below its honest peers'
    else:
        assert np.mean(honest_by_episode[last]) > threshold  # ... and still trusts its honest peers
