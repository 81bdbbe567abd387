"""The agent daemon: one learning agent as its own process, a Zenoh peer.

:func:`main` runs an honest agent in the shape of zenoh-python's examples: one session,
then start (learn the run's config from the environment, settle the id, declare every
publisher, subscriber, queryable and token in one place), run (follow the ticks), stop
(undeclare, close). Each step the agent observes its cell, publishes its position, and, when
its EHC says so, asks the agents in its neighbour zone (their cells in the tick, or with
``trust_positions`` their published positions; never a peer the tick names a liar) for
advice, all at once with a deadline; it merges what comes back, acts, and publishes its
action. Its queryable answers other agents' requests with its LDP-noised row, applying the
EGC and its budget itself, without ever waiting in Zenoh's callback: an ask for the step after
its current one is parked and answered by the agent's own thread when it gets there, asks for
later steps are refused and counted ``future``. All the learning is
:class:`brnes.learner.Learner`, which calls the simulator's own kernels.

At every episode end it reports its figures to the environment and writes a checkpoint
(Q-table, visit counts, budgets, stream state) atomically.

What kind of agent it is comes in a :class:`Role`: where its id comes from (:class:`OwnId`
for an honest agent, :class:`GuestSlot` for an adversary the environment gives a slot), its
learner, which cell it publishes (the truth, or a shadowed peer's), and an observer that
keeps a guest's statistics. ``brnes rogue`` (:mod:`brnes.daemons.rogue`) is this daemon
given a rogue's role.
"""

from __future__ import annotations

import fcntl
import hashlib
import logging
import os
import queue
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np
import zenoh

from brnes._jit import CompileLog, watch_compiles
from brnes.config import RunConfig, SharingConfig, scale_grid
from brnes.daemons import protocol as p
from brnes.daemons.counters import FUTURE, REPLAYED, SPOOFED, STALE, WRONG_RUN, Counters
from brnes.daemons.inbound import Inbound
from brnes.daemons.join import IdSource, Joined, OwnId, fetch_config
from brnes.daemons.lifecycle import stop_signals
from brnes.daemons.querying import gather_advice
from brnes.daemons.ticks import STEP_BOUND, TickGate, Verdict
from brnes.daemons.zconf import NetError, NetOptions, open_session
from brnes.errors import SettingsError
from brnes.learner import Learner
from brnes.metrics import PeerTally
from brnes.records.checkpoint import CheckpointError, checkpoint_path, load_checkpoint, save_checkpoint

log = logging.getLogger("brnes.agent")
PARK_STEPS = 8
"""How far ahead of this agent an ask may be and still wait for it (parked), in steps; also the asks kept per asker.

An honest asker is ahead when this agent is late: it saw the tick first, or this agent is done (nobody waits
for its action) and a busy machine has it a few ticks behind (then the window is :data:`DONE_PARK_STEPS`). An
honest advisee sends one ask per step, so at most this many per asker wait; beyond, an ask is refused as from the
future, unless this agent has itself received the environment's tick of that step and not yet played it (it lags
further, see ``AgentDaemon._lag``)."""
DONE_PARK_STEPS = STEP_BOUND
"""How far ahead an ask may be, and how many per asker may wait, while this agent is done for the episode.

Nobody waits for a done agent's action, so on a busy machine even its tick deliveries can fall behind its
peers' asks (an ask 11 steps ahead of every tick it had heard was seen in a full test run): an honest ask then
waits for this agent's tick of that step, as far ahead as an agent takes a tick at all (:data:`STEP_BOUND`)."""
ENV_GONE_GRACE_S = 1.0
"""How long the environment's token may be gone, with no tick, before an agent says so (a normal end's
stop tick can follow its token's end by milliseconds)."""


@dataclass(frozen=True)
class AgentSettings:
    """Everything ``brnes agent`` needs: which agent, and how to reach the swarm."""

    agent: int
    net: NetOptions
    checkpoint_dir: Path | None = None
    join_timeout: float = 30.0
    idle_timeout: float = 120.0

    def __post_init__(self) -> None:
        if self.agent < 0:
            raise SettingsError(f"must be an integer >= 0, got {self.agent}", field="agent")
        if self.join_timeout <= 0:
            raise SettingsError(f"must be > 0, got {self.join_timeout:g}", field="join_timeout")


# -- what kind of agent: its id (brnes.daemons.join), its learner, what it publishes, who keeps its statistics --


class AgentObserver(Protocol):
    """Sees what an agent does, for a guest's record; every call must be quick (``asked`` runs in a Zenoh callback)."""

    def stepped(self, tick: p.Tick, published: int, shadow_cell: int) -> None:
        """A step it plays began: it published ``published``; the shadowed peer's cell, as that peer published it."""
        ...

    def asked(self, ask: p.Ask, tick: p.Tick | None) -> None:
        """A valid request for the current step (``tick``) arrived and is being answered."""
        ...

    def episode_ended(self, tick: p.Tick, learner: Learner) -> None:
        """An episode it played ended and was reported (``learner.metrics`` are the episode's)."""
        ...

    def close(self) -> None:
        """The agent is leaving: write the last of the record."""
        ...


TRUE_CELL = "truth"
"""Publish the cell the agent is on."""
SHADOW_CELL = "shadow"
"""Publish the cell the shadowed peer says it is on (a spoofer), whatever the agent's own."""


@dataclass(frozen=True)
class Role:
    """What kind of agent a daemon runs: the honest one by default."""

    ids: IdSource
    learner: Callable[[RunConfig, int], Learner] = Learner
    publish: str = TRUE_CELL
    """Which cell it tells its peers it is on: :data:`TRUE_CELL` or :data:`SHADOW_CELL`."""
    shadow: int = -1
    """The peer whose published position it reads each step before publishing its own (``-1``: none)."""
    observer: Callable[[Joined, int, Learner], AgentObserver] | None = None
    """Builds the observer once the id and the learner are known."""


def honest(agent: int) -> Role:
    """The role of the run's agent ``agent``."""
    return Role(ids=OwnId(agent))


# -- the process --------------------------------------------------------------------------------


def main(settings: AgentSettings) -> int:
    """``brnes agent``: one honest agent until the environment says stop; the exit code (0, or 130 if interrupted)."""
    return serve(
        honest(settings.agent),
        settings.net,
        checkpoint_dir=settings.checkpoint_dir,
        join_timeout=settings.join_timeout,
        idle_timeout=settings.idle_timeout,
    )


def serve(
    role: Role,
    net: NetOptions,
    *,
    checkpoint_dir: Path | None = None,
    join_timeout: float = 30.0,
    idle_timeout: float = 120.0,
) -> int:
    """An agent of ``role`` in this process: one session; start, run, stop. SIGTERM stops it like Ctrl-C.

    The kernels are compiled (or loaded from numba's cache) first, before the session opens:
    an agent that compiled inside its first steps would miss their deadlines, and its token,
    which tells the environment and the launcher that it is ready, comes only after.
    """
    with stop_signals():
        warm_up()
    with stop_signals() as stop, open_session(net) as session:
        agent = AgentDaemon.start(
            session,
            p.Keys(net.swarm),
            role,
            checkpoint_dir=checkpoint_dir,
            join_timeout=join_timeout,
            idle_timeout=idle_timeout,
        )
        try:
            agent.run()
            if stop.seen:  # its KeyboardInterrupt was lost (raised inside a __del__), then the environment said stop
                raise KeyboardInterrupt
        except KeyboardInterrupt:
            log.info("agent %d interrupted: leaving swarm %r", agent.me, agent.keys.swarm)
            return 130
        finally:
            agent.stop()
    return 0


def warm_up(on_compile: Callable[[], None] | None = None) -> CompileLog:
    """Compile every kernel a :class:`Learner` calls (or load it from numba's cache), driving a throwaway one.

    Its kernels' types do not depend on the run's config, so a small BRNES run, whose agents
    ask, answer, merge, act and learn, compiles what any agent, rogue or not, will call.
    ``on_compile`` runs as a compilation starts (never when everything comes from the cache).
    """

    def compiling() -> None:
        log.info("compiling kernels (first run only)")
        if on_compile is not None:
            on_compile()

    # With both of trust's judgements on and judged from the first visit, so that two steps compile them too.
    sharing = SharingConfig(framework="brnes", trust=True, trust_by="both", trust_visits=1)
    config = RunConfig(grid=scale_grid("small"), sharing=sharing, episodes=1, seed=0)
    with _compile_lock(), watch_compiles(compiling) as compiled:
        t0 = time.perf_counter()
        learner = Learner(config, 0)  # one agent of the swarm compiles; the others, waiting, load its cache
        learner.begin_episode(0)
        for step in range(2):
            learner.observe(step, 0, False)  # the EHC; at the second, the judgement against the own table
            learner.wants_to_ask(1)  # the zone
            learner.answer(1, 0, 0)  # the give rules, the LDP mechanisms, the Byzantine strategies
            learner.merge(1, {1: np.zeros(len(learner.q[0]))})  # trust, the aggregators and the merge
            learner.act()
            learner.learn(0.0, 0, False)
    if compiled.kernels:
        log.info("kernels compiled in %.1f s (%d compilations)", time.perf_counter() - t0, compiled.kernels)
    return compiled


@contextmanager
def _compile_lock() -> Iterator[None]:
    """Hold a lock per numba cache while warming up: agents started together compile once, not once each.

    Five agents compiling at once on two cores take five times as long as one (over a minute
    here, against the launcher's two for readiness); the first compiles into the cache and the
    others, let in one by one, load from it. Once a warm-up has succeeded for these sources
    and this cache (a marker beside the lock says so), agents load in parallel, unlocked.
    """
    cache = os.environ.get("NUMBA_CACHE_DIR") or ""
    core = Path(__file__).resolve().parents[1] / "brnes"
    stamps = sorted((f.name, f.stat().st_mtime_ns, f.stat().st_size) for f in core.glob("*.py"))
    key = hashlib.sha256(repr((cache, str(core), stamps)).encode()).hexdigest()[:16]
    marker = Path(tempfile.gettempdir()) / f"brnes-kernels-{key}.warm"
    if marker.exists():
        yield
        return
    with open(Path(tempfile.gettempdir()) / f"brnes-kernels-{key}.lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)  # released when the file closes, or the process dies
        yield
        marker.touch()


def _soon(want: tuple[int, int], at: tuple[int, int], window: int = PARK_STEPS) -> bool:
    """Whether step ``want`` is ahead of ``at`` by at most ``window`` steps (or among the next episode's first)."""
    if want[0] == at[0]:
        return 0 < want[1] - at[1] <= window
    return want[0] == at[0] + 1 and want[1] < window


def _finalize(query: zenoh.Query) -> None:
    """Tell the asker no more replies are coming (as `with query:` does; the stubs leave `drop` untyped)."""
    with query:
        pass


class AgentDaemon:
    """One agent in a swarm: :meth:`start` joins, :meth:`run` follows the ticks, :meth:`stop` leaves."""

    @classmethod
    def start(
        cls,
        session: zenoh.Session,
        keys: p.Keys,
        role: Role,
        *,
        checkpoint_dir: Path | None = None,
        join_timeout: float = 30.0,
        idle_timeout: float = 120.0,
    ) -> AgentDaemon:
        """Learn the run's config, settle the id, build the learner (resumed from a checkpoint, if any), declare all."""
        joined = fetch_config(session, keys, join_timeout)
        me = role.ids.acquire(session, keys, joined)
        learner = role.learner(joined.config, me)
        return cls(session, keys, role, joined, me, learner, checkpoint_dir=checkpoint_dir, idle_timeout=idle_timeout)

    def __init__(
        self,
        session: zenoh.Session,
        keys: p.Keys,
        role: Role,
        joined: Joined,
        me: int,
        learner: Learner,
        *,
        checkpoint_dir: Path | None = None,
        idle_timeout: float = 120.0,
    ) -> None:
        self.session = session
        self.keys = keys
        self.role = role
        self.me = me
        self.learner = learner
        self.run_id = joined.run
        self.lim = joined.limits
        self.guests = joined.guests
        self.checkpoint_dir = checkpoint_dir
        self.idle_timeout = idle_timeout
        self.counters = Counters()
        self.inbound = Inbound(keys, self.lim, self.run_id, self.counters)
        self.peers: dict[int, PeerTally] = {}
        self._answers: dict[int, int] = {}  # per advisor, valid answers got in this episode (reported, then cleared)
        self.observer = role.observer(joined, me, learner) if role.observer is not None else None
        self._ticks: queue.Queue[p.Tick] = queue.Queue()
        self._cv = threading.Condition()  # guards the learner and the step it is at
        self._at: tuple[int, int] = (-1, -1)  # (episode, step) the learner has observed
        self._positions: dict[tuple[int, int], dict[int, int]] = {}
        # Asks for a step a little ahead of this agent's (the asker saw that tick first, or this agent lags),
        # answered by the agent's own thread when it gets there; at most PARK_STEPS per asker (its id is the
        # key's), the rest refused as from the future: one certificate fills only its own places.
        self._parked: list[tuple[zenoh.Query, p.Ask]] = []
        self._heard: tuple[int, int] = (-1, -1)  # (episode, step) of the newest tick taken, played or still queued
        self._done = False  # whether this agent is done (at the goal or out of steps) in the episode it plays
        self._deadline_s = 2.0
        self._tick: p.Tick | None = None
        self._tick_gate = TickGate()  # which ticks to take: forward, within bounds, recovering from a forged one
        self._env_gone_at: float | None = None  # when the environment's token vanished (it crashed or was cut off)
        self._env_gone_said = False  # whether that was logged (a second later, with no tick since)
        self._liars: set[int] = set()  # peers caught lying about their position this episode: not asked again in it
        # (episode, members) that need no mesh ping: the next episode's, when the last one ended with every member it
        # began with (anyone dropped, late, restarted or new changes the set, and the newcomer pings everyone itself).
        self._linked: tuple[int, list[int]] = (-1, [])
        self._started_with: list[int] = []
        self._resume()

        # Every handle of the daemon, declared here and only here (undeclared in reverse by stop()); the token last.
        self._handles = ExitStack()
        declare = self._handles.enter_context
        block = zenoh.CongestionControl.BLOCK
        self._hello = role.ids.hello(self.run_id, me)
        self._hello_pub = (
            declare(session.declare_publisher(keys.hello(me), congestion_control=block)) if self._hello else None
        )
        self._act_pub = declare(session.declare_publisher(keys.action(me), congestion_control=block))
        self._report_pub = declare(session.declare_publisher(keys.report(me), congestion_control=block))
        self._final_pub = declare(session.declare_publisher(keys.final(me), congestion_control=block))
        declare(session.declare_subscriber(keys.tick, self._on_tick))
        # Positions are published only where peers build zones from them (the paper's rule, --trust-positions): every
        # agent then receives every peer's. Otherwise a claim rides on the act (protocol 4), the environment checks it
        # against the truth and names the liars in its next tick, and a spoofer reads its shadow's cell from the tick.
        self._pos_pub: zenoh.Publisher | None = None
        if learner.params.trust_positions:
            self._pos_pub = declare(session.declare_publisher(keys.position(me), congestion_control=block))
            declare(session.declare_subscriber(keys.position(), self._on_position))
        declare(session.declare_queryable(keys.advice(me), self._on_query))
        declare(session.liveliness().declare_subscriber(keys.env_alive, self._on_env_alive))
        self._say_hello()  # a guest says what it is just before its token appears
        declare(session.liveliness().declare_token(keys.agent_alive(me)))
        log.info("agent %d joined swarm %r (run %s) as %s", me, keys.swarm, self.run_id, learner.role)

    def stop(self) -> None:
        """Leave: the parked asks finalized, the token (its body leaves at once), every other handle, the observer."""
        with self._cv:
            parked, self._parked = self._parked, []
        self._send_parked([(query, None) for query, _ in parked])
        try:
            self._handles.close()
        finally:
            if self.observer is not None:
                self.observer.close()

    def _say_hello(self) -> None:
        if self._hello_pub is not None and self._hello is not None:
            self._hello_pub.put(self._hello.encode())

    # -- inbound (Zenoh's threads: never block here for long) ------------------------------

    def _on_tick(self, sample: zenoh.Sample) -> None:
        tick = self.inbound.sample("tick", p.Tick.decode, sample)
        if tick is None:
            return
        with self._cv:
            verdict = self._tick_gate.admit(tick.order)
            if verdict.kind == Verdict.REPLAY:  # a replay, a duplicate, or what follows a forged tick until recovery
                self.counters.drop(REPLAYED, "tick", verdict.why)
                return
            if verdict.kind == Verdict.FUTURE:  # further than the environment could have gone: a forged tick
                self.counters.drop(FUTURE, "tick", verdict.why)
                return
            if tick.phase in (p.PHASE_START, p.PHASE_STEP):
                self._heard = (tick.episode, tick.step if tick.phase == p.PHASE_STEP else -1)
        if verdict.replaced is not None:
            log.warning(
                "agent %d: following the environment's ticks again: %s (the tick %s was forged, or a gap came before)",
                self.me,
                verdict.why,
                verdict.replaced,
            )
        self._ticks.put(tick)

    def _on_env_alive(self, sample: zenoh.Sample) -> None:
        # Only noted here: the main thread says it once no tick came for a second after (at a normal
        # end the environment's token may vanish a moment before its stop tick is taken off the queue).
        if sample.kind == zenoh.SampleKind.DELETE:
            self._env_gone_at = time.monotonic()
        elif self._env_gone_at is not None:
            if self._env_gone_said:
                away = time.monotonic() - self._env_gone_at
                log.info("agent %d: the environment is back after %.1f s", self.me, away)
            self._env_gone_at, self._env_gone_said = None, False

    def _on_position(self, sample: zenoh.Sample) -> None:
        pos = self.inbound.sample("pos", p.Position.decode, sample)
        if pos is None:
            return
        with self._cv:
            at, episode = (pos.episode, pos.step), self._at[0]
            if at < self._at:
                self.counters.drop(STALE, "pos", f"agent {pos.agent}'s for {at}, at {self._at}")
            elif episode >= 0 and at != self._at and not _soon(at, self._at):
                # Keep the current step's claims and those up to PARK_STEPS ahead (a peer saw its tick first, or
                # this agent lags, done): a member claiming steps far ahead must not grow this table without bound.
                self.counters.drop(FUTURE, "pos", f"for (episode, step) {at} at {self._at}")
            else:
                self._positions.setdefault(at, {})[pos.agent] = pos.cell
                self._cv.notify_all()

    def _note_liars(self, tick: p.Tick) -> None:
        """Under the lock: the peers the tick says published a false position for the last step, tallied and avoided."""
        for peer in tick.liars:
            if peer == self.me:
                continue
            self.peers.setdefault(peer, PeerTally()).lies += 1
            if peer not in self._liars:
                self._liars.add(peer)
                log.warning(
                    "agent %d: peer %d published a cell that is not its own (the environment says); "
                    "ignoring it this episode",
                    self.me,
                    peer,
                )

    def _on_query(self, query: zenoh.Query) -> None:
        """Answer, refuse or park a request at once: never wait here (a blocked callback thread stalls Zenoh)."""
        parked = False
        try:
            data = query.payload.to_bytes() if query.payload is not None else b""
            reply, parked = self._answer(query, data)
            if reply is not None:
                query.reply(query.key_expr, reply)
        except Exception as e:  # never let a request take the daemon down
            self.counters.bad("ask", f"{type(e).__name__}: {e}")
        finally:
            if not parked:
                _finalize(query)  # now, so the asker never waits for its timeout

    def _answer(self, query: zenoh.Query, data: bytes) -> tuple[bytes | None, bool]:
        """The reply to a request, or none; and whether the query was parked for the next step (then no reply yet)."""
        if self.inbound.too_big("ask", data):  # before any decoding, a ping's included
            return None, False
        try:
            ping = p.decode(data, "ping")
        except p.ProtocolError:
            pass
        else:
            if ping.get("run") != self.run_id:  # a pong would prove nothing to it, and tell a stranger this run's id
                self.counters.drop(WRONG_RUN, "ping", f"run {ping.get('run')!r}")
                return None, False
            return p.Pong(self.run_id, self.me).encode(), False
        ask = self.inbound.read("ask", p.Ask.decode, data)
        if ask is None:
            return None, False
        # The asker is who the key says (in a secured swarm the ACL lets agent-K ask only on .../advice/K): the ledger
        # and the noise slots key on that id, so a payload that claims another is refused, not answered under it.
        asker = self.keys.advisee_of(str(query.key_expr))
        if asker != ask.advisee:
            self.counters.drop(SPOOFED, "ask", f"id {ask.advisee} asked on the key of {asker}")
            return None, False
        want = (ask.episode, ask.step)
        with self._cv:
            at = self._at
            if want == at:
                return self._advice(ask), False
            window = DONE_PARK_STEPS if self._done else PARK_STEPS
            if (_soon(want, at, window) or at < want <= self._heard) and self._may_park(ask.advisee, window):
                # The asker saw the tick of the next step before this agent did: answered when this agent does.
                self._parked.append((query, ask))
                return None, True
        if want < at:
            self.counters.drop(STALE, "ask", f"agent {ask.advisee}'s for {want}, at {at}")
            return self._advice(ask, row=False), False
        # Beyond the next step (or more of them than bodies could send): nobody honest asks that. Refused, no reply.
        self.counters.drop(FUTURE, "ask", f"for (episode, step) {want} at {at}")
        return None, False

    def _may_park(self, asker: int, window: int) -> bool:
        """Under the lock: room for one more ask of ``asker`` ahead of this agent.

        ``window`` per asker (:data:`PARK_STEPS`, or :data:`DONE_PARK_STEPS` while done), more while this
        agent lags behind ticks it has received (an honest asker sends one ask per step).
        """
        per_asker = window + self._lag()
        mine = sum(1 for _, ask in self._parked if ask.advisee == asker)
        return mine < per_asker and len(self._parked) < per_asker * self.lim.agents

    def _lag(self) -> int:
        """Under the lock: how many steps of ticks this agent has received and not yet played (0 when it keeps up).

        A done agent lags when its machine is busy: nobody waits for its action, so the environment goes on
        while its ticks queue up; the asks of those steps are honest, and it answers them when it gets there.
        """
        (episode, step), (at_episode, at_step) = self._heard, self._at
        if (episode, step) <= (at_episode, at_step):
            return 0
        return step - at_step if episode == at_episode else step + 1

    def _advice(self, ask: p.Ask, *, row: bool = True) -> bytes:
        """The ``advice`` reply to ``ask``: from the learner (under the lock, at the ask's step) or ``row = nil``."""
        answer = None
        if row:
            if self.observer is not None:
                self.observer.asked(ask, self._tick)
            out = self.learner.answer(ask.advisee, ask.state, ask.visits)
            answer = None if out is None else out.tolist()
        return p.Advice(run=self.run_id, advisor=self.me, episode=ask.episode, step=ask.step, row=answer).encode()

    def _release_parked(self) -> list[tuple[zenoh.Query, bytes | None]]:
        """Under the lock, the step just moved: replies to the parked asks for it (``nil`` to those it passed)."""
        parked, self._parked = self._parked, []
        out: list[tuple[zenoh.Query, bytes | None]] = []
        for query, ask in parked:
            want = (ask.episode, ask.step)
            if want == self._at:
                out.append((query, self._advice(ask)))
            elif want < self._at:  # the step it waited for never came to this agent (a new episode, a miss): too late
                self.counters.drop(STALE, "ask", f"agent {ask.advisee}'s parked for {want}, at {self._at}")
                out.append((query, self._advice(ask, row=False)))
            else:  # still ahead: it waits on
                self._parked.append((query, ask))
        return out

    @staticmethod
    def _send_parked(replies: list[tuple[zenoh.Query, bytes | None]]) -> None:
        """Outside the lock: send each released reply and finalize its query."""
        for query, reply in replies:
            try:
                if reply is not None:
                    query.reply(query.key_expr, reply)
            except Exception as e:  # the asker is gone or the session closing: nothing to answer
                log.debug("could not answer a parked ask: %s", e)
            finally:
                _finalize(query)

    # -- the run ---------------------------------------------------------------------------

    def _resume(self) -> None:
        """Take up the last checkpoint of this agent in this run, if there is one (a restart after a crash)."""
        if self.checkpoint_dir is None or self.learner.guest:
            return
        path = checkpoint_path(self.checkpoint_dir, self.me)
        if not path.exists():
            return
        saved = load_checkpoint(
            path, run_id=self.run_id, agent=self.me, max_elements=self.learner.q.size, max_requesters=self.lim.agents
        )
        try:
            self.learner.restore(saved)
        except ValueError as e:
            raise CheckpointError(f"checkpoint {path} does not fit this run: {e}", field="checkpoint_dir") from e
        log.info(
            "agent %d resumed from its checkpoint after episode %d (%d visits learned)",
            self.me,
            saved["episode"],
            int(saved["visits"].sum()),
        )

    def run(self) -> None:
        """Follow the environment's ticks until it says stop."""
        learner = self.learner
        while True:
            tick = self._next_tick()
            self._deadline_s = tick.deadline_ms / 1000.0
            if tick.phase == p.PHASE_STOP:
                log.info("agent %d: the environment says stop", self.me)
                return
            if self.me not in tick.members:
                if tick.phase == p.PHASE_START:
                    self._say_hello()  # an episode without it: the environment may have missed its hello
                continue  # not playing this episode (joined late): wait for the next one
            if tick.phase == p.PHASE_START:
                self._started_with = list(tick.members)
                with self._cv:
                    learner.begin_episode(tick.episode)
                    self._at = (tick.episode, -1)
                    self._done = False
                    self._positions.clear()
                    self._liars.clear()
                    released = self._release_parked()
                self._send_parked(released)
                if (tick.episode, tick.members) != self._linked:
                    self._wait_for_mesh(tick)
                self._act_pub.put(p.Act(self.run_id, self.me, tick.episode, -1, -1).encode())
                continue
            if tick.episode != learner.episode:
                continue  # a tick of an episode this agent did not start (it joined mid-episode)
            with self._cv:
                self._learn_from(tick)
                self._note_liars(tick)
            if tick.phase == p.PHASE_END:
                self._end_episode(tick)
                continue
            self._step(tick)

    def _next_tick(self) -> p.Tick:
        """The next tick; while the environment is away, a status line every 10 s, an error after the idle timeout."""
        quiet_since = said_at = time.monotonic()
        while True:
            try:
                return self._ticks.get(timeout=1.0)
            except queue.Empty:
                now = time.monotonic()
                waited = now - quiet_since
                if waited >= self.idle_timeout:
                    raise NetError(
                        f"the environment of swarm {self.keys.swarm!r} sent nothing for {self.idle_timeout:g} s"
                    ) from None
                gone_at = self._env_gone_at
                if gone_at is None or now - gone_at < ENV_GONE_GRACE_S:
                    continue
                if not self._env_gone_said:
                    self._env_gone_said, said_at = True, now
                    log.warning(
                        "agent %d: the environment of swarm %r is gone; waiting for it to come back (up to %g s)",
                        self.me,
                        self.keys.swarm,
                        self.idle_timeout,
                    )
                elif now - said_at >= 10.0:
                    said_at = now
                    log.warning(
                        "agent %d: still waiting for the environment (%.0f s of %g)", self.me, waited, self.idle_timeout
                    )

    def _learn_from(self, tick: p.Tick) -> None:
        last, me = tick.last, self.me
        if last is None or not last.acted[me]:
            self.learner.forfeit()  # no step yet, or the action missed the deadline: it never counted
        else:
            self.learner.learn(last.rewards[me], tick.cells[me], last.reached[me])

    def _step(self, tick: p.Tick) -> None:
        learner, me = self.learner, self.me
        with self._cv:
            asking = learner.observe(tick.step, tick.cells[me], tick.done[me])
            self._at = (tick.episode, tick.step)
            self._done = bool(tick.done[me])
            self._tick = tick
            self._positions = {k: v for k, v in self._positions.items() if k >= self._at}
            released = self._release_parked()  # from the tables as they stand when the step begins, as if asked now
            self._cv.notify_all()
        self._send_parked(released)
        claim = self._published_cell(tick)
        if self._pos_pub is not None:  # peers build their zones from it, before they ask
            self._pos_pub.put(p.Position(self.run_id, me, tick.episode, tick.step, claim, tick.done[me]).encode())
        if asking:
            deadline = time.monotonic() + self._deadline_s / 2
            peers = [j for j in tick.members if j != me]
            targets = self._zone(peers, tick, deadline)
            answers = self._ask(targets, tick, deadline)
            with self._cv:
                learner.merge(len(targets), answers)
        with self._cv:
            action = learner.act()
        if action >= 0:
            self._act_pub.put(p.Act(self.run_id, me, tick.episode, tick.step, action, claim).encode())

    def _published_cell(self, tick: p.Tick) -> int:
        """The cell this agent tells its peers it is on: the truth, or (a spoofer) where its shadow says it is."""
        true_cell, shadow = tick.cells[self.me], self.role.shadow
        if shadow < 0:
            return true_cell
        at = (tick.episode, tick.step)
        if self._pos_pub is None:
            seen = tick.cells[shadow]  # no position is published: the tick says where the shadow is
        else:
            with self._cv:
                # The shadow's own published position for this step (else its cell in the tick).
                self._cv.wait_for(lambda: shadow in self._positions.get(at, {}), timeout=self._deadline_s / 4)
                seen = self._positions.get(at, {}).get(shadow, tick.cells[shadow])
        cell = seen if self.role.publish == SHADOW_CELL else true_cell
        if self.observer is not None:
            self.observer.stepped(tick, cell, seen)
        return cell

    def _zone(self, peers: list[int], tick: p.Tick, deadline: float) -> list[int]:
        learner = self.learner
        if not learner.params.zone:
            return peers
        at = (tick.episode, tick.step)
        if learner.params.trust_positions:
            with self._cv:
                # The paper's rule: the zone from the positions the peers publish for this step.
                # (Wait for each peer by id: this agent's own position comes back to it too.)
                self._cv.wait_for(
                    lambda: all(j in self._positions.get(at, {}) for j in peers),
                    timeout=max(0.0, deadline - time.monotonic()),
                )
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
                if (
                    j in seen
                    and (learner.params.trust_positions or j not in self._liars)
                    and learner.wants_to_ask(seen[j])
                ):
                    tally.seen_in_zone += 1
                    targets.append(j)
        return targets

    def _ask(self, targets: list[int], tick: p.Tick, deadline: float) -> dict[int, np.ndarray]:
        if not targets:
            return {}
        state, visits = self.learner.request
        ask = p.Ask(self.run_id, self.me, tick.episode, tick.step, state, visits).encode()
        timeout = max(0.05, deadline - time.monotonic())
        replies = gather_advice(
            self.session, [(j, self.keys.advice(j, self.me), ask) for j in targets], timeout, self.inbound
        )
        now = (tick.episode, tick.step)
        answers = {j: np.array(a.row) for j, a in replies if a.advisor == j and (a.episode, a.step) == now and a.row}
        for j in answers:
            self._answers[j] = self._answers.get(j, 0) + 1
        return answers

    def _wait_for_mesh(self, tick: p.Tick) -> None:
        """Wait until every other member answers a ping: peers link directly, not through the environment."""
        others = {j for j in tick.members if j != self.me}
        deadline = time.monotonic() + 15.0
        ping = p.encode("ping", run=self.run_id, id=self.me)
        while others and time.monotonic() < deadline:
            pending = [
                (j, self.session.get(self.keys.advice(j, self.me), payload=ping, timeout=0.5)) for j in sorted(others)
            ]
            for j, replies in pending:
                # Only a valid pong of this run from the peer pinged (the key's id) proves the link: a reply of another
                # release or run is dropped, counted and logged like any bad message, and the peer is pinged again.
                oks = [r.ok for r in replies if r.ok is not None]
                if any(self.inbound.read("pong", p.Pong.decode, ok.payload.to_bytes(), str(ok.key_expr)) for ok in oks):
                    others.discard(j)
            if others:
                time.sleep(0.05)
        if others:
            log.warning("agent %d cannot reach agents %s; it will not get their advice", self.me, sorted(others))

    def _end_episode(self, tick: p.Tick) -> None:
        if tick.members == self._started_with:
            self._linked = (tick.episode + 1, list(tick.members))
        learner = self.learner
        with self._cv:
            learner.settle()
            metrics = learner.metrics.as_dict()
            final = tick.final
            report = p.Report(
                run=self.run_id,
                agent=self.me,
                episode=tick.episode,
                role=learner.role,
                metrics=metrics,
                q=learner.q.copy() if final else None,
                visits=learner.visits.copy() if final else None,
                budgets=(learner.ask_budget, learner.give_budget) if final else None,
                dropped=self.counters.rejected,
                stale=self.counters.stale,
                peers={j: t.as_list() for j, t in sorted(self.peers.items())},
                answers=dict(sorted(self._answers.items())),
                reputation=dict(learner.trust.reputation) if learner.params.trust.on else None,
            )
            self._answers = {}
            checkpoint = learner.checkpoint()
        # The checkpoint first: once the environment has recorded an episode, this agent's checkpoint of it is on disk.
        if self.checkpoint_dir is not None:
            save_checkpoint(checkpoint_path(self.checkpoint_dir, self.me), checkpoint, self.run_id)
        # The figures on the report key (the environment and `brnes watch` read it); the final tables, after the last
        # episode, on the final key alone, which only the environment may receive (docs/protocol.md).
        self._report_pub.put(replace(report, q=None, visits=None, budgets=None).encode())
        if final:
            self._final_pub.put(report.encode())
        if self.observer is not None:
            self.observer.episode_ended(tick, learner)
