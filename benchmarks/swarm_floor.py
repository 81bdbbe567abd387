"""The bare-Zenoh floor of a swarm: the protocol's messages per step, and nothing else.

One environment process and N agent processes (each ``python benchmarks/swarm_floor.py env|agent
...``, started by ``benchmarks/swarm.py``), Zenoh peers linked as a swarm's are (the same
``brnes.daemons.zconf`` config, the same keys under a swarm name of their own), exchanging per step
what the protocol sends (``docs/protocol.md``), of the same sizes, with no learning, validation or
records:

- the environment publishes a ``tick`` (``env/tick``) padded to the swarm's tick size; it names
  which agents act this step (as the swarm's ``done`` flags do: done agents still publish their
  position but neither ask nor act);
- no position (protocol version 4: the claim rides on the act); ``--pos-to env`` has every agent
  publish one on the tick (``agent/<id>/pos``), which the environment receives (``agent/*/pos``: N
  deliveries per step, as version 3 had it), ``--pos-to all`` every agent too (N x N, as version 2);
- every acting agent sends ``k`` gets at once to peers (round robin) on ``agent/<peer>/advice/<id>``,
  ``k`` drawn so that its mean is the swarm's asking rate (advice asked per agent-step); each peer's
  queryable answers with a payload of the advice's size; the asker waits for every reply;
- then it publishes its ``act`` (``agent/<id>/act``); the environment waits for every acting
  agent's act, then sends the next tick.

``--asks-as puts`` is a what-if, not the protocol: the same asks and answers as publications (an
ask put on a key of the target's, the answer put back on a key of the asker's, each received by a
subscriber callback), to measure what a protocol without round-trip queries would allow.

Before the first step, a start round as the swarm's: each agent pings every peer's queryable until
all answer, then sends a ``ready`` act. The environment times the steps (from just before the first
step's tick to the last step's last act) and every process its own CPU over them (``os.times``),
each printing one JSON line on stdout at the end. Every process stops on SIGINT / SIGTERM and after
``--time-limit`` seconds at the latest.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

import msgpack
import zenoh

from brnes.daemons.lifecycle import stop_signals
from brnes.daemons.protocol import Keys
from brnes.daemons.zconf import NetOptions, open_session

JOIN_S = 60.0
"""How long the environment waits for every agent's token, and for every ready."""
MESH_S = 15.0
"""How long an agent pings its peers at the start (as the swarm's agent does)."""
GET_S = 2.0
"""A get's timeout (the swarm's: half the step deadline)."""


class TimeLimit(Exception):
    """The process ran out of its ``--time-limit``."""


def padded(size: int, **fields: Any) -> bytes:
    """A msgpack map of ``fields`` plus a ``pad`` of bytes, ``size`` bytes long (or as short as the fields allow)."""
    base = len(msgpack.packb({**fields, "pad": b""}, use_bin_type=True))
    for extra in range(3):  # a bin's header grows by a byte at 256 and at 65536 bytes
        n = max(0, size - base - extra)
        out: bytes = msgpack.packb({**fields, "pad": b"\0" * n}, use_bin_type=True)
        if len(out) == size or n == 0:
            return out
    return out


def cpu_s() -> float:
    """User plus system CPU seconds of this process so far."""
    t = os.times()
    return t.user + t.system


def _alarm(signum: int, frame: FrameType | None) -> None:
    raise TimeLimit


def bounded(seconds: float, body: Callable[[], dict[str, Any]]) -> int:
    """Run ``body`` under SIGINT / SIGTERM (a clean stop) and a wall-clock limit; print its JSON result."""
    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(max(1, int(seconds)))
    try:
        with stop_signals():
            result = body()
    except TimeLimit:
        print(f"error: over the time limit of {seconds:g} s", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        signal.alarm(0)
    print(json.dumps(result), flush=True)
    return 0


def net(a: argparse.Namespace, *, env: bool) -> NetOptions:
    """The network options a swarm's process gets (``brnes.daemons.zconf``): peers, loopback."""
    if env:
        return NetOptions(swarm=a.swarm, listen=(a.endpoint,))
    return NetOptions(swarm=a.swarm, connect=(a.endpoint,), listen=("tcp/127.0.0.1:0",))


# -- the environment ---------------------------------------------------------------------------------


def acting_schedule(agents: int, acts_per_step: float) -> Callable[[], list[int]]:
    """Each call, this step's acting agents: ids ``0 .. m-1``, ``m`` drawn so its mean is ``acts_per_step``."""
    owed = 0.0

    def nxt() -> list[int]:
        nonlocal owed
        owed += acts_per_step
        m = max(1, min(agents, int(owed)))
        owed -= m
        return list(range(m))

    return nxt


def run_env(a: argparse.Namespace) -> dict[str, Any]:
    keys = Keys(a.swarm)
    block = zenoh.CongestionControl.BLOCK
    with open_session(net(a, env=True)) as session:
        tick_pub = session.declare_publisher(keys.tick, congestion_control=block)
        acts = session.declare_subscriber(keys.action())  # a channel, read on this thread
        positions = {"n": 0}

        def on_pos(sample: zenoh.Sample) -> None:
            sample.payload.to_bytes()
            positions["n"] += 1

        pos_sub = session.declare_subscriber(keys.position(), on_pos) if a.pos_to != "none" else None

        def tick(phase: str, step: int, acting: list[int]) -> None:
            tick_pub.put(padded(a.tick_bytes, t="tick", phase=phase, step=step, acting=acting))

        def wait_acts(step: int, expected: set[int]) -> None:
            got: set[int] = set()
            while not expected <= got:
                msg = msgpack.unpackb(acts.recv().payload.to_bytes())
                if msg["step"] == step:
                    got.add(msg["id"])

        deadline = time.monotonic() + JOIN_S
        while True:  # every agent's token: it has declared its subscribers and queryable
            alive = {str(r.ok.key_expr) for r in session.liveliness().get(keys.agent_alive()) if r.ok is not None}
            if len(alive) >= a.agents:
                break
            if time.monotonic() > deadline:
                raise SystemExit(f"error: only {len(alive)} of {a.agents} floor agents up after {JOIN_S:g} s")
            time.sleep(0.1)
        tick("start", -1, [])
        wait_acts(-1, set(range(a.agents)))  # every agent reached every peer
        schedule = acting_schedule(a.agents, a.acts_per_step)
        agent_steps = 0
        c0, t0 = cpu_s(), time.perf_counter()
        for step in range(a.steps):
            acting = schedule()
            agent_steps += len(acting)
            tick("step", step, acting)
            wait_acts(step, set(acting))
        wall, cpu = time.perf_counter() - t0, cpu_s() - c0
        tick("stop", a.steps, [])
        time.sleep(0.3)  # the stop tick out before the session closes
        del pos_sub
    return {
        "steps": a.steps,
        "agent_steps": agent_steps,
        "wall_s": wall,
        "cpu_s": cpu,
        "positions_received": positions["n"],
    }


# -- an agent ------------------------------------------------------------------------------------


def run_agent(a: argparse.Namespace) -> dict[str, Any]:
    keys, me, n = Keys(a.swarm), a.id, a.agents
    block = zenoh.CongestionControl.BLOCK
    seen = {"pos": 0, "asked": 0}
    advice = padded(a.advice_bytes, t="advice", id=me)

    def on_pos(sample: zenoh.Sample) -> None:
        sample.payload.to_bytes()
        seen["pos"] += 1

    def on_query(query: zenoh.Query) -> None:
        with query:
            query.reply(query.key_expr, advice)
        seen["asked"] += 1

    # --asks-as puts: asks and answers as publications on keys of their own (not the protocol's).
    ask_key = f"brnes-floor/{a.swarm}/ask/{{target}}/{{asker}}"
    answered_n = [0]
    got_answer = threading.Condition()
    answer_pubs: dict[str, Any] = {}

    with open_session(net(a, env=False)) as session:

        def on_ask(sample: zenoh.Sample) -> None:
            sample.payload.to_bytes()
            asker = str(sample.key_expr).rsplit("/", 1)[1]
            if asker not in answer_pubs:
                answer_pubs[asker] = session.declare_publisher(
                    f"brnes-floor/{a.swarm}/answer/{asker}/{me}", congestion_control=block
                )
            answer_pubs[asker].put(advice)
            seen["asked"] += 1

        def on_answer(sample: zenoh.Sample) -> None:
            sample.payload.to_bytes()
            with got_answer:
                answered_n[0] += 1
                got_answer.notify()

        ticks = session.declare_subscriber(keys.tick)  # a channel, read on this thread
        handles = [session.declare_queryable(keys.advice(me), on_query)]
        ask_pubs: dict[int, Any] = {}
        if a.asks_as == "puts":
            handles.append(session.declare_subscriber(ask_key.format(target=me, asker="*"), on_ask))
            handles.append(session.declare_subscriber(f"brnes-floor/{a.swarm}/answer/{me}/*", on_answer))
            ask_pubs = {
                j: session.declare_publisher(ask_key.format(target=j, asker=me), congestion_control=block)
                for j in range(n)
                if j != me
            }
        if a.pos_to == "all":
            handles.append(session.declare_subscriber(keys.position(), on_pos))
        pos_pub = session.declare_publisher(keys.position(me), congestion_control=block)
        act_pub = session.declare_publisher(keys.action(me), congestion_control=block)
        token = session.liveliness().declare_token(keys.agent_alive(me))
        peers = [j for j in range(n) if j != me]
        owed, turn = 0.0, 0
        gets = answered = steps = acts = 0
        c0 = c1 = None
        while True:
            t = msgpack.unpackb(ticks.recv().payload.to_bytes())
            if t["phase"] == "stop":
                c1 = cpu_s()
                break
            if t["phase"] == "start":
                mesh(session, keys, me, peers)
                act_pub.put(padded(a.act_bytes, t="act", id=me, step=-1))
                continue
            if c0 is None:
                c0 = cpu_s()
            step = t["step"]
            steps += 1
            if a.pos_to != "none":
                pos_pub.put(padded(a.pos_bytes, t="pos", id=me, step=step))
            if me not in t["acting"]:
                continue
            owed += a.ask_rate
            k = min(len(peers), int(owed))
            owed -= k
            if k:
                ask = padded(a.ask_bytes, t="ask", id=me, step=step)
                targets = [peers[(turn + i) % len(peers)] for i in range(k)]
                turn += k
                gets += k
                if a.asks_as == "puts":
                    for j in targets:
                        ask_pubs[j].put(ask)
                    with got_answer:  # every answer of this step (none can be late: each step waits for all)
                        got_answer.wait_for(lambda want=gets: answered_n[0] >= want, timeout=GET_S)
                        answered = answered_n[0]
                else:
                    pending = [session.get(keys.advice(j, me), payload=ask, timeout=GET_S) for j in targets]
                    answered += sum(1 for replies in pending for r in replies if r.ok is not None)
            act_pub.put(padded(a.act_bytes, t="act", id=me, step=step))
            acts += 1
        del handles, token, ask_pubs  # undeclared before the session closes
        answer_pubs.clear()
    return {
        "id": me,
        "steps": steps,
        "acts": acts,
        "gets": gets,
        "answered": answered,
        "asked": seen["asked"],
        "positions_received": seen["pos"],
        "cpu_s": (c1 or 0.0) - (c0 if c0 is not None else (c1 or 0.0)),
    }


def mesh(session: zenoh.Session, keys: Keys, me: int, peers: list[int]) -> None:
    """Ping every peer's queryable until each answers, as a swarm's agent does at an episode start."""
    left, deadline = set(peers), time.monotonic() + MESH_S
    while left and time.monotonic() < deadline:
        pending = [(j, session.get(keys.advice(j, me), payload=b"ping", timeout=0.5)) for j in sorted(left)]
        for j, replies in pending:
            if any(r.ok is not None for r in replies):
                left.discard(j)
        if left:
            time.sleep(0.05)
    if left:
        raise SystemExit(f"error: floor agent {me} cannot reach peers {sorted(left)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("role", choices=("env", "agent"))
    ap.add_argument("--swarm", required=True)
    ap.add_argument("--endpoint", required=True, help="where the environment listens (agents connect there)")
    ap.add_argument("--agents", type=int, required=True)
    ap.add_argument("--time-limit", type=float, default=600.0, help="seconds before the process gives up")
    ap.add_argument("--steps", type=int, default=1000, help="env: steps to time")
    ap.add_argument("--acts-per-step", type=float, default=0.0, help="env: mean acting agents per step")
    ap.add_argument("--tick-bytes", type=int, default=300)
    ap.add_argument("--id", type=int, default=0, help="agent: its id")
    ap.add_argument("--ask-rate", type=float, default=0.0, help="agent: gets per step it acts (mean)")
    ap.add_argument("--pos-bytes", type=int, default=60)
    ap.add_argument(
        "--pos-to",
        choices=("none", "env", "all"),
        default="none",
        help="who gets a position a step: nobody (protocol 4, the claim is in the act), the environment (3), all (2)",
    )
    ap.add_argument("--ask-bytes", type=int, default=70)
    ap.add_argument("--advice-bytes", type=int, default=90)
    ap.add_argument("--act-bytes", type=int, default=60)
    ap.add_argument(
        "--asks-as", choices=("gets", "puts"), default="gets", help="agent: asks as gets (the protocol) or as puts"
    )
    a = ap.parse_args()
    return bounded(a.time_limit, (lambda: run_env(a)) if a.role == "env" else (lambda: run_agent(a)))


if __name__ == "__main__":
    sys.exit(main())
