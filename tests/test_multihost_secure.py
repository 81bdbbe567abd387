"""A secured swarm across hosts, for real (issue 15, item 2): network namespaces, ``tls/``, per-host credentials.

The environment runs in host 0 with its own credentials; agents 0, 2, 4 in host 1 and 1, 3 in
host 2, each with a credentials folder issued by ``brnes creds`` and copied into its host's
folder. While the run goes on, four probes act from their own namespaces: a stranger in host 3
with no certificate, one in host 3 with a certificate (named ``agent-3``) from another authority,
a member in host 1 holding agent 4's real credentials that publishes under agent 0's and 1's
keys, and the operator's ``watch`` in host 2, who may read every key but the final tables and
so sees what reaches the swarm. The run must equal ``brnes sim``'s.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import run_config, simulated
from netns import NetBed, namespaces_left, netns_unavailable
from swarmkit import BRNES, Swarm, episode_rows

from brnes.daemons import security as sec
from brnes.records.runfolder import read_run

WHY_NOT = netns_unavailable()
EPISODES = 30  # long enough that the run still goes on while the probes act (about 5 s), from episode 2
SEED = 4
WINDOW_S = 4.0  # how long each probe listens or publishes: a bound, not a figure
MARK = b"forged-by-agent-4"

# One probe, run in a namespace: opens a session as told, then listens to the whole swarm (or
# publishes a marker under other agents' keys) for WINDOW_S and prints what it saw as JSON.
PROBE = r"""
import json, sys, time
from pathlib import Path
import zenoh
from brnes.daemons import security
from brnes.daemons.zconf import NetOptions, zenoh_config

a = json.loads(sys.argv[1])
base = NetOptions(swarm=a["swarm"], connect=(a["endpoint"],), connect_timeout_ms=1500)
if a.get("creds"):  # a participant with a credentials folder, as the daemons configure one
    opts = security.secured(NetOptions(**{**base.__dict__, "creds": Path(a["creds"])}), a["name"])
else:  # a stranger: as a client (refused at open, or not), then as a peer that keeps trying
    opts = NetOptions(**{**base.__dict__, "extra": a["extra"]})
out = {}
if a.get("try_client"):
    try:
        zenoh.open(zenoh_config(NetOptions(**{**opts.__dict__, "mode": "client"}))).close()
        out["client_open"] = "linked"
    except zenoh.ZError:
        out["client_open"] = "refused"
    opts = NetOptions(**{**opts.__dict__, "mode": "peer", "extra": {**opts.extra, "connect/exit_on_failure": False}})
prefix = f"brnes/{a['swarm']}"
heard = {}
with zenoh.open(zenoh_config(opts)) as s:
    def on_sample(sample):
        kind = "mark" if sample.payload.to_bytes() == a["mark"].encode() else "real"
        label = f"{kind} {str(sample.key_expr).removeprefix(prefix + '/')}"
        heard[label] = heard.get(label, 0) + 1
    sub = s.declare_subscriber(f"{prefix}/**", on_sample)
    end = time.monotonic() + a["window"]
    while time.monotonic() < end:
        for key in a.get("forge", []):
            s.put(f"{prefix}/{key}", a["mark"].encode())
        time.sleep(0.05)
    out["config_answers"] = sum(1 for r in s.get(f"{prefix}/env/config", timeout=1.0) if r.ok is not None)
    out["peers"] = len(list(s.info.peers_zid()))
    out["routers"] = len(list(s.info.routers_zid()))
    sub.undeclare()
out["heard"] = dict(heard)
print(json.dumps(out), flush=True)
"""


def _creds(*args: str) -> None:
    r = subprocess.run([*BRNES, "creds", *args], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def _probe(ns: str, **args: object) -> subprocess.Popen[str]:
    cmd = ["ip", "netns", "exec", ns, sys.executable, "-c", PROBE, json.dumps(args)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(proc: subprocess.Popen[str]) -> dict[str, object]:
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])  # type: ignore[no-any-return]


def _heard(result: dict[str, object], kind: str, key_start: str = "") -> int:
    heard = result["heard"]
    assert isinstance(heard, dict)
    return sum(n for k, n in heard.items() if k.startswith(f"{kind} {key_start}"))


@pytest.mark.slow
@pytest.mark.skipif(WHY_NOT is not None, reason=f"network namespaces unusable here: {WHY_NOT}")
def test_a_secured_swarm_across_hosts_equals_the_simulator_and_keeps_strangers_and_forgers_out(tmp_path: Path):
    # The authority, and one credentials folder per participant, copied to the host that runs it.
    authority = tmp_path / "authority"
    _creds(str(authority / "ca"), "--new", "--name", "env", "--out", str(tmp_path / "issued" / "env"))
    for k in range(5):
        _creds(str(authority / "ca"), "--id", str(k), "--out", str(tmp_path / "issued" / f"agent-{k}"))
    _creds(str(authority / "ca"), "--name", "watch", "--out", str(tmp_path / "issued" / "watch"))
    host_of = {"env": 0, "watch": 2, **{f"agent-{k}": 1 + k % 2 for k in range(5)}}
    for name, host in host_of.items():
        shutil.copytree(tmp_path / "issued" / name, tmp_path / f"host{host}" / name)
    shutil.copytree(tmp_path / "issued" / "agent-4", tmp_path / "host1" / "forger")  # agent 4's, on its own host
    # A certificate of another authority, named like a real member, for the stranger in host 3.
    sec.create_authority(tmp_path / "other")
    other = sec.issue(tmp_path / "other", "agent-3", tmp_path / "host3" / "other-ca")

    run_args = ["--scale", "small", "--framework", "brnes", "--attackers", "0.4"]
    run_args += ["--episodes", str(EPISODES), "--seed", str(SEED)]
    with NetBed(hosts=4) as bed:
        endpoint = f"tls/{bed.addresses[0]}:7447"
        env_creds = ("--creds", str(tmp_path / "host0" / "env"))
        sw = Swarm(
            tmp_path, run_args, step_timeout=10, endpoint=endpoint, env_ns=bed.hosts[0], env_args=env_creds,
            name=f"ms{bed.tag}",
        )  # fmt: skip
        try:
            for k in range(5):
                host = host_of[f"agent-{k}"]
                creds = tmp_path / f"host{host}" / f"agent-{k}"
                sw.agent(k, "--creds", str(creds), connect=endpoint, ns=bed.hosts[host])
            sw.wait_episodes(2, timeout=240)
            common = {"swarm": sw.name, "endpoint": endpoint, "window": WINDOW_S, "mark": MARK.decode()}
            ca_pem = str(tmp_path / "host3" / "ca.pem")
            shutil.copy(tmp_path / "issued" / "env" / sec.CA_CERT, ca_pem)  # strangers trust the real authority
            other_tls = sec.tls_settings(
                replace(other, ca=Path(ca_pem))
            )  # it trusts the real one, to get as far as it can
            del other_tls["transport/link/protocols"]  # so that, as a peer, it may listen on Zenoh's default tcp/[::]:0
            no_cert = {"transport/link/tls": {"root_ca_certificate": ca_pem, "verify_name_on_connect": False}}
            forged_keys = [
                "agent/0/pos",
                "agent/0/act",
                "agent/1/report",
                "agent/0/advice/4",
                "env/tick",
                "agent/4/hello",
            ]
            probes = {
                "no-cert": _probe(bed.hosts[3], **common, extra=no_cert, try_client=True),
                "other-ca": _probe(bed.hosts[3], **common, extra=other_tls, try_client=True),
                "forger": _probe(
                    bed.hosts[1], **common, creds=str(tmp_path / "host1" / "forger"), name="agent-4", forge=forged_keys
                ),
                "watch": _probe(bed.hosts[2], **common, creds=str(tmp_path / "host2" / "watch"), name="watch"),
            }
            seen = {label: _result(proc) for label, proc in probes.items()}
            assert sw.wait(timeout=600) == 0, sw.log_tail()
        finally:
            sw.close()
        tag = bed.tag
    assert namespaces_left(tag) == []
    print(f"\nsecured across hosts: {json.dumps(seen)}")

    # Strangers: refused as clients; as peers, no link, nothing heard, no answer.
    for label in ("no-cert", "other-ca"):
        s = seen[label]
        assert s["client_open"] == "refused", (label, s)
        assert s["peers"] == s["routers"] == 0 and s["heard"] == {} and s["config_answers"] == 0, (label, s)
    # The operator's view heard the real swarm (ticks, agent 0's acts: protocol 4 publishes no positions here)
    # while the probes acted...
    watch = seen["watch"]
    assert _heard(watch, "real", "env/tick") > 0 and _heard(watch, "real", "agent/0/act") > 0, watch
    # ... and the forger is a linked member whose own key carries its marker, but nothing it put
    # under another id (or as the environment) reached anyone.
    forger = seen["forger"]
    assert forger["routers"] == 1 and forger["config_answers"] == 1, forger
    assert _heard(watch, "mark", "agent/4/hello") > 0, watch
    assert _heard(watch, "mark") == _heard(watch, "mark", "agent/4/hello"), watch

    # And the run is the simulator's, bit for bit: every agent played over tls across the hosts.
    run = read_run(tmp_path / "run")
    assert run.complete
    cfg = run_config("small", "brnes", 0.4, episodes=EPISODES, seed=SEED)
    assert episode_rows(tmp_path / "run") == simulated(cfg).rows
    assert np.array_equal(run.qtables()["q"], simulated(cfg).q)
