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
from pathlib import Path

import numpy as np
import pytest
from conftest import run_config, simulated
from swarmkit import BRNES, Swarm, episode_rows, run_with_insider

from brnes.daemons import protocol as p
from brnes.daemons import security
from brnes.daemons.zconf import NetOptions
from brnes.experiments.insiders import Insider, ReportFlood, ReportReader, costly_report, crowded_report
from brnes.records.events import GONE, MISSED, NO_REPORT, read_events

EPISODES = 5  # 1068 steps at this seed: the insider attacks for all of them, and the run must go on to its end
SMALL = ["--scale", "small", "--framework", "brnes", "--attackers", "0.4", "--episodes", str(EPISODES), "--seed", "11"]
CFG = run_config("small", "brnes", 0.4, episodes=EPISODES, seed=11)


def test_a_report_is_refused_by_its_size_and_its_entries_before_it_costs():
    lim = p.Limits.of(CFG, 4)
    assert lim.report_bytes == CFG.grid.cells * 5 * 8 + p.REPORT_HEADER_BYTES < len(costly_report())
    with pytest.raises(p.ProtocolError, match="byte limit"):
        p.Report.decode(costly_report(), lim)
    crowded = crowded_report()
    assert len(crowded) < lim.report_bytes
    with pytest.raises(p.ProtocolError, match="not msgpack"):  # msgpack stops at the first map over the bound
        p.Report.decode(crowded, lim)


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
    sw, ended, took = run_with_insider(tmp, SMALL, insider, creds=authority, timeout=180)
    assert ended == "completed", (
        f"{ended}: {sw.episodes_done()} of {EPISODES} episodes in {took:.0f} s\n{sw.log_tail()}"
    )
    return sw, took


def _insider(guest: Path, flood: bool) -> ReportFlood | ReportReader:
    opts = NetOptions(mode="client", extra=security.tls_settings(security.load(guest, "agent-5")))
    return ReportFlood(opts) if flood else ReportReader(opts)


@pytest.mark.slow
def test_costly_reports_from_a_member_neither_stall_nor_change_the_run(tmp_path, capsys):
    authority, guest = _guest_creds(tmp_path)
    insider = _insider(guest, flood=True)
    assert isinstance(insider, ReportFlood)
    sw, took = _secured_run_with(tmp_path, insider, authority)
    summary = json.loads((sw.out / "summary.json").read_text())
    dropped = summary["dropped_messages"]
    events = [e["event"] for e in read_events(sw.out / "events.jsonl")]
    with capsys.disabled():
        print(
            f"\ncostly reports: {insider.sent} published ({insider.error or 'session open'}); "
            f"{EPISODES} episodes in {took:.1f} s; env dropped {dropped}; "
            f"gone {events.count(GONE)}, missed {events.count(MISSED)}, no-report {events.count(NO_REPORT)}"
        )
    assert insider.error == "" and insider.sent >= 3 and insider.ticks > 100  # a member, attacking all run long
    assert episode_rows(sw.out) == simulated(CFG).rows
    assert np.array_equal(np.load(sw.out / "qtables.npz")["q"], simulated(CFG).q)
    assert events.count(GONE) == events.count(MISSED) == events.count(NO_REPORT) == 0  # no honest member stalled
    assert dropped["by_kind"]["report"] >= 3 and dropped["overflow"] > 0  # the attack was counted


@pytest.mark.slow
def test_a_member_reads_no_report_while_the_run_keeps_every_table(tmp_path, capsys):
    authority, guest = _guest_creds(tmp_path)
    insider = _insider(guest, flood=False)
    assert isinstance(insider, ReportReader)
    sw, took = _secured_run_with(tmp_path, insider, authority)
    q = np.load(sw.out / "qtables.npz")["q"]
    with capsys.disabled():
        print(
            f"\nreport reader: saw {insider.ticks} ticks, heard {len(insider.heard)} reports "
            f"({sorted(set(insider.heard))}), {insider.answered} get replies to {insider.sent} ({insider.error or 'session open'}); "
            f"qtables.npz {q.shape}, {EPISODES} episodes in {took:.1f} s"
        )
    assert insider.error == "" and insider.ticks > 100  # a member: it reads the ticks ...
    assert insider.heard == [] and insider.answered == {}  # ... but no report nor table, by subscription or by get
    # It asked for both, from its start (each get waits out its 0.5 s: how many it sent is how long the run took).
    assert insider.sent >= 2
    assert episode_rows(sw.out) == simulated(CFG).rows
    assert np.array_equal(q, simulated(CFG).q)  # every table reached the environment
