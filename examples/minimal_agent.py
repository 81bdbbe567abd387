"""A BRNES swarm agent written from docs/protocol.md and docs/semantics.md alone: zenoh, msgpack and numpy.

It plays honestly as a plain Q-learner that never asks for advice. It answers every valid ``ask`` on its
advice key with its own Q-row for the state asked, as it stands (no LDP, no EGC: a state it never visited
gets the row it started with), and every ``ping`` with a ``pong``. It reports each episode, and the last
one with its tables on its ``final`` key. It answers at once from its current tables and does not wait
for its own step, so unlike ``brnes agent`` it makes no claim to reproduce the simulator.

    python examples/minimal_agent.py --id 4 --swarm NAME --connect tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import json
import queue
import sys
import threading
import time
from typing import Any

import msgpack
import numpy as np
import zenoh

VERSION = 4
PHASES = ("start", "step", "end", "stop")  # a tick's order within an episode: start, steps, end (then stop)
KEYS = ("pos", "act", "report", "final")  # its publications, each on agent/<id>/<key>


def pack(msg_type: str, /, **fields: Any) -> bytes:
    """A message of type ``msg_type`` (a ``join`` has a field ``kind``): a msgpack map with the version and type."""
    return bytes(msgpack.packb({"v": VERSION, "t": msg_type, **fields}, use_bin_type=True))


def unpack(data: bytes, kind: str, any_version: bool = False) -> dict[str, Any] | None:
    """The map in ``data`` if it is a ``kind`` of this protocol version (or any), else ``None``."""
    try:
        msg = msgpack.unpackb(data, raw=False)
    except Exception:  # msgpack raises several unrelated types for bad input
        return None
    ok = isinstance(msg, dict) and (any_version or msg.get("v") == VERSION) and msg.get("t") == kind
    return msg if ok else None


def get_reply(session: zenoh.Session, key: str, kind: str, payload: bytes | None, seconds: float) -> dict[str, Any]:
    """The first valid ``kind`` reply to a query on ``key``, retried until ``seconds`` have passed."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for reply in session.get(key, payload=payload, timeout=1.0):
            data = reply.ok.payload.to_bytes() if reply.ok is not None else b""
            if (msg := unpack(data, kind)) is not None:
                return msg
            if (other := unpack(data, kind, any_version=True)) is not None:  # another release: no use going on
                sys.exit(f"error: the environment speaks protocol version {other.get('v')!r}, this agent {VERSION}")
        time.sleep(0.2)
    sys.exit(f"error: no {kind} reply on {key} within {seconds:g} s (is the environment running?)")


class MinimalAgent:
    """Agent ``me`` of the run the environment of ``prefix`` describes in ``config``."""

    def __init__(self, session: zenoh.Session, prefix: str, me: int, config: dict[str, Any]) -> None:
        self.session, self.prefix, self.me, self.run = session, prefix, me, config["run"]
        run = config["config"]
        grid, self.learning, sharing = run["grid"], run["learning"], run["sharing"]
        self.bodies = grid["agents"] + config["guests"]  # every per-body list of a tick has this many entries
        self.publishes_pos = bool(sharing.get("trust_positions"))  # peers build zones from positions only then
        cells = grid["height"] * grid["width"]
        # Bounds the main loop: a start, at most the step cap of steps and an end per episode, then a stop (twice
        # that, for restarts of the environment and duplicates).
        self.max_ticks = 2 * (run["episodes"] * (grid["step_cap_factor"] * grid["width"] + 2) + 1)
        self.rng = np.random.default_rng([run["seed"], me])  # its own draws: it makes no claim to the simulator's
        low, high = self.learning["q_init_low"], self.learning["q_init_high"]
        self.q = self.rng.uniform(low, high, size=(cells, 4))
        self.visits = np.zeros(cells, dtype=np.int64)
        self.ask_budget, self.give_total = sharing["ask_budget"], sharing["give_budget"]
        self.lock = threading.Lock()  # the Q-table and the counts: the query callback reads them on Zenoh's thread
        self.given = self.given_total = self.dropped = 0
        self.ticks: queue.Queue[bytes] = queue.Queue()
        self.pub: dict[str, zenoh.Publisher] = {}
        self.last_order: tuple[int, ...] = (-1, -1, -1, -1)
        self.episode, self.prev, self.figures = -1, None, dict[str, Any]()  # prev: (state, action, row) to learn

    def on_query(self, query: zenoh.Query) -> None:
        """Answer a ``ping`` or an ``ask`` at once; never block here (Zenoh's thread)."""
        with query:  # finalized on the way out, so the asker never waits for its timeout
            data = query.payload.to_bytes() if query.payload is not None else b""
            asker = str(query.key_expr).rsplit("/", 1)[-1]  # the asker's id is the key's last chunk
            if (ping := unpack(data, "ping")) is not None and ping.get("run") == self.run:
                query.reply(query.key_expr, pack("pong", run=self.run, id=self.me))
                return
            ask = unpack(data, "ask") or {}
            ok = all(type(ask.get(k)) is int for k in ("id", "episode", "step", "state")) and ask.get("run") == self.run
            with self.lock:
                if not ok or str(ask["id"]) != asker or not 0 <= (state := ask["state"]) < len(self.q):
                    self.dropped += 1  # malformed, of another run, or asked in another's name (the key's id)
                    return
                row = self.q[state].tolist()  # honest, if not always wise: what it believes now
                self.given += 1
                self.given_total += 1
            advice = dict(run=self.run, id=self.me, episode=ask["episode"], step=ask["step"], row=row)
            query.reply(query.key_expr, pack("advice", **advice))

    def play(self, idle_timeout: float) -> None:
        """Follow the ticks until ``stop``: learn, act, report."""
        block = zenoh.CongestionControl.BLOCK  # a busy link delays a message, never drops it
        mine = f"{self.prefix}/agent/{self.me}"
        self.pub = {k: self.session.declare_publisher(f"{mine}/{k}", congestion_control=block) for k in KEYS}
        for _ in range(self.max_ticks):
            try:
                data = self.ticks.get(timeout=idle_timeout)
            except queue.Empty:
                sys.exit(f"error: no tick for {idle_timeout:g} s")
            tick = unpack(data, "tick")
            try:
                if tick is not None and tick["run"] == self.run and not self.on_tick(tick):
                    return
                self.dropped += tick is None or tick["run"] != self.run  # not a tick, or of another run
            except (KeyError, IndexError, TypeError, ValueError):  # a tick without the fields docs/protocol.md lists
                self.dropped += 1

    def on_tick(self, tick: dict[str, Any]) -> bool:
        """One tick of this run; ``False`` once the environment says stop."""
        order = (tick.get("epoch", 0), tick["episode"], PHASES.index(tick["phase"]), tick["step"])
        if order <= self.last_order:  # ticks only move forward: a duplicate or a replay
            return True
        self.last_order, phase, me, run = order, tick["phase"], self.me, self.run
        if phase == "stop":
            return False
        if me not in tick["members"]:
            return True  # not playing this episode (it joined late, or was left out)
        if phase == "start":
            self.episode, self.prev = tick["episode"], None
            with self.lock:
                self.given = 0
            self.figures = dict(steps=0, reward=0.0, dq_sum=0.0, dq_changed=0)
            self.pub["act"].put(pack("act", run=run, id=me, episode=self.episode, step=-1, action=-1, cell=-1))  # ready
            return True
        if tick["episode"] != self.episode or len(tick["cells"]) != self.bodies:
            return True  # an episode it did not start (it joined mid-episode)
        last, cell, done = tick["last"], tick["cells"][me], tick["done"][me]
        if self.prev is not None and last is not None and last["acted"][me]:
            self.learn(last["rewards"][me], cell, last["reached"][me])
        self.prev = None
        if phase == "end":
            self.report(tick["final"])
            return True
        step = tick["step"]
        if self.publishes_pos:
            self.pub["pos"].put(pack("pos", run=run, id=me, episode=self.episode, step=step, cell=cell, done=done))
        if done:
            return True  # at the goal: it still answers asks, but acts no more
        with self.lock:
            self.visits[cell] += 1
            row = self.q[cell].copy()
        explore = self.learning["explore"] * (1 - self.learning["explore_decay"]) ** self.episode
        action = int(self.rng.integers(4)) if self.rng.random() < explore else int(np.argmax(row))  # ties: lowest
        self.pub["act"].put(pack("act", run=run, id=me, episode=self.episode, step=step, action=action, cell=cell))
        self.prev = (cell, action, row)
        return True

    def learn(self, reward: float, s2: int, reached: bool) -> None:
        """The Q-update of its last action; the episode's figures as docs/protocol.md defines them."""
        assert self.prev is not None
        (s, a, before), fig = self.prev, self.figures
        alpha, gamma = self.learning["alpha"], self.learning["gamma"]
        with self.lock:
            target = reward if reached else reward + gamma * float(self.q[s2].max())  # into the goal: just r
            self.q[s, a] += alpha * (target - self.q[s, a])
            changed = np.abs(self.q[s] - before)
        fig["steps"] += 1
        fig["reward"] += float(reward)
        fig["dq_sum"] += float(changed[changed > 0].sum())
        fig["dq_changed"] += int((changed > 0).sum())

    def report(self, final: bool) -> None:
        """The episode's ``report``; after the last one, the same with its tables on the ``final`` key."""
        with self.lock:
            metrics = dict(self.figures, advice_asked=0, advice_given=self.given, advice_received=0, advice_adopted=0)
            tables = {
                "q": self.q.astype("<f8").tobytes(),  # row-major S x 4, little-endian float64
                "visits": self.visits.astype("<i8").tobytes(),
                "ask_budget": self.ask_budget,  # it never asks, so it never spends
                "give_budget": max(0, self.give_total - self.given_total),
            }
        head = dict(run=self.run, id=self.me, episode=self.episode, role="honest", dropped=self.dropped)
        head["metrics"] = metrics
        self.pub["report"].put(pack("report", **head, final=None))
        if final:  # the last episode: the environment reads this one, on the key only it receives
            self.pub["final"].put(pack("report", **head, final=tables))


def main() -> None:
    """Join swarm ``--swarm`` as agent ``--id`` and play until the environment says stop."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--id", type=int, required=True, help="its agent id, 0..N-1")
    ap.add_argument("--swarm", default="default")
    ap.add_argument("--connect", action="append", required=True, help="the environment's endpoint")
    ap.add_argument("--listen", action="append", default=None, help="where peers reach it (tcp/127.0.0.1:0)")
    ap.add_argument("--idle-timeout", type=float, default=120.0, help="seconds without a tick before giving up")
    args = ap.parse_args()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("listen/endpoints", json.dumps(args.listen or ["tcp/127.0.0.1:0"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    prefix, me = f"brnes/{args.swarm}", args.id
    with zenoh.open(conf) as session:
        config = get_reply(session, f"{prefix}/env/config", "config", None, 30.0)
        join = get_reply(session, f"{prefix}/env/join/{me}", "joined", pack("join", kind="agent", id=me), 10.0)
        if join.get("id") != me:
            sys.exit(f"error: the environment refused id {me}: {join.get('reason')}")
        agent = MinimalAgent(session, prefix, me, config)
        tick_sub = session.declare_subscriber(f"{prefix}/env/tick", lambda s: agent.ticks.put(s.payload.to_bytes()))
        queryable = session.declare_queryable(f"{prefix}/agent/{me}/advice/*", agent.on_query)
        token = session.liveliness().declare_token(f"{prefix}/alive/agent/{me}")  # last: now it may be a member
        print(f"minimal agent {me} joined swarm {args.swarm!r} (run {agent.run})", flush=True)
        try:
            agent.play(args.idle_timeout)
        finally:
            token.undeclare()  # first: the environment sees it leave at once
            queryable.undeclare()
            tick_sub.undeclare()
    print(f"minimal agent {me}: the environment says stop", flush=True)


if __name__ == "__main__":
    main()
