"""The swarm's key space and messages (msgpack, versioned), with validation on the way in.

Every message is a msgpack map with ``v`` (protocol version) and ``t`` (type). Decoding
checks size, version, type, every field's type and range against the run (agent ids,
cells, episodes), and raises :class:`ProtocolError` naming what is wrong; daemons log and
drop such messages and count them. ``docs/protocol.md`` documents all of it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from brnes.errors import SettingsError
from brnes.metrics import AGENT_FLOAT_FIELDS, AGENT_INT_FIELDS, PEER_TALLY_FIELDS

PROTOCOL_VERSION = 4
MAX_MESSAGE_BYTES = 64 * 1024
"""Largest message accepted, except reports that carry final tables."""
MAX_REPORT_BYTES = 16 * 1024 * 1024
"""Largest report of any run (it may carry a final Q-table: 8 bytes x cells x 4, plus visit counts)."""
SMALL_MESSAGE_BYTES = 2048
"""Largest pos, act, ask, advice, hello, ping or join: a run id, a few ids and numbers (a few hundred bytes)."""
SMALL_KINDS = frozenset({"pos", "act", "ask", "advice", "hello", "ping", "pong", "join", "joined", "spy"})
REPORT_HEADER_BYTES = MAX_MESSAGE_BYTES
"""Room in a report for everything but its tables: figures, budgets, per-peer tallies (a few hundred bytes here)."""

ANY_ID = "any"
"""The join key's last chunk for a guest taking any free slot (unsecured swarms only: a certificate names its id)."""

SWARM_NAME = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")

PHASE_START = "start"
PHASE_STEP = "step"
PHASE_END = "end"
PHASE_STOP = "stop"
PHASES = (PHASE_START, PHASE_STEP, PHASE_END, PHASE_STOP)
_PHASE_RANK = {PHASE_START: 0, PHASE_STEP: 1, PHASE_END: 2, PHASE_STOP: 3}


class ProtocolError(ValueError):
    """An inbound message is malformed; the text says what is wrong."""


class VersionError(ProtocolError):
    """A well-formed message of another protocol version: the sender runs another release of brnes."""

    def __init__(self, kind: str, version: object) -> None:
        super().__init__(f"{kind}: protocol version {version!r}, expected {PROTOCOL_VERSION}")
        self.version = version


def check_swarm_name(name: str) -> str:
    """Return ``name`` if it can be a swarm name (letters, digits, ``_`` and ``-``); else a :class:`SettingsError`."""
    if not SWARM_NAME.match(name):
        raise SettingsError(f"{name!r} is not a valid swarm name (1-64 letters, digits, '_' or '-')", field="swarm")
    return name


class Keys:
    """The key expressions of one swarm, all under ``brnes/<swarm>/``."""

    def __init__(self, swarm: str) -> None:
        self.swarm = check_swarm_name(swarm)
        self.prefix = f"brnes/{swarm}"

    @property
    def tick(self) -> str:
        """Environment -> everyone: the lock-step tick (publication)."""
        return f"{self.prefix}/env/tick"

    @property
    def config(self) -> str:
        """Environment: the run's config (queryable)."""
        return f"{self.prefix}/env/config"

    def join(self, agent: int | str = "*") -> str:
        """Environment: hands out ids (queryable on ``*``); asked on the id wanted, or :data:`ANY_ID` (any guest slot).

        The id is in the key so that, in a secured swarm, the ACL lets ``agent-K`` ask for ``K`` only.
        """
        return f"{self.prefix}/env/join/{agent}"

    @property
    def env_alive(self) -> str:
        """Environment's liveliness token."""
        return f"{self.prefix}/alive/env"

    def agent_alive(self, agent: int | str = "*") -> str:
        """An agent's liveliness token (``*``: all of them)."""
        return f"{self.prefix}/alive/agent/{agent}"

    def position(self, agent: int | str = "*") -> str:
        """Agent -> everyone: its position each step."""
        return f"{self.prefix}/agent/{agent}/pos"

    def action(self, agent: int | str = "*") -> str:
        """Agent -> environment: its action each step (and its ``ready`` at episode start)."""
        return f"{self.prefix}/agent/{agent}/act"

    def advice(self, advisor: int | str = "*", advisee: int | str = "*") -> str:
        """Advisor ``advisor``'s advice queryable (``advisee`` ``*``), or one advisee's ask of it.

        The asker's id is the key's last chunk, so that in a secured swarm the ACL lets
        ``agent-K`` ask only as ``K``: the ledger and the noise slots key on it, not on a payload field.
        """
        return f"{self.prefix}/agent/{advisor}/advice/{advisee}"

    def advisee_of(self, key: str) -> int | None:
        """The asker's id in an advice key ``.../agent/<advisor>/advice/<advisee>``, if the key is one."""
        m = re.match(rf"^{re.escape(self.prefix)}/agent/\d{{1,9}}/advice/(\d{{1,9}})$", key)
        return int(m.group(1)) if m else None

    def report(self, agent: int | str = "*") -> str:
        """Agent -> environment (and ``watch``): its figures at each episode end, never its tables."""
        return f"{self.prefix}/agent/{agent}/report"

    def final(self, agent: int | str = "*") -> str:
        """Agent -> environment alone: the last episode's report with the final tables (only ``env`` may receive it)."""
        return f"{self.prefix}/agent/{agent}/final"

    def hello(self, agent: int | str = "*") -> str:
        """Guest -> environment: what it is (``rogue``, ``spy``), before it joins."""
        return f"{self.prefix}/agent/{agent}/hello"

    def spy(self, agent: int | str = "*") -> str:
        """Spy -> observers: its tally of each episode (``brnes watch`` draws its success rate)."""
        return f"{self.prefix}/agent/{agent}/spy"

    def agent_of(self, key: str) -> int | None:
        """The agent id in a key ``brnes/<swarm>/{agent,alive/agent}/<id>[/...]``, if it is one."""
        m = re.match(rf"^{re.escape(self.prefix)}/(?:alive/)?agent/(\d{{1,9}})(?:/|$)", key)
        return int(m.group(1)) if m else None


# -- encoding -------------------------------------------------------------------------------


def encode(msg_type: str, /, **fields: Any) -> bytes:
    """A message of type ``msg_type``."""
    out: bytes = msgpack.packb({"v": PROTOCOL_VERSION, "t": msg_type, **fields}, use_bin_type=True)
    return out


def decode(
    data: bytes, kind: str, *, max_bytes: int = MAX_MESSAGE_BYTES, max_entries: int | None = None
) -> dict[str, Any]:
    """Unpack and check the envelope: size, msgpack, map, version, type.

    The size is checked before any unpacking, and ``max_entries`` (when given) bounds every map
    and array inside, so a message built to be costly to decode is refused before it costs.
    """
    if len(data) > max_bytes:
        raise ProtocolError(f"{kind}: {len(data)} bytes is over the {max_bytes}-byte limit")
    bounds = {} if max_entries is None else {"max_map_len": max_entries, "max_array_len": max_entries}
    try:
        msg = msgpack.unpackb(data, raw=False, strict_map_key=True, **bounds)
    except Exception as e:  # msgpack raises several unrelated types for bad input
        raise ProtocolError(f"{kind}: not msgpack ({type(e).__name__})") from e
    if not isinstance(msg, dict):
        raise ProtocolError(f"{kind}: expected a map, got {type(msg).__name__}")
    if msg.get("v") != PROTOCOL_VERSION:
        raise VersionError(kind, msg.get("v"))
    if msg.get("t") != kind:
        raise ProtocolError(f"expected a {kind!r} message, got type {msg.get('t')!r}")
    return msg


def _int(msg: dict[str, Any], key: str, lo: int, hi: int) -> int:
    v = msg.get(key)
    if type(v) is not int or not lo <= v <= hi:
        raise ProtocolError(f"{msg.get('t')}: {key} must be an integer in [{lo}, {hi}], got {v!r}")
    return v


def _bool(msg: dict[str, Any], key: str) -> bool:
    v = msg.get(key)
    if type(v) is not bool:
        raise ProtocolError(f"{msg.get('t')}: {key} must be a boolean, got {v!r}")
    return v


def _str(msg: dict[str, Any], key: str, max_len: int = 128) -> str:
    v = msg.get(key)
    if not isinstance(v, str) or len(v) > max_len:
        raise ProtocolError(f"{msg.get('t')}: {key} must be a string of at most {max_len} characters")
    return v


def _int_list(msg: dict[str, Any], key: str, n: int | None, lo: int, hi: int) -> list[int]:
    v = msg.get(key)
    if not isinstance(v, list) or (n is not None and len(v) != n) or len(v) > 100_000:
        raise ProtocolError(f"{msg.get('t')}: {key} must be a list of {n if n is not None else 'some'} integers")
    if not all(type(x) is int and lo <= x <= hi for x in v):
        raise ProtocolError(f"{msg.get('t')}: {key} holds a value outside [{lo}, {hi}]")
    return v


def _bool_list(msg: dict[str, Any], key: str, n: int) -> list[bool]:
    v = msg.get(key)
    if not isinstance(v, list) or len(v) != n or not all(type(x) is bool for x in v):
        raise ProtocolError(f"{msg.get('t')}: {key} must be a list of {n} booleans")
    return v


def _float_list(msg: dict[str, Any], key: str, n: int, bound: float = 1e9) -> list[float]:
    v = msg.get(key)
    if not isinstance(v, list) or len(v) != n:
        raise ProtocolError(f"{msg.get('t')}: {key} must be a list of {n} numbers")
    out = []
    for x in v:
        if type(x) not in (int, float) or not math.isfinite(x) or abs(x) > bound:
            raise ProtocolError(f"{msg.get('t')}: {key} holds a value that is not a finite number within +-{bound:g}")
        out.append(float(x))
    return out


@dataclass(frozen=True)
class Limits:
    """What a run allows, for range checks: bodies (agents plus guest slots), cells, episodes."""

    agents: int
    cells: int
    episodes: int
    max_steps: int

    @classmethod
    def of(cls, config: Any, guests: int) -> Limits:
        """Limits of a run with ``config`` and room for ``guests`` adversaries (ids ``N .. N + guests - 1``)."""
        g = config.grid
        return cls(agents=g.agents + guests, cells=g.cells, episodes=config.episodes, max_steps=g.max_steps)

    @property
    def max_id(self) -> int:
        """Largest valid agent id."""
        return self.agents - 1

    @property
    def report_bytes(self) -> int:
        """Largest report of this run: its final tables (cells x 4 float64 and cells int64) and a small header."""
        return min(MAX_REPORT_BYTES, self.cells * 5 * 8 + REPORT_HEADER_BYTES)

    def message_bytes(self, kind: str) -> int:
        """Largest message of ``kind`` this run needs (refused unread above it): what its fields can take, with room.

        A tick carries a few values per body (its liars among them) and at most every cell in its obstacle and freeway
        lists; a report, the final tables; the small kinds, a few ids and numbers. Other kinds
        (the config) get the general limit.
        """
        if kind == "report":
            return self.report_bytes
        if kind == "tick":
            return min(MAX_MESSAGE_BYTES, 40 * self.agents + 16 * self.cells + SMALL_MESSAGE_BYTES)
        if kind in SMALL_KINDS:
            return SMALL_MESSAGE_BYTES
        return MAX_MESSAGE_BYTES

    @property
    def report_entries(self) -> int:
        """Most entries a map or array of a report may hold: no field of it has more than one per body or state."""
        return max(self.cells, self.agents, 64)


# -- messages ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Outcome:
    """What the last step did, for every agent (carried by a tick)."""

    rewards: list[float]
    reached: list[bool]
    acted: list[bool]


@dataclass(frozen=True)
class Tick:
    """Environment -> everyone: begin a phase of the lock-step round."""

    run: str
    episode: int
    step: int
    phase: str
    members: list[int]
    cells: list[int]
    done: list[bool]
    obstacles: list[int]
    freeways: list[int]
    last: Outcome | None
    final: bool
    deadline_ms: int
    epoch: int = 0
    """How often the environment has been restarted on this run (it resumes from its last complete episode)."""
    liars: list[int] = field(default_factory=list)
    """Ids whose published position for the step before this one was not their cell (the environment checks every
    claim against the truth, so no agent needs every peer's position): each agent tallies and avoids them."""

    @property
    def order(self) -> tuple[int, int, int, int]:
        """Where the tick falls in the run: ticks of one run only ever move forward in this order.

        A restarted environment replays from an episode start, so its epoch leads.
        """
        return (self.epoch, self.episode, _PHASE_RANK[self.phase], self.step)

    def encode(self) -> bytes:
        """Wire form."""
        last = (
            None
            if self.last is None
            else {"rewards": self.last.rewards, "reached": self.last.reached, "acted": self.last.acted}
        )
        return encode(
            "tick",
            run=self.run,
            episode=self.episode,
            step=self.step,
            phase=self.phase,
            members=self.members,
            cells=self.cells,
            done=self.done,
            obstacles=self.obstacles,
            freeways=self.freeways,
            last=last,
            final=self.final,
            deadline_ms=self.deadline_ms,
            epoch=self.epoch,
            liars=self.liars,
        )

    @classmethod
    def decode(cls, data: bytes, lim: Limits) -> Tick:
        """Checked wire form."""
        m = decode(data, "tick")
        phase = _str(m, "phase", 8)
        if phase not in PHASES:
            raise ProtocolError(f"tick: phase must be one of {', '.join(PHASES)}, got {phase!r}")
        n = lim.agents
        raw_last = m.get("last")
        last = None
        if raw_last is not None:
            if not isinstance(raw_last, dict):
                raise ProtocolError("tick: last must be a map or nil")
            raw_last = {"t": "tick.last", **raw_last}
            last = Outcome(
                _float_list(raw_last, "rewards", n),
                _bool_list(raw_last, "reached", n),
                _bool_list(raw_last, "acted", n),
            )
        members = _int_list(m, "members", None, 0, lim.max_id)
        if len(set(members)) != len(members) or len(members) > n:
            raise ProtocolError("tick: members must be distinct agent ids")
        liars = _int_list(m, "liars", None, 0, lim.max_id)
        if len(set(liars)) != len(liars) or len(liars) > n:
            raise ProtocolError("tick: liars must be distinct agent ids")
        return cls(
            run=_str(m, "run"),
            episode=_int(m, "episode", 0, lim.episodes),
            step=_int(m, "step", 0, lim.max_steps),
            phase=phase,
            members=members,
            cells=_int_list(m, "cells", n, 0, lim.cells - 1),
            done=_bool_list(m, "done", n),
            obstacles=_int_list(m, "obstacles", None, 0, lim.cells - 1),
            freeways=_int_list(m, "freeways", None, 0, lim.cells - 1),
            last=last,
            final=_bool(m, "final"),
            deadline_ms=_int(m, "deadline_ms", 1, 3_600_000),
            epoch=_int(m, "epoch", 0, 1_000_000) if "epoch" in m else 0,
            liars=liars,
        )


@dataclass(frozen=True)
class Position:
    """Agent -> everyone: where it is at the start of a step."""

    run: str
    agent: int
    episode: int
    step: int
    cell: int
    done: bool

    def encode(self) -> bytes:
        """Wire form."""
        return encode(
            "pos", run=self.run, id=self.agent, episode=self.episode, step=self.step, cell=self.cell, done=self.done
        )

    @classmethod
    def decode(cls, data: bytes, lim: Limits) -> Position:
        """Checked wire form."""
        m = decode(data, "pos")
        return cls(
            _str(m, "run"),
            _int(m, "id", 0, lim.max_id),
            _int(m, "episode", 0, lim.episodes),
            _int(m, "step", 0, lim.max_steps),
            _int(m, "cell", 0, lim.cells - 1),
            _bool(m, "done"),
        )


@dataclass(frozen=True)
class Ask:
    """Advisee -> advisor (query payload): advice about ``state``, which it has visited ``visits`` times."""

    run: str
    advisee: int
    episode: int
    step: int
    state: int
    visits: int

    def encode(self) -> bytes:
        """Wire form."""
        return encode(
            "ask",
            run=self.run,
            id=self.advisee,
            episode=self.episode,
            step=self.step,
            state=self.state,
            visits=self.visits,
        )

    @classmethod
    def decode(cls, data: bytes, lim: Limits) -> Ask:
        """Checked wire form."""
        m = decode(data, "ask")
        return cls(
            _str(m, "run"),
            _int(m, "id", 0, lim.max_id),
            _int(m, "episode", 0, lim.episodes),
            _int(m, "step", 0, lim.max_steps),
            _int(m, "state", 0, lim.cells - 1),
            _int(m, "visits", 0, 2**62),
        )


@dataclass(frozen=True)
class Advice:
    """Advisor -> advisee (query reply): its noised Q-row, or ``None`` for no advice."""

    run: str
    advisor: int
    episode: int
    step: int
    row: list[float] | None

    def encode(self) -> bytes:
        """Wire form."""
        return encode("advice", run=self.run, id=self.advisor, episode=self.episode, step=self.step, row=self.row)

    @classmethod
    def decode(cls, data: bytes, lim: Limits) -> Advice:
        """Checked wire form."""
        m = decode(data, "advice")
        row = None if m.get("row") is None else _float_list(m, "row", 4)
        return cls(
            _str(m, "run"),
            _int(m, "id", 0, lim.max_id),
            _int(m, "episode", 0, lim.episodes),
            _int(m, "step", 0, lim.max_steps),
            row,
        )


@dataclass(frozen=True)
class Act:
    """Agent -> environment: its action for a step, and the cell it claims it acted from.

    ``step = -1`` and ``action = -1`` say "ready" (``cell = -1``: no claim). The claim is the
    position the agent would publish (protocol 4: it rides on the act, and a position message is
    sent only where peers build zones from them, ``--trust-positions``); the environment checks it
    against the body and names a liar in its next tick.
    """

    run: str
    agent: int
    episode: int
    step: int
    action: int
    cell: int = -1

    def encode(self) -> bytes:
        """Wire form."""
        return encode(
            "act", run=self.run, id=self.agent, episode=self.episode, step=self.step, action=self.action, cell=self.cell
        )

    @classmethod
    def decode(cls, data: bytes, lim: Limits) -> Act:
        """Checked wire form."""
        m = decode(data, "act")
        return cls(
            _str(m, "run"),
            _int(m, "id", 0, lim.max_id),
            _int(m, "episode", 0, lim.episodes),
            _int(m, "step", -1, lim.max_steps),
            _int(m, "action", -1, 3),
            _int(m, "cell", -1, lim.cells - 1),
        )


REPORT_FIELDS_INT = AGENT_INT_FIELDS  # the schema's (brnes.metrics)
REPORT_FIELDS_FLOAT = AGENT_FLOAT_FIELDS


@dataclass(frozen=True)
class Report:
    """Agent -> environment at an episode's end: its figures; after the last episode, its tables too."""

    run: str
    agent: int
    episode: int
    role: str
    metrics: dict[str, float]
    q: np.ndarray | None = None
    visits: np.ndarray | None = None
    budgets: tuple[int, int] | None = None
    dropped: int = 0
    """Inbound messages the agent has rejected so far (every reason but stale: see ``Counters.rejected``)."""
    peers: dict[int, list[int]] | None = None
    """Per peer, over the run: ``[asking steps, seen in zone, truly in zone, position lies]``."""
    stale: int = 0
    """Valid messages that came too late to use so far (positions and requests of a step that was over): normal."""
    answers: dict[int, int] | None = None
    """Per advisor, the valid answers this agent got from it in this episode (the advice graph of ``watch --web``)."""
    reputation: dict[int, float] | None = None
    """With ``--trust``: the agent's reputation of each advisor that has answered it, as of the episode's end."""

    def encode(self) -> bytes:
        """Wire form (tables as raw little-endian bytes)."""
        final = None
        if self.q is not None and self.visits is not None and self.budgets is not None:
            final = {
                "q": np.ascontiguousarray(self.q, dtype="<f8").tobytes(),
                "visits": np.ascontiguousarray(self.visits, dtype="<i8").tobytes(),
                "ask_budget": self.budgets[0],
                "give_budget": self.budgets[1],
            }
        return encode(
            "report",
            run=self.run,
            id=self.agent,
            episode=self.episode,
            role=self.role,
            metrics=self.metrics,
            final=final,
            dropped=self.dropped,
            peers=None if self.peers is None else {str(k): v for k, v in self.peers.items()},
            stale=self.stale,
            answers=None if self.answers is None else {str(k): v for k, v in self.answers.items()},
            reputation=None if self.reputation is None else {str(k): v for k, v in self.reputation.items()},
        )

    @classmethod
    def decode(cls, data: bytes, lim: Limits) -> Report:
        """Checked wire form."""
        m = decode(data, "report", max_bytes=lim.report_bytes, max_entries=lim.report_entries)
        metrics = m.get("metrics")
        if not isinstance(metrics, dict):
            raise ProtocolError("report: metrics must be a map")
        metrics = {"t": "report.metrics", **metrics}
        figures: dict[str, float] = {k: _int(metrics, k, 0, 2**62) for k in REPORT_FIELDS_INT}
        for k in REPORT_FIELDS_FLOAT:
            figures[k] = _float_list({"t": "report.metrics", k: [metrics.get(k)]}, k, 1, 1e12)[0]
        q = visits = budgets = None
        final = m.get("final")
        if final is not None:
            if not isinstance(final, dict):
                raise ProtocolError("report: final must be a map or nil")
            qb, vb = final.get("q"), final.get("visits")
            if (
                not isinstance(qb, bytes)
                or len(qb) != lim.cells * 4 * 8
                or not isinstance(vb, bytes)
                or len(vb) != lim.cells * 8
            ):
                raise ProtocolError(f"report: final tables must be {lim.cells} x 4 float64 and {lim.cells} int64")
            q = np.frombuffer(qb, dtype="<f8").reshape(lim.cells, 4).copy()
            if not np.isfinite(q).all():
                raise ProtocolError("report: final Q-table holds a non-finite value")
            visits = np.frombuffer(vb, dtype="<i8").copy()
            final = {"t": "report.final", **final}
            budgets = (_int(final, "ask_budget", 0, 2**62), _int(final, "give_budget", 0, 2**62))
        return cls(
            _str(m, "run"),
            _int(m, "id", 0, lim.max_id),
            _int(m, "episode", 0, lim.episodes),
            _str(m, "role", 64),
            figures,
            q,
            visits,
            budgets,
            _int(m, "dropped", 0, 2**62),
            _peer_tallies(m.get("peers"), lim),
            _int(m, "stale", 0, 2**62) if "stale" in m else 0,  # absent from an agent of an older version
            _answer_counts(m.get("answers"), lim),
            _reputations(m.get("reputation"), lim),
        )


def _peer_tallies(raw: Any, lim: Limits) -> dict[int, list[int]] | None:
    if raw is None:
        return None
    out: dict[int, list[int]] = {}
    for key, value in _id_map(raw, lim, "peers").items():
        out[int(key)] = _int_list({"t": "report.peers", key: value}, key, len(PEER_TALLY_FIELDS), 0, 2**62)
    return out


def _id_map(raw: Any, lim: Limits, what: str) -> dict[str, Any]:
    """A map keyed by agent ids in decimal (at most one per body), checked; its values are the caller's to check."""
    if not isinstance(raw, dict) or len(raw) > lim.agents:
        raise ProtocolError(f"report: {what} must be a map of at most one entry per body")
    for key in raw:
        if not isinstance(key, str) or not key.isdigit() or int(key) > lim.max_id:
            raise ProtocolError(f"report: {what} key {key!r} is not an agent id")
    return raw


def _answer_counts(raw: Any, lim: Limits) -> dict[int, int] | None:
    if raw is None:
        return None  # an agent of an older release sends none
    checked = {"t": "report.answers", **_id_map(raw, lim, "answers")}
    return {int(k): _int(checked, k, 0, lim.max_steps) for k in raw}


@dataclass(frozen=True)
class SpyTally:
    """Spy -> observers at each episode end: how its predictions of its target's actions went in that episode."""

    run: str
    agent: int
    target: int
    episode: int
    predictions: int
    hits: int

    def encode(self) -> bytes:
        """Wire form."""
        return encode(
            "spy",
            run=self.run,
            id=self.agent,
            target=self.target,
            episode=self.episode,
            predictions=self.predictions,
            hits=self.hits,
        )

    @classmethod
    def decode(cls, data: bytes, lim: Limits) -> SpyTally:
        """Checked wire form (hits no more than predictions, at most one a step)."""
        m = decode(data, "spy")
        predictions = _int(m, "predictions", 0, lim.max_steps + 1)
        return cls(
            _str(m, "run"),
            _int(m, "id", 0, lim.max_id),
            _int(m, "target", 0, lim.max_id),
            _int(m, "episode", 0, lim.episodes),
            predictions,
            _int(m, "hits", 0, predictions),
        )


def _reputations(raw: Any, lim: Limits) -> dict[int, float] | None:
    if raw is None:
        return None
    checked = {"t": "report.reputation", **{k: [v] for k, v in _id_map(raw, lim, "reputation").items()}}
    return {int(k): _float_list(checked, k, 1, 1.0)[0] for k in raw}


@dataclass(frozen=True)
class Pong:
    """Advisor -> pinger (query reply): it is reachable. Checked like every other message, the version first.

    An agent counts a peer as linked only on a valid ``pong`` of this run from the id in the key it pinged: a
    reply of another release (version) or run proves nothing about this swarm's link.
    """

    run: str
    agent: int

    def encode(self) -> bytes:
        """Wire form."""
        return encode("pong", run=self.run, id=self.agent)

    @classmethod
    def decode(cls, data: bytes, lim: Limits) -> Pong:
        """Checked wire form."""
        m = decode(data, "pong")
        return cls(_str(m, "run"), _int(m, "id", 0, lim.max_id))


GUEST_KINDS = ("rogue", "spy")
JOIN_KINDS = ("agent", *GUEST_KINDS)


@dataclass(frozen=True)
class Hello:
    """Guest -> environment: an adversary says what it is (for the run record) and whether it wants a body."""

    run: str
    agent: int
    kind: str
    strategy: str
    target: int
    body: bool

    @property
    def role(self) -> str:
        """Its label in ``episodes.csv``: ``rogue-<strategy>`` or ``spy``."""
        return self.kind if self.kind == "spy" else f"{self.kind}-{self.strategy}"

    def encode(self) -> bytes:
        """Wire form."""
        return encode(
            "hello",
            run=self.run,
            id=self.agent,
            kind=self.kind,
            strategy=self.strategy,
            target=self.target,
            body=self.body,
        )

    @classmethod
    def decode(cls, data: bytes, lim: Limits) -> Hello:
        """Checked wire form."""
        m = decode(data, "hello")
        kind = _str(m, "kind", 16)
        if kind not in GUEST_KINDS:
            raise ProtocolError(f"hello: kind must be one of {', '.join(GUEST_KINDS)}, got {kind!r}")
        return cls(
            _str(m, "run"),
            _int(m, "id", 0, lim.max_id),
            kind,
            _str(m, "strategy", 16),
            _int(m, "target", -1, lim.max_id),
            _bool(m, "body"),
        )


def encode_join(kind: str, wanted: int) -> bytes:
    """A guest's request for an id (``wanted = -1``: any free one)."""
    return encode("join", kind=kind, id=wanted)


def decode_join(data: bytes) -> tuple[str, int]:
    """Checked join request: ``(kind, wanted id)``."""
    m = decode(data, "join")
    kind = _str(m, "kind", 16)
    if kind not in JOIN_KINDS:
        raise ProtocolError(f"join: kind must be one of {', '.join(JOIN_KINDS)}, got {kind!r}")
    return kind, _int(m, "id", -1, 1_000_000)


def encode_joined(agent: int, reason: str = "") -> bytes:
    """The environment's answer: the id granted (``-1`` and a reason when refused)."""
    return encode("joined", id=agent, reason=reason)


def decode_joined(data: bytes) -> tuple[int, str]:
    """Checked join answer: ``(id or -1, reason)``."""
    m = decode(data, "joined")
    return _int(m, "id", -1, 1_000_000), _str(m, "reason", 300)


@dataclass(frozen=True)
class ConfigReply:
    """Environment's answer to a config query."""

    run: str
    config: dict[str, Any]
    roles: list[str]
    guests: int

    def encode(self) -> bytes:
        """Wire form."""
        return encode("config", run=self.run, config=self.config, roles=self.roles, guests=self.guests)

    @classmethod
    def decode(cls, data: bytes) -> ConfigReply:
        """Checked wire form; the config itself is checked by ``RunConfig``."""
        m = decode(data, "config")
        config, roles = m.get("config"), m.get("roles")
        if not isinstance(config, dict) or not isinstance(roles, list) or not all(isinstance(r, str) for r in roles):
            raise ProtocolError("config: config must be a map and roles a list of strings")
        return cls(_str(m, "run"), config, roles, _int(m, "guests", 0, 1000))
