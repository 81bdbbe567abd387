"""``brnes spy``: an inference attacker as its own process, joining a running swarm.

As the paper's threat model has it (section III-B), it poses as an advisee and queries one
advisor (``--target``) about every state, over and over, to rebuild its Q-table; then, each
step, it predicts the target's next action from the position the target publishes, as the
argmax of the rebuilt row, and checks the prediction against the action the target
publishes. It is told nothing the protocol does not tell anyone: it claims to have visited
each state 0 times so that the target's EGC lets it answer, and it fights whatever LDP the
swarm uses. It takes no body on the grid.

Its run folder (``--out``) holds ``spy.csv`` (per episode: predictions, hits, success rate,
queries sent, answers received) and ``summary.json``.
"""

from __future__ import annotations

import csv
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from brnes.daemons import protocol as p
from brnes.daemons.counters import Counters
from brnes.daemons.join import fetch_config, guest_id
from brnes.daemons.querying import gather_advice
from brnes.daemons.zconf import NetError, NetOptions, open_session
from brnes.records.runfolder import atomic_savez, atomic_write_json

log = logging.getLogger("brnes.spy")

SPY_COLUMNS = ("episode", "predictions", "hits", "success_rate", "queries", "answers", "distinct_answers", "states_known")


@dataclass(frozen=True)
class SpySettings:
    """Everything ``brnes spy`` needs."""

    net: NetOptions
    target: int
    out: Path
    agent: int | None = None
    queries_per_step: int = 8
    join_timeout: float = 30.0
    idle_timeout: float = 120.0


@dataclass
class SpyEpisode:
    """One episode's tally."""

    predictions: int = 0
    hits: int = 0
    queries: int = 0
    answers: int = 0
    distinct: int = 0
    """Answers unlike every earlier one for the same state: the only ones that tell the spy anything new."""


class SpyDaemon:
    """Rebuilds the target's Q-table from its answers and predicts its actions."""

    def __init__(self, settings: SpySettings, on_episode: Callable[[int, SpyEpisode, float], None] | None = None) -> None:
        if settings.queries_per_step < 1:
            raise NetError(f"--queries-per-step: must be >= 1, got {settings.queries_per_step}")
        self.s = settings
        self.keys = p.Keys(settings.net.swarm)
        self.counters = Counters()
        self._ticks: queue.Queue[p.Tick] = queue.Queue()
        self._lock = threading.Lock()
        self._cells: dict[tuple[int, int], int] = {}  # the target's published cell per (episode, step)
        self._seen: set[tuple[int, tuple[float, ...]]] = set()  # (state, row) of every answer so far
        self._on_episode = on_episode
        self.me = -1
        self.total = SpyEpisode()
        self.episode = SpyEpisode()

    def run(self) -> int:
        """Spy until the swarm stops (or Ctrl-C); return the exit code."""
        self.s.out.mkdir(parents=True, exist_ok=True)
        with open_session(self.s.net) as session:
            joined = fetch_config(session, self.keys, self.s.join_timeout)
            n = joined.config.grid.agents
            if not 0 <= self.s.target < n:
                raise NetError(f"--target: must be an agent id in 0..{n - 1}, got {self.s.target}")
            self.me = guest_id(session, self.keys, self.s.agent, "spy")
            self.run_id, self.lim, self.cells = joined.run, joined.limits, joined.config.grid.cells
            self.sums = np.zeros((self.cells, 4))
            self.counts = np.zeros(self.cells, dtype=np.int64)
            self._write_meta(joined.config.to_dict())
            keep = [
                session.declare_subscriber(self.keys.tick, self._on_tick),
                session.declare_subscriber(self.keys.position(self.s.target), self._on_position),
                session.declare_subscriber(self.keys.action(self.s.target), self._on_action),
            ]
            hello = p.Hello(self.run_id, self.me, "spy", "rebuild", self.s.target, False)
            session.put(self.keys.hello(self.me), hello.encode())
            keep.append(session.liveliness().declare_token(self.keys.agent_alive(self.me)))
            log.info("spy %d watching agent %d of swarm %r", self.me, self.s.target, self.keys.swarm)
            status = "complete"
            try:
                self._follow(session)
            except KeyboardInterrupt:
                status = "interrupted"
            finally:
                self._finish(status)
                del keep
        return 0 if status == "complete" else 130

    # -- inbound ---------------------------------------------------------------------------

    def _on_tick(self, sample: zenoh.Sample) -> None:
        try:
            tick = p.Tick.decode(sample.payload.to_bytes(), self.lim)
        except p.ProtocolError as e:
            self.counters.bad("tick", str(e))
            return
        if tick.run == self.run_id:
            self._ticks.put(tick)

    def _on_position(self, sample: zenoh.Sample) -> None:
        try:
            pos = p.Position.decode(sample.payload.to_bytes(), self.lim)
        except p.ProtocolError as e:
            self.counters.bad("pos", str(e))
            return
        if pos.run == self.run_id and pos.agent == self.s.target:
            with self._lock:
                self._cells[(pos.episode, pos.step)] = pos.cell

    def _on_action(self, sample: zenoh.Sample) -> None:
        try:
            act = p.Act.decode(sample.payload.to_bytes(), self.lim)
        except p.ProtocolError as e:
            self.counters.bad("act", str(e))
            return
        if act.run != self.run_id or act.agent != self.s.target or act.step < 0:
            return
        with self._lock:
            cell = self._cells.pop((act.episode, act.step), None)
            if cell is None or self.counts[cell] == 0:
                return  # nothing known of that state yet: no prediction
            guess = int(np.argmax(self.sums[cell] / self.counts[cell]))
            self.episode.predictions += 1
            self.episode.hits += int(guess == act.action)

    # -- the attack ------------------------------------------------------------------------

    def _follow(self, session: zenoh.Session) -> None:
        next_state = 0
        while True:
            try:
                tick = self._ticks.get(timeout=self.s.idle_timeout)
            except queue.Empty:
                raise NetError(f"swarm {self.keys.swarm!r} sent nothing for {self.s.idle_timeout:g} s") from None
            if tick.phase == p.PHASE_STOP:
                return
            if tick.phase == p.PHASE_END:
                self._close_episode(tick.episode)
                continue
            if tick.phase != p.PHASE_STEP:
                continue
            # Ask about the next few states, round robin, all at once, claiming no visits of its own.
            states = [(next_state + k) % self.cells for k in range(self.s.queries_per_step)]
            next_state = (next_state + self.s.queries_per_step) % self.cells
            timeout = max(0.05, tick.deadline_ms / 2000.0)
            target = self.s.target
            asks = [(s, self.keys.advice(target), p.Ask(self.run_id, self.me, tick.episode, tick.step, s, 0).encode()) for s in states]
            replies = gather_advice(session, asks, timeout, self.lim, lambda why: self.counters.bad("advice", why))
            self.episode.queries += len(asks)
            for s, adv in replies:
                if adv.row is not None and adv.advisor == target:
                    with self._lock:
                        self.sums[s] += adv.row
                        self.counts[s] += 1
                    self.episode.answers += 1
                    answer = (s, tuple(adv.row))
                    if answer not in self._seen:  # a repeat (a ledger's memoized answer) adds nothing
                        self._seen.add(answer)
                        self.episode.distinct += 1

    def _close_episode(self, episode: int) -> None:
        with self._lock:
            e, self.episode = self.episode, SpyEpisode()
            known = int(np.count_nonzero(self.counts))
        for k in ("predictions", "hits", "queries", "answers", "distinct"):
            setattr(self.total, k, getattr(self.total, k) + getattr(e, k))
        rate = e.hits / e.predictions if e.predictions else 0.0
        path = self.s.out / "spy.csv"
        new = not path.exists()
        with path.open("a", newline="") as f:
            w = csv.writer(f)
            if new:
                w.writerow(SPY_COLUMNS)
            w.writerow([episode, e.predictions, e.hits, rate, e.queries, e.answers, e.distinct, known])
        if self._on_episode is not None:
            self._on_episode(episode, e, self.success_rate)

    @property
    def success_rate(self) -> float:
        """Share of predictions that were right, over the whole run so far."""
        return self.total.hits / self.total.predictions if self.total.predictions else 0.0

    def _write_meta(self, config: dict[str, Any]) -> None:
        atomic_write_json(self.s.out / "config.json", {
            "kind": "spy", "swarm": self.keys.swarm, "run": self.run_id, "id": self.me, "target": self.s.target,
            "queries_per_step": self.s.queries_per_step, "swarm_config": config, "started": time.time(),
        })  # fmt: skip

    def rebuilt(self) -> np.ndarray:
        """The spy's picture of the target's Q-table: the mean answer per state (NaN where it has none)."""
        with self._lock:
            est = np.full_like(self.sums, np.nan)
            known = self.counts > 0
            est[known] = self.sums[known] / self.counts[known, None]
        return est

    def _finish(self, status: str) -> None:
        if hasattr(self, "sums"):  # it joined: keep what it rebuilt, to be scored against the target's real table
            atomic_savez(self.s.out / "rebuilt.npz", q=self.rebuilt(), answers=self.counts.copy())
        atomic_write_json(self.s.out / "summary.json", {
            "status": status, "success_rate": self.success_rate, "predictions": self.total.predictions,
            "hits": self.total.hits, "queries": self.total.queries, "answers": self.total.answers, "distinct_answers": self.total.distinct,
            "states_known": int(np.count_nonzero(self.counts)), "dropped_messages": self.counters.malformed,
        })  # fmt: skip
