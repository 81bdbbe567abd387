"""One helper builds every ``zenoh.Config`` (as zenoh-python's examples' ``common.py`` does)."""

from __future__ import annotations

import errno
import json
import logging
import secrets
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from brnes.errors import BrnesError

log = logging.getLogger("brnes.net")


class NetError(BrnesError):
    """The network cannot be set up: a bad endpoint, an unreachable peer, no environment."""


@dataclass(frozen=True)
class NetOptions:
    """How a process joins a swarm."""

    swarm: str = "default"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    multicast: bool = False
    mode: str = "peer"
    connect_timeout_ms: int = 5000
    lease_ms: int = 3000
    extra: dict[str, object] = field(default_factory=dict)
    creds: Path | None = None
    """A folder of credentials: the swarm is secured (mutual TLS, access control; see :mod:`brnes.daemons.security`)."""


ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
_STREAM = ("tcp", "tls", "ws")
"""Protocols over a TCP socket (``udp`` and ``quic`` take a UDP one; ``unixsock-stream`` a path)."""


@dataclass(frozen=True)
class Endpoint:
    """An endpoint's parts: ``<protocol>/<host>:<port>`` (``port`` is ``None`` for a ``unixsock-stream`` path)."""

    protocol: str
    host: str
    port: int | None


def parse_endpoint(endpoint: str, field: str) -> Endpoint:
    """The parts of ``endpoint``; a :class:`NetError` naming ``field`` (connect or listen) when it is not one.

    Checked here, before anything is written or a session opened: the protocol, a host, and a
    port in 0..65535 (Zenoh would say only "invalid port value", after the run folder was made).
    Zenoh's ``?metadata`` and ``#config`` suffixes are allowed and left to Zenoh.
    """
    proto, slash, rest = endpoint.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    protocols = ", ".join(ENDPOINT_PROTOCOLS)
    like = f"an endpoint like tcp/192.168.1.5:7447 ({protocols})"
    if not slash and ":" in endpoint:  # host:port without a protocol, the commonest slip
        raise NetError(f"{endpoint!r} is not {like}: did you mean tcp/{endpoint}?", field=field)
    if proto not in ENDPOINT_PROTOCOLS or not address:
        raise NetError(f"{endpoint!r} is not {like}", field=field)
    if proto == "unixsock-stream":
        return Endpoint(proto, address, None)
    host, colon, port = address.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not colon or not host:
        raise NetError(f"{endpoint!r} is not {like}: it needs a host and a port", field=field)
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise NetError(f"{endpoint!r}: the port must be a number in 0..65535, got {port!r}", field=field)
    return Endpoint(proto, host, int(port))


def check_endpoint(endpoint: str, field: str) -> str:
    """``endpoint`` if it is ``<protocol>/<host>:<port>`` (:func:`parse_endpoint`), else a :class:`NetError`."""
    parse_endpoint(endpoint, field)
    return endpoint


def check_can_listen(endpoints: tuple[str, ...] | list[str], field: str = "listen") -> None:
    """Fail now, before a run folder is written, if a listen endpoint's port is taken (or its address is not ours).

    Binds each with a plain socket and lets it go (``SO_REUSEADDR`` as Zenoh's listener does, so a
    port in TIME_WAIT is not called busy). Port 0 (any free port), hosts that do not resolve and
    ``unixsock-stream`` paths are left to Zenoh, whose own failure is still handled where the
    session opens: this check narrows the window, it cannot close it.
    """
    for endpoint in endpoints:
        e = parse_endpoint(endpoint, field)
        if e.port is None or e.port == 0:
            continue
        kind = socket.SOCK_STREAM if e.protocol in _STREAM else socket.SOCK_DGRAM
        try:
            family, _, _, _, address = socket.getaddrinfo(e.host, e.port, type=kind)[0]
        except (OSError, UnicodeError):
            continue  # a name that does not resolve here: Zenoh will say so
        with socket.socket(family, kind) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(address)
            except OSError as err:
                why = err.strerror or str(err)
                busy = err.errno == errno.EADDRINUSE
                hint = " (another swarm or program holds it: pick another port)" if busy else ""
                raise NetError(f"cannot listen on {endpoint}: {why}{hint}", field=field) from err


def zenoh_config(opts: NetOptions) -> zenoh.Config:
    """A Zenoh config: file first (if any), then mode, endpoints, scouting, lease from the options."""
    if opts.config_file is not None:
        try:
            conf = zenoh.Config.from_file(str(opts.config_file))
        except Exception as e:  # zenoh raises ZError with the parser's message
            raise NetError(f"cannot read Zenoh config {opts.config_file}: {e}", field="config_file") from e
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(opts.mode))
    if opts.connect:
        conf.insert_json5("connect/endpoints", json.dumps([check_endpoint(e, "connect") for e in opts.connect]))
        # Fail at start, within the timeout, when no endpoint answers (instead of retrying forever).
        conf.insert_json5("connect/timeout_ms", json.dumps(opts.connect_timeout_ms))
        conf.insert_json5("connect/exit_on_failure", "true")
    if opts.listen:
        conf.insert_json5("listen/endpoints", json.dumps([check_endpoint(e, "listen") for e in opts.listen]))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(opts.multicast))
    # One link per pair of peers instead of duplicates (docs/design.md section 5: half the idle CPU).
    conf.insert_json5("scouting/gossip/autoconnect_strategy", json.dumps({"peer": {"to_peer": "greater-zid"}}))
    conf.insert_json5("transport/link/tx/lease", json.dumps(opts.lease_ms))
    for key, value in opts.extra.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


ZENOH_RUNTIME_ENV = "ZENOH_RUNTIME"
"""The variable Zenoh reads its runtime layout from, once per process, at its first session."""
ONE_RUNTIME = "(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app))"
"""A ``ZENOH_RUNTIME`` value that hands Zenoh's runtimes (receive, send, accept, network) over to its application one.

The default of a swarm started on loopback alone (``LocalSwarm``, so ``swarm up`` and the tests), and
otherwise opt-in, for speed: ``export ZENOH_RUNTIME="$(python -c 'from brnes.daemons.zconf import ONE_RUNTIME;
print(ONE_RUNTIME)')"`` before starting a process. Zenoh runs each runtime on threads of its own; a swarm
puts 11 or 21 processes on a machine of 2 cores, where every hop between those threads is a context
switch. On one runtime (one thread, ``app-0``) the medium swarm ran 217, 196 and 249 env steps a
second against 124, 176 and 163 with Zenoh's default layout (``benchmarks/swarm.py``, 8 episodes,
alternating runs; docs/performance.md). Not the default across a network: with it, a host cut off from the swarm for
seconds once took 16 episodes to rejoin and once did not rejoin before the run ended
(``tests/test_multihost.py``), where Zenoh's default layout rejoined within 5 or 6.
"""


def with_one_runtime(env: Mapping[str, str]) -> dict[str, str]:
    """``env`` for a child process, with Zenoh on :data:`ONE_RUNTIME` unless ``env`` already sets a layout."""
    return {ZENOH_RUNTIME_ENV: ONE_RUNTIME, **env}


def open_session(opts: NetOptions) -> zenoh.Session:
    """Open a session, turning Zenoh's failures into a :class:`NetError` that says what to check."""
    conf = zenoh_config(opts)
    try:
        return zenoh.open(conf)
    except Exception as e:
        reason = str(e).split(" at /")[0]  # drop Zenoh's Rust source location
        if opts.connect:
            endpoints = ", ".join(opts.connect)
            within = f"within {opts.connect_timeout_ms} ms"
            raise NetError(f"cannot reach {endpoints} {within} ({reason})", field="connect") from e
        where = ", ".join(opts.listen) or "the default endpoints"
        field = "listen" if opts.listen else None
        raise NetError(f"cannot open a Zenoh session on {where}: {reason}", field=field) from e


EPHEMERAL_PORTS = Path("/proc/sys/net/ipv4/ip_local_port_range")
LOWEST_PICKED_PORT = 10000


def ephemeral_ports() -> tuple[int, int]:
    """The kernel's range for ports it picks itself (a port-0 bind, an outgoing connection's own port)."""
    try:
        low, high = (int(v) for v in EPHEMERAL_PORTS.read_text().split())
        return low, high
    except (OSError, ValueError):
        return 32768, 60999  # Linux's default


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now, below the kernel's ephemeral range (for tests and ``swarm up``).

    Below it, because a port the kernel may pick can be taken the moment its listener dies: by any
    process's port-0 listener, or an outgoing connection given it as its own port (a connection to
    that very port then connects to itself). An environment restarted on its own port after a
    crash found it in use so, once in the test suite. Random, so that processes picking at once
    rarely pick alike; the bind proves it free. Where the range leaves no room, the kernel picks.
    """
    low, _ = ephemeral_ports()
    for _ in range(64) if low - LOWEST_PICKED_PORT > 1000 else ():
        port = LOWEST_PICKED_PORT + secrets.randbelow(low - LOWEST_PICKED_PORT)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
