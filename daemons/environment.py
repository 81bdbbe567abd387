"""The environment daemon: steps the shared grid in lock-step rounds and keeps the run record.

One round (docs/design.md section 5, ``docs/protocol.md``): publish a tick with every body's
cell and the last step's outcome; wait for each playing agent's action until the step
deadline (an agent that misses it stays put, and the miss is counted); apply all actions
at once with :class:`brnes.grid.GridWorld`; repeat. Episodes begin with a ``start`` tick
that every member answers with ``ready`` once it can reach every other member, and end
with an ``end`` tick that every member answers with its figures.

Membership follows Zenoh liveliness: an agent whose token appears joins at the next
episode start; one whose token disappears is dropped at once (its body leaves the grid)
and the run goes on. Every such event goes to ``events.jsonl`` in the run folder
(:class:`brnes.records.events.EventLog`).

:func:`main` is the process: check the folder and the listen ports (writing nothing), open
one session, open the run record (so a start that fails, a port taken or a peer unreachable,
leaves the folder as it was), then start (declare every handle), run (every episode), stop
(the stop tick, undeclare); the run record is finished whatever happened, with the status
``complete``, ``interrupted`` or ``failed``. A run that fails or stops before its first
episode is not a run to keep (:func:`brnes.records.runfolder.failed_before_first_episode`): the
next start may take its folder over. Progress is logged at every tenth of the run, and the
end with what deadline misses changed. SIGTERM stops it like Ctrl-C.
"""

from __future__ import annotations

import dataclasses
import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from brnes._jit import CompileLog, watch_compiles
from brnes.byzantine import choose_byzantine, roles_of
from brnes.config import RunConfig, scale_grid
from brnes.daemons import protocol as p
from brnes.daemons.counters import FUTURE, SPOOFED, STALE, Counters
from brnes.daemons.inbound import Inbound, RawInbox, StepActs
from brnes.daemons.lifecycle import StopRequest, stop_signals
from brnes.daemons.zconf import NetError, NetOptions, check_can_listen, open_session
from brnes.errors import SettingsError
from brnes.grid import NO_ACTION, GridWorld
from brnes.metrics import AGENT_FIELDS, PEER_TALLY_FIELDS, EpisodeMetrics, RunTotals
from brnes.records import events as ev
from brnes.records.checkpoint import load_env_state, save_env_state
from brnes.records.events import EventLog
from brnes.records.layout import RunLayout
from brnes.records.runfolder import (
    STATUS_COMPLETE,
    STATUS_FAILED,
    STATUS_INTERRUPTED,
    RunFolder,
    RunFolderError,
    check_new_run,
    check_resumable,
)
from brnes.records.runstats import ProgressLines, episode_figures
from brnes.seeding import env_generators, guest_generator

log = logging.getLogger("brnes.env")


@dataclass(frozen=True)
class EnvSettings:
    """Everything ``brnes env`` needs."""

    config: RunConfig
    net: NetOptions
    out: Path
    command: list[str]
    min_agents: int | None = None
    step_timeout: float = 2.0
    join_timeout: float = 120.0
    ready_timeout: float = 20.0
    report_timeout: float = 10.0
    guests: int = 4
    """Bodies kept for adversaries that join (``brnes rogue``), ids ``N .. N + guests - 1``."""
    resume: bool = False
    """Go on with the run in ``out`` from its last complete episode (after a crash), instead of starting one."""

    def __post_init__(self) -> None:
        n = self.config.grid.agents
        if self.min_agents is not None and not 1 <= self.min_agents <= n:
            raise SettingsError(f"must be in [1, {n}], got {self.min_agents}", field="min_agents")
        for name in ("step_timeout", "join_timeout", "ready_timeout", "report_timeout"):
            if not getattr(self, name) > 0:
                raise SettingsError(f"must be > 0, got {getattr(self, name):g}", field=name)
        if not 0 <= self.guests <= 1000:
            raise SettingsError(f"must be an integer in [0, 1000], got {self.guests}", field="guests")


def warm_up(on_compile: Callable[[], None] | None = None) -> CompileLog:
    """Compile the kernels the environment calls (or load them from numba's cache): a throwaway grid's reset and step.

    With a guest body, so that the guests' moves compile too. ``on_compile`` runs as a compilation starts
    (never when everything comes from the cache).
    """
    with watch_compiles(on_compile) as compiled:
        grid = scale_grid("small")
        layout, obstacles = env_generators(0)
        world = GridWorld(grid, layout, obstacles, guests=1, guest_rng=guest_generator(0))
        world.reset(guests=[0])
        world.step(np.zeros(grid.agents + 1, dtype=np.int64))
    return compiled


def main(settings: EnvSettings, on_event: Callable[[dict[str, Any]], None] | None = None) -> int:
    """``brnes env``: run every episode; the exit code (0 complete, 130 interrupted; an error is raised).

    Nothing is written until the session is open: the folder and the listen ports are checked
    first, and a session that Zenoh cannot open (a port taken since, an unreachable peer) fails
    with the folder as it was, so the same command can simply be run again.
    """
    env = EnvironmentDaemon(settings, on_event)
    with stop_signals() as stop:
        env.check_record()
        check_can_listen(settings.net.listen)
        with open_session(settings.net) as session:
            folder = env.open_record()
            status, final = STATUS_FAILED, dict[int, p.Report]()
            try:
                env.start(session)
                try:
                    status, final = env.run(folder, stop)
                except KeyboardInterrupt:
                    status = STATUS_INTERRUPTED
                    log.warning("interrupted: telling the agents to stop")
                finally:
                    env.stop()
            finally:
                env.finish(folder, status, final)
    return {STATUS_COMPLETE: 0, STATUS_INTERRUPTED: 130}.get(status, 1)


class ClaimCheck:
    """Every member's claimed position for the current step, checked against where its body truly is.

    The claims are the cells the acts carry (protocol 4) and the positions published where the
    paper's rule builds zones from them (``--trust-positions``); the environment alone knows the
    truth, so it checks each claim once, for everyone, and names the liars in its next tick.
    Claims for any other step are late (or early) and not checked.
    """

    def __init__(self, counters: Counters) -> None:
        self.counters = counters
        self._lock = threading.Lock()
        self._at: tuple[int, int] | None = None
        self._cells: list[int] = []
        self._caught: set[int] = set()
        self.lies: dict[int, int] = {}
        """False positions caught over the run, per id."""

    def next_step(self, at: tuple[int, int] | None, cells: list[int]) -> list[int]:
        """Check claims for ``at`` against ``cells`` from now on (``None``: none); returns the liars caught since."""
        with self._lock:
            caught, self._caught = self._caught, set()
            self._at, self._cells = at, cells
        return sorted(caught)

    def claim(self, pos: p.Position) -> None:
        """A subscriber's sink: a false claim for the current step is caught (it never blocks)."""
        current, at = self._check(pos.agent, (pos.episode, pos.step), pos.cell)
        if not current:  # late (normal: a done agent's, after the step), or claimed for a step to come (nobody honest)
            claimed = (pos.episode, pos.step)
            ahead = at is not None and claimed > at
            # Who and which step: a peer that keeps claiming steps that are over is told apart from the usual late one.
            self.counters.drop(FUTURE if ahead else STALE, "pos", f"agent {pos.agent}'s for {claimed}, at {at}")

    def claim_of(self, act: p.Act) -> None:
        """The claim an act carries (protocol 4), checked as a position's (a late or early act is counted as an act)."""
        if act.cell >= 0:
            self._check(act.agent, (act.episode, act.step), act.cell)

    def _check(self, agent: int, claimed: tuple[int, int], cell: int) -> tuple[bool, tuple[int, int] | None]:
        """Catch ``agent`` if ``cell`` is not its body's at the current step; whether ``claimed`` is it; the step."""
        with self._lock:
            at = self._at
            current = claimed == at and 0 <= agent < len(self._cells)
            if current and self._cells[agent] != cell and agent not in self._caught:
                self._caught.add(agent)
                self.lies[agent] = self.lies.get(agent, 0) + 1
        return current, at


class EnvironmentDaemon:
    """A run's environment: :meth:`open_record`; :meth:`start`, :meth:`run`, :meth:`stop` on a session; then finish."""

    def __init__(self, settings: EnvSettings, on_event: Callable[[dict[str, Any]], None] | None = None) -> None:
        self.s = settings
        cfg = settings.config
        self.cfg = cfg
        self.keys = p.Keys(settings.net.swarm)
        self.layout = RunLayout(settings.out)
        self.lim = p.Limits.of(cfg, settings.guests)
        self.run_id = uuid.uuid4().hex[:12]
        self.roles = roles_of(cfg, choose_byzantine(cfg)) + ["guest"] * settings.guests
        self._guest_rng = guest_generator(cfg.seed)  # the guests' bodies, apart from every agent's stream
        self.world = GridWorld(cfg.grid, *env_generators(cfg.seed), guests=settings.guests, guest_rng=self._guest_rng)
        self._hellos: dict[int, p.Hello] = {}
        self._reserved: dict[int, float] = {}  # guest id -> when its reservation lapses
        self._agent_dropped: dict[int, int] = {}  # what each agent says it rejected, as of its last report
        self._agent_stale: dict[int, int] = {}  # and what came too late for it to use
        self._peer_tallies: dict[
            int, dict[int, list[int]]
        ] = {}  # what each agent saw of its peers, as of its last report
        self.counters = Counters()
        self.inbound = Inbound(self.keys, self.lim, self.run_id, self.counters)
        self._on_event = on_event
        self._alive: set[int] = set()
        self._alive_cv = threading.Condition()
        self._stopping = False
        # Acts are small (2 KiB cap, checked before decoding) and decoded here in the callback. Not per-sender slots
        # as the reports: unsecured, anyone may put on any act key, and replays there would crowd out the real one.
        self._acts = StepActs(self.counters)  # the awaited step's acts only: bounded by the run's ids
        self._claims = ClaimCheck(self.counters)
        # Decoded on the run's thread, never on a receive thread; over the run's report size, refused unread.
        self._reports = RawInbox(self.inbound, "report", p.Report.decode, self.lim.report_bytes)
        self._finals = RawInbox(self.inbound, "report", p.Report.decode, self.lim.report_bytes)  # the last episode's
        self._secured = settings.net.creds is not None  # then an id is its certificate's (the ACL checks the join key)
        self.events: EventLog | None = None
        self._tick_pub: zenoh.Publisher | None = None
        self._handles = ExitStack()
        self.totals = RunTotals()
        self.epoch = 0
        self.first_episode = 0
        self._state: dict[str, Any] | None = None  # the resume state, read by check_record

    # -- inbound ---------------------------------------------------------------------------

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        agent = self.keys.agent_of(str(sample.key_expr))
        if agent is None or not 0 <= agent < self.lim.agents:
            return
        with self._alive_cv:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(agent)
                # Its token showed: the reservation is fulfilled. Left in place, it would outlive
                # the holder and refuse its own restart ("already in the swarm") until it lapsed.
                self._reserved.pop(agent, None)
            else:
                self._alive.discard(agent)
            self._alive_cv.notify_all()
        if not self._stopping:
            self._event(ev.ALIVE if sample.kind == zenoh.SampleKind.PUT else ev.GONE, agent=agent)

    def _on_config_query(self, query: zenoh.Query) -> None:
        with query:  # finalized on the way out, so the asker never waits for its timeout
            reply = p.ConfigReply(self.run_id, self.cfg.to_dict(), self.roles[: self.cfg.grid.agents], self.s.guests)
            query.reply(query.key_expr, reply.encode())

    def _on_join_query(self, query: zenoh.Query) -> None:
        """Hand out an id: an agent's own (if nobody holds it), or a guest slot (the one wanted, else the lowest free).

        The environment sees every liveliness token, a newcomer not yet (peers link to it only
        after gossip), so ids are settled here; an id granted is reserved until its token shows.
        """
        with query:
            try:
                data = query.payload.to_bytes() if query.payload is not None else b""
                if self.inbound.too_big("join", data):
                    return
                kind, wanted = p.decode_join(data)
            except p.ProtocolError as e:
                self.counters.bad("join", str(e))
                return
            asked_as = str(query.key_expr).rsplit("/", 1)[-1]
            if asked_as != (p.ANY_ID if wanted < 0 else str(wanted)):
                # The key is what the ACL checked (agent-K may ask on .../join/K only): a payload that disagrees lies.
                self.counters.drop(SPOOFED, "join", f"asked for id {wanted} on the join key of {asked_as!r}")
                query.reply(query.key_expr, p.encode_joined(-1, f"the join key says {asked_as}, the request {wanted}"))
                return
            grant, why = self._grant(kind, wanted)
            query.reply(query.key_expr, p.encode_joined(grant, why))
            if grant >= 0 and kind != "agent":
                self._event(ev.GUEST_ID, agent=grant, kind=kind)

    def _grant(self, kind: str, wanted: int) -> tuple[int, str]:
        n, now = self.cfg.grid.agents, time.monotonic()
        slots = range(0, n) if kind == "agent" else range(n, n + self.s.guests)
        with self._alive_cv:
            self._reserved = {k: until for k, until in self._reserved.items() if until > now and k not in self._alive}
            taken = self._alive | set(self._reserved)
            if wanted >= 0:
                if wanted not in slots:
                    return (
                        -1,
                        f"{'agents' if kind == 'agent' else 'guests'} take ids {slots.start}..{slots.stop - 1}, "
                        f"got {wanted}",
                    )
                # Secured, only agent-K's certificate can ask for K (the join key), so a reservation not yet
                # fulfilled is that same participant asking again (a restart): granted again, not refused.
                if wanted in self._alive or (wanted in taken and not self._secured):
                    return -1, f"id {wanted} is already in the swarm; pick another id"
                grant = wanted
            else:
                grant = next((k for k in slots if k not in taken), -1)
                if grant < 0:
                    return -1, f"all {self.s.guests} guest slots are taken (the environment sets how many)"
            self._reserved[grant] = now + 30.0
        return grant, ""

    def _on_act(self, act: p.Act) -> None:
        # Its claim first: the last act of a step wakes the main thread, which then collects the step's liars.
        self._claims.claim_of(act)
        self._acts.put(act)

    def _on_hello(self, hello: p.Hello) -> None:
        if hello.agent < self.cfg.grid.agents:
            # Only guests describe themselves.
            self.counters.drop(SPOOFED, "hello", f"agent {hello.agent} is not a guest")
            return
        self._hellos[hello.agent] = hello
        self.roles[hello.agent] = hello.role
        h = hello
        self._event(ev.GUEST, agent=h.agent, kind=h.kind, strategy=h.strategy, target=h.target, body=h.body)
        target = "no target" if hello.target < 0 else f"target agent {hello.target}"
        log.info("guest %d joined: %s (%s)", hello.agent, hello.role, target)

    # -- the run ---------------------------------------------------------------------------

    def check_record(self) -> None:
        """Before any network, writing nothing: the folder can take a new run (``resume``: holds one to go on with)."""
        if self.s.resume:
            check_resumable(self.s.out)
            self._state = load_env_state(self.s.out)
        else:
            check_new_run(self.s.out)

    def open_record(self) -> RunFolder:
        """The run folder, new or (``resume``) taken up again, and its event log (after :meth:`check_record`)."""
        if self.s.resume:
            folder = self._reopen()
        else:
            folder = RunFolder.create(
                self.s.out, self.cfg, self.s.command, extra={"mode": "swarm", "swarm": self.keys.swarm}
            )
        self.events = EventLog(self.layout.events)
        if self.s.resume:
            self._event(ev.RESUMED, run=self.run_id, episode=self.first_episode, epoch=self.epoch)
        return folder

    def start(self, session: zenoh.Session) -> None:
        """Declare every handle of the environment, here and only here; the token last, then ``env-up``."""
        declare, keys, inbound = self._handles.enter_context, self.keys, self.inbound
        self._tick_pub = declare(session.declare_publisher(keys.tick, congestion_control=zenoh.CongestionControl.BLOCK))
        declare(session.declare_queryable(keys.config, self._on_config_query))
        declare(session.declare_queryable(keys.join(), self._on_join_query))
        declare(session.declare_subscriber(keys.action(), inbound.subscriber("act", p.Act.decode, self._on_act)))
        declare(
            session.declare_subscriber(
                keys.position(), inbound.subscriber("pos", p.Position.decode, self._claims.claim)
            )
        )
        declare(session.declare_subscriber(keys.report(), self._reports.callback))
        declare(session.declare_subscriber(keys.final(), self._finals.callback))
        declare(session.declare_subscriber(keys.hello(), inbound.subscriber("hello", p.Hello.decode, self._on_hello)))
        declare(session.liveliness().declare_subscriber(keys.agent_alive(), self._on_liveliness, history=True))
        declare(session.liveliness().declare_token(keys.env_alive))
        log.info("environment of swarm %r up (run %s), waiting for agents", self.keys.swarm, self.run_id)
        self._event(ev.ENV_UP, run=self.run_id)

    def stop(self) -> None:
        """Tell everyone to stop (the stop tick), then undeclare every handle."""
        self._stopping = True  # agents leaving after the stop tick are not "gone": they were told to go
        try:
            if self._tick_pub is not None:
                self._publish(self._tick(self.cfg.episodes, 0, p.PHASE_STOP, [], None))
        finally:
            self._handles.close()
            self._tick_pub = None

    def finish(self, folder: RunFolder, status: str, final: dict[int, p.Report]) -> None:
        """Write the end of the run record (tables, summary with ``status``) and close the event log."""
        self._finish(folder, status, final)

    def run(self, folder: RunFolder, stop: StopRequest | None = None) -> tuple[str, dict[int, p.Report]]:
        """Every episode of the run (from the first not yet recorded); the status, and the final tables by agent.

        ``stop``: a signal whose ``KeyboardInterrupt`` Python lost (raised inside a ``__del__``) still
        stops the run, at the next episode.
        """
        need = self.s.min_agents or self.cfg.grid.agents
        self._wait_for_agents(need, self.s.join_timeout)
        final: dict[int, p.Report] = {}
        g = self.cfg.grid
        progress = ProgressLines(f"{self.cfg.sharing.framework} {g.height}x{g.width}", self.cfg.episodes)
        for episode in range(self.first_episode, self.cfg.episodes):
            if stop is not None and stop.seen:
                raise KeyboardInterrupt
            members = self._members()
            if not members:
                self._wait_for_agents(1, self.s.join_timeout)
                members = self._members()
            m, final = self._episode(episode, members)
            folder.append([m])
            self.totals.add(m)
            self._save_state(folder, episode + 1)
            for figures in episode_figures(m.rows()):  # one (none if nobody played it)
                line = progress.add(episode + 1, figures)
                if line is not None:
                    log.info("%s", line)
        return STATUS_COMPLETE, final

    # -- surviving a crash -------------------------------------------------------------------

    def _save_state(self, folder: RunFolder, episodes_done: int) -> None:
        """After each complete episode: enough to resume the run exactly from the next one."""
        save_env_state(
            self.s.out,
            {
                "run": self.run_id,
                "epoch": self.epoch,
                "episodes_done": episodes_done,
                "csv_bytes": folder.csv_bytes,
                "layout": self.world.layout_rng.bit_generator.state,
                "obstacles": self.world.obstacle_stream.state(),
                "guests": self._guest_rng.bit_generator.state,
                "totals": dataclasses.asdict(self.totals),
                "config": self.cfg.to_dict(),
                "swarm": self.keys.swarm,
                "guest_slots": self.s.guests,
            },
        )

    def _reopen(self) -> RunFolder:
        """Take the run in ``out`` up again: same run id, the next epoch, from its last complete episode."""
        state = self._state if self._state is not None else load_env_state(self.s.out)
        if state["config"] != self.cfg.to_dict():
            what = f"{self.s.out} holds a run of another config (resume with its own config)"
            raise RunFolderError(what, field="resume")
        if state["guest_slots"] != self.s.guests:
            raise RunFolderError(f"the run had {state['guest_slots']} guest slots, not {self.s.guests}", field="guests")
        folder = RunFolder.reopen(self.s.out, int(state["csv_bytes"]))
        self.run_id = str(state["run"])
        self.inbound.run = self.run_id  # the same run goes on: its agents' messages carry its id
        self.epoch = int(state["epoch"]) + 1
        self.first_episode = int(state["episodes_done"])
        self.world.layout_rng.bit_generator.state = state["layout"]
        try:
            self.world.obstacle_stream.restore(state["obstacles"])
        except (KeyError, TypeError, ValueError) as e:
            raise RunFolderError(f"{self.s.out}: its obstacle noise state does not fit ({e})", field="resume") from e
        self._guest_rng.bit_generator.state = state["guests"]
        self.totals = RunTotals(**state["totals"])
        log.info("resuming run %s at episode %d (restart %d)", self.run_id, self.first_episode, self.epoch)
        return folder

    def _members(self) -> list[int]:
        """Who plays the next episode: live agents, and live guests that asked for a body."""
        n = self.cfg.grid.agents
        with self._alive_cv:
            alive = sorted(self._alive)
        return [i for i in alive if i < n or (i in self._hellos and self._hellos[i].body)]

    def _alive_ids(self) -> set[int]:
        with self._alive_cv:
            return set(self._alive)

    def _wait_for_agents(self, need: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        n = self.cfg.grid.agents
        with self._alive_cv:
            while len([i for i in self._alive if i < n]) < need:
                left = deadline - time.monotonic()
                if left <= 0:
                    joined = len([i for i in self._alive if i < n])
                    raise NetError(
                        f"only {joined} of {need} agents joined swarm {self.keys.swarm!r} within {timeout:g} s "
                        "(start the missing ones with `brnes agent`, or let the run start with fewer)"
                    )
                self._alive_cv.wait(min(left, 0.5))

    def _episode(self, episode: int, members: list[int]) -> tuple[EpisodeMetrics, dict[int, p.Report]]:
        t0 = time.perf_counter()
        world, n = self.world, self.cfg.grid.agents
        playing = set(members)
        # Absent agents have no body this episode; guest slots in play get one.
        world.reset(guests=[i - n for i in members if i >= n], absent=[i for i in range(n) if i not in playing])
        self._event(ev.EPISODE, episode=episode, members=members)

        # Start: every member answers "ready" once it can reach every other member.
        self._acts.expect(episode, -1)
        self._claims.next_step(None, [])
        self._publish(self._tick(episode, 0, p.PHASE_START, members, None))
        ready = self._acts.wait(set(members), time.monotonic() + self.s.ready_timeout, self._alive_ids)
        for agent in sorted(playing - set(ready)):
            self._drop(agent, episode, 0, ev.NOT_READY)
            playing.discard(agent)
        started = set(playing)
        m = EpisodeMetrics.empty(episode, list(self.roles))
        bodies = self.lim.agents
        steps = np.zeros(bodies, dtype=np.int64)
        reward = np.zeros(bodies)
        last: p.Outcome | None = None
        while not world.episode_over:
            step = world.steps
            self._acts.expect(episode, step)
            cells = self.world.body_positions.tolist()
            liars = self._claims.next_step((episode, step), cells)  # of the step before: the claims this one checks
            self._publish(self._tick(episode, step, p.PHASE_STEP, sorted(playing), last, liars=liars, cells=cells))
            done = self._done()
            acting = {i for i in playing if not done[i]}
            acts = self._acts.wait(acting, time.monotonic() + self.s.step_timeout, self._alive_ids)
            actions = np.full(bodies, NO_ACTION, dtype=np.int64)
            for agent, action in acts.items():
                actions[agent] = action
            for agent in acting - set(acts):
                m.deadline_misses[agent] += 1
                self._event(ev.MISSED, episode=episode, step=step, agent=agent)
            _, step_rewards, step_reached = world.step(actions)  # every body: agents and guests (brnes.grid)
            rewards, reached = step_rewards.copy(), step_reached.copy()
            acted = [bool(actions[i] >= 0) and i in acting for i in range(bodies)]
            steps[[i for i in range(bodies) if acted[i]]] += 1
            reward += rewards
            last = p.Outcome(rewards=rewards.tolist(), reached=reached.tolist(), acted=acted)
            alive = self._alive_ids()
            for agent in sorted(playing - alive):  # gone: drop it, the run goes on
                self._drop(agent, episode, world.steps, ev.LEFT)
                playing.discard(agent)
        final = episode == self.cfg.episodes - 1
        liars = self._claims.next_step(None, [])
        self._publish(self._tick(episode, world.steps, p.PHASE_END, sorted(playing), last, final=final, liars=liars))
        reports = self._collect_reports(episode, set(playing), time.monotonic() + self.s.report_timeout, final=final)

        # A row for everyone who started the episode: one that left keeps what was measured of it.
        for i in sorted(started):
            r = reports.get(i)
            if r is None:
                if i in playing:
                    self._event(ev.NO_REPORT, episode=episode, agent=i)
                m.steps[i], m.reward[i] = steps[i], reward[i]
                continue
            for f in AGENT_FIELDS:  # what the agent measured, as it reported it
                m.values[f.name][i] = r.metrics[f.name]
        m.members = sorted(started)
        m.episode_steps = world.steps
        m.wall_s = time.perf_counter() - t0
        return m, {i: r for i, r in reports.items() if r.q is not None}

    def _done(self) -> list[bool]:
        """Done flags of every body: agents, then guest slots."""
        return [bool(d) for d in self.world.body_done]

    def _drop(self, agent: int, episode: int, step: int, why: str) -> None:
        self.world.remove(agent)  # its body leaves the grid for this episode
        self._event(why, episode=episode, step=step, agent=agent)
        log.warning("agent %d %s in episode %d; the run goes on without it", agent, why, episode)

    def _collect_reports(
        self, episode: int, expected: set[int], deadline: float, *, final: bool = False
    ) -> dict[int, p.Report]:
        # The last episode's reports carry the final tables, on the key only the environment receives.
        inbox = self._finals if final else self._reports
        reports = self._collect(inbox, "report", lambda r: r.episode == episode, expected, deadline)
        for agent, r in reports.items():
            self._agent_dropped[agent] = r.dropped
            self._agent_stale[agent] = r.stale
            if r.peers is not None:
                self._peer_tallies[agent] = r.peers
            if r.reputation:
                # The run record keeps each agent's reputations episode by episode: a rogue's fall is seen there.
                reputation = {str(j): v for j, v in sorted(r.reputation.items())}
                self._event("reputation", episode=episode, agent=agent, of=reputation)
        return reports

    def _collect(
        self,
        inbox: RawInbox[Any],
        kind: str,
        current: Callable[[Any], bool],
        expected: set[int],
        deadline: float,
    ) -> dict[int, Any]:
        """One message per expected agent that is ``current``, until all came or ``deadline``; others are stale."""
        got: dict[int, Any] = {}
        while not expected <= set(got):
            left = deadline - time.monotonic()
            if left <= 0:
                break
            try:
                msg = inbox.get(timeout=min(left, 0.25))
            except queue.Empty:
                expected &= self._alive_ids() | set(got)  # stop waiting for agents that died
                continue
            if current(msg) and msg.agent in expected:
                got[msg.agent] = msg
            else:
                self.counters.drop(STALE, kind, f"agent {msg.agent}'s of episode {msg.episode}")
        return got

    def _tick(
        self,
        episode: int,
        step: int,
        phase: str,
        members: list[int],
        last: p.Outcome | None,
        *,
        final: bool = False,
        liars: list[int] | None = None,
        cells: list[int] | None = None,
    ) -> p.Tick:
        """The tick of this phase; ``cells``: the bodies' cells if the caller already has them as a list."""
        st = self.world.state
        return p.Tick(
            run=self.run_id,
            episode=episode,
            step=step,
            phase=phase,
            members=members,
            cells=cells if cells is not None else self.world.body_positions.tolist(),
            done=self._done(),
            obstacles=np.flatnonzero(st.obstacle_mask).tolist(),
            freeways=st.freeway_cells.tolist(),
            last=last,
            final=final,
            deadline_ms=int(self.s.step_timeout * 1000),
            epoch=self.epoch,
            liars=liars or [],
        )

    def _publish(self, tick: p.Tick) -> None:
        assert self._tick_pub is not None, "publish after start()"
        self._tick_pub.put(tick.encode())

    def _event(self, event: str, **fields: Any) -> None:
        if self.events is None:
            return  # before the run record is open: nothing to record yet
        record = self.events.write(event, **fields)
        if self._on_event is not None:
            self._on_event(record)

    def _finish(self, folder: RunFolder, status: str, final: dict[int, p.Report]) -> None:
        g = self.cfg.grid
        q = np.full((g.agents, g.cells, 4), np.nan)
        visits = np.zeros((g.agents, g.cells), dtype=np.int64)
        budgets = np.zeros((2, g.agents), dtype=np.int64)
        for i, r in final.items():
            if i < g.agents and r.q is not None and r.visits is not None and r.budgets is not None:
                q[i], visits[i], budgets[:, i] = r.q, r.visits, r.budgets
        folder.finish(
            status=status,
            totals=self.totals,
            q=q,
            visits=visits,
            ask_budget=budgets[0],
            give_budget=budgets[1],
            roles=self.roles[: g.agents],
            grid_shape=(g.height, g.width),
            extra={
                # Rejected (something wrong with them) apart from stale (valid, but late: normal in lock-step).
                "dropped_messages": {
                    **self.counters.rejected_dict(),
                    "by_agents": {str(k): v for k, v in sorted(self._agent_dropped.items())},
                },
                "stale_messages": {
                    "environment": self.counters.stale,
                    "by_agents": {str(k): v for k, v in sorted(self._agent_stale.items())},
                },
                "false_positions": {str(k): v for k, v in sorted(self._claims.lies.items())},  # caught, per id
                "tables_from": sorted(final),
                "peers": {
                    str(i): {str(j): dict(zip(PEER_TALLY_FIELDS, v, strict=True)) for j, v in sorted(t.items())}
                    for i, t in sorted(self._peer_tallies.items())
                },
                "guests": {
                    str(i): {"kind": h.kind, "strategy": h.strategy, "target": h.target, "body": h.body}
                    for i, h in sorted(self._hellos.items())
                },
            },
        )
        if self.events is not None:
            self.events.close()
