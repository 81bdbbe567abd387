"""The insider: each attack of issue 13 against a real secured swarm, and what it did to the run.

One control swarm (no attacker) and one swarm per attack, the same run each time (small scale,
brnes, the privacy ledger with a cap of 2, 5 agent processes, seed 11), secured (`--creds`: mutual
TLS and the environment's ACL). The attacker is a real Zenoh session in this process holding a
genuine guest certificate (`agent-5`, as `brnes creds AUTH --id 5` issues), connected before the
agents start (``brnes.experiments.insiders``). The forged tick needs no certificate and an
unsecured swarm: it runs against one.

Prints, per attack: the episodes completed, the honest agents' mean steps to goal (SG) against
the control's, whether every honest row equals the control's, the deadline misses and
``gone`` events, what the attacker sent and got answered, and what the swarm counted and dropped.
Each swarm's folder stays in ``--out`` (``<attack>/run``, ``<attack>/logs``); ``results.json``
holds the table. ``--quick`` runs 6 episodes per swarm (about two minutes in all).

    python benchmarks/insider.py [--episodes 20] [--out runs/insider] [--quick] [--only sybil,squatter]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from brnes.cli.progress import JobProgress
from brnes.config import RunConfig
from brnes.daemons import security
from brnes.daemons.lifecycle import stop_signals
from brnes.daemons.zconf import NetOptions, free_tcp_port
from brnes.experiments import insiders as ins
from brnes.experiments.jobs import duration
from brnes.experiments.launcher import LaunchError, LocalSwarm
from brnes.records.events import GONE, MISSED, read_events
from brnes.records.runfolder import RunFolderError, read_run

AGENTS = 5
GUEST = 5
"""The attacker's id: the first guest slot, its certificate ``agent-5``."""


@dataclass(frozen=True)
class Attack:
    """One row of the table: how to make the attacker, and whether the swarm is secured."""

    what: str
    make: Callable[[NetOptions, RunConfig], ins.Insider] | None
    secured: bool = True


ATTACKS = {
    "control": Attack("no attacker", None),
    "future-asks": Attack(
        "3 asks per agent per tick for a step far ahead",
        lambda o, c: ins.FutureAsker(o, me=GUEST, agents=AGENTS, episodes=c.episodes, max_steps=c.grid.max_steps),
    ),
    "future-claims": Attack(
        "its own position claimed for the 50 steps after the next, each tick",
        lambda o, c: ins.FuturePositions(o, me=GUEST),
    ),
    "report-flood": Attack("15.7 MB and crowded reports on its report and final keys", lambda o, c: ins.ReportFlood(o)),
    "report-reader": Attack(
        "subscribes to and gets agent/*/report and agent/*/final", lambda o, c: ins.ReportReader(o)
    ),
    "sybil": Attack(
        "asks advisor 0 as ids 0-8 each step", lambda o, c: ins.Sybil(o, me=GUEST, ids=AGENTS + 4, cells=c.grid.cells)
    ),
    "squatter": Attack("asks env/join for id 4, any, *, 6 every 0.5 s", lambda o, c: ins.Squatter(o, me=GUEST)),
    "far-tick": Attack(
        "unsecured: a copy of tick (1, 1) with epoch 1,000,000",
        lambda o, c: ins.TickForger(o, near_at=None),
        secured=False,
    ),
    "forged-tick": Attack(
        "unsecured: that, then at tick (2, 1) its episode's start with the next epoch (in bounds: acted on)",
        lambda o, c: ins.TickForger(o),
        secured=False,
    ),
}


def run_args(episodes: int, seed: int) -> list[str]:
    """The run every swarm plays (the privacy ledger on, so that Sybils have something to gain)."""
    run = ["--scale", "small", "--framework", "brnes", "--episodes", str(episodes), "--seed", str(seed)]
    return [*run, "--ledger", "--privacy-cap", "2"]


def swarm_s(episodes: int) -> float:
    """Rough wall time of one swarm, recorded here: start-up, then about 0.5 s per small-scale episode."""
    return 12.0 + 0.5 * episodes


def attack_swarm(name: str, folder: Path, episodes: int, seed: int, timeout: float) -> dict[str, Any]:
    """One swarm under attack ``name`` in ``folder`` (from nothing); the figures of its row."""
    attack = ATTACKS[name]
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    creds: Path | None = None
    extra: dict[str, object] = {}
    if attack.secured:
        creds = folder / "creds"
        security.issue_swarm(creds, AGENTS)
        extra = security.tls_settings(security.issue(creds, security.agent_name(GUEST), folder / "guest"))
    scheme = "tls" if attack.secured else "tcp"
    swarm = LocalSwarm(
        folder / "run",
        run_args(episodes, seed),
        endpoint=f"{scheme}/127.0.0.1:{free_tcp_port()}",
        step_timeout=5.0,
        creds=creds,
        logs=folder / "logs",
    )
    attacker: ins.Insider | None = None
    ended, t0 = "completed", time.monotonic()
    with swarm:
        if attack.make is not None:
            mode = {"mode": "client"} if attack.secured else {"mode": "peer", "listen": ("tcp/127.0.0.1:0",)}
            opts = NetOptions(swarm=swarm.name, connect=(swarm.endpoint,), extra=extra, **mode)  # type: ignore[arg-type]
            attacker = attack.make(opts, swarm.config).start()
            time.sleep(1.5)  # connected (and, the squatter, asking) before the first agent joins
        try:
            swarm.start_agents()
            code = swarm.wait(timeout)
            ended = "completed" if code == 0 else f"exit {code}"
        except LaunchError as e:
            ended = "not finished: " + str(e).split("; see ")[0][:100]
        finally:
            if attacker is not None:
                attacker.finish()
    return figures(folder / "run", attacker, ended, time.monotonic() - t0)


def figures(run: Path, attacker: ins.Insider | None, ended: str, wall_s: float) -> dict[str, Any]:
    """What the run folder and the attacker say about one swarm."""
    try:
        rows = [{k: v for k, v in r.items() if k != "wall_s"} for r in read_run(run).episodes]
    except RunFolderError:
        rows = []
    honest = [r for r in rows if r["role"] == "honest"]
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
    dropped = summary.get("dropped_messages", {})
    by_agents = dropped.get("by_agents", {})
    events = [e["event"] for e in read_events(run / "events.jsonl")] if (run / "events.jsonl").exists() else []
    env_dropped = sum(v for k, v in dropped.items() if isinstance(v, int))
    return {
        "ended": ended,
        "episodes": len({r["episode"] for r in rows}),
        "sg": sum(float(r["steps"]) for r in honest) / len(honest) if honest else float("nan"),
        "rows": rows,
        "misses": sum(int(r["deadline_misses"]) for r in rows),
        "missed_events": events.count(MISSED),
        "gone_events": events.count(GONE),
        "sent": 0 if attacker is None else attacker.sent,
        "answered": {} if attacker is None else dict(attacker.answered),
        "attacker_error": "" if attacker is None else attacker.error,
        "dropped_by_env": env_dropped,
        "dropped_by_agents": sum(by_agents.values()),
        "wall_s": wall_s,
    }


def same_rows(rows: list[dict[str, str]], control: list[dict[str, str]]) -> str:
    """``yes``; ``yes but advice_given`` (advisor 0 answered the guest as itself: its due); or ``no``."""
    if rows == control:
        return "yes"
    if len(rows) == len(control) and all(
        {**r, "advice_given": ""} == {**c, "advice_given": ""} for r, c in zip(rows, control, strict=True)
    ):
        return "yes but given"
    return "no"


def table(results: dict[str, dict[str, Any]], episodes: int) -> str:
    """The figures as a plain-text table (one line per attack), the control first."""
    control = results.get("control")
    head = (
        f"{'attack':<14} {'episodes':>9} {'honest SG':>9} {'control':>8} {'rows = control':>15} "
        f"{'misses':>6} {'gone':>5} {'sent':>7} {'answered':>9} {'dropped':>8} {'wall s':>7}  how it ended"
    )
    lines = [head, "-" * len(head)]
    for name, r in results.items():
        ctrl_sg = f"{control['sg']:.2f}" if control else "-"
        same = same_rows(r["rows"], control["rows"]) if control else "-"
        lines.append(
            f"{name:<14} {r['episodes']:>4} of {episodes:<2} {r['sg']:>9.2f} {ctrl_sg:>8} {same:>15} "
            f"{r['misses']:>6} {r['gone_events']:>5} {r['sent']:>7} {sum(r['answered'].values()):>9} "
            f"{r['dropped_by_env'] + r['dropped_by_agents']:>8} {r['wall_s']:>7.1f}  {r['ended']}"
            + (f" (attacker: {r['attacker_error']})" if r["attacker_error"] else "")
        )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=None, help="episodes per swarm (20; 6 with --quick)")
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", type=Path, default=None, help="results folder (runs/insider; runs/insider-quick)")
    ap.add_argument("--quick", action="store_true", help="6 episodes per swarm")
    ap.add_argument("--only", default="", help=f"comma-separated attacks, of: {', '.join(ATTACKS)} (control always)")
    a = ap.parse_args()
    episodes = a.episodes or (6 if a.quick else 20)
    out = a.out or Path("runs/insider-quick" if a.quick else "runs/insider")
    names = [n for n in a.only.split(",") if n] or list(ATTACKS)
    unknown = [n for n in names if n not in ATTACKS]
    if unknown:
        ap.error(f"--only: no attack {', '.join(unknown)} (choose from {', '.join(ATTACKS)})")
    names = ["control", *[n for n in names if n != "control"]]
    results: dict[str, dict[str, Any]] = {}
    timeout = 60.0 + 6.0 * episodes  # a stalled run is cut off here and counted by its episodes
    print(
        f"{len(names)} swarms, {episodes} episodes each; expected about {duration(len(names) * swarm_s(episodes))} "
        f"(a stalled one is cut off after {timeout:.0f} s)",
        flush=True,
    )
    code = 0
    with stop_signals():
        try:
            with JobProgress("insider", len(names), unit="swarms") as progress:
                for name in names:
                    print(f"{name}: {ATTACKS[name].what}", flush=True)
                    results[name] = attack_swarm(name, out / name, episodes, a.seed, timeout)
                    progress.advance(name)
        except KeyboardInterrupt:
            print("interrupted: the table has the swarms that finished", file=sys.stderr, flush=True)
            code = 130
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(
        json.dumps({k: {f: v for f, v in r.items() if f != "rows"} for k, r in results.items()}, indent=2)
    )
    print()
    print(table(results, episodes))
    print(f"\nSG: mean steps to goal of the honest agents over every episode; folders and results.json in {out}")
    return code


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # The table and results.json are written. Leave without interpreter finalization: Zenoh's runtime threads can
    # still be tearing down the attackers' sessions, and one of them caught by finalization aborts the process
    # (SIGABRT, "FATAL: exception not rethrown"), which turned a finished run into a failure now and then.
    os._exit(code)
