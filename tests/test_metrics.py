"""The one metric schema (brnes.metrics) drives the csv, the wire, the simulator, the Learner and the live view."""

from __future__ import annotations

import csv
import dataclasses
import io

import numpy as np
from conftest import run_config

from brnes.daemons import protocol as p
from brnes.learner import Learner
from brnes.metrics import (
    AGENT,
    AGENT_FIELDS,
    AGENT_FLOAT_FIELDS,
    AGENT_INT_FIELDS,
    ENVIRONMENT,
    EPISODE_COLUMNS,
    LIVE_FIELDS,
    PEER_TALLY_FIELDS,
    PER_AGENT_FIELDS,
    AgentFigures,
    EpisodeMetrics,
    MetricField,
    PeerTally,
)
from brnes.simulator import M_FLOAT, M_INT, Simulator

LIM = p.Limits(agents=5, cells=25, episodes=100, max_steps=500)


def test_the_csv_columns_are_todays_and_come_from_the_schema():
    today = (
        "episode agent role steps reward dq_mean dq_changed advice_asked advice_given advice_received advice_adopted "
        "deadline_misses episode_steps wall_s"
    )
    assert today.split() == list(EPISODE_COLUMNS)
    assert EPISODE_COLUMNS[3:-2] == tuple(f.column for f in PER_AGENT_FIELDS)
    m = EpisodeMetrics.empty(0, ["honest", "byzantine-paper"])
    m.dq_sum[:] = [1.5, 0.0]
    m.dq_changed[:] = [3, 0]
    rows = m.rows()
    assert [list(r) for r in rows] == [list(EPISODE_COLUMNS)] * 2
    assert rows[0]["dq_mean"] == 0.5 and rows[1]["dq_mean"] == 0.0  # written as the mean over dq_changed
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(EPISODE_COLUMNS))
    writer.writeheader()
    writer.writerows(rows)
    assert out.getvalue().splitlines()[0] == ",".join(EPISODE_COLUMNS)


def test_every_consumer_derives_its_fields_from_the_schema():
    agent = tuple(f.name for f in PER_AGENT_FIELDS if f.measured_by == AGENT)
    assert tuple(f.name for f in AGENT_FIELDS) == agent and all(
        f.measured_by in (AGENT, ENVIRONMENT) for f in PER_AGENT_FIELDS
    )
    assert (p.REPORT_FIELDS_INT, p.REPORT_FIELDS_FLOAT) == (AGENT_INT_FIELDS, AGENT_FLOAT_FIELDS)
    assert set(AGENT_INT_FIELDS) | set(AGENT_FLOAT_FIELDS) == set(agent)
    assert tuple(M_INT) == AGENT_INT_FIELDS and tuple(M_FLOAT) == AGENT_FLOAT_FIELDS  # the simulator's accumulators
    assert tuple(AgentFigures().as_dict()) == agent  # the Learner's figures
    assert tuple(Learner(run_config("small"), 0).metrics.as_dict()) == agent
    assert set(EpisodeMetrics.empty(0, ["honest"]).values) == {f.name for f in PER_AGENT_FIELDS}
    assert [f.label for f in LIVE_FIELDS] == ["SG", "reward", "asked", "given", "received"]
    assert PEER_TALLY_FIELDS == tuple(f.name for f in dataclasses.fields(PeerTally))
    assert PeerTally(1, 2, 3, 4).as_list() == [1, 2, 3, 4]


def test_figures_take_only_the_schemas_names_with_its_kinds():
    fig = AgentFigures()
    fig.steps += 2
    fig.reward += 0.5
    assert fig.as_dict()["steps"] == 2 and isinstance(fig.as_dict()["steps"], int) and isinstance(fig.reward, float)
    for bad in (lambda: fig.stpes, lambda: setattr(fig, "stpes", 1)):
        try:
            bad()
        except AttributeError:
            continue
        raise AssertionError("a name outside the schema was accepted")
    m = EpisodeMetrics.empty(1, ["honest"] * 3)
    assert all(getattr(m, f.name).dtype == (np.int64 if f.kind is int else np.float64) for f in PER_AGENT_FIELDS)
    assert (
        MetricField("x", int, "", AGENT, "x").format(3.0) == "3"
        and MetricField("y", float, "", AGENT, "y").format(2) == "2.00"
    )


def test_a_learners_report_round_trips_on_the_wire_into_the_episode_row():
    """The Learner's figures go over the wire and into the environment's episode metrics under the same names."""
    sim = Simulator(run_config("small", "adhoctd", 0.4, episodes=20, seed=3))
    last = sim.run()[-1]
    figures = {name: getattr(last, name)[2].item() for name in (f.name for f in AGENT_FIELDS)}
    report = p.Report("r1", 2, 19, "honest", figures, peers={1: PeerTally(5, 4, 3, 0).as_list()})
    back = p.Report.decode(report.encode(), LIM)
    assert back.metrics == figures and back.peers == {1: [5, 4, 3, 0]}
    m = EpisodeMetrics.empty(19, sim.roles)
    for f in AGENT_FIELDS:  # the environment's copy
        m.values[f.name][2] = back.metrics[f.name]
    mine = {k: v for k, v in m.rows()[2].items() if k not in ("episode_steps", "wall_s", "deadline_misses")}
    theirs = {k: v for k, v in last.rows()[2].items() if k not in ("episode_steps", "wall_s", "deadline_misses")}
    assert mine == theirs
