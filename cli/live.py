"""The live view of a running swarm (``brnes watch``, ``brnes swarm up``)."""

from __future__ import annotations

import time
from collections.abc import Callable

from rich.console import Group
from rich.live import Live
from rich.panel import Panel
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from brnes.cli import display
from brnes.daemons.monitor import SwarmMonitor, SwarmView
from brnes.metrics import LIVE_FIELDS

AGENT_STYLE = "bold cyan"
BYZANTINE_STYLE = "bold red"


def grid_text(view: SwarmView) -> Text:
    """The grid: ``G`` goal, ``F`` freeway, ``#`` obstacle, agent ids (red: Byzantine), ``.`` empty."""
    g = view.config.grid
    text = Text()
    tick = view.tick
    if tick is None:
        return Text("waiting for the first tick ...", style="dim")
    cell_of: dict[int, list[int]] = {}
    for i in tick.members:
        if not tick.done[i] or tick.cells[i] == g.goal_state:
            cell_of.setdefault(tick.cells[i], []).append(i)
    obstacles, freeways = set(tick.obstacles), set(tick.freeways)
    wide = g.agents > 10
    for y in range(g.height):
        for x in range(g.width):
            c = y * g.width + x
            if c in cell_of:
                i = cell_of[c][0]
                label = f"{i:>2}" if wide else str(i)
                style = BYZANTINE_STYLE if view.roles[i] != "honest" else AGENT_STYLE
                if len(cell_of[c]) > 1:
                    label = f"{len(cell_of[c]):>2}" if wide else "*"
                text.append(label, style=style)
            elif c == g.goal_state:
                text.append(" G" if wide else "G", style="bold green")
            elif c in freeways:
                text.append(" F" if wide else "F", style="bold yellow")
            elif c in obstacles:
                text.append(" #" if wide else "#", style="bold magenta")
            else:
                text.append(" ." if wide else ".", style="dim")
            text.append(" ")
        text.append("\n")
    return text


def agents_table(view: SwarmView) -> Table:
    """Per-agent figures of the last episode each agent reported."""
    table = Table(title="agents (last reported episode)", title_justify="left", expand=False)
    for col in ("id", "role", "alive", "episode", *(f.label for f in LIVE_FIELDS)):
        table.add_column(col, justify="right" if col not in ("role",) else "left")
    for i in sorted(set(range(view.config.grid.agents)) | set(view.reports)):
        r = view.reports.get(i)
        role = r.role if r and i >= view.config.grid.agents else view.roles[i]
        figures = [f.format(r.metrics[f.name]) if r else "-" for f in LIVE_FIELDS]
        table.add_row(str(i), role, "yes" if i in view.alive else "[red]no[/]", str(r.episode) if r else "-", *figures)
    return table


def render(view: SwarmView) -> Group:
    """The whole live view."""
    cfg = view.config
    tick = view.tick
    head = Text(f"swarm run {view.run}  {cfg.sharing.framework}  {cfg.grid.height}x{cfg.grid.width}  ", style="bold")
    if tick is not None:
        head.append(
            f"episode {min(tick.episode + 1, cfg.episodes)}/{cfg.episodes}  step {tick.step}  phase {tick.phase}"
        )
    progress = Table.grid(padding=(0, 1))
    progress.add_row(
        ProgressBar(total=max(1, cfg.episodes), completed=view.episodes_done, width=50),
        f"{view.episodes_done}/{cfg.episodes} episodes",
    )
    return Group(head, progress, Panel(grid_text(view), title="grid", expand=False), agents_table(view))


def watch(monitor: SwarmMonitor, until: Callable[[], bool], refresh: float = 0.25) -> None:
    """Show the live view until ``until()`` is true or the swarm stops (plain lines when not a terminal)."""
    if display.console.is_terminal:
        with Live(render(monitor.view), console=display.console, refresh_per_second=8) as live:
            while not until():
                with monitor.lock:
                    live.update(render(monitor.view))
                    if monitor.view.stopped:
                        break
                time.sleep(refresh)
        return
    last = -1
    while not until():
        with monitor.lock:
            done, stopped = monitor.view.episodes_done, monitor.view.stopped
        if done != last:
            display.console.print(f"swarm: {done}/{monitor.view.config.episodes} episodes", highlight=False)
            last = done
        if stopped:
            break
        time.sleep(refresh * 4)
