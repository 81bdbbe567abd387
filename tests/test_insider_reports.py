"""A member of a secured swarm, under its own genuine guest certificate, against the report path.

Issue 13, items 2 and 5. The insider is a real Zenoh session in this test process with the
credentials ``brnes creds AUTH --id 5`` issues (guest slot 5 of a 5-agent swarm): it may put on
its own keys, including ``agent/5/report``, and subscribe to anything the ACL lets a member.

- Costly reports: it publishes a 15.7 MB msgpack report (a 1.3-million-entry map, under the old
  16 MiB limit) on its own report key, again and again through the run, each followed by ten
  40 KB ones (under the run's report size, a 5000-entry map each). Decoded on the
  environment's receive thread, each stopped the router for seconds, and so the whole swarm.
- Reading tables: it subscribes to ``agent/*/report`` (and ``get``s there); the final reports
  carry every agent's Q-table.
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh
from conftest import run_config, simulated
from swarmkit import BRNES, Swarm, episode_rows

from brnes.daemons import protocol as p
from brnes.daemons import security
from brnes.daemons.zconf import NetOptions, free_tcp_port, open_session
from brnes.records.events import GONE, MISSED, NO_REPORT, read_events

SMALL = ["--scale", "small", "--framework", "brnes", "--attackers", "0.4", "--episodes", "20", "--seed", "11"]
CFG = run_config("small", "brnes", 0.4, episodes=20, seed=11)


def _costly_report() -> bytes:
    """A report-typed message whose one field is a map of 1.3 million entries (15.7 MB: under the old 16 MiB limit)."""
    pad = {str(i): i for i in range(1_300_000)}
    return msgpack.packb({"v": p.PROTOCOL_VERSION, "t": "report", "run": "x", "id": 5, "pad": pad}, use_bin_type=True)


def _crowded_report() -> bytes:
    """A report-typed message under the run's report size (about 40 KB) whose map holds 5000 entries."""
    pad = {str(i): i for i in range(5000)}
    return msgpack.packb({"v": p.PROTOCOL_VERSION, "t": "report", "run": "x", "id": 5, "pad": pad}, use_bin_type=True)


def test_a_report_is_refused_by_its_size_and_its_entries_before_it_costs():
    lim = p.Limits.of(CFG, 4)
    assert lim.report_bytes == CFG.grid.cells * 5 * 8 + p.REPORT_HEADER_BYTES < len(_costly_report())
    with pytest.raises(p.ProtocolError, match="byte limit"):
        p.Report.decode(_costly_report(), lim)
    crowded = _crowded_report()
    assert len(crowded) < lim.report_bytes
    with pytest.raises(p.ProtocolError, match="not msgpack"):  # msgpack stops at the first map over the bound
        p.Report.decode(crowded, lim)


@dataclass
class Insider:
    """Agent 5's certificate: floods its own report key with costly reports, and/or listens for others' reports."""

    opts: NetOptions
    flood: bool = False
    published: int = 0
    heard: list[str] = field(default_factory=list)
    replies: int = 0
    ticks: int = 0
    error: str = ""
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        keys = p.Keys(self.opts.swarm)
        costly, crowded = (_costly_report(), _crowded_report()) if self.flood else (b"", b"")

        def on_tick(sample: zenoh.Sample) -> None:
            self.ticks += 1

        def on_report(sample: zenoh.Sample) -> None:
            self.heard.append(str(sample.key_expr))

        try:
            with open_session(self.opts) as session:
                subs = [session.declare_subscriber(keys.tick, on_tick)]
                if not self.flood:
                    subs.append(session.declare_subscriber(keys.report(), on_report))
                    subs.append(session.declare_subscriber(keys.final(), on_report))
                block = zenoh.CongestionControl.BLOCK
                pub = session.declare_publisher(keys.report(5), congestion_control=block)
                final_pub = session.declare_publisher(keys.final(5), congestion_control=block)
                deadline = time.monotonic() + 240
                while not self.stop.is_set() and time.monotonic() < deadline:
                    if self.flood:
                        for publisher in (pub, final_pub):  # figures' key and final tables' key alike
                            publisher.put(costly)
                            for _ in range(10):  # under the size cap: these reach the slot, which they overflow
                                publisher.put(crowded)
                        self.published += 22  # as fast as the link takes them (congestion control BLOCK)
                    else:
                        for key in (keys.report(), keys.final()):
                            self.replies += sum(1 for r in session.get(key, timeout=0.5) if r.ok is not None)
                        time.sleep(0.5)
                del subs, pub, final_pub
        except Exception as e:  # reported, and asserted on by the tests
            self.error = f"{type(e).__name__}: {e}"


def _guest_creds(tmp: Path) -> tuple[Path, Path]:
    authority = tmp / "creds"
    security.issue_swarm(authority, 5)
    guest = tmp / "guest-creds"
    r = subprocess.run(
        [*BRNES, "creds", str(authority), "--id", "5", "--out", str(guest)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    return authority, guest


def _secured_run_with(tmp: Path, insider: Insider, authority: Path) -> tuple[Swarm, float]:
    secure = ("--creds", str(authority))
    sw = Swarm(tmp, SMALL, step_timeout=5, env_args=secure, endpoint=f"tls/127.0.0.1:{free_tcp_port()}")
    thread = threading.Thread(target=insider.run, daemon=True)
    try:
        sw.wait_log("env", "waiting for", timeout=60)
        insider.opts = NetOptions(**{**insider.opts.__dict__, "swarm": sw.name, "connect": (sw.endpoint,)})
        thread.start()
        time.sleep(1.0)  # let it connect before the run starts
        t0 = time.monotonic()
        for k in range(5):
            sw.agent(k, *secure)
        code = sw.wait(timeout=180)
        took = time.monotonic() - t0
        assert code == 0, f"{sw.episodes_done()} of 20 episodes in {took:.0f} s\n{sw.log_tail()}"
    finally:
        insider.stop.set()
        thread.join(timeout=30)
        sw.close()
    return sw, took


def _insider(guest: Path, flood: bool) -> Insider:
    return Insider(NetOptions(mode="client", extra=security.tls_settings(security.load(guest, "agent-5"))), flood=flood)


@pytest.mark.slow
def test_costly_reports_from_a_member_neither_stall_nor_change_the_run(tmp_path, capsys):
    authority, guest = _guest_creds(tmp_path)
    insider = _insider(guest, flood=True)
    sw, took = _secured_run_with(tmp_path, insider, authority)
    summary = json.loads((sw.out / "summary.json").read_text())
    dropped = summary["dropped_messages"]
    events = [e["event"] for e in read_events(sw.out / "events.jsonl")]
    with capsys.disabled():
        print(
            f"\ncostly reports: {insider.published} published ({insider.error or 'session open'}); "
            f"20 episodes in {took:.1f} s; env dropped {dropped}; "
            f"gone {events.count(GONE)}, missed {events.count(MISSED)}, no-report {events.count(NO_REPORT)}"
        )
    assert insider.error == "" and insider.published >= 3 and insider.ticks > 100  # a member, attacking all run long
    assert episode_rows(sw.out) == simulated(CFG).rows
    assert np.array_equal(np.load(sw.out / "qtables.npz")["q"], simulated(CFG).q)
    assert events.count(GONE) == events.count(MISSED) == events.count(NO_REPORT) == 0  # no honest member stalled
    assert dropped["by_kind"]["report"] >= 3 and dropped["overflow"] > 0  # the attack was counted


@pytest.mark.slow
def test_a_member_reads_no_report_while_the_run_keeps_every_table(tmp_path, capsys):
    authority, guest = _guest_creds(tmp_path)
    insider = _insider(guest, flood=False)
    sw, took = _secured_run_with(tmp_path, insider, authority)
    q = np.load(sw.out / "qtables.npz")["q"]
    with capsys.disabled():
        print(
            f"\nreport reader: saw {insider.ticks} ticks, heard {len(insider.heard)} reports "
            f"({sorted(set(insider.heard))}), {insider.replies} get replies ({insider.error or 'session open'}); "
            f"qtables.npz {q.shape}, 20 episodes in {took:.1f} s"
        )
    assert insider.error == "" and insider.ticks > 100  # a member: it reads the ticks ...
    assert insider.heard == [] and insider.replies == 0  # ... but no report, by subscription or by get
    assert episode_rows(sw.out) == simulated(CFG).rows
    assert np.array_equal(q, simulated(CFG).q)  # every table reached the environment
