"""A member that sends what the protocol refuses: a version-2 pong, acts in another's name, stale positions.

The member is a real Zenoh session in this test process, agent 1 of a two-agent swarm whose agent 0 is a
``brnes agent`` process. It answers agent 0's pings with ``pong``s of protocol version 2, sends its ``ready``,
leaves at the first step (its token goes) and then, at every step tick, publishes an ``act`` in agent 0's name
for the step before and its own position for the step before. Every one of them must be dropped, counted and
logged (docs/protocol.md, Validation): the log is how an operator finds who misbehaves.
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh
from swarmkit import Swarm

from brnes.daemons import protocol as p
from brnes.daemons.zconf import NetOptions, open_session
from brnes.records.runfolder import read_run

FAKE = 1
"""The test's member: agent 1 of 2."""
RUN_ARGS = ["--scale", "small", "--agents", "2", "--framework", "independent", "--episodes", "1", "--seed", "3"]


@dataclass
class OldPeer:
    """Agent ``FAKE`` on its own session: pongs of version 2, then acts in agent 0's name and stale positions."""

    opts: NetOptions
    pongs: int = 0
    sent: dict[str, int] = field(default_factory=lambda: {"act": 0, "pos": 0})
    error: str = ""
    stop: threading.Event = field(default_factory=threading.Event)
    _ticks: queue.Queue[dict[str, Any]] = field(default_factory=queue.Queue)

    def on_query(self, query: zenoh.Query) -> None:
        with query:  # finalized on the way out: the pinger never waits for its timeout
            head = msgpack.unpackb(query.payload.to_bytes()) if query.payload is not None else {}
            if isinstance(head, dict) and head.get("t") == "ping":
                old = {"v": 2, "t": "pong", "run": head.get("run"), "id": FAKE}  # an older release's pong
                query.reply(query.key_expr, msgpack.packb(old))
                self.pongs += 1

    def run(self) -> None:
        keys = p.Keys(self.opts.swarm)
        try:
            with open_session(self.opts) as s:
                handles = [
                    s.declare_queryable(keys.advice(FAKE), self.on_query),
                    s.declare_subscriber(
                        keys.tick, lambda sample: self._ticks.put(msgpack.unpackb(sample.payload.to_bytes()))
                    ),
                ]
                token: Any = s.liveliness().declare_token(keys.agent_alive(FAKE))
                deadline = time.monotonic() + 300  # bounded: the run takes well under a minute
                while not self.stop.is_set() and time.monotonic() < deadline:
                    try:
                        tick = self._ticks.get(timeout=0.5)
                    except queue.Empty:
                        continue
                    run, episode, step = tick["run"], tick["episode"], tick["step"]
                    if tick["phase"] == p.PHASE_START:
                        s.put(keys.action(FAKE), p.Act(run, FAKE, episode, -1, -1).encode())  # ready at once
                    elif tick["phase"] == p.PHASE_STEP:
                        if token is not None:
                            token.undeclare()  # it leaves: the environment drops it, agent 0 plays alone
                            token = None
                        if step > 0:  # what the environment no longer waits for: the step before
                            s.put(keys.action(0), p.Act(run, 0, episode, step - 1, 0).encode())
                            s.put(keys.position(FAKE), p.Position(run, FAKE, episode, step - 1, 0, False).encode())
                            self.sent["act"] += 1
                            self.sent["pos"] += 1
                del handles
        except Exception as e:  # reported by the test
            self.error = f"{type(e).__name__}: {e}"


@dataclass(frozen=True)
class Played:
    run: Path
    env_log: str
    agent_log: str
    peer: OldPeer


@pytest.fixture(scope="module")
def played(tmp_path_factory: pytest.TempPathFactory) -> Played:
    tmp = tmp_path_factory.mktemp("peer-checks")
    sw = Swarm(tmp, RUN_ARGS, step_timeout=2)
    peer = OldPeer(NetOptions(swarm=sw.name, connect=(sw.endpoint,), listen=("tcp/127.0.0.1:0",)))
    thread = threading.Thread(target=peer.run, daemon=True)
    try:
        thread.start()
        sw.wait_event(60, event="alive", agent=FAKE)
        sw.agent(0)
        assert sw.wait(timeout=240) == 0
    finally:
        peer.stop.set()
        thread.join(timeout=30)
        sw.close()
    return Played(
        sw.out,
        sw.launcher.log("env").read_text(errors="replace"),
        sw.launcher.log("agent-0").read_text(errors="replace"),
        peer,
    )


@pytest.mark.slow
def test_a_pong_of_another_protocol_version_is_refused_counted_and_logged(played):
    assert played.peer.error == "" and played.peer.pongs > 0
    assert read_run(played.run).complete
    lines = [line for line in played.agent_log.splitlines() if "dropped a malformed pong message" in line]
    assert lines and f"protocol version 2, expected {p.PROTOCOL_VERSION}" in lines[0], played.agent_log[-3000:]
    # No valid pong came: agent 0 never counted the old peer as reachable, and said so before its ready.
    assert f"cannot reach agents [{FAKE}]" in played.agent_log
    assert read_run(played.run).summary["dropped_messages"]["by_agents"]["0"] >= 1


@pytest.mark.slow
def test_an_act_in_another_agents_name_for_a_step_that_is_over_is_logged(played):
    assert played.peer.sent["act"] > 0
    lines = [line for line in played.env_log.splitlines() if "dropped a stale act message" in line]
    assert lines and "agent 0" in lines[0], played.env_log[-3000:]


@pytest.mark.slow
def test_stale_positions_are_logged_naming_the_sender(played):
    assert played.peer.sent["pos"] > 0
    lines = [line for line in played.env_log.splitlines() if "dropped a stale pos message" in line]
    assert any(f"agent {FAKE}" in line for line in lines), played.env_log[-3000:]
