"""Wire messages: round trips, and every kind of malformed input is refused with a reason."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest

from brnes.daemons import protocol as p
from brnes.daemons.inbound import Inbound
from brnes.errors import SettingsError

LIM = p.Limits(agents=5, cells=25, episodes=100, max_steps=500)


def tick(**kw: object) -> p.Tick:
    base = dict(
        run="r1",
        episode=3,
        step=7,
        phase="step",
        members=[0, 1, 2, 3, 4],
        cells=[0, 5, 24, 3, 3],
        done=[False] * 5,
        obstacles=[12],
        freeways=[6],
        last=p.Outcome([0.0, -0.5, 10.0, 0.5, -1.5], [False, False, True, False, False], [True] * 5),
        final=False,
        deadline_ms=2000,
        liars=[3],
    )
    base.update(kw)
    return p.Tick(**base)  # type: ignore[arg-type]


def test_round_trips():
    t = tick()
    assert p.Tick.decode(t.encode(), LIM) == t
    assert p.Tick.decode(tick(last=None, phase="start").encode(), LIM).last is None
    for msg, cls in [
        (p.Position("r1", 2, 3, 7, 24, True), p.Position),
        (p.Ask("r1", 1, 3, 7, 12, 150), p.Ask),
        (p.Advice("r1", 4, 3, 7, [0.1, -2.0, 10.5, 3.0]), p.Advice),
        (p.Advice("r1", 4, 3, 7, None), p.Advice),
        (p.Act("r1", 0, 3, 7, 2, 11), p.Act),  # with the cell it claims (protocol 4)
        (p.Act("r1", 0, 3, -1, -1), p.Act),
    ]:
        assert cls.decode(msg.encode(), LIM) == msg
    q, v = np.random.default_rng(0).random((25, 4)), np.arange(25)
    r = p.Report(
        "r1",
        3,
        9,
        "honest",
        {
            "steps": 5,
            "reward": 9.5,
            "dq_sum": 0.25,
            "dq_changed": 7,
            "advice_asked": 1,
            "advice_given": 2,
            "advice_received": 3,
            "advice_adopted": 1,
        },
        q,
        v,
        (10, 20),
    )
    back = p.Report.decode(r.encode(), LIM)
    assert (
        np.array_equal(back.q, q)
        and np.array_equal(back.visits, v)
        and back.budgets == (10, 20)
        and back.metrics == r.metrics
    )


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"\xc1", "not msgpack"),
        (msgpack.packb([1, 2]), "expected a map"),
        (msgpack.packb({"v": p.PROTOCOL_VERSION + 1, "t": "pos"}), "protocol version"),
        (msgpack.packb({"v": p.PROTOCOL_VERSION, "t": "act"}), "expected a 'pos'"),
        (b"\x00" * (p.MAX_MESSAGE_BYTES + 1), "over the"),
        (p.Position("r1", 5, 0, 0, 0, False).encode(), "id must be an integer in [0, 4]"),
        (p.Position("r1", 1, 0, 0, 25, False).encode(), "cell"),
        (p.Position("r1", 1, 0, -1, 0, False).encode(), "step"),
        (p.encode("pos", run="r1", id=True, episode=0, step=0, cell=0, done=False), "id must be an integer"),
        (p.encode("pos", run="r1", id=1, episode=0, step=0, cell=0, done=1), "done must be a boolean"),
        (p.encode("pos", run=["x"], id=1, episode=0, step=0, cell=0, done=False), "run must be a string"),
    ],
)
def test_malformed_positions_are_refused(data, reason):
    with pytest.raises(p.ProtocolError, match=reason.replace("[", r"\[").replace("]", r"\]")):
        p.Position.decode(data, LIM)


@pytest.mark.parametrize(
    "row", [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0, math.nan], [1.0, 2.0, 3.0, math.inf], [1, 2, 3, "4"], [1e300] * 4]
)
def test_bad_advice_rows_are_refused(row):
    with pytest.raises(p.ProtocolError):
        p.Advice.decode(p.encode("advice", run="r", id=1, episode=0, step=0, row=row), LIM)


def test_bad_ticks_are_refused():
    for bad in (
        tick(phase="dance"),
        tick(cells=[0, 1, 2]),
        tick(members=[0, 0]),
        tick(members=[9]),
        tick(liars=[1, 1]),
        tick(liars=[9]),
        tick(obstacles=[25]),
        tick(last=p.Outcome([0.0] * 4, [False] * 5, [True] * 5)),
        tick(deadline_ms=0),
    ):
        with pytest.raises(p.ProtocolError):
            p.Tick.decode(bad.encode(), LIM)


def test_bad_final_tables_are_refused():
    good = p.Report("r", 1, 0, "honest", dict.fromkeys(p.REPORT_FIELDS_INT, 0) | {"reward": 0.0, "dq_sum": 0.0})
    assert p.Report.decode(good.encode(), LIM).q is None
    short = p.Report("r", 1, 0, "honest", good.metrics, np.zeros((24, 4)), np.zeros(24, dtype=np.int64), (0, 0))
    with pytest.raises(p.ProtocolError, match="final tables"):
        p.Report.decode(short.encode(), LIM)
    nan = p.Report("r", 1, 0, "honest", good.metrics, np.full((25, 4), np.nan), np.zeros(25, dtype=np.int64), (0, 0))
    with pytest.raises(p.ProtocolError, match="non-finite"):
        p.Report.decode(nan.encode(), LIM)


def test_keys_and_ids():
    k = p.Keys("lab-1")
    assert k.position(3) == "brnes/lab-1/agent/3/pos"
    assert k.agent_of("brnes/lab-1/agent/12/act") == 12 and k.agent_of("brnes/lab-1/alive/agent/4") == 4
    assert k.agent_of("brnes/other/agent/1/act") is None and k.agent_of("brnes/lab-1/agent/x/act") is None
    for bad in ("", "a/b", "a*", "x" * 65, "sp ace"):
        with pytest.raises(SettingsError, match="not a valid swarm name") as e:
            p.Keys(bad)
        assert e.value.field == "swarm" and "--" not in e.value.message  # the CLI names the flag, not the library


def _largest_tick(lim: p.Limits) -> p.Tick:
    """A tick as large as a run's can be: every body a member, every cell an obstacle or a freeway, big numbers."""
    n, half = lim.agents, lim.cells // 2
    outcome = p.Outcome([-123.456789] * n, [True] * n, [True] * n)
    return p.Tick(
        "r" * 12,
        lim.episodes,
        lim.max_steps,
        p.PHASE_STEP,
        list(range(n)),
        [lim.cells - 1] * n,
        [False] * n,
        list(range(half)),
        list(range(half, lim.cells)),
        outcome,
        False,
        3_600_000,
        epoch=1_000_000,
        liars=list(range(n)),
    )


@pytest.mark.parametrize("scale", ["small", "medium", "large"])
def test_each_kind_is_capped_at_what_the_run_needs(scale):
    from brnes.config import RunConfig, scale_grid

    lim = p.Limits.of(RunConfig(grid=scale_grid(scale), episodes=100_000), guests=1000)
    inbound = Inbound(p.Keys("s"), lim, "r" * 12)
    biggest = {
        "tick": _largest_tick(lim).encode(),
        "pos": p.Position("r" * 12, lim.max_id, lim.episodes, lim.max_steps, lim.cells - 1, True).encode(),
        "act": p.Act("r" * 12, lim.max_id, lim.episodes, lim.max_steps, 3, lim.cells - 1).encode(),
        "ask": p.Ask("r" * 12, lim.max_id, lim.episodes, lim.max_steps, lim.cells - 1, 10**12).encode(),
        "advice": p.Advice("r" * 12, lim.max_id, lim.episodes, lim.max_steps, [-1.234567891e300] * 4).encode(),
        "join": p.encode_join("agent", 1_000_000),
        "joined": p.encode_joined(-1, "x" * 300),
    }
    for kind, data in biggest.items():
        assert not inbound.too_big(kind, data), (kind, len(data), lim.message_bytes(kind))
        # A message of the kind, padded past the cap, is refused before any decoding, and counted.
        padded = data + b"\x00" * (lim.message_bytes(kind) - len(data) + 1)
        assert inbound.too_big(kind, padded)
    assert inbound.counters.rejected == len(biggest)
    assert lim.message_bytes("ask") == p.SMALL_MESSAGE_BYTES < lim.message_bytes("tick") <= p.MAX_MESSAGE_BYTES
