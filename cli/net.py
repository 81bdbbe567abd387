"""Network options shared by every swarm command (``env``, ``agent``, ``router``, ``watch``, ``swarm up``)."""

from __future__ import annotations

import logging
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Annotated

import typer

from brnes.daemons.protocol import check_swarm_name
from brnes.daemons.zconf import NetError, NetOptions

NET = "Network options"

Swarm = Annotated[str, typer.Option("--swarm", envvar="BRNES_SWARM", help="Swarm name: keys live under brnes/<swarm>/.", rich_help_panel=NET)]
Connect = Annotated[
    list[str] | None, typer.Option("--connect", help="Endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable).", rich_help_panel=NET)
]
Listen = Annotated[list[str] | None, typer.Option("--listen", help="Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).", rich_help_panel=NET)]
ZConfig = Annotated[Path | None, typer.Option("--config", help="A Zenoh config file (JSON5), applied first.", rich_help_panel=NET)]
Creds = Annotated[
    Path | None,
    typer.Option(
        "--creds",
        help="Folder with this participant's credentials: a secured swarm (mutual TLS, access control). See brnes creds.",
        rich_help_panel=NET,
    ),
]
Multicast = Annotated[bool, typer.Option("--multicast/--no-multicast", help="Multicast scouting (off unless asked for).", rich_help_panel=NET)]


def net_options(
    swarm: str, connect: list[str] | None, listen: list[str] | None, config: Path | None, multicast: bool, creds: Path | None = None, **kw: object
) -> NetOptions:
    """Checked :class:`NetOptions` from the command line."""
    try:
        check_swarm_name(swarm)
    except ValueError as e:
        raise NetError(str(e)) from e
    if config is not None and not config.is_file():
        raise NetError(f"--config: {config} is not a file")
    if creds is not None and not creds.is_dir():
        raise NetError(f"--creds: {creds} is not a folder (make one with brnes creds)")
    if creds is None and not listen and connect and all(_loopback(e) for e in connect):
        listen = ["tcp/127.0.0.1:0"]  # a swarm on this machine: peers must reach us on loopback too
    return NetOptions(swarm=swarm, connect=tuple(connect or ()), listen=tuple(listen or ()), config_file=config, multicast=multicast,
                      creds=creds, **kw)  # type: ignore[arg-type]  # fmt: skip


def _loopback(endpoint: str) -> bool:
    host = endpoint.partition("/")[2].rsplit(":", 1)[0].strip("[]")
    return host in ("127.0.0.1", "localhost", "::1")


def setup_daemon_process(name: str) -> None:
    """Plain log lines on stderr, and SIGTERM handled like Ctrl-C, so daemons always close cleanly."""
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format=f"%(asctime)s {name} %(levelname)s %(message)s")
    stop_like_ctrl_c()


def stop_like_ctrl_c() -> None:
    """SIGTERM (and SIGINT, even in a background job, which a shell starts with it ignored) raise KeyboardInterrupt.

    So ``kill`` reaches the same clean stop as Ctrl-C: children stopped, the run folder written.
    """

    def stop(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, signal.default_int_handler)
