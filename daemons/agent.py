"""The agent daemon: one learning agent as its own process, a Zenoh peer.

It learns the run's config from the environment, then follows the ticks. Each step it
observes its cell, publishes its position, and, when its EHC says so, asks the agents in
its neighbour zone (their published positions) for advice, all at once with a deadline;
it merges what comes back, acts, and publishes its action. Its queryable answers other
agents' requests with its LDP-noised row, applying the EGC and its budget itself. All the
learning is :class:`brnes.learner.Learner`, which calls the simulator's own kernels.

At every episode end it reports its figures to the environment and writes a checkpoint
(Q-table, visit counts, budgets, stream state) atomically.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zenoh

from brnes.config import RunConfig
from brnes.daemons import protocol as p
from brnes.daemons.counters import Counters
from brnes.daemons.join import Joined, fetch_config, guest_id
from brnes.daemons.querying import gather_advice
from brnes.daemons.zconf import NetError, NetOptions, open_session
from brnes.learner import Learner
from brnes.metrics import PeerTally
from brnes.records.checkpoint import CheckpointError, checkpoint_path, load_checkpoint, save_checkpoint

log = logging.getLogger("brnes.agent")


@dataclass(frozen=True)
class AgentSettings:
    """Everything ``brnes agent`` needs: which agent, and how to reach the swarm."""

    agent: int
    net: NetOptions
    checkpoint_dir: Path | None = None
    join_timeout: float = 30.0
    idle_timeout: float = 120.0


class AgentDaemon:
    """``main(settings)`` around a Zenoh session: join, follow the ticks, leave."""

    def __init__(self, settings: AgentSettings, learner_factory: Callable[[RunConfig, int], Learner] = Learner) -> None:
        self.s = settings
        self.me = settings.agent
        """This agent's id (a guest learns its id only when it joins)."""
        self.keys = p.Keys(settings.net.swarm)
        self.counters = Counters()
        self._factory = learner_factory
        self._ticks: queue.Queue[p.Tick] = queue.Queue()
        self._cv = threading.Condition()  # guards the learner and the step it is at
        self._at: tuple[int, int] = (-1, -1)  # (episode, step) the learner has observed
        self._positions: dict[tuple[int, int], dict[int, int]] = {}
        self.learner: Learner | None = None
        self.run_id = ""
        self.lim: p.Limits | None = None
        self.guests = 0
        self._deadline_s = 2.0
        self._tick: p.Tick | None = None
        self._last_tick: tuple[int, int, int] = (-1, -1, -1)
        self.peers: dict[int, PeerTally] = {}
        self._env_gone_at: float | None = None  # when the environment's token vanished (it crashed or was cut off)
        self._liars: set[int] = set()  # peers caught lying about their position this episode: not asked again in it

    # -- joining ---------------------------------------------------------------------------

    def _check_id(self, session: zenoh.Session, joined: Joined) -> None:
        """An honest agent's id is one of the run's ``0..N-1`` that nobody holds: the environment says which."""
        n = joined.config.grid.agents
        if not 0 <= self.me < n:
            raise NetError(f"--id: {self.me} is outside 0..{n - 1} for swarm {self.keys.swarm!r}")
        try:
            guest_id(session, self.keys, self.me, "agent")
        except NetError as e:
            raise NetError(f"--id: {e}") from e

    def _joining(self, session: zenoh.Session) -> None:
        """Hook run just before the agent's token appears (a guest says what it is here)."""

    def _not_member(self, tick: p.Tick) -> None:
        """Hook: an episode started without this agent (it joined late, or the environment missed its hello)."""

    def _published_cell(self, tick: p.Tick) -> int:
        """The cell this agent tells its peers it is on: the truth, for an honest agent."""
        return tick.cells[self.me]

    def _asked(self, ask: p.Ask) -> None:
        """Hook: a valid request for the current step arrived (adversaries keep statistics here)."""

    # -- inbound ---------------------------------------------------------------------------

    def _on_tick(self, sample: zenoh.Sample) -> None:
        assert self.lim is not None
        try:
            tick = p.Tick.decode(sample.payload.to_bytes(), self.lim)
        except p.ProtocolError as e:
            self.counters.bad("tick", str(e))
            return
        if tick.run != self.run_id:
            self.counters.wrong_run += 1
            return
        with self._cv:
            if tick.order <= self._last_tick:  # a replay (or a duplicate): ticks only move forward
                self.counters.replayed += 1
                return
            self._last_tick = tick.order
        self._ticks.put(tick)

    def _on_env_alive(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            self._env_gone_at = time.monotonic()
            log.warning("agent %d: the environment of swarm %r is gone; waiting for it to come back (up to %g s)",
                        self.me, self.keys.swarm, self.s.idle_timeout)  # fmt: skip
        elif self._env_gone_at is not None:
            log.info("agent %d: the environment is back after %.1f s", self.me, time.monotonic() - self._env_gone_at)
            self._env_gone_at = None

    def _on_position(self, sample: zenoh.Sample) -> None:
        assert self.lim is not None
        try:
            pos = p.Position.decode(sample.payload.to_bytes(), self.lim)
        except p.ProtocolError as e:
            self.counters.bad("pos", str(e))
            return
        if pos.run != self.run_id:
            self.counters.wrong_run += 1
            return
        if self.keys.agent_of(str(sample.key_expr)) != pos.agent:
            self.counters.spoofed += 1
            return
        with self._cv:
            at = (pos.episode, pos.step)
            if at >= self._at:  # keep only the current step and the next
                self._positions.setdefault(at, {})[pos.agent] = pos.cell
                if at == self._at:
                    self._check_claim(pos.agent, pos.cell)
                self._cv.notify_all()
            else:
                self.counters.stale += 1

    def _check_claim(self, peer: int, cell: int) -> None:
        """Compare a peer's published cell with the environment's tick for the current step (under the lock)."""
        tick = self._tick
        if tick is None or peer == self.me or peer >= len(tick.cells) or tick.cells[peer] == cell:
            return
        self.peers.setdefault(peer, PeerTally()).lies += 1
        if peer not in self._liars:
            self._liars.add(peer)
            log.warning("agent %d: peer %d claims cell %d, the tick has %d; ignoring it this episode", self.me, peer, cell, tick.cells[peer])

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            data = query.payload.to_bytes() if query.payload is not None else b""
            reply = self._answer(data)
            if reply is not None:
                query.reply(query.key_expr, reply)
        except Exception as e:  # never let a request take the daemon down
            self.counters.bad("ask", f"{type(e).__name__}: {e}")
        finally:
            query.drop()

    def _answer(self, data: bytes) -> bytes | None:
        assert self.lim is not None and self.learner is not None
        try:
            head = p.decode(data, "ping")
            return p.encode("pong", run=self.run_id, id=self.me) if head else None
        except p.ProtocolError:
            pass
        try:
            ask = p.Ask.decode(data, self.lim)
        except p.ProtocolError as e:
            self.counters.bad("ask", str(e))
            return None
        if ask.run != self.run_id:
            self.counters.wrong_run += 1
            return None
        want = (ask.episode, ask.step)
        row = None
        with self._cv:
            # A request can arrive before this agent has seen the tick of that step: wait for it.
            self._cv.wait_for(lambda: self._at >= want, timeout=self._deadline_s)
            if self._at == want:
                self._asked(ask)
                out = self.learner.answer(ask.advisee, ask.state, ask.visits)
                row = None if out is None else out.tolist()
            else:
                self.counters.stale += 1
        return p.Advice(run=self.run_id, advisor=self.me, episode=ask.episode, step=ask.step, row=row).encode()

    # -- the run ---------------------------------------------------------------------------

    def run(self) -> int:
        """Join the swarm and follow the environment until it says stop; return the exit code."""
        with open_session(self.s.net) as session:
            joined = fetch_config(session, self.keys, self.s.join_timeout)
            self.run_id, config, self.guests, self.lim = joined.run, joined.config, joined.guests, joined.limits
            self._check_id(session, joined)
            self.learner = self._factory(config, self.me)
            self._resume()
            self._joining(session)
            keep = [
                session.declare_subscriber(self.keys.tick, self._on_tick),
                session.declare_subscriber(self.keys.position(), self._on_position),
                session.declare_queryable(self.keys.advice(self.me), self._on_query),
                session.liveliness().declare_subscriber(self.keys.env_alive, self._on_env_alive),
            ]
            self._pos_pub = session.declare_publisher(self.keys.position(self.me), congestion_control=zenoh.CongestionControl.BLOCK)
            self._act_pub = session.declare_publisher(self.keys.action(self.me), congestion_control=zenoh.CongestionControl.BLOCK)
            self._report_pub = session.declare_publisher(self.keys.report(self.me), congestion_control=zenoh.CongestionControl.BLOCK)
            keep.append(session.liveliness().declare_token(self.keys.agent_alive(self.me)))
            log.info("agent %d joined swarm %r (run %s) as %s", self.me, self.keys.swarm, self.run_id, self.learner.role)
            try:
                self._follow(session)
            finally:
                del keep
        return 0

    def _resume(self) -> None:
        """Take up the last checkpoint of this agent in this run, if there is one (a restart after a crash)."""
        assert self.learner is not None
        if self.s.checkpoint_dir is None or self.learner.guest:
            return
        path = checkpoint_path(self.s.checkpoint_dir, self.me)
        if not path.exists():
            return
        saved = load_checkpoint(path, run_id=self.run_id, agent=self.me)
        try:
            self.learner.restore(saved)
        except ValueError as e:
            raise CheckpointError(f"checkpoint {path} does not fit this run: {e}") from e
        log.info("agent %d resumed from its checkpoint after episode %d (%d visits learned)", self.me, saved["episode"], int(saved["visits"].sum()))

    def _follow(self, session: zenoh.Session) -> None:
        learner = self.learner
        assert learner is not None
        while True:
            tick = self._next_tick()
            self._deadline_s = tick.deadline_ms / 1000.0
            if tick.phase == p.PHASE_STOP:
                log.info("agent %d: the environment says stop", self.me)
                return
            if self.me not in tick.members:
                if tick.phase == p.PHASE_START:
                    self._not_member(tick)
                continue  # not playing this episode (joined late): wait for the next one
            if tick.phase == p.PHASE_START:
                with self._cv:
                    learner.begin_episode(tick.episode)
                    self._at = (tick.episode, -1)
                    self._positions.clear()
                    self._liars.clear()
                self._wait_for_mesh(session, tick)
                self._act_pub.put(p.Act(self.run_id, self.me, tick.episode, -1, -1).encode())
                continue
            if tick.episode != learner.episode:
                continue  # a tick of an episode this agent did not start (it joined mid-episode)
            with self._cv:
                self._learn_from(tick)
            if tick.phase == p.PHASE_END:
                self._end_episode(tick)
                continue
            self._step(session, tick)

    def _next_tick(self) -> p.Tick:
        """The next tick; while the environment is away, a status line every 10 s, and an error after the idle timeout."""
        quiet_since = time.monotonic()
        while True:
            try:
                return self._ticks.get(timeout=10.0)
            except queue.Empty:
                waited = time.monotonic() - quiet_since
                if waited >= self.s.idle_timeout:
                    raise NetError(f"the environment of swarm {self.keys.swarm!r} sent nothing for {self.s.idle_timeout:g} s") from None
                if self._env_gone_at is not None:
                    log.warning("agent %d: still waiting for the environment (%.0f s of %g)", self.me, waited, self.s.idle_timeout)

    def _learn_from(self, tick: p.Tick) -> None:
        assert self.learner is not None
        last, me = tick.last, self.me
        if last is None or not last.acted[me]:
            self.learner.forfeit()  # no step yet, or the action missed the deadline: it never counted
        else:
            self.learner.learn(last.rewards[me], tick.cells[me], last.reached[me])

    def _step(self, session: zenoh.Session, tick: p.Tick) -> None:
        learner, me = self.learner, self.me
        assert learner is not None
        with self._cv:
            asking = learner.observe(tick.step, tick.cells[me], tick.done[me])
            self._at = (tick.episode, tick.step)
            self._tick = tick
            self._positions = {k: v for k, v in self._positions.items() if k >= self._at}
            for peer, cell in self._positions.get(self._at, {}).items():  # claims that came before the tick
                self._check_claim(peer, cell)
            self._cv.notify_all()
        self._pos_pub.put(p.Position(self.run_id, me, tick.episode, tick.step, self._published_cell(tick), tick.done[me]).encode())
        if asking:
            deadline = time.monotonic() + self._deadline_s / 2
            peers = [j for j in tick.members if j != me]
            targets = self._zone(peers, tick, deadline)
            answers = self._ask(session, targets, tick, deadline)
            with self._cv:
                learner.merge(len(targets), answers)
        with self._cv:
            action = learner.act()
        if action >= 0:
            self._act_pub.put(p.Act(self.run_id, me, tick.episode, tick.step, action).encode())

    def _zone(self, peers: list[int], tick: p.Tick, deadline: float) -> list[int]:
        learner = self.learner
        assert learner is not None
        if not learner.params.zone:
            return peers
        at = (tick.episode, tick.step)
        if learner.params.trust_positions:
            with self._cv:
                # The paper's rule: the zone from the positions the peers publish for this step.
                # (Wait for each peer by id: this agent's own position comes back to it too.)
                self._cv.wait_for(lambda: all(j in self._positions.get(at, {}) for j in peers), timeout=max(0.0, deadline - time.monotonic()))
                seen = dict(self._positions.get(at, {}))
        else:
            # The environment's tick says where every body is: no claim needs to be believed, or awaited.
            seen = {j: tick.cells[j] for j in peers}
        targets = []
        with self._cv:
            for j in peers:
                tally = self.peers.setdefault(j, PeerTally())
                tally.asking_steps += 1
                tally.truly_in_zone += int(learner.wants_to_ask(tick.cells[j]))
                if j in seen and (learner.params.trust_positions or j not in self._liars) and learner.wants_to_ask(seen[j]):
                    tally.seen_in_zone += 1
                    targets.append(j)
        return targets

    def _ask(self, session: zenoh.Session, targets: list[int], tick: p.Tick, deadline: float) -> dict[int, np.ndarray]:
        learner = self.learner
        assert learner is not None and self.lim is not None
        if not targets:
            return {}
        state, visits = learner.request
        ask = p.Ask(self.run_id, self.me, tick.episode, tick.step, state, visits).encode()
        timeout = max(0.05, deadline - time.monotonic())
        replies = gather_advice(session, [(j, self.keys.advice(j), ask) for j in targets], timeout, self.lim,
                                lambda why: self.counters.bad("advice", why))  # fmt: skip
        now = (tick.episode, tick.step)
        return {j: np.array(a.row) for j, a in replies if a.advisor == j and a.run == self.run_id and (a.episode, a.step) == now and a.row}

    def _wait_for_mesh(self, session: zenoh.Session, tick: p.Tick) -> None:
        """Wait until every other member answers a ping: peers link directly, not through the environment."""
        others = {j for j in tick.members if j != self.me}
        deadline = time.monotonic() + 15.0
        ping = p.encode("ping", run=self.run_id, id=self.me)
        while others and time.monotonic() < deadline:
            pending = [(j, session.get(self.keys.advice(j), payload=ping, timeout=0.5)) for j in sorted(others)]
            for j, replies in pending:
                if any(r.ok is not None for r in replies):
                    others.discard(j)
            if others:
                time.sleep(0.05)
        if others:
            log.warning("agent %d cannot reach agents %s; it will not get their advice", self.me, sorted(others))

    def _end_episode(self, tick: p.Tick) -> None:
        learner = self.learner
        assert learner is not None
        with self._cv:
            learner.settle()
            metrics = learner.metrics.as_dict()
            final = tick.final
            report = p.Report(
                run=self.run_id, agent=self.me, episode=tick.episode, role=learner.role, metrics=metrics,
                q=learner.q.copy() if final else None, visits=learner.visits.copy() if final else None,
                budgets=(learner.ask_budget, learner.give_budget) if final else None, dropped=self.counters.total,
                peers={j: t.as_list() for j, t in sorted(self.peers.items())},
            )  # fmt: skip
            checkpoint = learner.checkpoint()
        # The checkpoint first: once the environment has recorded an episode, this agent's checkpoint of it is on disk.
        if self.s.checkpoint_dir is not None:
            save_checkpoint(checkpoint_path(self.s.checkpoint_dir, self.me), checkpoint, self.run_id)
        self._report_pub.put(report.encode())
