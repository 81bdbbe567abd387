"""The swarm at the speed of its network: real swarms against a bare-Zenoh floor (issue 14, item 1).

Two swarms, each a real ``brnes env`` and one ``brnes agent`` process per agent on loopback,
unsecured, started with the launcher (``LocalSwarm``): the 10-agent medium swarm (``--scale medium
--framework brnes --attackers 0.3``, 30 episodes) and the 20-agent large one (``--scale large``, the
same options, 20 episodes). After each, in the same run, its floor (``benchmarks/swarm_floor.py``):
as many processes (1 environment + N agents) exchanging per step the messages the protocol sends,
of the same sizes, at the rates that swarm run measured, with no learning, validation or records.

How each figure is measured:

- **env steps/s**: environment steps over the stepping time. This process subscribes to the
  swarm's ``env/tick`` (a Zenoh client of the environment, decoding each tick with msgpack) and
  timestamps, per episode, its first ``step`` tick (step 0) and its ``end`` tick; the stepping
  time is the sum over episodes of end minus step 0, in which the episode's ``episode_steps``
  steps run. **agent-steps/s**: the agents' ``steps`` of ``episodes.csv`` over the same time.
  **overall steps/s**: env steps from the first episode's step 0 to the last one's end (the
  per-episode overhead included). The floor's: its steps (and acts) from just before its first
  tick to its last act, timed by its environment.
- **per-episode overhead**: ms from one episode's ``end`` tick to the next episode's first step
  tick, as this process sees them (reports, checkpoints, the start round: ping mesh and ready).
  **What bounds it** (a line per swarm, from the run of the shortest median gap): the gap split at
  the ``start`` tick, and the CPU the environment and the agents spent from the end tick to the next
  step-0 tick (``/proc`` read at both), divided by the cores: the least that gap can last here.
- **CPU ms per env step**: utime + stime of ``/proc/<pid>/stat`` of the environment and of each
  agent, read at each step-0 tick and each end tick, summed over the stepping intervals and
  divided by the env steps (10 ms resolution, read over whole episodes); agent: the mean over
  the agents and the busiest one. The floor's processes read their own (``os.times``) over the
  timed steps.
- **the floor's messages per step** come from the swarm run it follows: the mean size of the
  swarm's step ticks (as received here), no positions (protocol 4: the claim rides on the act), as many
  acting agents as the run's agent-steps per env step, each sending gets at the run's asking rate
  (``advice_asked`` per agent-step of its ``episodes.csv``), answered by the peer's queryable, and
  one act each; pos, ask, advice and act sizes as ``brnes.daemons.protocol`` encodes them for the
  run. They are printed with the table.

Each figure is the best of ``--repeat`` runs (3; the floor's of its own runs); ratios are the
swarm's best over the floor's best. Targets (issue 14): the medium swarm at least 300 env steps/s
and at least 60 % of its floor, a per-episode overhead under 20 ms (median), the large swarm at
least 100 env steps/s. ``--quick``: 6 medium episodes, 2 large ones on a 10 x 10 grid (the step cap
is 100 x the width: 1000 steps instead of 3000), floors of 500 steps, one repeat; a few minutes.
Mind the asking rate printed with each floor: BRNES agents barely ask in their first episodes (a
peer's advice is asked for only in states it has visited enough), so figures of the first two or
three episodes alone are those of a swarm that hardly queries, two to three times the rate of a
whole run (on the medium grid the agents ask 4 to 6 times per agent-step from the fifth episode).
``--puts-floor`` adds a what-if floor whose asks and answers are publications rather than queries.
Results (every repeat) go to ``results.json`` in ``--out``, the swarms' folders and every log beside it.

    python benchmarks/swarm.py [--repeat 3] [--medium-episodes 30] [--large-episodes 20] [--quick] [--puts-floor]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import msgpack
import zenoh

from brnes.cli.progress import JobProgress
from brnes.config import scale_grid
from brnes.daemons import protocol as p
from brnes.daemons.lifecycle import signals_deferred, stop_signals
from brnes.daemons.zconf import NetError, NetOptions, free_tcp_port, open_session, with_one_runtime
from brnes.experiments.jobs import duration
from brnes.experiments.launcher import GRACE_S, LaunchError, LocalSwarm
from brnes.records.runfolder import RunFolderError, read_run

FLOOR = Path(__file__).with_name("swarm_floor.py")
CLK_TCK = os.sysconf("SC_CLK_TCK")
START_S = 25.0
"""Rough start and stop of one swarm here (spawn, import, join, the final tables): for the expected duration."""
FLOOR_START_S = 8.0
TARGET_MEDIUM_STEPS = 300.0
TARGET_FLOOR_SHARE = 0.60
TARGET_OVERHEAD_MS = 20.0
TARGET_LARGE_STEPS = 100.0


@dataclass(frozen=True)
class Swarm:
    """One swarm of the table."""

    name: str
    scale: str
    episodes: int
    size: int | None = None
    """Grid height and width, if not the scale's (``--quick`` shrinks the large one)."""
    rate: float = 100.0
    """Rough env steps/s here, for the expected duration."""

    @property
    def agents(self) -> int:
        return scale_grid(self.scale).agents

    @property
    def max_steps(self) -> int:
        return scale_grid(self.scale, height=self.size, width=self.size).max_steps

    def run_args(self, seed: int) -> list[str]:
        args = ["--scale", self.scale, "--framework", "brnes", "--attackers", "0.3"]
        if self.size is not None:
            args += ["--height", str(self.size), "--width", str(self.size)]
        return [*args, "--episodes", str(self.episodes), "--seed", str(seed)]

    def label(self) -> str:
        grid = f", {self.size}x{self.size}" if self.size is not None else ""
        return f"{self.name} ({self.agents} agents{grid})"


# -- reading processes ---------------------------------------------------------------------------


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of process ``pid`` in seconds (``None`` once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # fields 14 and 15 of stat(5); [0] is field 3


class TickWatch:
    """A subscriber to a swarm's ticks: when each episode's stepping began and ended, the CPU of each process then."""

    def __init__(self, pids: dict[str, subprocess.Popen[bytes] | None], agents: dict[int, subprocess.Popen[bytes]]):
        self._env = pids
        self._agents = agents
        self._lock = threading.Lock()
        self.first: dict[int, tuple[float, dict[str, float | None]]] = {}
        """Episode -> (time of its step-0 tick, CPU seconds by process then)."""
        self.end: dict[int, tuple[float, int, dict[str, float | None]]] = {}
        """Episode -> (time of its end tick, its steps, CPU seconds by process then)."""
        self.start: dict[int, float] = {}
        """Episode -> time of its start tick (the ready round's), which splits the gap before its step 0."""
        self.tick_bytes = 0
        self.step_ticks = 0
        self.bad = 0
        self.run_id = ""

    def _cpu(self) -> dict[str, float | None]:
        procs = {"env": self._env.get("env")} | {f"agent-{k}": p for k, p in list(self._agents.items())}
        return {name: proc_cpu_s(p.pid) for name, p in procs.items() if p is not None}

    def __call__(self, sample: zenoh.Sample) -> None:
        t = time.perf_counter()
        data = sample.payload.to_bytes()
        try:
            msg = msgpack.unpackb(data)
            phase, episode, step = msg["phase"], int(msg["episode"]), int(msg["step"])
        except Exception:  # not a tick of ours: counted, never raised on Zenoh's thread
            self.bad += 1
            return
        with self._lock:
            self.run_id = str(msg.get("run", ""))
            if phase == p.PHASE_STEP:
                self.tick_bytes += len(data)
                self.step_ticks += 1
                if step == 0 and episode not in self.first:
                    self.first[episode] = (t, self._cpu())
            elif phase == p.PHASE_END and episode not in self.end:
                self.end[episode] = (t, step, self._cpu())
            elif phase == p.PHASE_START and episode not in self.start:
                self.start[episode] = t

    def figures(self) -> dict[str, Any]:
        """Stepping time, steps, overhead between episodes, CPU over the stepping, from what was seen."""
        with self._lock:
            first, end, start = dict(self.first), dict(self.end), dict(self.start)
        episodes = sorted(e for e in first if e in end and end[e][0] >= first[e][0])
        stepping = sum(end[e][0] - first[e][0] for e in episodes)
        steps = sum(end[e][1] for e in episodes)
        gaps = [self._gap(end[e], start.get(e + 1), first[e + 1]) for e in episodes if e + 1 in first]
        cpu: dict[str, float] = {}
        for e in episodes:
            for name, after in end[e][2].items():
                before = first[e][1].get(name)
                if after is not None and before is not None:
                    cpu[name] = cpu.get(name, 0.0) + after - before
        span = end[episodes[-1]][0] - first[episodes[0]][0] if episodes else 0.0
        return {
            "episodes_seen": len(episodes),
            "env_steps": steps,
            "stepping_s": stepping,
            "span_s": span,
            "overhead_ms": [g["wall_ms"] for g in gaps],
            "gaps": gaps,
            "cpu_s": cpu,
            "tick_bytes": self.tick_bytes / self.step_ticks if self.step_ticks else 0.0,
            "run_id": self.run_id,
        }

    @staticmethod
    def _gap(
        end: tuple[float, int, dict[str, float | None]],
        start: float | None,
        first: tuple[float, dict[str, float | None]],
    ) -> dict[str, float]:
        """One gap between episodes: its wall ms, split at the start tick, and the CPU ms its processes spent in it."""
        nan = float("nan")
        cpu = [a - b for k, b in end[2].items() if b is not None and (a := first[1].get(k)) is not None]
        return {
            "wall_ms": 1000 * (first[0] - end[0]),
            "reports_ms": 1000 * (start - end[0]) if start is not None else nan,  # reports, the record, the reset
            "ready_ms": 1000 * (first[0] - start) if start is not None else nan,  # the start tick, readies, step 0
            "cpu_ms": 1000 * sum(cpu),  # every process of the swarm, read at the two ticks (10 ms resolution each)
        }


# -- one swarm ---------------------------------------------------------------------------------------


def swarm_run(spec: Swarm, folder: Path, seed: int, step_timeout: float) -> dict[str, Any]:
    """One real swarm of ``spec`` in ``folder`` (from nothing), watched; its figures."""
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    run = folder / "run"
    swarm = LocalSwarm(run, spec.run_args(seed), step_timeout=step_timeout, logs=folder / "logs")
    timeout = 120.0 + spec.episodes * spec.max_steps / 10.0  # 10 env steps/s at the very least
    ended, t0 = "completed", time.monotonic()
    env: dict[str, subprocess.Popen[bytes] | None] = {}
    watch = TickWatch(env, swarm.agents)
    try:
        with swarm:
            env["env"] = swarm.env
            # A client of the environment: it receives the ticks and takes no part in the mesh.
            opts = NetOptions(swarm=swarm.name, connect=(swarm.endpoint,), mode="client")
            with open_session(opts) as session:
                sub = session.declare_subscriber(p.Keys(swarm.name).tick, watch)
                try:
                    swarm.start_agents()
                    code = swarm.wait(timeout)
                    ended = "completed" if code == 0 else f"exit {code}"
                finally:
                    sub.undeclare()  # type: ignore[no-untyped-call]
    except (LaunchError, NetError) as e:
        ended = "not finished: " + str(e).split("; see ")[0][:100]
    out = {"ended": ended, "wall_s": time.monotonic() - t0, **watch.figures()}
    out.update(run_figures(run))
    return out


def run_figures(run: Path) -> dict[str, Any]:
    """What the swarm's ``episodes.csv`` says: agent-steps, advice asked, misses."""
    try:
        rows = read_run(run).episodes
    except RunFolderError:
        return {"agent_steps": 0, "advice_asked": 0, "misses": 0, "csv_env_steps": 0, "csv_episodes": 0}
    per_episode = {r["episode"]: int(r["episode_steps"]) for r in rows}
    return {
        "agent_steps": sum(int(r["steps"]) for r in rows),
        "advice_asked": sum(int(r["advice_asked"]) for r in rows),
        "misses": sum(int(r["deadline_misses"]) for r in rows),
        "csv_env_steps": sum(per_episode.values()),
        "csv_episodes": len(per_episode),
    }


# -- its floor -----------------------------------------------------------------------------------------


def floor_rates(spec: Swarm, r: dict[str, Any]) -> dict[str, float | int]:
    """The floor's messages per step, from swarm run ``r``: rates from its csv, sizes from its ticks and protocol."""
    env_steps = r.get("csv_env_steps") or 0
    agent_steps = r.get("agent_steps") or 0
    acts = agent_steps / env_steps if env_steps else float(spec.agents)
    ask_rate = r["advice_asked"] / agent_steps if agent_steps else 0.0
    run_id = r.get("run_id") or "0" * 12
    grid = scale_grid(spec.scale, height=spec.size, width=spec.size)
    n, episode, step, cell = spec.agents, spec.episodes // 2, grid.max_steps // 2, grid.cells // 2
    row = [0.123456789, -0.5, 1.25, 3.0e-3]  # four float64s: an answered row
    return {
        "tick_bytes": round(r.get("tick_bytes") or 0) or len(_tick_like(grid, run_id)),
        "acts_per_step": max(1.0, min(float(n), acts)),
        "ask_rate": ask_rate,
        "gets_per_step": ask_rate * acts,
        "pos_bytes": len(p.Position(run_id, n - 1, episode, step, cell, False).encode()),
        "ask_bytes": len(p.Ask(run_id, n - 1, episode, step, cell, 100).encode()),
        "advice_bytes": len(p.Advice(run_id, n - 1, episode, step, row).encode()),
        "act_bytes": len(p.Act(run_id, n - 1, episode, step, 3, cell).encode()),
    }


def _tick_like(grid: Any, run_id: str) -> bytes:
    """A step tick of this grid, when none was seen (its size only)."""
    n = grid.agents
    last = p.Outcome(rewards=[-0.1] * n, reached=[False] * n, acted=[True] * n)
    cells = list(range(n))
    return p.Tick(run_id, 1, 1, p.PHASE_STEP, cells, cells, [False] * n, [], [], last, False, 5000).encode()


class Children:
    """Processes of a floor, each in its own process group; on leaving, SIGINT, the grace, SIGKILL, every one reaped."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._files: list[BinaryIO] = []

    def __enter__(self) -> Children:
        self.logs.mkdir(parents=True, exist_ok=True)
        return self

    def __exit__(self, *exc: object) -> None:
        live = [c for c in self.procs.values() if c.poll() is None]
        for c in live:
            with contextlib.suppress(ProcessLookupError):
                c.send_signal(signal.SIGINT)
        until = time.monotonic() + GRACE_S
        try:
            for c in live:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.wait(timeout=max(0.0, until - time.monotonic()))
        finally:
            for c in self.procs.values():
                if c.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        c.kill()
            for c in self.procs.values():
                c.wait()
                if c.stdout is not None:
                    c.stdout.close()
            for f in self._files:
                f.close()

    def spawn(self, label: str, args: Sequence[str]) -> subprocess.Popen[bytes]:
        log = (self.logs / f"{label}.log").open("ab")
        self._files.append(log)
        with signals_deferred():
            proc = subprocess.Popen(
                [sys.executable, str(FLOOR), *args],
                stdout=subprocess.PIPE,
                stderr=log,
                process_group=0,
                # The runtime layout of the swarm it is the floor of: LocalSwarm's on loopback, unless the user set one.
                env=with_one_runtime({**os.environ, "PYTHONUNBUFFERED": "1"}),
            )
            self.procs[label] = proc
        return proc


def floor_run(
    spec: Swarm, rates: dict[str, float | int], folder: Path, steps: int, asks: str = "gets"
) -> dict[str, Any]:
    """The floor of ``spec`` at ``rates`` for ``steps`` steps, asks sent as ``asks`` (``gets``, the protocol's, or
    ``puts``, a what-if); its figures (from its processes' JSON lines)."""
    if folder.exists():
        shutil.rmtree(folder)
    n = spec.agents
    name, endpoint = f"floor{os.getpid()}", f"tcp/127.0.0.1:{free_tcp_port()}"
    limit = 90.0 + steps / 10.0
    common = ["--swarm", name, "--endpoint", endpoint, "--agents", str(n), "--time-limit", f"{limit:.0f}"]
    sizes = [f"--{k.replace('_', '-')}={rates[k]}" for k in ("pos_bytes", "ask_bytes", "advice_bytes", "act_bytes")]
    t0 = time.monotonic()
    out: dict[str, Any] = {"ended": "completed"}
    with Children(folder / "logs") as kids:
        env = kids.spawn(
            "env",
            [
                "env",
                *common,
                f"--steps={steps}",
                f"--acts-per-step={rates['acts_per_step']}",
                f"--tick-bytes={rates['tick_bytes']}",
            ],
        )
        agents = [
            kids.spawn(
                f"agent-{k}",
                ["agent", *common, f"--id={k}", f"--ask-rate={rates['ask_rate']}", f"--asks-as={asks}", *sizes],
            )
            for k in range(n)
        ]
        try:
            code = env.wait(timeout=limit + 10.0)
        except subprocess.TimeoutExpired:
            code = -1
        results = []
        if code == 0:
            until = time.monotonic() + GRACE_S
            for a in agents:
                with contextlib.suppress(subprocess.TimeoutExpired):
                    a.wait(timeout=max(0.1, until - time.monotonic()))
            results = [json_line(a) for a in agents if a.poll() == 0]
            out.update(json_line(env))
        else:
            out["ended"] = f"floor environment exit {code}; see {folder / 'logs'}"
    out["agents"] = results
    out["total_s"] = time.monotonic() - t0
    return out


def json_line(proc: subprocess.Popen[bytes]) -> dict[str, Any]:
    """The last JSON line a finished floor process printed."""
    assert proc.stdout is not None
    lines = [line for line in proc.stdout.read().decode(errors="replace").splitlines() if line.startswith("{")]
    return dict(json.loads(lines[-1])) if lines else {}


# -- the table ----------------------------------------------------------------------------------------


def swarm_figures(r: dict[str, Any]) -> dict[str, float]:
    """The row figures of one swarm run (NaN where not measured)."""
    nan = float("nan")
    stepping, steps = r.get("stepping_s", 0.0), r.get("env_steps", 0)
    over = r.get("overhead_ms", [])
    cpu = r.get("cpu_s", {})
    agents = [v for k, v in cpu.items() if k.startswith("agent-")]
    per = (lambda s: 1000 * s / steps) if steps else (lambda s: nan)
    return {
        "env_steps_s": steps / stepping if stepping > 0 else nan,
        "agent_steps_s": r.get("agent_steps", 0) / stepping if stepping > 0 else nan,
        "overall_steps_s": steps / r["span_s"] if r.get("span_s", 0) > 0 else nan,
        "overhead_median_ms": statistics.median(over) if over else nan,
        "overhead_mean_ms": statistics.fmean(over) if over else nan,
        "env_cpu_ms": per(cpu["env"]) if "env" in cpu else nan,
        "agent_cpu_ms": per(statistics.fmean(agents)) if agents else nan,
        "agent_cpu_max_ms": per(max(agents)) if agents else nan,
        "misses": float(r.get("misses", 0)),
    }


def floor_figures(r: dict[str, Any]) -> dict[str, float]:
    """The row figures of one floor run."""
    nan = float("nan")
    wall, steps = r.get("wall_s", 0.0), r.get("steps", 0)
    agents = [a["cpu_s"] for a in r.get("agents", []) if "cpu_s" in a]
    ok = r.get("ended") == "completed" and steps
    per = (lambda s: 1000 * s / steps) if ok else (lambda s: nan)
    return {
        "env_steps_s": steps / wall if ok and wall > 0 else nan,
        "agent_steps_s": r.get("agent_steps", 0) / wall if ok and wall > 0 else nan,
        "overall_steps_s": nan,
        "overhead_median_ms": nan,
        "overhead_mean_ms": nan,
        "env_cpu_ms": per(r["cpu_s"]) if "cpu_s" in r else nan,
        "agent_cpu_ms": per(statistics.fmean(agents)) if agents else nan,
        "agent_cpu_max_ms": per(max(agents)) if agents else nan,
        "misses": nan,
    }


HIGHER = {"env_steps_s", "agent_steps_s", "overall_steps_s"}
"""Figures where more is better (the rest: less is)."""


def best(runs: list[dict[str, float]]) -> dict[str, float]:
    """Each figure's best over the runs (the highest rate, the lowest overhead, CPU and misses); NaN if none."""
    out: dict[str, float] = {}
    for k in runs[0] if runs else []:
        vals = [r[k] for r in runs if r[k] == r[k]]
        out[k] = (max(vals) if k in HIGHER else min(vals)) if vals else float("nan")
    return out


COLUMNS = (
    ("env_steps_s", "env steps/s", "{:.1f}"),
    ("agent_steps_s", "agent-steps/s", "{:.1f}"),
    ("overall_steps_s", "overall/s", "{:.1f}"),
    ("overhead_median_ms", "ep. overhead ms med", "{:.1f}"),
    ("overhead_mean_ms", "mean", "{:.1f}"),
    ("env_cpu_ms", "env CPU ms/step", "{:.3f}"),
    ("agent_cpu_ms", "agent CPU ms/step", "{:.3f}"),
    ("agent_cpu_max_ms", "busiest", "{:.3f}"),
    ("misses", "misses", "{:.0f}"),
)


def _cell(v: float, fmt: str) -> str:
    return "-" if v != v else fmt.format(v)


def table(rows: list[tuple[str, dict[str, float], bool]]) -> str:
    """Rows of (label, figures, is a ratio) as a plain-text table."""
    width = max(len(label) for label, _, _ in rows) + 2
    head = f"{'':<{width}}" + " ".join(f"{h:>{max(len(h), 8)}}" for _, h, _ in COLUMNS)
    lines = [head, "-" * len(head)]
    for label, fig, ratio in rows:
        cells = []
        for k, h, fmt in COLUMNS:
            v = fig.get(k, float("nan"))
            cells.append(f"{_cell(v, '{:.2f}x' if ratio else fmt):>{max(len(h), 8)}}")
        lines.append(f"{label:<{width}}" + " ".join(cells))
    return "\n".join(lines)


def ratio(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    """``a / b`` figure by figure (NaN where either is not measured or ``b`` is 0)."""
    out = {}
    for k, v in a.items():
        w = b.get(k, float("nan"))
        out[k] = v / w if v == v and w == w and w != 0 else float("nan")
    return out


def verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("met" if ok else "NOT met")


def targets(results: dict[str, dict[str, Any]]) -> list[str]:
    """The issue's targets against the best figures, one line each."""
    lines = []
    med, lar = results.get("medium"), results.get("large")

    def check(v: float | None, good: bool) -> bool | None:
        return None if v is None or v != v else good

    if med is not None:
        s, f = med["best"]["env_steps_s"], med["floor_best"]["env_steps_s"]
        ok = check(s, s >= TARGET_MEDIUM_STEPS)
        lines.append(f"medium swarm >= {TARGET_MEDIUM_STEPS:.0f} env steps/s: {_cell(s, '{:.1f}')}: {verdict(ok)}")
        share = s / f if f == f and f else float("nan")
        lines.append(
            f"medium swarm >= {TARGET_FLOOR_SHARE:.0%} of its floor: {share:.0%} of {f:.1f}: "
            f"{verdict(check(share, share >= TARGET_FLOOR_SHARE))}"
        )
    for name, r in (("medium", med), ("large", lar)):
        if r is not None:
            o = r["best"]["overhead_median_ms"]
            lines.append(
                f"{name} per-episode overhead < {TARGET_OVERHEAD_MS:.0f} ms (median): {_cell(o, '{:.1f}')} ms: "
                f"{verdict(check(o, o < TARGET_OVERHEAD_MS))}"
            )
    if lar is not None:
        s = lar["best"]["env_steps_s"]
        ok = check(s, s >= TARGET_LARGE_STEPS)
        lines.append(f"large swarm >= {TARGET_LARGE_STEPS:.0f} env steps/s: {_cell(s, '{:.1f}')}: {verdict(ok)}")
    return lines


def cpu_bounds(name: str, agents: int, swarm: dict[str, float], floor: dict[str, float]) -> str:
    """What bounds a swarm on this machine's cores: the CPU one env step costs all its processes, and the rate that
    allows if every core were busy all the time, beside the floor's (the best figures of each)."""
    cores = os.cpu_count() or 1

    def budget(f: dict[str, float]) -> tuple[float, float]:
        total = f["env_cpu_ms"] + agents * f["agent_cpu_ms"]
        return total, (cores * 1000 / total if total == total and total > 0 else float("nan"))

    (st, sb), (ft, fb) = budget(swarm), budget(floor)
    used = swarm["env_steps_s"] / sb if sb == sb and sb else float("nan")
    return (
        f"{name}: CPU per env step: environment {_cell(swarm['env_cpu_ms'], '{:.2f}')} ms + {agents} agents x "
        f"{_cell(swarm['agent_cpu_ms'], '{:.2f}')} ms = {_cell(st, '{:.2f}')} ms on {cores} cores: at most "
        f"{_cell(sb, '{:.0f}')} env steps/s with every core busy (reached {_cell(used, '{:.0%}')}); the floor's "
        f"{_cell(ft, '{:.2f}')} ms allows {_cell(fb, '{:.0f}')}"
    )


def gap_bounds(name: str, runs: list[dict[str, Any]]) -> str | None:
    """What bounds the gap between episodes, in the run of the shortest median gap: its two rounds (the end tick to
    the start tick: reports, the record, the reset; then the readies to step 0), and the CPU every process of the
    swarm spent in a gap against what this machine's cores give in that time."""
    runs = [r for r in runs if r.get("gaps")]
    if not runs:
        return None
    r = min(runs, key=lambda r: statistics.median(g["wall_ms"] for g in r["gaps"]))
    gaps, cores = r["gaps"], os.cpu_count() or 1

    def med(k: str) -> float:
        vals = [g[k] for g in gaps if g[k] == g[k]]
        return statistics.median(vals) if vals else float("nan")

    wall, cpu = statistics.fmean(g["wall_ms"] for g in gaps), statistics.fmean(g["cpu_ms"] for g in gaps)
    floor = cpu / cores
    return (
        f"{name}: gap between episodes, median of {len(gaps)}: {med('wall_ms'):.1f} ms; end tick to start tick "
        f"(reports, record, reset) {_cell(med('reports_ms'), '{:.1f}')} ms, start tick to step 0 (readies) "
        f"{_cell(med('ready_ms'), '{:.1f}')} ms; the swarm's processes spent {cpu:.1f} CPU ms a gap (mean): at least "
        f"{floor:.1f} ms on {cores} cores with every core busy, against a mean gap of {wall:.1f} ms "
        f"({floor / wall if wall else float('nan'):.0%} of it)"
    )


def message_lines(name: str, rates: dict[str, float | int]) -> str:
    return (
        f"{name} floor, per env step: 1 tick of {rates['tick_bytes']} B; no positions (each act carries its claim); "
        f"{rates['acts_per_step']:.2f} acting agents, each {rates['ask_rate']:.2f} gets "
        f"({rates['gets_per_step']:.2f} per step: asks of {rates['ask_bytes']} B, answers of "
        f"{rates['advice_bytes']} B) "
        f"and 1 act of {rates['act_bytes']} B"
    )


def plain(obj: Any) -> Any:
    """``obj`` with every NaN as ``None`` (strict JSON)."""
    if isinstance(obj, float):
        return None if obj != obj else obj
    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    return obj


# -- main ----------------------------------------------------------------------------------------------


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=None, help="runs of each swarm and floor; best of them (3; 1 quick)")
    ap.add_argument("--medium-episodes", type=int, default=None, help="the medium swarm's episodes (30; 6 quick)")
    ap.add_argument("--large-episodes", type=int, default=None, help="the large swarm's episodes (20; 2 quick)")
    ap.add_argument("--medium-size", type=int, default=None, help="the medium grid's side (10, the scale's)")
    ap.add_argument("--large-size", type=int, default=None, help="the large grid's side (30, the scale's; 10 quick)")
    ap.add_argument("--floor-steps", type=int, default=None, help="steps each floor runs (3000; 500 quick)")
    ap.add_argument("--only", default="", help="comma-separated swarms, of: medium, large (default both)")
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--step-timeout", type=float, default=5.0, help="the swarms' step deadline (s)")
    ap.add_argument("--out", type=Path, default=None, help="results folder (runs/swarm-bench; runs/swarm-bench-quick)")
    ap.add_argument("--quick", action="store_true", help="a few episodes, a small large grid, one repeat")
    ap.add_argument(
        "--puts-floor",
        action="store_true",
        help="also a floor with the asks and answers as puts, not gets (a what-if for the protocol, not a target)",
    )
    a = ap.parse_args()
    q = a.quick
    repeat = a.repeat or (1 if q else 3)
    large_size = a.large_size if a.large_size is not None else (10 if q else None)
    specs = {
        "medium": Swarm(
            "medium",
            "medium",
            a.medium_episodes or (6 if q else 30),
            size=None if a.medium_size in (None, 10) else a.medium_size,
        ),
        "large": Swarm(
            "large",
            "large",
            a.large_episodes or (2 if q else 20),
            size=None if large_size in (None, 30) else large_size,
            rate=80.0,
        ),
    }
    names = [n for n in a.only.split(",") if n] or list(specs)
    if unknown := [n for n in names if n not in specs]:
        ap.error(f"--only: no swarm {', '.join(unknown)} (choose from medium, large)")
    if repeat < 1 or any(specs[n].episodes < 1 for n in names):
        ap.error("--repeat and the episodes must be at least 1")
    floor_steps = a.floor_steps or (500 if q else 3000)
    out = a.out or Path("runs/swarm-bench-quick" if q else "runs/swarm-bench")
    expected = repeat * sum(
        START_S + s.episodes * s.max_steps / s.rate + FLOOR_START_S + floor_steps / (3 * s.rate)
        for s in (specs[n] for n in names)
    )
    print(
        f"swarm bench: {', '.join(specs[n].label() + f' x {specs[n].episodes} episodes' for n in names)}; "
        f"floors of {floor_steps} steps; best of {repeat}; expected about {duration(expected)}",
        flush=True,
    )
    raw: dict[str, dict[str, list[dict[str, Any]]]] = {
        n: {"swarm": [], "floor": [], "rates": [], "puts": []} for n in names
    }
    per_repeat = 3 if a.puts_floor else 2
    code = 0
    with stop_signals():
        try:
            with JobProgress("swarm bench", repeat * len(names) * per_repeat, unit="runs") as progress:
                for k in range(repeat):
                    for n in names:
                        spec = specs[n]
                        r = swarm_run(spec, out / n / f"swarm-{k + 1}", a.seed, a.step_timeout)
                        raw[n]["swarm"].append(r)
                        progress.advance(f"{n} swarm {k + 1}: {r['ended']}")
                        rates = floor_rates(spec, r)
                        raw[n]["rates"].append(rates)
                        f = floor_run(spec, rates, out / n / f"floor-{k + 1}", floor_steps)
                        raw[n]["floor"].append(f)
                        progress.advance(f"{n} floor {k + 1}: {f['ended']}")
                        if a.puts_floor:
                            fp = floor_run(spec, rates, out / n / f"floor-puts-{k + 1}", floor_steps, asks="puts")
                            raw[n]["puts"].append(fp)
                            progress.advance(f"{n} floor, asks as puts {k + 1}: {fp['ended']}")
        except KeyboardInterrupt:
            print("interrupted: the table has the runs that finished", file=sys.stderr, flush=True)
            code = 130
    results: dict[str, dict[str, Any]] = {}
    rows: list[tuple[str, dict[str, float], bool]] = []
    for n in names:
        swarms = [swarm_figures(r) for r in raw[n]["swarm"]]
        floors = [floor_figures(r) for r in raw[n]["floor"]]
        b, fb = best(swarms), best(floors)
        results[n] = {"best": b, "floor_best": fb, "runs": raw[n], "figures": swarms, "floor_figures": floors}
        rows += [(f"{specs[n].label()} swarm", b, False), (f"{n} floor", fb, False)]
        rows.append((f"{n} swarm / floor", ratio(b, fb), True))
        if raw[n]["puts"]:
            results[n]["puts_floor_best"] = pb = best([floor_figures(r) for r in raw[n]["puts"]])
            rows.append((f"{n} floor, asks as puts (what-if)", pb, False))
        if any(r["ended"] != "completed" for r in raw[n]["swarm"] + raw[n]["floor"]):
            code = code or 1
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(plain(results), indent=2, default=str))
    print()
    if rows:
        print(table(rows))
    print()
    for n in names:
        if raw[n]["rates"]:
            print(message_lines(n, raw[n]["rates"][-1]))
        each = "; ".join(
            f"{_cell(s['env_steps_s'], '{:.1f}')} / {_cell(f['env_steps_s'], '{:.1f}')}"
            for s, f in zip(results[n]["figures"], results[n]["floor_figures"], strict=False)
        )
        print(f"{n}: env steps/s of each run, swarm / floor: {each}")
        for r in raw[n]["swarm"] + raw[n]["floor"]:
            if r["ended"] != "completed":
                print(f"{n}: a run ended {r['ended']}")
    print()
    for n in names:
        if results[n]["figures"] and results[n]["floor_figures"]:
            print(cpu_bounds(n, specs[n].agents, results[n]["best"], results[n]["floor_best"]))
        if (line := gap_bounds(n, raw[n]["swarm"])) is not None:
            print(line)
    print()
    for line in targets({n: r for n, r in results.items() if r["figures"]}):
        print(line)
    print(
        f"\nsteps/s over the stepping time (step-0 tick to end tick of each episode, seen here); overall: first "
        f"step 0 to last end; best of {repeat}; ratios: swarm best / floor best. Folders and results.json in {out}"
    )
    return code


if __name__ == "__main__":
    sys.exit(main())
