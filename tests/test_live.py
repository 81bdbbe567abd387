"""The live view of a swarm (``brnes watch``, ``brnes swarm up``) and how ``watch`` ends.

Views are built by hand from the ticks and reports a monitor would receive (``SwarmView.fold_tick``
is what the monitor calls on each tick) and rendered with Rich at a terminal's size; one slow
test watches a real swarm through the real ``brnes watch`` and ``brnes spy`` commands.
"""

from __future__ import annotations

import re
import signal
import subprocess

import pytest
from rich.console import Console
from swarmkit import BRNES, Swarm

from brnes.cli.display import CHANCE, success_text, wilson_interval
from brnes.cli.live import final_line, render
from brnes.cli.options import RunOptions
from brnes.daemons import protocol as p
from brnes.daemons.monitor import COMPLETE, ENV_GONE, STILL_RUNNING, STOPPED_EARLY, SwarmView
from brnes.records.events import read_events
from brnes.records.runfolder import read_run

COLUMNS = ("id", "role", "up", "ep", "SG", "reward", "asked", "given", "recv", "misses")


def make_view(scale: str = "small", episodes: int = 10, attackers: float = 0.4) -> SwarmView:
    cfg = RunOptions(scale=scale, attackers=attackers, attack="mimic", episodes=episodes).to_config()
    n = cfg.grid.agents
    roles = ["byzantine-mimic" if i < cfg.attack.count(n) else "honest" for i in range(n)]
    return SwarmView(config=cfg, run="a1b2c3d4", roles=[*roles, "guest", "guest"], alive=set(range(n)))


def tick(
    view: SwarmView,
    episode: int,
    step: int,
    phase: str = p.PHASE_STEP,
    *,
    acted: list[bool] | None = None,
    done: list[bool] | None = None,
    final: bool = False,
    epoch: int = 0,
) -> p.Tick:
    bodies = len(view.roles)
    n = view.config.grid.agents
    last = None if acted is None else p.Outcome(rewards=[0.0] * bodies, reached=[False] * bodies, acted=acted)
    return p.Tick(
        run=view.run,
        episode=episode,
        step=step,
        phase=phase,
        members=list(range(n)),
        cells=[(3 * i) % view.config.grid.cells for i in range(bodies)],
        done=done or [False] * bodies,
        obstacles=[7],
        freeways=[11],
        last=last,
        final=final,
        deadline_ms=2000,
        epoch=epoch,
    )


def report(agent: int, episode: int, role: str, big: bool = False) -> p.Report:
    """A report with the widest figures a large run gives (3,000-step episodes, tens of thousands of requests)."""
    metrics = {
        "steps": 3000 if big else 41,
        "reward": -4321.5 if big else 8.25,
        "dq_sum": 1.0,
        "dq_changed": 3,
        "advice_asked": 57_000 if big else 12,
        "advice_given": 57_000 if big else 30,
        "advice_received": 57_000 if big else 11,
        "advice_adopted": 4,
    }
    return p.Report(run="a1b2c3d4", agent=agent, episode=episode, role=role, metrics=metrics)


def screen(view: SwarmView, width: int = 80, height: int = 24) -> str:
    console = Console(width=width, height=height, record=True, color_system=None)
    console.print(render(view, width, height))
    return console.export_text()


def table_header(text: str) -> str:
    (line,) = [ln for ln in text.splitlines() if ln.split()[:2] == ["id", "role"]]
    return line


# ---------------------------------------------------------------- 80x24


@pytest.mark.parametrize("scale", ["small", "medium", "large"])
def test_at_80x24_no_column_is_cut(scale):
    view = make_view(scale, episodes=1000)
    n = view.config.grid.agents
    for e in range(998):
        view.fold_tick(tick(view, e, 0, p.PHASE_START))
    view.fold_tick(tick(view, 998, 2999))
    view.fold_tick(tick(view, 998, 3000, p.PHASE_END, acted=[False] * len(view.roles)))  # a miss each, 4 digits wide
    view.misses = {i: 1234 for i in range(n + 1)}
    view.reports = {i: report(i, 998, view.roles[i], big=True) for i in range(n)}
    view.reports[n] = report(n, 998, "rogue-mimic", big=True)  # the widest role a guest has
    text = screen(view)
    print(text)
    assert "…" not in text and "..." not in text  # Rich's ellipsis cuts nothing
    assert table_header(text).split() == list(COLUMNS)  # every heading whole, in order
    for line in text.splitlines():
        assert len(line.rstrip()) <= 80
    rows = [ln.split() for ln in text.splitlines() if re.match(r"^ *\d+ +(honest|byz:|rogue:)", ln)]
    assert rows and all(len(r) == len(COLUMNS) for r in rows), rows  # every value whole: nothing shortened
    assert [str(n), "rogue:mimic", "no", "999", "3000", "-4321.50", "57000", "57000", "57000", "1234"] in rows
    if scale == "small":  # the grid fits beside its legend
        assert len(text.splitlines()) <= 24 and "G  goal" in text and "*  2+ agents in a cell" in text
    else:  # taller than the terminal: the grid gives way, and says so
        assert re.search(r"episodes done +grid hidden: needs \d+ rows", text)


def test_the_grid_has_a_legend_for_every_mark():
    view = make_view()
    view.fold_tick(tick(view, 0, 0))
    view.tick = tick(view, 0, 1)
    cells = list(view.tick.cells)
    cells[1] = cells[2]  # two agents in one cell: a star
    view.tick = p.Tick(**{**view.tick.__dict__, "cells": cells})
    text = screen(view, 100, 40)
    grid = [ln for ln in text.splitlines() if ln.startswith("│")]
    marks = {c for ln in grid for c in ln.strip("│ ").split("│")[0].split()}
    legend = {"G": "goal", "F": "freeway", "#": "obstacle", ".": "empty", "*": "2+ agents in a cell"}
    assert {"G", "F", "#", ".", "*"} <= marks
    for mark, meaning in legend.items():
        assert re.search(rf"{re.escape(mark)}  {re.escape(meaning)}", text), mark
    assert "agent 3, Byzantine (or a rogue)" in text
    assert "misses: deadline misses (any miss: the run differs from brnes sim)" in text


# ---------------------------------------------------------------- episodes: header, table, bar


def test_the_header_the_table_and_the_bar_count_episodes_alike():
    view = make_view(episodes=10)
    view.fold_tick(tick(view, 3, 0, p.PHASE_START))
    view.fold_tick(tick(view, 3, 41, p.PHASE_END, acted=[True] * len(view.roles)))
    view.reports = {i: report(i, 3, view.roles[i]) for i in range(5)}  # what agents send at the end of episode 3
    text = screen(view)
    assert "episode 4/10" in text  # 1-based
    rows = [ln.split() for ln in text.splitlines() if re.match(r"^ *\d+ +(honest|byz:)", ln)]
    assert {r[3] for r in rows} == {"4"}  # the table's "ep" is the same episode, counted alike
    assert "4/10 episodes done" in text


def test_after_resume_the_bar_starts_where_the_run_is():
    view = make_view(episodes=10)
    view.fold_tick(tick(view, 6, 0, p.PHASE_START, epoch=1))  # a resumed run's first tick: episodes 0-5 are done
    assert view.episodes_done == 6
    assert "6/10 episodes done" in screen(view)


# ---------------------------------------------------------------- misses


def test_misses_are_counted_per_agent_as_the_environment_counts_them():
    view = make_view()
    bodies = len(view.roles)
    everyone = [True] * bodies
    view.fold_tick(tick(view, 0, 0, p.PHASE_START))
    view.fold_tick(tick(view, 0, 0))
    view.fold_tick(tick(view, 0, 1, acted=[i != 1 for i in range(bodies)]))  # agent 1's action was late at step 0
    done = [i == 2 for i in range(bodies)]
    view.fold_tick(tick(view, 0, 2, acted=everyone, done=done))  # agent 2 reached the goal
    view.fold_tick(tick(view, 0, 3, acted=[i != 2 for i in range(bodies)], done=done))  # done agents do not act
    view.fold_tick(tick(view, 0, 9, acted=[False] * bodies))  # steps 4-8 were never seen: nothing is counted
    view.fold_tick(tick(view, 0, 10, p.PHASE_END, acted=[i != 4 for i in range(bodies)]))  # the last step too
    assert view.misses == {1: 1, 4: 1}
    text = screen(view)
    rows = {ln.split()[0]: ln.split() for ln in text.splitlines() if re.match(r"^ *\d+ +(honest|byz:)", ln)}
    assert rows["1"][-1] == "1" and rows["4"][-1] == "1" and rows["0"][-1] == "0"
    assert "misses 2" in text.splitlines()[0]  # the header adds them up


# ---------------------------------------------------------------- how watch ends


def test_the_final_line_says_how_the_run_ended():
    view = make_view(episodes=10)
    view.fold_tick(tick(view, 4, 0, p.PHASE_START))
    assert view.status == STILL_RUNNING
    assert final_line(view) == "run a1b2c3d4: still running, 4 of 10 episodes so far; stopped watching"
    gone = make_view(episodes=10)
    gone.fold_tick(tick(gone, 4, 0, p.PHASE_START))
    gone.env_gone = True
    assert gone.status == ENV_GONE and "environment gone after 4 of 10 episodes" in final_line(gone)
    view.fold_tick(tick(view, 10, 0, p.PHASE_STOP))
    assert view.status == STOPPED_EARLY and "stopped early, after 4 of 10 episodes" in final_line(view)
    done = make_view(episodes=10)
    done.fold_tick(tick(done, 9, 0, p.PHASE_START))
    done.fold_tick(tick(done, 9, 1, p.PHASE_END, acted=[True] * len(done.roles), final=True))
    done.fold_tick(tick(done, 10, 0, p.PHASE_STOP))
    assert done.status == COMPLETE and final_line(done) == "run a1b2c3d4: complete, 10 of 10 episodes"


# ---------------------------------------------------------------- a spy's rate beside chance


def test_a_rate_is_shown_with_its_interval_and_the_chance_level():
    assert CHANCE == 0.25
    low, high = wilson_interval(70, 171)  # the 40.9 % of 171
    assert (round(low, 3), round(high, 3)) == (0.338, 0.484)
    assert success_text(70, 171) == "40.9% of 171 (95% CI 33.8-48.4%; chance 25%: above chance)"
    assert "too few predictions" in success_text(4, 10)
    assert success_text(30, 100).endswith("not told apart from chance)")


@pytest.mark.slow
def test_watch_and_spy_on_a_real_swarm(tmp_path):
    """``brnes watch`` follows a run to its end and says so; ``brnes spy`` shows its rate beside chance; a rogue
    without ``--target`` says it has none."""
    sw = Swarm(tmp_path, ["--scale", "small", "--episodes", "3", "--seed", "3"], step_timeout=5)
    net = ["--swarm", sw.name, "--connect", sw.endpoint, "--listen", "tcp/127.0.0.1:0"]
    try:
        watch = subprocess.Popen([*BRNES, "watch", *net], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        sw.adopt("watch", watch)
        assert watch.stdout is not None
        first = watch.stdout.readline()  # joined: it has the config, so it sees every tick from the first
        assert first.startswith("swarm: 0/3 episodes"), first
        spy = subprocess.Popen(
            [*BRNES, "spy", "--target", "0", "--out", str(tmp_path / "spy"), *net],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        sw.adopt("spy", spy)
        sw.wait_event(60, event="guest", kind="spy")
        rogue_log = tmp_path / "rogue.log"
        with rogue_log.open("wb") as log:  # a rogue without --target: it has none, and says so
            sw.adopt("rogue", subprocess.Popen([*BRNES, "rogue", "--strategy", "liar", *net], stdout=log, stderr=log))
        sw.wait_event(60, event="guest", kind="rogue")
        sw.wait_log("env", "(no target)", 30)
        for k in range(5):
            sw.agent(k)
        assert sw.wait(timeout=300) == 0, sw.log_tail()
        rest, _ = watch.communicate(timeout=60)
        spied, _ = spy.communicate(timeout=60)
    finally:
        sw.close()
    lines = [first.strip(), *rest.strip().splitlines()]
    print("\n".join(lines), "\n", spied)
    run = read_run(sw.out)
    misses = sum(int(r["deadline_misses"]) for r in run.episodes)
    assert watch.returncode == 0
    assert lines[-2] == "swarm: 3/3 episodes"
    (up,) = [e for e in read_events(sw.out / "events.jsonl") if e["event"] == "env-up"]
    expected = f"watch: run {up['run']}: complete, 3 of 3 episodes"
    assert lines[-1] == expected + (f"; {misses} deadline misses seen" if misses else ""), lines[-1]
    episodes = [ln for ln in spied.splitlines() if ln.startswith("spy: episode")]
    assert len(episodes) == 3 and all("chance 25%" in ln and "95% CI" in ln for ln in episodes), spied
    assert "spy: success rate" in spied and "chance 25%" in spied.splitlines()[-1]
    assert "joining swarm" in rogue_log.read_text() and ", no target" in rogue_log.read_text()
    assert "target -1" not in rogue_log.read_text() + (sw.logs / "env.log").read_text()


@pytest.mark.slow
def test_watch_ends_when_the_environment_is_killed(tmp_path):
    """A killed environment sends no stop tick: ``brnes watch`` sees its token go and ends, saying so (it used to hang)."""
    sw = Swarm(tmp_path, ["--scale", "small", "--episodes", "500", "--seed", "3"], step_timeout=5)
    net = ["--swarm", sw.name, "--connect", sw.endpoint, "--listen", "tcp/127.0.0.1:0"]
    try:
        watch = subprocess.Popen([*BRNES, "watch", *net], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        sw.adopt("watch", watch)
        assert watch.stdout is not None
        assert watch.stdout.readline().startswith("swarm: 0/500 episodes")
        for k in range(5):
            sw.agent(k)
        sw.wait_episodes(2, timeout=120)
        sw.env.send_signal(signal.SIGKILL)
        rest, _ = watch.communicate(timeout=60)
    finally:
        sw.close()
    last = rest.strip().splitlines()[-1]
    assert watch.returncode == 0
    assert re.fullmatch(r"watch: run \w+: environment gone after \d+ of 500 episodes, without stopping the run.*", last)
