"""``brnes spy``: an inference attacker as its own process, joining a running swarm.

As the paper's threat model has it (section III-B), it poses as an advisee and queries one
advisor (its ``target``) about every state, over and over, to rebuild its Q-table; then, each
step, it predicts the target's next action from the cell the target claims (in its act, or in
the position it publishes under ``--trust-positions``), as the argmax of the rebuilt row, and
checks the prediction against the action the target publishes. It is told nothing the protocol
does not tell anyone: it claims to have visited each state 0 times so that the target's EGC lets
it answer, and it fights whatever LDP the swarm uses. It takes no body on the grid. An advisor
answers only at the step it is at, so the spy asks at the newest step tick it has, skipping
those it fell behind on.

:func:`main` is one session: start (join, take a guest slot, declare everything), run (until
the swarm stops), stop; SIGTERM stops it like Ctrl-C. Its record folder (``out``, written by
:class:`brnes.records.guest.SpyRecord`) holds ``config.json``, ``spy.csv`` (per episode:
predictions, hits, success rate, queries sent, answers received), ``rebuilt.npz`` and
``summary.json``, whose status says whether the run ended, was interrupted or failed.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import deque
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import zenoh

from brnes.daemons import protocol as p
from brnes.daemons.counters import Counters
from brnes.daemons.inbound import Inbound
from brnes.daemons.join import GuestSlot, Joined, fetch_config
from brnes.daemons.lifecycle import stop_signals
from brnes.daemons.querying import gather_advice
from brnes.daemons.zconf import NetError, NetOptions, open_session
from brnes.errors import SettingsError
from brnes.records.guest import SpyRecord
from brnes.records.runfolder import STATUS_COMPLETE, STATUS_FAILED, STATUS_INTERRUPTED

log = logging.getLogger("brnes.spy")


@dataclass(frozen=True)
class SpySettings:
    """Everything ``brnes spy`` needs."""

    net: NetOptions
    target: int
    """The agent whose Q-table it rebuilds and whose actions it predicts."""
    out: Path
    """Its record folder."""
    agent: int | None = None
    """The guest id it wants (``None``: the lowest free one)."""
    queries_per_step: int = 8
    join_timeout: float = 30.0
    idle_timeout: float = 120.0

    def __post_init__(self) -> None:
        if self.queries_per_step < 1:
            raise SettingsError(f"must be >= 1, got {self.queries_per_step}", field="queries_per_step")
        if self.target < 0:
            raise SettingsError(f"must be an agent id (>= 0), got {self.target}", field="target")
        if self.join_timeout <= 0:
            raise SettingsError(f"must be > 0, got {self.join_timeout:g}", field="join_timeout")


@dataclass
class SpyEpisode:
    """One episode's tally."""

    predictions: int = 0
    hits: int = 0
    queries: int = 0
    answers: int = 0
    distinct: int = 0
    """Answers unlike every earlier one for the same state: the only ones that tell the spy anything new."""

    def add(self, other: SpyEpisode) -> None:
        """Add ``other``'s counts to these."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    @property
    def success_rate(self) -> float:
        """Share of predictions that were right."""
        return self.hits / self.predictions if self.predictions else 0.0


EpisodeHook = Callable[[int, SpyEpisode, float], None]
"""Called at each episode end with the episode, its tally and the success rate so far."""


def main(settings: SpySettings, on_episode: EpisodeHook | None = None) -> int:
    """``brnes spy``: spy until the swarm stops (0) or the spy is interrupted (130); its record is written anyway."""
    record = SpyRecord(settings.out)  # the folder is checked before joining
    with stop_signals() as stop, open_session(settings.net) as session:
        spy = SpyDaemon.start(session, settings, record, on_episode)
        status = STATUS_FAILED
        try:
            spy.run()
            if stop.seen:  # a KeyboardInterrupt lost inside a __del__: still an interrupted run
                raise KeyboardInterrupt
            status = STATUS_COMPLETE
        except KeyboardInterrupt:
            status = STATUS_INTERRUPTED
            log.info("spy %d interrupted: leaving swarm %r", spy.me, spy.keys.swarm)
        finally:
            spy.stop(status)
    return 0 if status == STATUS_COMPLETE else 130


class SpyDaemon:
    """Rebuilds the target's Q-table from its answers, predicts its moves: :meth:`start`, :meth:`run`, :meth:`stop`."""

    @classmethod
    def start(
        cls, session: zenoh.Session, settings: SpySettings, record: SpyRecord, on_episode: EpisodeHook | None = None
    ) -> SpyDaemon:
        """Learn the run's config, take a guest slot (the target checked against the run), declare everything."""
        keys = p.Keys(settings.net.swarm)
        joined = fetch_config(session, keys, settings.join_timeout)
        slot = GuestSlot(
            "spy", "rebuild", settings.target, body=False, wanted=settings.agent, target_needed="must be an agent id"
        )
        me = slot.acquire(session, keys, joined)
        return cls(session, keys, settings, record, joined, me, slot, on_episode)

    def __init__(
        self,
        session: zenoh.Session,
        keys: p.Keys,
        settings: SpySettings,
        record: SpyRecord,
        joined: Joined,
        me: int,
        slot: GuestSlot,
        on_episode: EpisodeHook | None = None,
    ) -> None:
        self.session = session
        self.keys = keys
        self.s = settings
        self.record = record
        self.me = me
        self.run_id = joined.run
        self.lim = joined.limits
        self.cells = joined.config.grid.cells
        self.counters = Counters()
        self.inbound = Inbound(keys, self.lim, self.run_id, self.counters)
        self.sums = np.zeros((self.cells, 4))
        self.counts = np.zeros(self.cells, dtype=np.int64)
        self.total = SpyEpisode()
        self.episode = SpyEpisode()
        self._on_episode = on_episode
        self._ticks: queue.Queue[p.Tick] = queue.Queue()
        self._held: deque[p.Tick] = deque()  # ticks taken off the queue while skipping ahead, not yet handled
        self._lock = threading.Lock()
        self._cells: dict[tuple[int, int], int] = {}  # the target's published cell per (episode, step)
        self._seen: set[tuple[int, tuple[float, ...]]] = set()  # (state, row) of every answer so far
        record.start(
            {
                "swarm": keys.swarm,
                "run": self.run_id,
                "id": me,
                "target": settings.target,
                "queries_per_step": settings.queries_per_step,
                "swarm_config": joined.config.to_dict(),
            }
        )

        # Every handle, declared here and only here (undeclared in reverse by stop()); the hello just before the token.
        self._handles = ExitStack()
        declare = self._handles.enter_context
        target = settings.target
        declare(session.declare_subscriber(keys.tick, self.inbound.subscriber("tick", p.Tick.decode, self._ticks.put)))
        declare(
            session.declare_subscriber(
                keys.position(target), self.inbound.subscriber("pos", p.Position.decode, self._on_position)
            )
        )
        declare(
            session.declare_subscriber(
                keys.action(target), self.inbound.subscriber("act", p.Act.decode, self._on_action)
            )
        )
        self._tally_pub = declare(session.declare_publisher(keys.spy(me)))
        session.put(keys.hello(me), slot.hello(self.run_id, me).encode())
        declare(session.liveliness().declare_token(keys.agent_alive(me)))
        log.info("spy %d watching agent %d of swarm %r", me, settings.target, keys.swarm)

    def stop(self, status: str) -> None:
        """Write what it rebuilt and its summary (``status``: complete, interrupted or failed); undeclare everything."""
        try:
            seen = SpyEpisode()  # the closed episodes and the one a stop cut short: nothing learned is left out
            with self._lock:
                seen.add(self.total)
                seen.add(self.episode)
                # The rebuilt table's counts are the answers by definition: a signal between the two
                # updates in `run` cannot make the summary disagree with the table it describes.
                seen.answers = int(self.counts.sum())
            totals = {
                "success_rate": seen.success_rate,
                "predictions": seen.predictions,
                "hits": seen.hits,
                "queries": seen.queries,
                "answers": seen.answers,
                "distinct_answers": seen.distinct,
                "states_known": int(np.count_nonzero(self.counts)),
                "dropped_messages": self.counters.total,
                "dropped_by_reason": self.counters.as_dict(),
            }
            self.record.finish(status, totals, (self.rebuilt(), self.counts.copy()))
            log.info(
                "spy %d: success rate %.1f%% over %d predictions (%s)",
                self.me,
                100 * seen.success_rate,
                seen.predictions,
                status,
            )
        finally:
            self._handles.close()

    # -- inbound (Zenoh's threads) ---------------------------------------------------------

    def _on_position(self, pos: p.Position) -> None:
        with self._lock:
            self._cells[(pos.episode, pos.step)] = pos.cell

    def _on_action(self, act: p.Act) -> None:
        if act.step < 0:
            return  # a "ready", not a move
        with self._lock:
            published = self._cells.pop((act.episode, act.step), None)  # positions exist under --trust-positions only
            cell = act.cell if act.cell >= 0 else published  # protocol 4: the act says where it was taken
            if cell is None or self.counts[cell] == 0:
                return  # nothing known of that state yet: no prediction
            guess = int(np.argmax(self.sums[cell] / self.counts[cell]))
            self.episode.predictions += 1
            self.episode.hits += int(guess == act.action)

    # -- the attack ------------------------------------------------------------------------

    def run(self) -> None:
        """Ask, rebuild and predict until the swarm stops."""
        next_state = 0
        while True:
            tick = self._next_tick()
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
            asks = [
                (
                    s,
                    self.keys.advice(target, self.me),
                    p.Ask(self.run_id, self.me, tick.episode, tick.step, s, 0).encode(),
                )
                for s in states
            ]
            replies = gather_advice(self.session, asks, timeout, self.inbound)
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

    def _next_tick(self) -> p.Tick:
        """The next tick to handle; of several step ticks already waiting, only the newest.

        The target answers an ask only at the step it is at (older asks get ``nil``), so a spy that
        fell a step behind would ask about steps already gone for the rest of the run: each round
        of asks takes a round trip, as long as a step of a fast swarm. It skips ahead instead, as a
        real attacker would; start, end and stop ticks are never skipped.
        """
        if self._held:
            return self._held.popleft()
        try:
            tick = self._ticks.get(timeout=self.s.idle_timeout)
        except queue.Empty:
            raise NetError(f"swarm {self.keys.swarm!r} sent nothing for {self.s.idle_timeout:g} s") from None
        while tick.phase == p.PHASE_STEP:
            try:
                newer = self._ticks.get_nowait()
            except queue.Empty:
                break
            if newer.phase != p.PHASE_STEP:
                self._held.append(newer)
                break
            tick = newer
        return tick

    def _close_episode(self, episode: int) -> None:
        with self._lock:
            e, self.episode = self.episode, SpyEpisode()
            known = int(np.count_nonzero(self.counts))
        self.total.add(e)
        self.record.episode(
            {
                "episode": episode,
                "predictions": e.predictions,
                "hits": e.hits,
                "success_rate": e.success_rate,
                "queries": e.queries,
                "answers": e.answers,
                "distinct_answers": e.distinct,
                "states_known": known,
            }
        )
        # Observers (``brnes watch --web``) draw the success rate from these; nobody in the run acts on them.
        tally = p.SpyTally(self.run_id, self.me, self.s.target, episode, e.predictions, e.hits)
        self._tally_pub.put(tally.encode())
        if self._on_episode is not None:
            self._on_episode(episode, e, self.success_rate)

    @property
    def success_rate(self) -> float:
        """Share of predictions that were right, over the whole run so far."""
        return self.total.success_rate

    def rebuilt(self) -> np.ndarray:
        """The spy's picture of the target's Q-table: the mean answer per state (NaN where it has none)."""
        with self._lock:
            est = np.full_like(self.sums, np.nan)
            known = self.counts > 0
            est[known] = self.sums[known] / self.counts[known, None]
        return est
