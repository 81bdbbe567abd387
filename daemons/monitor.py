"""A passive observer of a swarm: the latest tick, each agent's last report, who is alive.

``brnes watch`` and the live view of ``brnes swarm up`` read a :class:`SwarmView` that this
keeps up to date; it only subscribes and never publishes (besides asking for the config).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import zenoh

from brnes.config import RunConfig
from brnes.daemons import protocol as p
from brnes.daemons.join import fetch_config
from brnes.daemons.zconf import NetOptions, open_session


@dataclass
class SwarmView:
    """What an observer knows of a swarm right now."""

    config: RunConfig
    run: str
    roles: list[str]
    tick: p.Tick | None = None
    alive: set[int] = field(default_factory=set)
    reports: dict[int, p.Report] = field(default_factory=dict)
    episodes_done: int = 0
    stopped: bool = False
    updated: float = 0.0


class SwarmMonitor:
    """Subscribes to a swarm's ticks, reports and liveliness; read :attr:`view` under :attr:`lock`."""

    def __init__(self, net: NetOptions, join_timeout: float = 15.0) -> None:
        self.keys = p.Keys(net.swarm)
        self.lock = threading.Lock()
        self._session = open_session(net)
        try:
            joined = fetch_config(self._session, self.keys, join_timeout)
        except BaseException:
            self._session.close()
            raise
        self.guests = joined.guests
        self.lim = joined.limits
        self.view = SwarmView(config=joined.config, run=joined.run, roles=joined.roles + ["guest"] * joined.guests)
        self._keep = [
            self._session.declare_subscriber(self.keys.tick, self._on_tick),
            self._session.declare_subscriber(self.keys.report(), self._on_report),
            self._session.liveliness().declare_subscriber(self.keys.agent_alive(), self._on_alive, history=True),
        ]

    def _on_tick(self, sample: zenoh.Sample) -> None:
        try:
            tick = p.Tick.decode(sample.payload.to_bytes(), self.lim)
        except p.ProtocolError:
            return
        with self.lock:
            if tick.run != self.view.run:
                return
            if tick.phase == p.PHASE_STOP:
                self.view.stopped = True  # keep showing the last real tick
            else:
                self.view.tick = tick
            if tick.phase == p.PHASE_END:
                self.view.episodes_done = tick.episode + 1
            self.view.updated = time.monotonic()

    def _on_report(self, sample: zenoh.Sample) -> None:
        try:
            r = p.Report.decode(sample.payload.to_bytes(), self.lim)
        except p.ProtocolError:
            return
        with self.lock:
            if r.run == self.view.run:
                self.view.reports[r.agent] = r

    def _on_alive(self, sample: zenoh.Sample) -> None:
        agent = self.keys.agent_of(str(sample.key_expr))
        if agent is None:
            return
        with self.lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.view.alive.add(agent)
            else:
                self.view.alive.discard(agent)

    def close(self) -> None:
        """Undeclare everything and close the session."""
        self._keep.clear()
        self._session.close()
