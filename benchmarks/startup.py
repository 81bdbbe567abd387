"""What a swarm costs to start: ``brnes swarm up`` with warm starts (children forked from a zygote) and without.

Each run is ``brnes swarm up --scale S --episodes 2 --no-live`` in a fresh folder, so start-up
and shut-down are most of it; warm (the default) and cold (``BRNES_WARM_START=0``: every child a
new interpreter) alternate, so a change in the machine's load falls on both. The figures are
wall seconds and the CPU seconds of the whole process tree (``swarm up``, the zygote, every
child: each reaped by its parent, so the kernel counts them in this process's children's
usage), best of ``--repeat``, and cold / warm as ratios. A run's episodes must match between
the two (the same seed): the check that a warm start changes only the cost.

Then swarms in a row from one process, as a benchmark, a sweep's inference stage or a test
worker starts them: ``--in-a-row`` (4) small 1-episode swarms started with the launcher
(``LocalSwarm``) one after another, each swarm's zygote forked from this process's warm mother
(the default) or each a new interpreter (``mother=False``), alternating; wall and CPU seconds of
the whole row (the mother's included: it is closed at the row's end), and the episodes checked
equal between the two.

The first Ctrl-C or SIGTERM stops it at once, after the rows printed. ``--quick``: the small
scale once, and one row of 2 swarms each way.

    python benchmarks/startup.py [--repeat 3] [--scales small,medium,large] [--in-a-row 4] [--quick]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from brnes.cli.progress import JobProgress
from brnes.daemons.lifecycle import stop_signals
from brnes.experiments.jobs import duration
from brnes.experiments.launcher import BRNES_COMMAND, WARM_START_ENV, LocalSwarm
from brnes.experiments.zygote import close_mothers
from brnes.records.runfolder import read_run

RECORDED_S = {"small": 11.0, "medium": 22.0, "large": 97.0}
"""Seconds of one warm and one cold run together, per scale, measured here: the expected duration said up front."""
IN_A_ROW_S = 6.0
"""Seconds per swarm of a row, the two ways together (2.2 with the mother, 3.7 without, measured here)."""


def children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def one_run(scale: str, warm: bool, folder: Path) -> tuple[float, float, list[dict[str, str]]]:
    """Wall s, CPU s of the whole tree, and the run's ``episodes.csv`` without its wall-clock column."""
    out = folder / f"{scale}-{'warm' if warm else 'cold'}"
    args = [*BRNES_COMMAND, "swarm", "up", "--scale", scale, "--episodes", "2", "--seed", "1", "--no-live"]
    env = {**os.environ, WARM_START_ENV: "1" if warm else "0"}
    c0, t0 = children_cpu(), time.perf_counter()
    proc = subprocess.run([*args, "--out", str(out)], env=env, capture_output=True, text=True, check=False)
    wall, cpu = time.perf_counter() - t0, children_cpu() - c0
    if proc.returncode != 0:
        raise SystemExit(f"swarm up ({'warm' if warm else 'cold'}, {scale}) exited {proc.returncode}: {proc.stderr}")
    rows = [{k: v for k, v in row.items() if k != "wall_s"} for row in read_run(out).episodes]
    return wall, cpu, rows


def one_row(count: int, mother: bool, folder: Path) -> tuple[float, float, list[list[dict[str, str]]]]:
    """Wall s and CPU s of ``count`` small 1-episode swarms started one after another, and their episodes."""
    c0, t0 = children_cpu(), time.perf_counter()
    episodes = []
    for i in range(count):
        out = folder / f"{'mother' if mother else 'fresh'}-{i}"
        args = ["--scale", "small", "--framework", "brnes", "--episodes", "1", "--seed", str(i + 1)]
        with LocalSwarm(out, args, mother=mother) as swarm:
            swarm.start_agents()
            code = swarm.wait(timeout=600)
        if code != 0:
            raise SystemExit(f"swarm {i} of the row ({'mother' if mother else 'fresh zygotes'}) exited {code}")
        episodes.append([{k: v for k, v in row.items() if k != "wall_s"} for row in read_run(out).episodes])
    close_mothers()  # its CPU counts once it is reaped, and the next row with a mother starts its own
    return time.perf_counter() - t0, children_cpu() - c0, episodes


def rows_in_a_row(count: int, repeat: int, folder: Path, progress: JobProgress) -> bool:
    """Print the in-a-row table; false if the two ways' episodes differ."""
    print(f"\n{count} small swarms in a row, from one process")
    print(f"{'zygotes':<26}{'wall s':>10}{'CPU s':>10}{'wall s/swarm':>14}{'CPU s/swarm':>13}", flush=True)
    runs: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    episodes: dict[bool, list[list[dict[str, str]]]] = {}
    for r in range(repeat):
        for mother in (True, False) if r % 2 == 0 else (False, True):
            wall, cpu, episodes[mother] = one_row(count, mother, folder / f"row{r}")
            runs[mother].append((wall, cpu))
            progress.advance(f"row {'mother' if mother else 'fresh'}")
    if episodes[True] != episodes[False]:
        print("the swarms' episodes differ with and without the mother", file=sys.stderr)
        return False
    for mother, label in ((True, "forks of one warm mother"), (False, "a new interpreter each")):
        wall, cpu = min(w for w, _ in runs[mother]), min(c for _, c in runs[mother])
        print(f"{label:<26}{wall:>10.2f}{cpu:>10.2f}{wall / count:>14.2f}{cpu / count:>13.2f}", flush=True)
    return True


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=None, help="runs of each kind per scale; the best (3; 1 quick)")
    parser.add_argument("--scales", default="small,medium,large", help="comma-separated scales")
    parser.add_argument("--in-a-row", type=int, default=None, help="swarms of each row from one process (4; 2 quick)")
    parser.add_argument("--quick", action="store_true", help="the small scale once, and rows of 2 swarms")
    args = parser.parse_args()
    scales = ["small"] if args.quick else [s.strip() for s in args.scales.split(",") if s.strip()]
    repeat = args.repeat or (1 if args.quick else 3)
    in_a_row = args.in_a_row or (2 if args.quick else 4)
    if in_a_row < 1 or repeat < 1:
        parser.error("--repeat and --in-a-row: at least 1")
    expected = sum(RECORDED_S.get(s, 20.0) * repeat for s in scales) + IN_A_ROW_S * in_a_row * repeat
    print(
        f"{len(scales)} scales x {repeat} warm and cold runs each, then {repeat} x 2 rows of {in_a_row} swarms;"
        f" expected about {duration(expected)}",
        flush=True,
    )
    columns = (("scale", 8), ("warm wall s", 12), ("cold wall s", 12), ("ratio", 7))
    columns += (("warm CPU s", 12), ("cold CPU s", 12), ("ratio", 7))
    head = "".join(f"{name:<{width}}" if name == "scale" else f"{name:>{width}}" for name, width in columns)
    with stop_signals(), tempfile.TemporaryDirectory(prefix="brnes-startup-") as tmp:
        try:
            print(head, flush=True)
            with JobProgress("startup", (len(scales) + 1) * repeat * 2) as progress:
                for scale in scales:
                    runs: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
                    episodes: dict[bool, list[dict[str, str]]] = {}
                    for r in range(repeat):
                        for warm in (True, False) if r % 2 == 0 else (False, True):
                            wall, cpu, episodes[warm] = one_run(scale, warm, Path(tmp) / str(r))
                            runs[warm].append((wall, cpu))
                            progress.advance(f"{scale} {'warm' if warm else 'cold'}")
                    if episodes[True] != episodes[False]:
                        print(f"{scale}: the warm and the cold run's episodes differ", file=sys.stderr)
                        return 1
                    (ww, wc), (cw, cc) = (
                        (min(w for w, _ in runs[k]), min(c for _, c in runs[k])) for k in (True, False)
                    )
                    print(
                        f"{scale:<8}{ww:>12.2f}{cw:>12.2f}{cw / ww:>7.2f}{wc:>12.2f}{cc:>12.2f}{cc / wc:>7.2f}",
                        flush=True,
                    )
                if not rows_in_a_row(in_a_row, repeat, Path(tmp), progress):
                    return 1
        except KeyboardInterrupt:
            print("interrupted: the rows above are the scales measured", file=sys.stderr, flush=True)
            return 130
    print("the same episodes, warm or cold (checked per scale), with or without the mother; ratio: cold / warm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
