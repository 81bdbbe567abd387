"""Secured swarm on loopback: real Zenoh sessions, mutual TLS, the environment's ACL as the one enforcer.

Topology under test (the recommended one, ``security.secure_options``): the environment is a
router listening on ``tls/127.0.0.1:P`` with the ACL; participants are clients. A "malicious"
participant holds a valid certificate but opens its session with TLS only, no ACL of its own.
Every "not delivered" check first proves that the same path delivers something allowed
(often a sentinel sent after the forgery, over the same link, so the forgery would have
arrived first).
"""

from __future__ import annotations

import contextlib
import os
import stat
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest
import zenoh

from brnes.daemons import security as sec
from brnes.daemons.protocol import ANY_ID, Keys
from brnes.daemons.zconf import NetOptions, free_tcp_port, zenoh_config

IDS = 8
WAIT = 3.0  # bound on every wait for something that must arrive


# -- helpers ----------------------------------------------------------------------------------


class Inbox:
    """Samples a callback received, and bounded waits on them."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.cv = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.cv:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self.cv.notify_all()

    def wait_for(self, pred: Callable[[list[tuple[str, bytes]]], bool], timeout: float = WAIT) -> bool:
        with self.cv:
            return self.cv.wait_for(lambda: pred(self.items), timeout=timeout)

    def has(self, payload: bytes) -> bool:
        with self.cv:
            return any(p == payload for _, p in self.items)

    def keys(self) -> set[str]:
        with self.cv:
            return {k for k, _ in self.items}


@dataclass
class Node:
    """An open session and what it declared (kept referenced, or Zenoh undeclares them)."""

    session: zenoh.Session
    held: list[object] = field(default_factory=list)
    queries: list[tuple[str, str]] = field(default_factory=list)  # (queryable's key, query's key)

    def subscribe(self, key: str) -> Inbox:
        inbox = Inbox()
        self.held.append(self.session.declare_subscriber(key, inbox))
        return inbox

    def watch_alive(self, key: str) -> Inbox:
        inbox = Inbox()
        self.held.append(
            self.session.liveliness().declare_subscriber(key, inbox, history=True)
        )  # tokens already there too
        return inbox

    def token(self, key: str) -> None:
        self.held.append(self.session.liveliness().declare_token(key))

    def serve(self, key: str, answer: bytes) -> None:
        def on_query(query: zenoh.Query) -> None:
            with query:
                self.queries.append((key, str(query.key_expr)))
                query.reply(key, answer)  # under the declared key (the query's may be a wildcard)

        self.held.append(self.session.declare_queryable(key, on_query))

    def ask(self, key: str, timeout: float = 1.0) -> list[bytes]:
        """Payloads of the ok replies to a get (the iterator ends when the query completes or times out)."""
        return [r.ok.payload.to_bytes() for r in self.session.get(key, timeout=timeout) if r.ok is not None]


@dataclass
class Bench:
    """A credentials folder, a swarm name and the environment router's endpoint."""

    folder: Path
    keys: Keys
    endpoint: str
    stack: contextlib.ExitStack

    def creds(self, name: str) -> sec.Credentials:
        return sec.issue(self.folder, name, self.folder / name)

    def open(self, opts: NetOptions) -> Node:
        node = Node(self.stack.enter_context(zenoh.open(zenoh_config(opts))))
        self.stack.callback(node.held.clear)  # undeclare before the session closes (LIFO)
        return node

    def env(self) -> Node:
        opts = NetOptions(swarm=self.keys.swarm, listen=(self.endpoint,))
        return self.open(sec.secure_options(opts, self.creds("env"), IDS))

    def member(self, name: str) -> Node:
        """An honest participant: the recommended client config."""
        opts = NetOptions(swarm=self.keys.swarm, connect=(self.endpoint,))
        return self.open(sec.secure_options(opts, self.creds(name), IDS))

    def rogue(self, name: str, mode: str = "client") -> Node:
        """A credentialed participant running its own config: TLS with its valid certificate, no ACL at all."""
        listen = ("tls/127.0.0.1:0",) if mode != "client" else ()
        opts = NetOptions(
            swarm=self.keys.swarm,
            mode=mode,
            connect=(self.endpoint,),
            listen=listen,
            extra=sec.tls_settings(self.creds(name)),
        )
        return self.open(opts)


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[Bench]:
    sec.create_authority(tmp_path / "ca")
    keys = Keys(f"sec-{uuid.uuid4().hex[:8]}")
    with contextlib.ExitStack() as stack:
        yield Bench(tmp_path / "ca", keys, f"tls/127.0.0.1:{free_tcp_port()}", stack)


def settle() -> None:
    """Let declarations propagate through the router (they are asynchronous)."""
    time.sleep(0.5)


# -- a: no credentials, no way in -------------------------------------------------------------


def _outsider_extra(kind: str, bench: Bench, tmp_path: Path) -> tuple[str, dict[str, object]]:
    if kind == "plain-tcp":
        return "tcp/" + bench.endpoint.removeprefix("tls/"), {}
    if kind == "tls-without-client-cert":
        ca = bench.folder / sec.CA_CERT
        return bench.endpoint, {"transport/link/tls": {"root_ca_certificate": str(ca), "verify_name_on_connect": False}}
    # A certificate named like a real agent, from another authority (which it also trusts, to get as far as it can).
    sec.create_authority(tmp_path / "other")
    forged = sec.issue(tmp_path / "other", "agent-3", tmp_path / "forged")
    tls = sec.tls_settings(replace(forged, ca=bench.folder / sec.CA_CERT))
    del tls["transport/link/protocols"]  # so that, as a peer, it may listen on Zenoh's default tcp/[::]:0
    return bench.endpoint, tls


@pytest.mark.parametrize("kind", ["plain-tcp", "tls-without-client-cert", "other-ca-cert"])
def test_outsider_can_neither_send_nor_ask_nor_listen(bench: Bench, tmp_path: Path, kind: str) -> None:
    k = bench.keys
    env = bench.env()
    env_inbox = env.subscribe(f"{k.prefix}/**")
    a5 = bench.member("agent-5")
    a5.serve(k.advice(5), b"advice-5")
    a3 = bench.member("agent-3")
    a3_inbox = a3.subscribe(f"{k.prefix}/**")
    endpoint, extra = _outsider_extra(kind, bench, tmp_path)
    # A client is refused at open; a peer's open returns and it keeps retrying in the background, so it can try everything.
    with pytest.raises(zenoh.ZError):
        zenoh.open(
            zenoh_config(
                NetOptions(swarm=k.swarm, mode="client", connect=(endpoint,), connect_timeout_ms=1000, extra=extra)
            )
        )
    out_opts = NetOptions(
        swarm=k.swarm, connect=(endpoint,), connect_timeout_ms=500, extra={**extra, "connect/exit_on_failure": False}
    )
    outsider = bench.open(out_opts)
    out_inbox = outsider.subscribe(f"{k.prefix}/**")
    settle()
    # Positive path: a member's position reaches the environment and another member; its advice answers a member.
    a5.session.put(k.position(5), b"pos-5")
    assert env_inbox.wait_for(lambda items: (k.position(5), b"pos-5") in items)
    assert a3_inbox.wait_for(lambda items: (k.position(5), b"pos-5") in items)
    assert a3.ask(k.advice(5, 3)) == [b"advice-5"]
    # The outsider: no link at all, its put reaches no one, its get has no answer, it heard nothing.
    assert list(outsider.session.info.peers_zid()) == [] and list(outsider.session.info.routers_zid()) == []
    outsider.session.put(k.action(5), b"forged-act")
    assert outsider.ask(k.advice(5, 3)) == []
    assert not env_inbox.wait_for(lambda items: any(p == b"forged-act" for _, p in items), timeout=0.5)
    assert not a3_inbox.has(b"forged-act") and a5.queries == [(k.advice(5), k.advice(5, 3))]
    assert not out_inbox.has(b"pos-5")


# -- b: a credentialed agent without ACL of its own -------------------------------------------


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_rogue_agent_is_held_to_its_own_keys(bench: Bench, mode: str) -> None:
    k = bench.keys
    env = bench.env()
    env_inbox = env.subscribe(f"{k.prefix}/**")
    a5 = bench.member("agent-5")
    a5_inbox = a5.subscribe(f"{k.prefix}/**")
    a5_alive = a5.watch_alive(k.agent_alive())
    env.serve(k.join(), b"joined")
    rogue = bench.rogue("agent-3", mode)  # as a peer it also listens: it tries to get linked directly
    rogue.serve(k.advice(4), b"forged-advice-4")
    rogue.serve(k.advice(3), b"advice-3")
    rogue.token(k.agent_alive(4))
    rogue.token(k.agent_alive(3))
    settle()
    # Forgeries first, then a sentinel over the same link: when the sentinel has arrived, so would have they.
    rogue.session.put(k.position(4), b"forged-pos-4")
    rogue.session.put(k.tick, b"forged-tick")
    rogue.session.put(k.action(4), b"forged-act-4")
    rogue.session.put(k.position(3), b"pos-3")
    for inbox in (env_inbox, a5_inbox):
        assert inbox.wait_for(lambda items: (k.position(3), b"pos-3") in items)
        assert not {k.position(4), k.tick, k.action(4)} & inbox.keys()
    # Advice: its own queryable answers; the one in agent 4's name never gets a get for agent 4.
    assert a5.ask(k.advice(3, 5)) == [b"advice-3"]
    assert a5.ask(k.advice(4, 5)) == [] and env.ask(k.advice(4)) == []
    assert [q for q in rogue.queries if q[0] == k.advice(4)] == []
    # A wildcard get reaches the rogue's session, which hands it to both its queryables; the reply in agent 4's
    # name is dropped by the environment (replies are checked on their own key).
    assert a5.ask(k.advice("*", 5)) == [b"advice-3"]
    assert sorted(rogue.queries) == sorted(
        [(k.advice(3), k.advice(3, 5)), (k.advice(3), k.advice("*", 5)), (k.advice(4), k.advice("*", 5))]
    )
    # Asking in another's name (a Sybil: one certificate, many ids) or for every id at once is refused at the router:
    # agent-5 asks only on .../advice/5, so the advisor's ledger and noise slots key on the certificate's id.
    queries_before = len(rogue.queries)
    assert a5.ask(k.advice(3, 2)) == [] and a5.ask(k.advice(3)) == [] and a5.ask(k.advice(3, "**")) == []
    assert len(rogue.queries) == queries_before
    # The join key, likewise: only its own id (a squatter cannot reserve another member's id or every guest slot).
    assert a5.ask(k.join(5)) == [b"joined"]
    assert a5.ask(k.join(4)) == [] and a5.ask(k.join(ANY_ID)) == [] and a5.ask(k.join()) == []
    assert [key for _, key in env.queries] == [k.join(5)]
    # Liveliness: its own token is seen, a token in agent 4's name is not.
    assert a5_alive.wait_for(lambda items: any(key == k.agent_alive(3) for key, _ in items))
    assert k.agent_alive(4) not in a5_alive.keys()
    # It still reads the swarm, as any agent must: the environment's tick reaches it.
    rogue_inbox = rogue.subscribe(k.tick)
    settle()
    env.session.put(k.tick, b"tick-1")
    assert rogue_inbox.wait_for(lambda items: (k.tick, b"tick-1") in items)


def test_unknown_agent_id_gets_nothing_through(bench: Bench) -> None:
    k = bench.keys
    env = bench.env()
    env_inbox = env.subscribe(f"{k.prefix}/**")
    outsider = bench.rogue(f"agent-{IDS}")  # valid certificate, but no such id in this swarm's ACL
    out_inbox = outsider.subscribe(f"{k.prefix}/**")
    a5 = bench.member("agent-5")
    settle()
    outsider.session.put(k.position(IDS), b"pos-out")
    a5.session.put(k.position(5), b"pos-5")
    assert env_inbox.wait_for(lambda items: (k.position(5), b"pos-5") in items)
    assert not env_inbox.wait_for(lambda items: any(p == b"pos-out" for _, p in items), timeout=0.5)
    assert not out_inbox.has(b"pos-5")


# -- c: the read-only observer ----------------------------------------------------------------


def test_watch_reads_but_cannot_write(bench: Bench) -> None:
    k = bench.keys
    env = bench.env()
    env_inbox = env.subscribe(f"{k.prefix}/**")
    env.serve(k.config, b"config")
    a5 = bench.member("agent-5")
    a5_inbox = a5.subscribe(f"{k.prefix}/**")
    a5.serve(k.advice(5), b"advice-5")
    a5.token(k.agent_alive(5))
    watch = bench.rogue("watch")  # even without an ACL of its own
    watch_inbox = watch.subscribe(f"{k.prefix}/**")
    watch_alive = watch.watch_alive(k.agent_alive())
    watch.serve(k.advice(6), b"forged-advice-6")
    settle()
    a5.session.put(k.position(5), b"pos-5")
    assert watch_inbox.wait_for(lambda items: (k.position(5), b"pos-5") in items)
    assert watch_alive.wait_for(lambda items: any(key == k.agent_alive(5) for key, _ in items))
    # Its puts are dropped: after them, its (allowed) config get is answered over the same link.
    watch.session.put(k.position(5), b"forged-pos-5")
    watch.session.put(k.tick, b"forged-tick")
    assert watch.ask(k.config) == [b"config"]
    a5.session.put(k.position(5), b"pos-5-again")
    assert env_inbox.wait_for(lambda items: (k.position(5), b"pos-5-again") in items)
    assert a5_inbox.wait_for(lambda items: (k.position(5), b"pos-5-again") in items)
    for inbox in (env_inbox, a5_inbox):
        assert not inbox.has(b"forged-pos-5") and not inbox.has(b"forged-tick")
    # It may not ask agents, nor serve anyone (while the environment and agent 5 can).
    assert watch.ask(k.advice(5)) == [] and watch.ask(k.advice(5, 6)) == [] and a5.queries == []
    assert env.ask(k.advice(5)) == [b"advice-5"]
    assert a5.ask(k.advice(6, 5)) == [] and watch.queries == []
    assert a5.ask(k.config) == [b"config"]


def test_final_tables_reach_the_environment_alone(bench: Bench) -> None:
    # Reports (figures) go to the environment and the watcher; final tables (agent/K/final) to the environment only;
    # other members get neither, however wide their subscription.
    k = bench.keys
    env = bench.env()
    env_inbox = env.subscribe(f"{k.prefix}/**")
    a5 = bench.member("agent-5")
    a3 = bench.member("agent-3")
    a3_inbox = a3.subscribe(f"{k.prefix}/**")
    a3_reports = a3.subscribe(k.final())
    watch = bench.rogue("watch")
    watch_inbox = watch.subscribe(f"{k.prefix}/**")
    settle()
    a5.session.put(k.report(5), b"figures-5")
    a5.session.put(k.final(5), b"tables-5")
    a5.session.put(k.position(5), b"pos-5")  # the sentinel: once it arrived, so would have the others
    assert env_inbox.wait_for(lambda items: {(k.report(5), b"figures-5"), (k.final(5), b"tables-5")} <= set(items))
    assert watch_inbox.wait_for(lambda items: (k.position(5), b"pos-5") in items)
    assert a3_inbox.wait_for(lambda items: (k.position(5), b"pos-5") in items)
    assert watch_inbox.has(b"figures-5") and not watch_inbox.has(b"tables-5")
    assert not a3_inbox.has(b"figures-5") and not a3_inbox.has(b"tables-5") and not a3_reports.has(b"tables-5")


# -- an impostor environment ------------------------------------------------------------------


def test_member_trusts_only_the_environment(bench: Bench) -> None:
    # Name verification is off, so a participant's valid certificate passes the handshake when it poses as the
    # environment's router; the member's own ACL (trust_rules) then passes nothing either way.
    k = bench.keys
    impostor_opts = NetOptions(
        swarm=k.swarm, mode="router", listen=(bench.endpoint,), extra=sec.tls_settings(bench.creds("agent-3"))
    )
    impostor = bench.open(impostor_opts)
    impostor_inbox = impostor.subscribe(f"{k.prefix}/**")
    naive = bench.rogue("agent-6")  # TLS only: it takes the impostor's word
    naive_inbox = naive.subscribe(k.tick)
    a5 = bench.member("agent-5")
    a5_inbox = a5.subscribe(k.tick)
    settle()
    a5.session.put(k.position(5), b"pos-5")
    naive.session.put(k.position(6), b"pos-6")
    impostor.session.put(k.tick, b"impostor-tick")
    # The attack works on a naive member, both ways.
    assert naive_inbox.wait_for(lambda items: (k.tick, b"impostor-tick") in items)
    assert impostor_inbox.wait_for(lambda items: (k.position(6), b"pos-6") in items)
    assert not a5_inbox.wait_for(lambda items: len(items) > 0, timeout=0.5)
    assert not impostor_inbox.has(b"pos-5")


# -- files ------------------------------------------------------------------------------------


def _mode(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_authority_and_certificates_on_disk(tmp_path: Path) -> None:
    ca = tmp_path / "ca"
    sec.create_authority(ca)
    assert _mode(ca / "ca.key") == 0o600 and (ca / "ca.pem").read_bytes().startswith(b"-----BEGIN CERTIFICATE-----")
    with pytest.raises(sec.CredentialError, match="already exists"):
        sec.create_authority(ca)
    before = (ca / "ca.pem").read_bytes()
    creds = sec.issue(ca, "agent-3", tmp_path / "a3")
    assert creds == sec.Credentials(
        "agent-3", tmp_path / "a3/agent-3.pem", tmp_path / "a3/agent-3.key", tmp_path / "a3/ca.pem"
    )
    assert _mode(creds.key) == 0o600 and creds.ca.read_bytes() == before
    assert sec.load(tmp_path / "a3", "agent-3") == creds
    assert sec.issue(ca, "env").cert == ca / "env.pem"  # no out: next to the CA
    sec.create_authority(ca, overwrite=True)
    assert (ca / "ca.pem").read_bytes() != before
    with pytest.raises(sec.CredentialError, match="not issued by the authority"):
        sec.load(ca, "env")  # the new CA did not sign it


@pytest.mark.parametrize(
    "name", ["agent", "agent-", "agent--1", "agent-01", "Agent-1", "env2", "watcher", "ca", "../env"]
)
def test_names_are_checked(tmp_path: Path, name: str) -> None:
    sec.create_authority(tmp_path)
    with pytest.raises(sec.CredentialError, match="not a participant name"):
        sec.issue(tmp_path, name)


def test_load_names_the_problem(tmp_path: Path) -> None:
    with pytest.raises(sec.CredentialError, match=r"CA certificate .*ca\.pem does not exist"):
        sec.issue(tmp_path, "env")
    sec.create_authority(tmp_path)
    with pytest.raises(sec.CredentialError, match=r"certificate of agent-2 .*agent-2\.pem does not exist"):
        sec.load(tmp_path, "agent-2")
    a1, a2 = sec.issue(tmp_path, "agent-1"), sec.issue(tmp_path, "agent-2")
    a1.key.write_bytes(a2.key.read_bytes())
    with pytest.raises(sec.CredentialError, match="does not belong to certificate"):
        sec.load(tmp_path, "agent-1")
    a2.cert.write_bytes(b"garbage")
    with pytest.raises(sec.CredentialError, match="is not a PEM certificate"):
        sec.load(tmp_path, "agent-2")
    w = sec.issue(tmp_path, "watch")
    w.cert.rename(tmp_path / "env.pem")
    w.key.rename(tmp_path / "env.key")
    with pytest.raises(sec.CredentialError, match="is for 'watch', not 'env'"):
        sec.load(tmp_path, "env")
    if os.geteuid() != 0:  # root reads anything
        sec.issue(tmp_path, "agent-4").key.chmod(0)
        with pytest.raises(sec.CredentialError, match="cannot be read"):
            sec.load(tmp_path, "agent-4")


def test_secure_options_pick_the_topology(tmp_path: Path) -> None:
    sec.create_authority(tmp_path)
    env, a1 = sec.issue(tmp_path, "env"), sec.issue(tmp_path, "agent-1")
    e = sec.secure_options(NetOptions(swarm="s", listen=("tls/0.0.0.0:7447",)), env, 3)
    assert e.mode == "router" and e.extra["access_control"] == sec.access_rules("s", 3)
    c = sec.secure_options(NetOptions(swarm="s", connect=("tls/10.0.0.1:7447",), listen=("tcp/0.0.0.0:0",)), a1, 3)
    assert c.mode == "client" and c.listen == () and c.extra["access_control"] == sec.trust_rules("s")
    zenoh_config(e), zenoh_config(c)  # Zenoh accepts both
    with pytest.raises(sec.CredentialError, match="not a TLS endpoint"):
        sec.secure_options(NetOptions(swarm="s", connect=("tcp/10.0.0.1:7447",)), a1, 3)
    with pytest.raises(sec.CredentialError, match="needs a tls"):
        sec.secure_options(NetOptions(swarm="s"), env, 3)
