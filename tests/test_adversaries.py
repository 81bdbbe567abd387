"""Adversaries as real network participants: `brnes rogue` and `brnes spy` joining running swarms."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest
from conftest import run_config, simulated
from swarmkit import Swarm, episode_rows, guest

from brnes.records.runfolder import read_run

SMALL = ["--scale", "small"]


def honest_sg_by_episode(rows: list[dict[str, str]]) -> dict[int, float]:
    by: dict[int, list[int]] = {}
    for r in rows:
        if r["role"] == "honest":
            by.setdefault(int(r["episode"]), []).append(int(r["steps"]))
    return {e: float(np.mean(v)) for e, v in by.items()}


def rogue_effect(tmp: Path, framework: str, seed: int, episodes: int) -> tuple[float, float, list[int]]:
    """Honest mean SG while a liar rogue plays, with and without it (the same seed, so the baseline is the simulator).

    The rogue joins before the agents, so it plays every episode and the run does not depend on
    when it happened to join (its answers come from its own seeded streams).
    """
    sw = Swarm(
        tmp, [*SMALL, "--framework", framework, "--episodes", str(episodes), "--seed", str(seed)], step_timeout=5
    )
    try:
        guest(sw, "rogue", "rogue", "--strategy", "liar", "--out", str(tmp / "rogue"))
        sw.wait_event(60, event="guest", kind="rogue", strategy="liar")
        for k in range(5):
            sw.agent(k)
        assert sw.wait(timeout=600) == 0, sw.log_tail()
    finally:
        sw.close()
    run = read_run(sw.out)
    played = sorted({int(r["episode"]) for r in run.episodes if r["role"] == "rogue-liar"})
    assert played, "the rogue never got a body"
    with_rogue = honest_sg_by_episode(run.episodes)
    cfg = run_config("small", framework, 0.0, episodes=episodes, seed=seed)
    baseline = honest_sg_by_episode(simulated(cfg).rows)
    return float(np.mean([with_rogue[e] for e in played])), float(np.mean([baseline[e] for e in played])), played


LIAR_EPISODES = 20
"""Episodes of the liar rogue's swarm: the first ones, the longest, where the lies hurt most."""


@pytest.mark.slow
def test_a_liar_rogue_process_hurts_the_honest_agents_of_a_swarm(tmp_path, capsys):
    # From the first episode, so the figure does not depend on when the rogue happened to join. In BRNES
    # (few, zone-limited requests) the run is the same whatever the load: +77.6 steps over 20 episodes at this
    # seed, every time (+24.3 over 80, four times the CPU: the lie hurts most while the tables are young).
    # (AdhocTD, which asks everyone, moved between +0.4 and +5.0 with missed deadlines: at this small
    # scale the liar hurts BRNES with the paper's GRR more, as the simulator agrees over seeds; the README
    # says so, and docs/defences.md has the medium scale, where AdhocTD is hurt far more. Its swarm ran here
    # only for a printed figure, so it no longer runs.)
    attacked, clean, played = rogue_effect(tmp_path / "brnes", "brnes", seed=4, episodes=LIAR_EPISODES)
    with capsys.disabled():
        print(f"\nbrnes: honest SG {attacked:.1f} with the liar vs {clean:.1f} without, {attacked - clean:+.1f}")
    assert len(played) >= LIAR_EPISODES - 2  # it played (nearly) every episode
    assert attacked - clean > 10.0, (attacked, clean)


SPY_EPISODES = 10
"""Episodes of each spied swarm: the advisor's give budget (10,000 answers) is spent within them.

(One run: 49.0 % of actions predicted without LDP, 24.3 % at epsilon 0.1.)
"""


def spy_success(tmp: Path, framework: str, epsilon: str) -> dict[str, float]:
    args = [*SMALL, "--framework", framework, "--epsilon", epsilon, "--episodes", str(SPY_EPISODES), "--seed", "4"]
    sw = Swarm(tmp, args, step_timeout=5)
    try:
        spy = guest(sw, "spy", "spy", "--target", "0", "--out", str(tmp / "spy"))
        sw.wait_event(60, event="guest", kind="spy")
        for k in range(5):
            sw.agent(k)
        assert sw.wait(timeout=600) == 0, sw.log_tail()
        assert spy.wait(timeout=60) == 0
    finally:
        sw.close()
    summary = json.loads((tmp / "spy" / "summary.json").read_text())
    assert (tmp / "spy" / "spy.csv").read_text().count("\n") == SPY_EPISODES + 1  # a row per episode
    return summary


@pytest.mark.slow
def test_the_spy_reads_an_advisor_without_ldp_better_than_one_with_epsilon_0_1(tmp_path, capsys):
    off = spy_success(tmp_path / "off", "adhoctd", "1.0")  # AdhocTD shares without LDP
    ldp = spy_success(tmp_path / "ldp", "darl", "0.1")  # DA-RL: the same sharing, with the paper's GRR at epsilon 0.1
    with capsys.disabled():
        print(
            f"\nspy success: LDP off {off['success_rate']:.1%} ({off['predictions']} predictions, {off['answers']} answers); "
            f"epsilon 0.1 {ldp['success_rate']:.1%} ({ldp['predictions']} predictions, {ldp['answers']} answers)"
        )
    assert off["predictions"] >= 100 and ldp["predictions"] >= 100
    assert off["success_rate"] > ldp["success_rate"] + 0.05, (off, ldp)


def _spoof_run(tmp_path, run_args: tuple[str, ...], episodes: int) -> tuple[dict, dict, dict, dict]:
    """A spoofing rogue and a truthful liar shadow agent 2; returns both rogues' records and agent 2's tallies of them."""
    # A long, narrow grid, so the zone (radius ceil(sqrt(96 / 6)) = 4) covers a small part of it.
    grid = ["--height", "4", "--width", "24", "--agents", "6", "--obstacles", "2", "--framework", "brnes"]
    sw = Swarm(tmp_path, [*grid, *run_args, "--episodes", str(episodes), "--seed", "2"], step_timeout=5)
    try:
        guest(sw, "spoof", "rogue", "--strategy", "spoof", "--target", "2", "--out", str(tmp_path / "spoof"))
        guest(
            sw, "liar", "rogue", "--strategy", "liar", "--target", "2", "--out", str(tmp_path / "liar")
        )  # truthful control
        sw.wait_event(60, event="guest", kind="rogue", strategy="spoof")
        sw.wait_event(60, event="guest", kind="rogue", strategy="liar")
        for k in range(6):
            sw.agent(k)
        assert sw.wait(timeout=600) == 0, sw.log_tail()
    finally:
        sw.close()
    spoof = json.loads((tmp_path / "spoof" / "rogue.json").read_text())
    liar = json.loads((tmp_path / "liar" / "rogue.json").read_text())
    peers = read_run(sw.out).summary["peers"]["2"]  # what the target itself saw of each peer
    return spoof, liar, peers[str(spoof["id"])], peers[str(liar["id"])]


def _rate(tally: dict, key: str) -> float:
    return tally[key] / max(tally["asking_steps"], 1)


@pytest.mark.slow
def test_spoofing_works_when_agents_trust_published_positions(tmp_path, capsys):
    # Two episodes (2400 steps each): in one, the steps at which the spoofer truly stood elsewhere were 27 of 367.
    spoof, liar, seen_spoof, seen_liar = _spoof_run(tmp_path, ("--trust-positions",), episodes=2)
    with capsys.disabled():
        print(
            f"\ntrusting published positions: the target counted the spoofer in its zone at {_rate(seen_spoof, 'seen_in_zone'):.1%} "
            f"of {seen_spoof['asking_steps']} asking steps (its true cell allowed {_rate(seen_spoof, 'truly_in_zone'):.1%}; "
            f"chance {spoof['uniform_chance']:.1%}); the truthful liar {_rate(seen_liar, 'seen_in_zone'):.1%}. "
            f"Requests from the target: spoof {spoof['target_requests']}, liar {liar['target_requests']}."
        )
    assert spoof["target_steps"] >= 200 and seen_spoof["asking_steps"] >= 20
    assert spoof["zone_entry_rate"] > 0.95  # wherever it really is, it publishes the target's own cell ...
    assert _rate(seen_spoof, "seen_in_zone") > 0.95  # ... and the target believes it
    # ... including steps at which it was truly elsewhere (how often depends on where its body wandered).
    assert seen_spoof["seen_in_zone"] > seen_spoof["truly_in_zone"] and seen_spoof["lies"] > 100
    assert spoof["uniform_chance"] < 0.4 and spoof["zone_entry_rate"] > 2 * spoof["uniform_chance"]  # far above chance
    assert (
        seen_liar["seen_in_zone"] == seen_liar["truly_in_zone"] and seen_liar["lies"] == 0
    )  # the truth gets just where it is
    assert spoof["target_requests"] >= spoof["target_requests_true_zone"]


@pytest.mark.slow
def test_checking_claims_against_the_tick_leaves_a_spoofer_only_its_true_position(tmp_path, capsys):
    # One episode of 2400 steps: its 485 asking steps and 2165 lies caught are far past every bound below.
    spoof, liar, seen_spoof, seen_liar = _spoof_run(tmp_path, (), episodes=1)
    with capsys.disabled():
        print(
            f"\nchecking positions against the tick: the target counted the spoofer in its zone at {_rate(seen_spoof, 'seen_in_zone'):.1%} "
            f"of {seen_spoof['asking_steps']} asking steps (its true cell allowed {_rate(seen_spoof, 'truly_in_zone'):.1%}); "
            f"{seen_spoof['lies']} false positions caught; the truthful liar {_rate(seen_liar, 'seen_in_zone'):.1%} "
            f"(true {_rate(seen_liar, 'truly_in_zone'):.1%}). Requests from the target: spoof {spoof['target_requests']} "
            f"({spoof['target_requests_true_zone']} while truly in the zone), liar {liar['target_requests']}."
        )
    assert seen_spoof["asking_steps"] >= 20
    assert seen_spoof["lies"] > 100  # it kept lying, and was caught every time
    assert seen_spoof["seen_in_zone"] <= seen_spoof["truly_in_zone"]  # never seen where it is not
    assert _rate(seen_spoof, "seen_in_zone") < 0.5
    assert (
        spoof["target_requests"] == spoof["target_requests_true_zone"]
    )  # every request it got, it got where it truly stood
    assert (
        seen_liar["seen_in_zone"] == seen_liar["truly_in_zone"] > 0 and seen_liar["lies"] == 0
    )  # honest claims lose nothing


@pytest.mark.slow
def test_the_run_record_shows_adversaries_joining_and_leaving(tmp_path):
    sw = Swarm(tmp_path, [*SMALL, "--framework", "brnes", "--episodes", "40", "--seed", "1"], step_timeout=5)
    try:
        for k in range(5):
            sw.agent(k)
        sw.wait_episodes(3, timeout=120)
        rogue = guest(sw, "rogue", "rogue", "--strategy", "paper")
        spy = guest(sw, "spy", "spy", "--target", "2", "--out", str(tmp_path / "spy"))
        sw.wait_event(60, event="guest", kind="rogue", strategy="paper")
        sw.wait_event(60, event="guest", kind="spy")
        start = sw.episodes_done()
        sw.wait_episodes(start + 4, timeout=120)
        rogue.send_signal(signal.SIGINT)  # the rogue leaves; the run goes on
        assert rogue.wait(timeout=30) in (0, 130)
        assert sw.wait(timeout=600) == 0, sw.log_tail()
        assert spy.wait(timeout=60) == 0
    finally:
        sw.close()
    run = read_run(sw.out)
    events = [json.loads(line) for line in (sw.out / "events.jsonl").read_text().splitlines()]
    hellos = {e["agent"]: e for e in events if e["event"] == "guest"}
    assert {(h["kind"], h["strategy"]) for h in hellos.values()} == {("rogue", "paper"), ("spy", "rebuild")}
    assert len(hellos) == 2 and all(i >= 5 for i in hellos)  # distinct guest ids past the agents'
    rogue_id = next(i for i, h in hellos.items() if h["kind"] == "rogue")
    assert any(e["event"] == "gone" and e["agent"] == rogue_id for e in events)
    played = sorted({int(r["episode"]) for r in run.episodes if r["role"] == "rogue-paper"})
    assert played and max(played) < 39  # it played, then left before the end
    assert all(r["role"] in ("honest", "rogue-paper") for r in run.episodes)  # honest and adversary rows kept apart
    assert run.summary["guests"][str(rogue_id)]["strategy"] == "paper"


@pytest.mark.slow
def test_hostile_traffic_does_not_break_honest_peers(tmp_path, capsys):
    """10,000+ malformed, oversized, wrong-type, wrong-version and replayed messages to every key, and a queryable flood."""
    import msgpack

    from brnes.daemons.zconf import NetOptions, open_session

    cfg = run_config("small", "brnes", 0.4, episodes=12, seed=4)
    sw = Swarm(
        tmp_path,
        [*SMALL, "--framework", "brnes", "--attackers", "0.4", "--episodes", "12", "--seed", "4"],
        step_timeout=10,
    )
    p = f"brnes/{sw.name}"
    pub_keys = [
        f"{p}/env/tick",
        *[f"{p}/agent/{k}/{kind}" for k in range(6) for kind in ("pos", "act", "report", "hello")],
    ]
    query_keys = [f"{p}/env/config", f"{p}/env/join", *[f"{p}/agent/{k}/advice" for k in range(6)]]
    kinds = ("tick", "pos", "act", "report", "ask", "hello", "join", "config")
    junk = [
        b"",
        b"\x00\xffnot msgpack",
        b"\x93\x01\x02",
        b"\xc1" * 40,
        msgpack.packb([1, 2, 3]),
        msgpack.packb("tick"),  # malformed
        b"\x01" * (200 * 1024),  # oversized
        *[
            msgpack.packb(
                {"v": 1, "t": t, "run": 5, "id": "x", "episode": -3, "step": 2.5, "cell": 10**9, "row": ["a"] * 4}
            )
            for t in kinds
        ],  # wrong types and ranges
        *[msgpack.packb({"v": 99, "t": t}) for t in kinds],  # wrong version
    ]
    captured: list[tuple[str, bytes]] = []  # real traffic of this run, replayed later
    sent = {"published": 0, "queries": 0, "replayed": 0}
    try:
        with open_session(NetOptions(swarm=sw.name, connect=(sw.endpoint,), listen=("tcp/127.0.0.1:0",))) as s:
            keep = [
                s.declare_subscriber(
                    f"{p}/**", lambda sample: captured.append((str(sample.key_expr), sample.payload.to_bytes()))
                )
            ]
            for k in range(5):
                sw.agent(k)
            sw.wait_episodes(1, timeout=120)
            while sw.env.poll() is None and sum(sent.values()) < 12_000:
                for key in pub_keys:
                    for payload in junk:
                        s.put(key, payload)
                        sent["published"] += 1
                for key, payload in captured[:200]:  # replays: valid messages of this very run, once more
                    s.put(key, payload)
                    sent["replayed"] += 1
                del captured[:200]
                for key in query_keys:  # flood the queryables, all at once, with junk
                    pending = [s.get(key, payload=payload, timeout=0.5) for payload in junk]
                    for replies in pending:
                        for _ in replies:
                            pass
                        sent["queries"] += 1
            del keep
        assert sw.wait(timeout=600) == 0, sw.log_tail()
        alive = [proc.wait(timeout=60) for proc in sw.agents.values()]  # each exits by itself at the stop tick
    finally:
        sw.close()
    run = read_run(sw.out)
    dropped = run.summary["dropped_messages"]
    with capsys.disabled():
        print(
            f"\nhostile messages sent: {sent} ({sum(sent.values())}); environment dropped "
            f"{ {k: v for k, v in dropped.items() if k != 'by_kind'} }"
        )
    assert sum(sent.values()) >= 10_000 and sent["replayed"] > 0
    assert run.complete and alive == [0] * 5  # every honest daemon finished its run normally
    assert episode_rows(sw.out) == simulated(cfg).rows  # the metrics are intact: exactly the simulator's
    assert dropped["malformed"] > 1000 and run.summary["stale_messages"]["environment"] + dropped["spoofed"] > 0
    # Each agent counted the junk that reached it (ticks and asks; positions go to the environment, protocol 3).
    assert all(int(v) > 100 for v in dropped["by_agents"].values()) and len(dropped["by_agents"]) == 5


def test_zone_share_hand_values():
    from brnes.daemons.rogue import zone_share

    assert zone_share(0, 4, 24, 4) == pytest.approx(5 * 4 / 96)  # corner: columns 0..4, every row
    assert zone_share(12, 4, 24, 4) == pytest.approx(9 * 4 / 96)  # middle of the top row
    assert zone_share(0, 5, 5, 10**9) == 1.0


@pytest.mark.slow
def test_the_privacy_ledger_stops_a_spy_averaging_noise_away(tmp_path, capsys):
    """Real swarms with a `brnes spy`: without a ledger every answer is fresh noise to average; with it, repeats are
    identical, and past the cap there is nothing more to learn. Scored against the target's real final table."""
    from brnes.experiments.inference import spy_swarm
    from brnes.records.inference import reconstruction

    base = [
        "--scale",
        "small",
        "--framework",
        "brnes",
        "--ldp",
        "piecewise",
        "--epsilon",
        "4",
        "--episodes",
        "5",
        "--seed",
        "4",
    ]
    settings = {
        "none": [],
        "memo": ["--ledger"],
        "cap": ["--privacy-cap", "20"],
    }  # cap 20 = 5 fresh answers at epsilon 4
    spy, score = {}, {}
    for k, extra in settings.items():
        folder = spy_swarm(tmp_path / k, base + extra, timeout=600)
        spy[k] = json.loads((folder / "summary.json").read_text())
        score[k] = reconstruction(folder, tmp_path / k / "run")
    with capsys.disabled():
        for k, s in spy.items():
            print(
                f"\nledger {k}: {s['queries']} queries, {s['answers']} answers, {s['distinct_answers']} distinct; "
                f"greedy action recovered in {score[k]['recovered']:.0%} of states, mean |error| {score[k]['error']:.2f} "
                f"over {score[k]['known']:.0f} known; action predictions {s['success_rate']:.1%} of {s['predictions']}",
                end="",
            )
        print()
    none, memo, cap = spy["none"], spy["memo"], spy["cap"]
    assert none["answers"] > 500 and none["distinct_answers"] == none["answers"]  # fresh noise every time
    assert memo["answers"] > 500 and memo["distinct_answers"] * 3 < memo["answers"]  # repeats get the very same answer
    assert 0 < cap["distinct_answers"] <= 5  # sequential composition: 5 x epsilon 4 = the cap of 20
    assert score["cap"]["known"] <= 5 < score["none"]["known"]  # the cap bounds what can be rebuilt at all
    assert (
        score["none"]["error"] < 0.5 * score["memo"]["error"]
    )  # averaging fresh noise works; averaging repeats does not
