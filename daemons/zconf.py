"""One helper builds every ``zenoh.Config`` (as zenoh-python's examples' ``common.py`` does)."""

from __future__ import annotations

import json
import logging
import socket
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


def check_endpoint(endpoint: str, field: str) -> str:
    """Reject an endpoint that is not ``<protocol>/<address>`` before Zenoh sees it (``field``: connect or listen)."""
    proto, _, addr = endpoint.partition("/")
    if proto not in ENDPOINT_PROTOCOLS or not addr:
        protocols = ", ".join(ENDPOINT_PROTOCOLS)
        raise NetError(f"{endpoint!r} is not an endpoint like tcp/192.168.1.5:7447 ({protocols})", field=field)
    return endpoint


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


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` now (for tests and ``swarm up``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
