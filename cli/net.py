"""Network options written once (:func:`with_net_options`) for every swarm command, and the daemons' process setup."""

from __future__ import annotations

import copy
import inspect
import logging
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Annotated, Any

import typer

from brnes.cli.options import Command, add_options
from brnes.daemons.protocol import check_swarm_name
from brnes.daemons.zconf import NetOptions, check_endpoint
from brnes.errors import BrnesError, OptionError

ZENOH_LISTEN = "Zenoh's default"
"""What ``--help`` shows as the default of ``--listen`` where no endpoint is set."""

NET = "Network options"

Swarm = Annotated[
    str,
    typer.Option(
        "--swarm", envvar="BRNES_SWARM", help="Swarm name: keys live under brnes/<swarm>/.", rich_help_panel=NET
    ),
]
Connect = Annotated[
    list[str] | None,
    typer.Option(
        "--connect",
        help="Endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable).",
        show_default="none",
        rich_help_panel=NET,
    ),
]
Listen = Annotated[
    list[str] | None,
    typer.Option(
        "--listen",
        help="Endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable).",
        show_default=ZENOH_LISTEN,
        rich_help_panel=NET,
    ),
]
ZConfig = Annotated[
    Path | None,
    typer.Option(
        "--config", help="A Zenoh config file (JSON5), applied first.", show_default="none", rich_help_panel=NET
    ),
]
Creds = Annotated[
    Path | None,
    typer.Option(
        "--creds",
        help="Folder with this participant's credentials: a secured swarm (mutual TLS, access control). "
        "See brnes creds.",
        show_default="none: not secured",
        rich_help_panel=NET,
    ),
]
Multicast = Annotated[
    bool,
    typer.Option("--multicast/--no-multicast", help="Multicast scouting (off unless asked for).", rich_help_panel=NET),
]


def with_net_options(
    *,
    swarm: bool = True,
    creds: bool = True,
    listen_at: str | None = None,
    connect_help: str | None = None,
    listen_help: str | None = None,
    listen_shown: str | None = None,
    loopback_listen: bool = True,
) -> Callable[[Command], Command]:
    """Give a Typer command the network options; it receives them checked, as ``network: NetOptions``.

    ``swarm``/``creds``: whether it takes ``--swarm``/``--creds`` (a router serves every swarm,
    ``swarm up`` secures itself with ``--secure``); ``listen_at``: the ``host:port`` it listens
    on when no ``--listen`` is given (tls with ``--creds``, else tcp); ``connect_help``,
    ``listen_help``, ``listen_shown``: the command's own wording of those options and of
    ``--listen``'s default; ``loopback_listen``: a process that only connects to loopback listens
    there too (see :func:`net_options`; not ``swarm up``, which picks its endpoints itself).
    """
    if listen_shown is None:
        listen_shown = (
            ZENOH_LISTEN if listen_at is None else f"tcp/{listen_at}" + (", tls/ with --creds" if creds else "")
        )
    annotations: dict[str, object] = {
        "swarm": Swarm,
        "connect": Connect if connect_help is None else _reworded(Connect, connect_help),
        "listen": _reworded(Listen, listen_help or _help(Listen), show_default=listen_shown),
        "config": ZConfig,
        "multicast": Multicast,
        "creds": Creds,
    }
    defaults: dict[str, object] = {"swarm": "default", "multicast": False}  # the others: None
    taken = [name for name in annotations if (swarm or name != "swarm") and (creds or name != "creds")]
    params = [
        inspect.Parameter(
            name, inspect.Parameter.KEYWORD_ONLY, default=defaults.get(name), annotation=annotations[name]
        )
        for name in taken
    ]

    def build(values: dict[str, Any]) -> NetOptions:
        folder = values.get("creds")
        listen = values["listen"] or ([f"{'tls' if folder else 'tcp'}/{listen_at}"] if listen_at else None)
        return net_options(
            values.get("swarm", "default"),
            values["connect"],
            listen,
            values["config"],
            values["multicast"],
            folder,
            loopback_listen=loopback_listen,
        )

    return add_options("network", params, build)


def _help(annotation: Any) -> str:
    return str(annotation.__metadata__[0].help)


def _reworded(annotation: Any, help_text: str, **changes: object) -> Any:
    """The same option with another help text (and other ``typer.Option`` settings, e.g. ``show_default``)."""
    info = copy.copy(annotation.__metadata__[0])
    info.help = help_text
    for key, value in changes.items():
        setattr(info, key, value)
    return Annotated[annotation.__origin__, info]


def net_options(
    swarm: str,
    connect: list[str] | None,
    listen: list[str] | None,
    config: Path | None,
    multicast: bool,
    creds: Path | None = None,
    *,
    loopback_listen: bool = True,
) -> NetOptions:
    """Checked :class:`NetOptions` from the command line (``loopback_listen``: see :func:`with_net_options`)."""
    try:
        check_swarm_name(swarm)
    except ValueError as e:  # a bare ValueError naming --swarm until the daemons raise a SettingsError(field="swarm")
        if isinstance(e, BrnesError):
            raise
        raise OptionError(str(e)) from e
    if config is not None and not config.is_file():
        raise OptionError(f"--config: {config} is not a file")
    if creds is not None and not creds.is_dir():
        raise OptionError(f"--creds: {creds} is not a folder (make one with brnes creds)")
    # Every endpoint's syntax and port range now, before any command writes a file or opens a session.
    for field, endpoints in (("connect", connect), ("listen", listen)):
        for endpoint in endpoints or ():
            check_endpoint(endpoint, field)
    if loopback_listen and creds is None and not listen and connect and all(_loopback(e) for e in connect):
        listen = ["tcp/127.0.0.1:0"]  # a swarm on this machine: peers must reach us on loopback too
    return NetOptions(
        swarm=swarm,
        connect=tuple(connect or ()),
        listen=tuple(listen or ()),
        config_file=config,
        multicast=multicast,
        creds=creds,
    )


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
