"""A secured swarm of real processes (``--creds``, ``swarm up --secure``): outsiders get nothing, members only their own keys.

The forger below is a real Zenoh session in this test process. It spams the environment with
actions for agent 1 (with this run's id and the step it just saw), which, if they arrived,
would replace agent 1's own action and change the run. The control test shows that in an
unsecured swarm they do; the secured tests show that with a guest's certificate they never
arrive (the run equals the simulator), and that without credentials nothing gets in or out.
"""

from __future__ import annotations

import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import pytest
import zenoh
from conftest import run_config, simulated
from swarmkit import BRNES, Swarm, episode_rows

from brnes.daemons import protocol as p
from brnes.daemons import security
from brnes.daemons.zconf import NetOptions, free_tcp_port, open_session

SMALL = ["--scale", "small", "--framework", "brnes", "--attackers", "0.4", "--episodes", "20", "--seed", "4"]
CFG = run_config("small", "brnes", 0.4, episodes=20, seed=4)


@dataclass
class Forger:
    """Follows the ticks it can see and forges agent 1's action at every step, until stopped."""

    opts: NetOptions
    ticks: int = 0
    forged: int = 0
    config_replies: int = 0
    error: str = ""
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        keys = p.Keys(self.opts.swarm)
        latest: list[dict] = []

        def on_tick(sample: zenoh.Sample) -> None:
            self.ticks += 1
            latest.append(msgpack.unpackb(sample.payload.to_bytes()))

        try:
            with open_session(self.opts) as session:
                sub = session.declare_subscriber(keys.tick, on_tick)
                deadline = time.monotonic() + 120
                while not self.stop.is_set() and time.monotonic() < deadline:
                    if self.config_replies == 0:
                        self.config_replies += sum(r.ok is not None for r in session.get(keys.config, timeout=0.3))
                    if latest and latest[-1].get("phase") == "step":
                        t = latest[-1]
                        session.put(keys.action(1), p.Act(t["run"], 1, t["episode"], t["step"], 3).encode())
                        self.forged += 1
                    time.sleep(0.001)
                del sub
        except Exception as e:  # an outsider's session may not even open: that is a result too
            self.error = f"{type(e).__name__}: {e}"

    def start(self) -> threading.Thread:
        thread = threading.Thread(target=self.run, daemon=True)
        thread.start()
        return thread


def _run_with(tmp: Path, forgers: list[Forger], creds: Path | None = None) -> Swarm:
    """A small swarm (secured when ``creds`` holds its authority) with the forgers connected before it starts."""
    secure = ("--creds", str(creds)) if creds is not None else ()
    sw = Swarm(
        tmp, SMALL, step_timeout=5, env_args=secure, endpoint=f"{'tls' if creds else 'tcp'}/127.0.0.1:{free_tcp_port()}"
    )
    threads = []
    try:
        sw.wait_log("env", "waiting for", timeout=60)
        for f in forgers:
            f.opts = NetOptions(**{**f.opts.__dict__, "swarm": sw.name, "connect": (sw.endpoint,)})
            threads.append(f.start())
        time.sleep(1.0)  # let the forgers connect (or fail to) before the run starts
        for k in range(5):
            sw.agent(k, *secure)
        assert sw.wait(timeout=300) == 0, sw.log_tail()
    finally:
        for f in forgers:
            f.stop.set()
        for t in threads:
            t.join(timeout=10)
        sw.close()
    return sw


@pytest.mark.slow
def test_without_security_a_forger_changes_the_run(tmp_path):
    forger = Forger(NetOptions(mode="peer", listen=("tcp/127.0.0.1:0",)))
    sw = _run_with(tmp_path, [forger])
    assert forger.ticks > 100 and forger.forged > 100, forger
    assert (
        episode_rows(sw.out) != simulated(CFG).rows
    )  # its actions replaced agent 1's: the control that the forgery bites


@pytest.mark.slow
def test_a_secured_swarm_keeps_outsiders_out_and_members_to_their_own_keys(tmp_path, capsys):
    guest = tmp_path / "guest-creds"
    # A guest's credentials, issued the way a user would for another machine.
    authority = tmp_path / "creds"
    security.issue_swarm(authority, 5)
    r = subprocess.run(
        [*BRNES, "creds", str(authority), "--id", "5", "--out", str(guest)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    assert sorted(f.name for f in guest.iterdir()) == ["agent-5.key", "agent-5.pem", "ca.pem"]
    member = Forger(
        NetOptions(mode="client", extra=security.tls_settings(security.load(guest, "agent-5")))
    )  # no ACL of its own
    outsider = Forger(NetOptions(mode="peer", listen=("tcp/127.0.0.1:0",)))  # no certificate at all
    stranger_ca = tmp_path / "stranger"
    security.issue_swarm(stranger_ca, 1)  # a certificate for "agent-0" from another authority
    stranger = Forger(
        NetOptions(
            mode="peer",
            listen=(f"tls/127.0.0.1:{free_tcp_port()}",),
            extra=security.tls_settings(security.load(stranger_ca, "agent-0")),
        )
    )
    sw = _run_with(tmp_path, [member, outsider, stranger], authority)
    with capsys.disabled():
        print(
            f"\nsecured swarm: the credentialed guest saw {member.ticks} ticks and forged {member.forged} actions for agent 1; "
            f"the outsider saw {outsider.ticks} ticks, {outsider.config_replies} config replies ({outsider.error or 'session open'}); "
            f"the other authority's agent-0 saw {stranger.ticks} ticks ({stranger.error or 'session open'})"
        )
    assert member.ticks > 100 and member.forged > 100 and member.config_replies == 1  # a member: it reads the swarm ...
    assert (
        episode_rows(sw.out) == simulated(CFG).rows
    )  # ... but none of its forgeries arrived: the run is the simulator's
    for o in (outsider, stranger):
        assert o.ticks == 0 and o.config_replies == 0  # receives nothing, gets no answer (and its puts changed nothing)


@pytest.mark.slow
def test_swarm_up_secure_runs_the_simulators_run(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run(
        [
            *BRNES,
            "swarm",
            "up",
            "--secure",
            *SMALL,
            "--no-live",
            "--out",
            str(out),
            "--swarm",
            "sec" + str(free_tcp_port()),
            "--listen",  # a port of its own: another test's swarm may take the default one between check and bind
            f"tcp/127.0.0.1:{free_tcp_port()}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "tls/127.0.0.1:" in r.stderr and "brnes creds" in r.stderr  # the endpoint and how to join, on the console
    assert episode_rows(out) == simulated(CFG).rows
    names = {f.name for f in (out / "creds").iterdir()}
    assert {"ca.pem", "ca.key", "env.pem", "watch.pem", *(f"agent-{k}.pem" for k in range(5))} <= names
    assert ((out / "creds" / "ca.key").stat().st_mode & 0o077) == 0  # the authority's key is private


def test_a_guest_of_a_secured_swarm_must_name_its_id(tmp_path):
    security.issue_swarm(tmp_path / "c", 1)
    r = subprocess.run(
        [*BRNES, "rogue", "--creds", str(tmp_path / "c"), "--connect", "tls/127.0.0.1:9"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 1 and "--id" in r.stderr and "agent-K" in r.stderr
    r = subprocess.run(
        [*BRNES, "agent", "--id", "3", "--creds", str(tmp_path / "c"), "--connect", "tls/127.0.0.1:9"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert (
        r.returncode == 1 and "agent-3" in r.stderr
    )  # no certificate for agent 3 in that folder: said so, before any network
