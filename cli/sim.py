"""``brnes sim``: run the in-process simulator and write a run folder."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from brnes.cli import display
from brnes.cli.options import RunOptions
from brnes.metrics import EpisodeMetrics
from brnes.records.runfolder import STATUS_COMPLETE, STATUS_FAILED, STATUS_INTERRUPTED, RunFolder
from brnes.seeding import draw_seed
from brnes.simulator import Simulator

ADVICE = ("advice_asked", "advice_given", "advice_received", "advice_adopted")


def default_out(command: str, seed: int) -> Path:
    """``runs/<command>-<UTC time>-s<seed>``."""
    return Path("runs") / f"{command}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}-s{seed}"


def run_sim(options: RunOptions, seed: int | None, out: Path | None) -> int:
    """Run ``brnes sim``; return the exit code."""
    if seed is None:
        seed = draw_seed()
        display.console.print(f"seed: [bold]{seed}[/] (pass --seed {seed} to repeat this run)", highlight=False)
    config = RunOptions(**{**options.__dict__, "seed": seed}).to_config()
    folder = RunFolder.create(out or default_out("sim", seed), config, command=sys.argv)
    sim = Simulator(config)
    history: list[EpisodeMetrics] = []
    status = STATUS_FAILED
    g = config.grid
    title = f"{config.sharing.framework} {g.height}x{g.width}"
    try:
        with display.EpisodeProgress(config.episodes, title) as progress:
            for m in sim.episodes(config.episodes):
                folder.append([m])
                history.append(m)
                progress.update(m)
        status = STATUS_COMPLETE
    except KeyboardInterrupt:
        status = STATUS_INTERRUPTED
    finally:
        folder.finish_simulation(status, sim)
    display.out.print(display.summary_table(f"brnes sim: {status}", summary_rows(sim, history, folder.path)))
    if status == STATUS_INTERRUPTED:
        display.error(f"interrupted after {len(history)} episodes; what ran is saved in {folder.path}")
        return 130
    return 0


def summary_rows(sim: Simulator, history: list[EpisodeMetrics], path: Path) -> list[tuple[str, str]]:
    """Figures of the summary table."""
    t = sim.totals
    rows = [
        ("framework", sim.config.sharing.framework),
        ("Byzantine agents", f"{int(sim.byzantine.sum())} of {sim.config.grid.agents} ({sim.config.attack.strategy})"),
        *display.sharing_rows(sim.config),
        ("episodes", str(t.episodes)),
        ("TG (s)", f"{t.wall_s:.2f}"),
        ("environment steps", f"{t.env_steps:,}"),
        ("agent-steps", f"{t.agent_steps:,}"),
    ]
    if history:
        k = max(1, len(history) // 10)
        sg = np.array([m.honest_mean(m.steps.astype(float)) for m in history])
        rew = np.array([m.honest_mean(m.reward) for m in history])
        total = {key: sum(int(getattr(m, key).sum()) for m in history) for key in ADVICE}
        rows += [
            (f"honest SG, first {k}", f"{sg[:k].mean():.1f}"),
            (f"honest SG, last {k}", f"{sg[-k:].mean():.1f}"),
            (f"honest reward, last {k}", f"{rew[-k:].mean():.2f}"),
            ("advice asked / given", f"{total['advice_asked']:,} / {total['advice_given']:,}"),
            ("advice received / adopted", f"{total['advice_received']:,} / {total['advice_adopted']:,}"),
        ]
    rows.append(("run folder", str(path)))
    return rows
