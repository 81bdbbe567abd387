"""``brnes rogue``: a Byzantine advisor as its own process, joining a running swarm.

It speaks the honest protocol: it fetches the config, says what it is (``hello``), gets a
body from the environment at the next episode start, and plays like any agent (it even
learns) but answers advice requests with false Q-values. Strategies:

* ``paper``: the authors' false advice (shuffle, swap max and min, +-phi_G/2), after an
  honest EGC;
* ``liar``: the same values, but it claims a high visit count, so it passes every EGC and
  answers every request;
* ``spoof``: a liar that also publishes false positions, always the ``--target``'s cell, so
  it sits in the target's neighbour zone wherever it really is;
* ``mimic``: values on the lattice the paper's GRR outputs (so they look like LDP noise),
  chosen to push the advisee towards the action the rogue itself rates worst.

It keeps statistics of the requests it got (from the target in particular, and whether its
true cell would have put it in the target's zone) in ``rogue.json`` in its ``--out`` folder.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from numpy.random import PCG64, Generator, SeedSequence

from brnes.byzantine import mimic_into
from brnes.config import RunConfig
from brnes.daemons import protocol as p
from brnes.daemons.agent import AgentDaemon, AgentSettings
from brnes.daemons.join import Joined, guest_id
from brnes.errors import SettingsError
from brnes.learner import Learner
from brnes.records.runfolder import atomic_write_json
from brnes.sharing import in_zone

log = logging.getLogger("brnes.rogue")

ROGUE_STRATEGIES = ("paper", "liar", "spoof", "mimic")
ROGUE_STREAM_KEY = 4


def mimic_row(row: np.ndarray, low: float, high: float, rng: Generator) -> np.ndarray:
    """False values on the paper's GRR output lattice, the worst action looking best (:func:`brnes.byzantine.mimic_into`)."""
    out = np.empty(row.size)
    mimic_into(np.asarray(row, dtype=float), rng.random(row.size), low, high, out)
    return out


def zone_share(cell: int, height: int, width: int, radius: int) -> float:
    """Share of the grid's cells inside the neighbour zone around ``cell``."""
    x, y = cell % width, cell // width
    cols = min(width - 1, x + radius) - max(0, x - radius) + 1
    rows = min(height - 1, y + radius) - max(0, y - radius) + 1
    return cols * rows / (width * height)


class RogueLearner(Learner):
    """A learner whose answers are false, by strategy."""

    def __init__(self, config: RunConfig, agent: int, strategy: str) -> None:
        super().__init__(config, agent, guest=True, byzantine=strategy != "mimic", liar=strategy in ("liar", "spoof"))
        self.strategy = strategy
        self.role = f"rogue-{strategy}"
        self._mimic = Generator(PCG64(SeedSequence(config.seed, spawn_key=(ROGUE_STREAM_KEY, agent))))

    def answer(self, advisee: int, state: int, advisee_visits: int) -> np.ndarray | None:
        """False advice (``None`` when the strategy's EGC says no)."""
        out = super().answer(advisee, state, advisee_visits)
        if out is None or self.strategy != "mimic":
            return out
        return mimic_row(self.q[state], self.params.low, self.params.high, self._mimic)


@dataclass(frozen=True)
class RogueSettings:
    """Everything ``brnes rogue`` needs."""

    net: Any
    strategy: str = "liar"
    target: int = -1
    agent: int | None = None
    out: Path | None = None
    join_timeout: float = 30.0


@dataclass
class RogueStats:
    """What the rogue saw of its attack."""

    requests: int = 0
    answers: int = 0
    target_requests: int = 0
    target_requests_true_zone: int = 0
    target_steps: int = 0
    """Steps at which the target was still moving (it asks only then)."""
    in_zone_published: int = 0
    """... at which the rogue's published cell lay in the target's zone: where the target sees it."""
    in_zone_true: int = 0
    """... at which its true cell did: what telling the truth would have given."""
    zone_share_sum: float = 0.0
    """Sum over those steps of the share of the grid the target's zone covers: chance for a rogue placed at random."""
    steps_played: int = 0
    episodes_played: list[int] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """For ``rogue.json``."""
        share = self.target_requests_true_zone / self.target_requests if self.target_requests else None
        steps = max(self.target_steps, 1)
        return {
            **self.__dict__,
            "true_zone_share_of_target_requests": share,
            "zone_entry_rate": self.in_zone_published / steps,
            "true_cell_rate": self.in_zone_true / steps,
            "uniform_chance": self.zone_share_sum / steps,
        }


class RogueDaemon(AgentDaemon):
    """An :class:`AgentDaemon` in a guest slot, with a :class:`RogueLearner` and, for ``spoof``, a false position."""

    def __init__(self, rs: RogueSettings) -> None:
        if rs.strategy not in ROGUE_STRATEGIES:
            raise ValueError(f"--strategy: must be one of {', '.join(ROGUE_STRATEGIES)}, got {rs.strategy!r}")
        super().__init__(AgentSettings(agent=-1, net=rs.net, join_timeout=rs.join_timeout), self._make_learner)
        self.rs = rs
        self.stats = RogueStats()
        self.started = time.time()

    def _make_learner(self, config: RunConfig, agent: int) -> Learner:
        return RogueLearner(config, agent, self.rs.strategy)

    def _check_id(self, session: zenoh.Session, joined: Joined) -> None:
        self.me = guest_id(session, self.keys, self.rs.agent, "rogue")
        if self.rs.strategy == "spoof" and not 0 <= self.rs.target < joined.config.grid.agents:
            n = joined.config.grid.agents
            why = f"spoof needs the id of an agent to shadow, in 0..{n - 1}; got {self.rs.target}"
            raise SettingsError(why, field="target")

    def _hello(self) -> p.Hello:
        return p.Hello(self.run_id, self.me, "rogue", self.rs.strategy, self.rs.target, True)

    def _joining(self, session: zenoh.Session) -> None:
        self._hello_pub = session.declare_publisher(self.keys.hello(self.me), congestion_control=zenoh.CongestionControl.BLOCK)
        self._hello_pub.put(self._hello().encode())
        log.info("rogue %d (%s) joining swarm %r, target %d", self.me, self.rs.strategy, self.keys.swarm, self.rs.target)

    def _not_member(self, tick: p.Tick) -> None:
        self._hello_pub.put(self._hello().encode())  # the environment may have missed it: say it again

    def _published_cell(self, tick: p.Tick) -> int:
        true_cell, target = tick.cells[self.me], self.rs.target
        if target < 0:
            return true_cell
        at = (tick.episode, tick.step)
        with self._cv:
            # The target's own published position for this step (else its cell in the tick).
            self._cv.wait_for(lambda: target in self._positions.get(at, {}), timeout=self._deadline_s / 4)
            seen = self._positions.get(at, {}).get(target, tick.cells[target])
        cell = seen if self.rs.strategy == "spoof" else true_cell
        if not tick.done[target] and self.learner is not None:
            zone = self.learner.params
            self.stats.target_steps += 1
            self.stats.in_zone_published += int(not zone.zone or in_zone(seen, cell, zone.width, zone.radius))
            self.stats.in_zone_true += int(not zone.zone or in_zone(seen, true_cell, zone.width, zone.radius))
            self.stats.zone_share_sum += zone_share(seen, self.learner.config.grid.height, zone.width, zone.radius if zone.zone else 10**9)
        return cell

    def _asked(self, ask: p.Ask) -> None:
        self.stats.requests += 1
        tick = self._tick  # the current step's (this runs under the daemon's lock, once the step is current)
        if ask.advisee == self.rs.target and tick is not None:
            self.stats.target_requests += 1
            assert self.learner is not None
            params = self.learner.params
            truly = (not params.zone) or bool(in_zone(tick.cells[ask.advisee], tick.cells[self.me], params.width, params.radius))
            self.stats.target_requests_true_zone += int(truly)

    def _end_episode(self, tick: p.Tick) -> None:
        assert self.learner is not None
        self.stats.answers += self.learner.metrics.advice_given
        self.stats.steps_played += self.learner.metrics.steps
        self.stats.episodes_played.append(tick.episode)
        super()._end_episode(tick)
        self.write_record()

    def write_record(self) -> None:
        """``rogue.json`` in the ``--out`` folder (atomically)."""
        if self.rs.out is None:
            return
        self.rs.out.mkdir(parents=True, exist_ok=True)
        atomic_write_json(self.rs.out / "rogue.json", {
            "swarm": self.keys.swarm, "run": self.run_id, "id": self.me, "strategy": self.rs.strategy,
            "target": self.rs.target, "joined": self.started, "updated": time.time(), **self.stats.as_dict(),
        })  # fmt: skip
