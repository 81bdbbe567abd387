"""The daemons' shared machinery: the inbound checks, the monitor, a spy's stop on SIGTERM, settings errors at join."""

from __future__ import annotations

import csv
import logging
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import msgpack
import numpy as np
import pytest
from swarmkit import BRNES, Swarm

from brnes.daemons import protocol as p
from brnes.daemons.counters import Counters
from brnes.daemons.inbound import Inbound, StepActs
from brnes.daemons.monitor import SwarmMonitor
from brnes.daemons.zconf import LOWEST_PICKED_PORT, NetOptions, ephemeral_ports, free_tcp_port, open_session
from brnes.records import events as ev
from brnes.records.events import read_events
from brnes.records.guest import read_guest_summary
from brnes.records.layout import GuestLayout
from brnes.records.runfolder import STATUS_INTERRUPTED

KEYS = p.Keys("unit")
LIM = p.Limits(agents=6, cells=25, episodes=10, max_steps=50)
RUN = "run-a"


def metrics() -> dict[str, float]:
    return {**{k: 0 for k in p.REPORT_FIELDS_INT}, **{k: 0.0 for k in p.REPORT_FIELDS_FLOAT}}


def tick(run: str, n: int = LIM.agents) -> p.Tick:
    """A valid step tick of ``run`` for ``n`` bodies."""
    return p.Tick(
        run=run,
        episode=0,
        step=1,
        phase=p.PHASE_STEP,
        members=[0, 1],
        cells=[0] * n,
        done=[False] * n,
        obstacles=[],
        freeways=[],
        last=None,
        final=False,
        deadline_ms=1000,
    )


def test_inbound_accepts_valid_messages_and_counts_every_drop_by_reason(caplog):
    inbound = Inbound(KEYS, LIM, RUN)
    pos = p.Position(RUN, 2, 0, 1, 7, False)
    # Valid: a position on its sender's own key, a tick (its key names no agent), an ask read off a query (no key).
    assert inbound.read("pos", p.Position.decode, pos.encode(), KEYS.position(2)) == pos
    assert inbound.read("tick", p.Tick.decode, tick(RUN).encode(), KEYS.tick) == tick(RUN)
    ask = p.Ask(RUN, 3, 0, 1, 4, 0)
    assert inbound.read("ask", p.Ask.decode, ask.encode()) == ask
    assert inbound.counters.total == 0

    with caplog.at_level(logging.WARNING, logger="brnes.net"):
        # Malformed: not msgpack, the wrong type, an id past the run's bodies, an oversized message.
        for junk in (
            b"\x00\xffnot msgpack",
            p.encode("act", run=RUN),
            p.Position(RUN, 99, 0, 1, 7, False).encode(),
            b"\x01" * 70_000,
        ):
            assert inbound.read("pos", p.Position.decode, junk, KEYS.position(2)) is None
        # Of another run.
        assert (
            inbound.read("pos", p.Position.decode, p.Position("run-b", 2, 0, 1, 7, False).encode(), KEYS.position(2))
            is None
        )
        assert inbound.read("tick", p.Tick.decode, tick("run-b").encode(), KEYS.tick) is None
        # Spoofed: agent 3's id on agent 2's key; an advice whose advisor is not the replier.
        assert (
            inbound.read("pos", p.Position.decode, p.Position(RUN, 3, 0, 1, 7, False).encode(), KEYS.position(2))
            is None
        )
        advice = p.Advice(RUN, 2, 0, 1, [0.0, 1.0, 2.0, 3.0]).encode()
        assert inbound.read("advice", p.Advice.decode, advice, KEYS.advice(1)) is None
        assert inbound.read("advice", p.Advice.decode, advice, KEYS.advice(2)) is not None
        # Many more malformed ones of one kind: only the first few are logged one by one.
        for _ in range(20):
            inbound.read("report", p.Report.decode, msgpack.packb({"v": 1, "t": "report", "run": RUN}), KEYS.report(1))

    c = inbound.counters
    assert (c.malformed, c.wrong_run, c.spoofed, c.stale, c.replayed) == (24, 2, 2, 0, 0)
    assert c.by_kind == {"pos": 4, "report": 20} and c.total == 28
    assert c.as_dict() == {
        "malformed": 24,
        "wrong_run": 2,
        "stale": 0,
        "spoofed": 2,
        "replayed": 0,
        "future": 0,
        "overflow": 0,
        "by_kind": c.by_kind,
    }
    logged = [r.getMessage() for r in caplog.records]
    assert sum("malformed report" in m for m in logged) == 5  # the first five of that kind, then quiet
    assert sum("malformed pos" in m for m in logged) == 4 and sum("wrong-run" in m for m in logged) == 2
    assert sum("spoofed" in m for m in logged) == 2


def test_counters_shared_by_two_inbound_checks_and_the_run_set_later():
    counters = Counters()
    before, after = Inbound(KEYS, LIM, "", counters), Inbound(KEYS, LIM, RUN, counters)
    assert before.read("tick", p.Tick.decode, tick(RUN).encode(), KEYS.tick) is None  # not joined yet: no run is ours
    before.run = RUN
    assert before.read("tick", p.Tick.decode, tick(RUN).encode(), KEYS.tick) is not None
    assert after.read("tick", p.Tick.decode, b"", KEYS.tick) is None
    assert (counters.wrong_run, counters.malformed) == (1, 1)


# -- real processes ---------------------------------------------------------------------------------


def guest_command(sw: Swarm, *args: str) -> list[str]:
    """``brnes <args>`` joining ``sw`` from loopback."""
    return [*BRNES, *args, "--swarm", sw.name, "--connect", sw.endpoint, "--listen", "tcp/127.0.0.1:0"]


def test_the_environment_keeps_only_the_awaited_steps_first_act_per_sender():
    counters = Counters()
    acts = StepActs(counters)
    act = lambda agent, episode, step, action=1: p.Act(RUN, agent, episode, step, action)  # noqa: E731
    acts.put(act(0, 0, 0))  # before any step is awaited: nobody waits for it
    acts.expect(3, 5)
    for step in range(5):  # replays of the past, thousands of them: each dropped on arrival, none kept
        for _ in range(200):
            acts.put(act(0, 3, step, 2))
    for _ in range(50):
        acts.put(act(1, 3, 6))  # from the future
        acts.put(act(1, 4, 0))
    acts.put(act(0, 3, 5, action=3))  # agent 0's real act ...
    acts.put(act(0, 3, 5, action=0))  # ... then a replay of another: the first one counts
    acts.put(act(2, 3, 5, action=1))
    assert acts.wait({0, 2}, time.monotonic() + 5, alive=lambda: {0, 2}) == {0: 3, 2: 1}
    assert (counters.stale, counters.future) == (1 + 1000 + 1, 100)
    assert len(acts._got) == 2  # held: one per sender of the awaited step, whatever came
    # An agent that died is not waited for until the deadline; one that is alive and silent is.
    t0 = time.monotonic()
    assert acts.wait({0, 1, 2}, t0 + 30, alive=lambda: {0, 2}) == {0: 3, 2: 1}
    assert time.monotonic() - t0 < 29  # it stopped at the first check of who is alive, not at the deadline
    acts.expect(3, 6)  # the next step: nothing of the last one is kept
    assert acts.wait({0}, time.monotonic() + 0.3, alive=lambda: {0}) == {}


@pytest.fixture(scope="module")
def lone_env(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Swarm]:
    """An environment with no agent yet (it waits for them): enough to join, ask for the config, get refused."""
    sw = Swarm(
        tmp_path_factory.mktemp("lone"),
        ["--scale", "small", "--episodes", "5", "--seed", "1"],
        env_args=("--join-timeout", "600"),
    )
    try:
        sw.wait_event(60, event=ev.ENV_UP)
        yield sw
    finally:
        sw.close()


def test_the_monitor_drops_and_counts_bad_messages(lone_env: Swarm):
    sw = lone_env
    net = NetOptions(swarm=sw.name, connect=(sw.endpoint,), listen=("tcp/127.0.0.1:0",))
    with SwarmMonitor(net, join_timeout=30) as monitor, open_session(net) as hostile:
        keys, run = p.Keys(sw.name), monitor.view.run
        other_run = tick("not-this-run", monitor.lim.agents)
        spoofed = p.Report(run=run, agent=2, episode=0, role="honest", metrics=metrics())
        deadline = time.monotonic() + 60
        c = monitor.counters
        while not (c.malformed and c.wrong_run and c.spoofed):  # until the links are up and each kind has arrived
            assert time.monotonic() < deadline, c
            hostile.put(keys.tick, b"\x00\xffnot msgpack")
            hostile.put(keys.tick, other_run.encode())
            hostile.put(keys.report(1), spoofed.encode())  # agent 2's report on agent 1's key
            time.sleep(0.1)
        with monitor.lock:
            assert monitor.view.tick is None and monitor.view.reports == {}  # none of it reached the view
        assert c.by_kind.get("tick", 0) >= 1 and c.stale == 0


def test_a_spoof_rogue_with_a_target_outside_the_run_is_a_one_line_settings_error(
    lone_env: Swarm, kernels_cached: None
):
    sw = lone_env
    r = subprocess.run(
        guest_command(sw, "rogue", "--strategy", "spoof", "--target", "42"), capture_output=True, text=True, timeout=120
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1, r.stderr
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    # The library's SettingsError names the field (target); the CLI says it as a flag.
    assert lines[0] == "error: --target: spoof needs the id of an agent to shadow (0..4), got 42", r.stderr
    assert not [
        e for e in read_events(sw.out / "events.jsonl") if e["event"] == ev.GUEST_ID
    ]  # no guest slot taken for it


def test_sigterm_stops_a_spy_cleanly_with_its_record(tmp_path: Path):
    # AdhocTD: its EGC answers a spy (no visits) from the first visits on, so there is something to rebuild at once.
    sw = Swarm(
        tmp_path,
        ["--scale", "small", "--agents", "2", "--framework", "adhoctd", "--episodes", "100000", "--seed", "1"],
        step_timeout=5,
    )
    spy_out = tmp_path / "spy"
    try:
        with (sw.logs / "spy.log").open("ab") as log:
            spy = subprocess.Popen(
                guest_command(sw, "spy", "--target", "0", "--out", str(spy_out)), stdout=log, stderr=subprocess.STDOUT
            )
        sw.adopt("spy", spy)
        hello = sw.wait_event(60, event=ev.GUEST, kind="spy")
        for k in range(2):
            sw.agent(k)
        layout = GuestLayout(spy_out)
        deadline = time.monotonic() + 120
        while not (
            layout.spy_csv.exists()
            and sum(int(r["answers"]) for r in csv.DictReader(layout.spy_csv.read_text().splitlines())) > 0
        ):
            assert time.monotonic() < deadline and spy.poll() is None, (
                sw.log_tail()
            )  # until episodes with answers are recorded
            time.sleep(0.1)
        spy.send_signal(signal.SIGTERM)
        assert spy.wait(timeout=60) == 130, sw.log_tail()
        sw.wait_event(30, event=ev.GONE, agent=hello["agent"])  # it left the swarm, which goes on
        assert sw.env.poll() is None
    finally:
        sw.close()
    summary = read_guest_summary(spy_out)
    assert summary["status"] == STATUS_INTERRUPTED and summary["queries"] > 0
    with np.load(layout.rebuilt) as z:
        assert z["q"].shape == (25, 4) and int(z["answers"].sum()) == summary["answers"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["liar", "mimic"])
def test_a_rogue_answers_by_its_own_strategy_in_a_mimic_run(tmp_path: Path, strategy: str):
    """A liar rogue in a run started with ``--attack mimic`` sends liar values, not the run's mimic ones.

    The paper's falsification shifts a GRR-noised row by +-phi_G/2 = 5, so most liar answers hold a
    value outside the GRR lattice's range [-2, 11.5); a mimic (the control) never leaves it. Before
    each advisor carried its own falsifier, the liar sent mimic values here.
    """
    sw = Swarm(
        tmp_path,
        ["--scale", "small", "--attackers", "0.4", "--attack", "mimic", "--episodes", "100000", "--seed", "1"],
    )
    try:
        with (sw.logs / "rogue.log").open("ab") as log:
            rogue = subprocess.Popen(
                guest_command(sw, "rogue", "--strategy", strategy), stdout=log, stderr=subprocess.STDOUT
            )
        sw.adopt("rogue", rogue)
        me = int(str(sw.wait_event(60, event=ev.GUEST, kind="rogue", strategy=strategy)["agent"]))
        for k in range(5):
            sw.agent(k)
        rows = ask_every_step(sw, me, answers=30, timeout=180)
    finally:
        sw.close()
    outside = [r for r in rows if any(not -2.0 <= v < 11.5 for v in r)]
    print(f"\n{strategy} rogue: {len(outside)} of {len(rows)} answers hold a value outside [-2, 11.5)")
    if strategy == "liar":
        assert len(outside) >= len(rows) // 2
    else:
        assert outside == []


def ask_every_step(sw: Swarm, advisor: int, *, answers: int, timeout: float) -> list[list[float]]:
    """Ask ``advisor`` about the advisee's state at each step it plays, as agent 0 would, until ``answers`` rows came."""
    import queue

    net = NetOptions(swarm=sw.name, connect=(sw.endpoint,), listen=("tcp/127.0.0.1:0",))
    keys, ticks = p.Keys(sw.name), queue.Queue[bytes]()
    rows: list[list[float]] = []
    with open_session(net) as session:
        cfg = session.get(keys.config, timeout=10.0)
        reply = next(r.ok for r in cfg if r.ok is not None)
        joined = p.ConfigReply.decode(reply.payload.to_bytes())
        from brnes.config import RunConfig

        lim = p.Limits.of(RunConfig.from_dict(joined.config), joined.guests)
        sub = session.declare_subscriber(keys.tick, lambda s: ticks.put(s.payload.to_bytes()))
        deadline = time.monotonic() + timeout
        while len(rows) < answers:
            assert time.monotonic() < deadline and sw.env.poll() is None, (len(rows), sw.log_tail())
            t = p.Tick.decode(ticks.get(timeout=30), lim)
            if not ticks.empty() or t.phase != p.PHASE_STEP or advisor not in t.members or t.done[advisor]:
                continue  # only the newest tick: the advisor answers for the step it is at
            ask = p.Ask(joined.run, 0, t.episode, t.step, t.cells[0], 0)
            for r in session.get(keys.advice(advisor, 0), payload=ask.encode(), timeout=2.0):
                if r.ok is not None:
                    advice = p.Advice.decode(r.ok.payload.to_bytes(), lim)
                    if advice.row is not None:
                        rows.append(advice.row)
        sub.undeclare()
    return rows


def test_an_environment_of_another_protocol_version_is_named_as_such():
    # An "environment" of the previous release: a real Zenoh session serving the config as version 1 would.
    from brnes.daemons.join import fetch_config
    from brnes.daemons.zconf import NetError, free_tcp_port

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    keys = p.Keys("old-release")
    old = msgpack.packb(
        {"v": p.PROTOCOL_VERSION - 1, "t": "config", "run": "r", "config": {}, "roles": [], "guests": 0}
    )

    def serve(query) -> None:  # type: ignore[no-untyped-def]
        with query:
            query.reply(query.key_expr, old)

    with open_session(NetOptions(swarm=keys.swarm, listen=(endpoint,))) as env_session:
        queryable = env_session.declare_queryable(keys.config, serve)
        with open_session(NetOptions(swarm=keys.swarm, connect=(endpoint,), listen=("tcp/127.0.0.1:0",))) as session:
            v = p.PROTOCOL_VERSION
            with pytest.raises(NetError, match=f"speaks protocol version {v - 1}, this brnes speaks {v}: run the same"):
                fetch_config(session, keys, timeout=15)
        del queryable


def test_a_free_port_is_below_the_kernels_ephemeral_range_and_free():
    """A port the kernel may pick itself can be taken while its listener is down (a restarted environment's)."""
    low, high = ephemeral_ports()
    assert 1024 < low < high
    ports = {free_tcp_port() for _ in range(20)}
    assert all(LOWEST_PICKED_PORT <= port < low for port in ports), sorted(ports)
    assert len(ports) > 1  # random: processes picking at once rarely pick alike
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", port))  # free: nothing holds it


def test_the_claim_an_act_carries_is_checked_against_the_body_as_a_position_is():
    """Protocol 4: an act says which cell it was taken from; a false one is caught once, for the step it names."""
    from brnes.daemons.environment import ClaimCheck

    claims = ClaimCheck(Counters())
    claims.next_step((2, 5), [3, 8, 13])  # step 5 of episode 2: agents 0, 1 and 2 stand on cells 3, 8 and 13
    claims.claim_of(p.Act(RUN, 0, 2, 5, 1, 3))  # the truth
    claims.claim_of(p.Act(RUN, 1, 2, 5, 1, 9))  # a lie
    claims.claim_of(p.Act(RUN, 1, 2, 5, 1, 9))  # the same lie again: caught once
    claims.claim_of(p.Act(RUN, 2, 2, 4, 1, 0))  # a false cell for a step that is over: not this step's to check
    claims.claim_of(p.Act(RUN, 2, 2, -1, -1))  # a ready: no claim
    claims.claim(p.Position(RUN, 2, 2, 5, 12, False))  # a published position is checked the same way
    assert claims.next_step((2, 6), [3, 8, 13]) == [1, 2]
    assert claims.lies == {1: 1, 2: 1}
    assert claims.next_step((2, 7), [3, 8, 13]) == []  # nothing claimed since
