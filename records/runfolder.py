"""The run folder: everything needed to rebuild any table or figure of a run later.

Layout::

    config.json     resolved config, seed, command line, package versions, start time
    episodes.csv    one row per episode and agent (brnes.metrics.EPISODE_COLUMNS), appended
                    and flushed as each episode ends
    qtables.npz     final Q-tables (N, S, 4), visit counts, budgets, roles
    heatmaps.npz    final visit counts per agent as (N, H, W) grids
    summary.json    status ("running", "complete", "interrupted" or "failed"), TG, steps

A folder is complete only when ``summary.json`` says ``"status": "complete"``: it is
written last, and every file is written to a temporary name and renamed into place, so a
crash never leaves a truncated file under a final name.
"""

from __future__ import annotations

import csv
import datetime as _dt
import functools
import json
import os
import platform
import shutil
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from brnes.config import RunConfig
from brnes.errors import BrnesError
from brnes.metrics import EPISODE_COLUMNS, EpisodeMetrics, RunTotals
from brnes.records.layout import RunLayout

if TYPE_CHECKING:
    from brnes.simulator import Simulator

STATUS_RUNNING = "running"
STATUS_COMPLETE = "complete"
STATUS_INTERRUPTED = "interrupted"
STATUS_FAILED = "failed"


class RunFolderError(BrnesError):
    """The run folder cannot be created, written or read."""


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode())


def atomic_savez(path: Path, *, compressed: bool = True, **arrays: np.ndarray) -> None:
    """``numpy.savez_compressed`` (or, not ``compressed``, ``numpy.savez``) to ``path``, atomically."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".npz", dir=path.parent)
    os.close(fd)
    try:
        if compressed:
            np.savez_compressed(tmp, **arrays)  # type: ignore[arg-type]
        else:
            np.savez(tmp, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def package_versions() -> dict[str, str]:
    """Versions of Python and of the packages a result depends on (a fresh copy of the process's one reading)."""
    return dict(_package_versions())


@functools.cache
def _package_versions() -> dict[str, str]:
    # Read once per process: each lookup scans sys.path and parses a METADATA file (7 ms a run folder, which a
    # sweep worker creating hundreds of small runs paid every time), and an installed version does not change
    # under a running process.
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for name in ("brnes", "numpy", "numba", "eclipse-zenoh", "msgpack", "typer", "rich"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def expected_bytes(config: RunConfig) -> int:
    """A generous estimate of what a run writes: episode rows, final tables and heatmaps, logs."""
    g = config.grid
    return config.episodes * g.agents * 200 + g.agents * g.cells * 64 + (1 << 20)


def check_writable(path: Path, field: str, *, need: int = 1 << 20) -> None:
    """Fail now, not an hour into a run, if ``path`` cannot be created and written or lacks ``need`` bytes of room.

    ``field`` names the setting that chose ``path`` (e.g. ``"out"``, ``"checkpoint_dir"``), for the error.
    """
    if path.exists() and not path.is_dir():
        raise RunFolderError(f"{path} is a file, not a folder", field=field)
    try:
        path.mkdir(parents=True, exist_ok=True)
        # A probe of its own: several agents may check one checkpoint folder at the same moment.
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-probe-") as probe:
            probe.write(b"0" * 4096)
            probe.flush()
        free = shutil.disk_usage(path).free
    except OSError as e:
        raise RunFolderError(f"cannot write to {path}: {e.strerror or e}", field=field) from e
    if free < need:
        why = f"only {free / 1e6:.2f} MB free on {path}; this run needs about {need / 1e6:.1f} MB"
        raise RunFolderError(why, field=field)


def failed_before_first_episode(path: Path) -> bool:
    """Whether ``path`` holds a run that failed or was interrupted before its first episode: not a run to keep.

    Such a folder (a start that failed: agents that never came, a stop while they joined) holds
    nothing to resume or report, so the next attempt may take the folder over.
    """
    layout = RunLayout(Path(path))
    try:
        summary = json.loads(layout.summary.read_text())
        with layout.episodes.open(newline="") as f:
            has_rows = next(csv.DictReader(f), None) is not None
    except FileNotFoundError:
        return False
    except (OSError, ValueError):
        return False  # damaged: nothing to judge by, so it is kept as it is
    return (
        isinstance(summary, dict)
        and summary.get("status") in (STATUS_FAILED, STATUS_INTERRUPTED)
        and summary.get("episodes") == 0
        and not has_rows
    )


def check_new_run(path: Path, hint: str = "choose another folder") -> None:
    """Fail if ``path`` already holds a run (one that failed before its first episode does not count)."""
    if RunLayout(Path(path)).config.exists() and not failed_before_first_episode(path):
        raise RunFolderError(f"{path} already holds a run; {hint}", field="out")


def clear_failed_start(path: Path) -> None:
    """Remove what a run that failed before its first episode left in ``path``, so a new run starts clean there.

    Nothing else is touched: a folder that holds a real run (or no run) is left as it is.
    """
    if not failed_before_first_episode(path):
        return
    layout = RunLayout(Path(path))
    for file in (layout.summary, layout.episodes, layout.qtables, layout.heatmaps, layout.events, layout.env_state):
        file.unlink(missing_ok=True)
    for folder in (layout.logs, layout.agents, layout.creds, layout.guests):
        shutil.rmtree(folder, ignore_errors=True)
    layout.config.unlink(missing_ok=True)  # last: until it goes, the folder still reads as the failed run


def check_resumable(path: Path) -> RunRecord:
    """The run in ``path`` read back, if there is something to resume; else a plain :class:`RunFolderError`."""
    path = Path(path)
    if not RunLayout(path).config.exists():
        raise RunFolderError(f"{path} holds no run: nothing to resume (start a new run there instead)", field="resume")
    if failed_before_first_episode(path):
        status = json.loads(RunLayout(path).summary.read_text()).get("status")
        ended = "was interrupted" if status == STATUS_INTERRUPTED else "failed"
        why = f"nothing to resume in {path}: its run {ended} before its first episode"
        raise RunFolderError(f"{why}; start it anew instead, in the same folder", field="resume")
    run = read_run(path)
    if run.complete:
        raise RunFolderError(f"the run in {path} is complete; nothing to resume", field="resume")
    return run


class RunFolder:
    """Writes one run's folder; open it with :meth:`create`, close it with :meth:`finish`."""

    def __init__(self, path: Path, csv_file: TextIO) -> None:
        self.path = path
        self._csv_file = csv_file
        self._writer = csv.DictWriter(csv_file, fieldnames=list(EPISODE_COLUMNS))

    @classmethod
    def create(
        cls, path: Path, config: RunConfig, command: list[str], extra: dict[str, Any] | None = None
    ) -> RunFolder:
        """Create the folder (it must not hold a run already) and write ``config.json``.

        Fails at once, before any learning, when the folder cannot be written.
        """
        path = Path(path)
        check_new_run(path)
        check_writable(path, "out", need=expected_bytes(config))
        clear_failed_start(path)
        meta: dict[str, Any] = {
            "config": config.to_dict(),
            "seed": config.seed,
            "command": command,
            "versions": package_versions(),
            "started": _now(),
        }
        if extra:
            meta.update(extra)
        atomic_write_json(RunLayout(path).config, meta)
        atomic_write_json(RunLayout(path).summary, {"status": STATUS_RUNNING, "started": meta["started"]})
        f = RunLayout(path).episodes.open("w", newline="")
        folder = cls(path, f)
        folder._writer.writeheader()
        f.flush()
        return folder

    @classmethod
    def reopen(cls, path: Path, csv_bytes: int) -> RunFolder:
        """Open a run folder again to go on appending, cut back to ``csv_bytes`` of ``episodes.csv``.

        What lies past that point (an episode half written when the writer died) goes, so
        a resumed run has no gap and no duplicate.
        """
        path = Path(path)
        csv_path = RunLayout(path).episodes
        try:
            size = csv_path.stat().st_size
            if size < csv_bytes:
                why = f"{csv_path} is shorter ({size} bytes) than when its last episode was recorded ({csv_bytes})"
                raise RunFolderError(why, field="resume")
            f = csv_path.open("r+", newline="")
            f.truncate(csv_bytes)
            f.seek(csv_bytes)
        except OSError as e:
            raise RunFolderError(f"cannot reopen {csv_path}: {e.strerror or e}", field="resume") from e
        meta = {"status": STATUS_RUNNING, "resumed": _now()}
        atomic_write_json(RunLayout(path).summary, meta)
        return cls(path, f)

    @property
    def csv_bytes(self) -> int:
        """Bytes of ``episodes.csv`` written so far (flushed)."""
        return self._csv_file.tell()

    def append(self, metrics: Iterable[EpisodeMetrics]) -> None:
        """Append episodes to ``episodes.csv`` and flush, so a crash keeps them."""
        for m in metrics:
            self._writer.writerows(m.rows())
        self._csv_file.flush()

    def finish_simulation(
        self, status: str, sim: Simulator, extra: dict[str, Any] | None = None, totals: RunTotals | None = None
    ) -> None:
        """:meth:`finish` with what an in-process simulator learned and measured (``extra``: more summary fields).

        ``totals``: the totals of the episodes this folder recorded, if they are not the simulator's own
        (an interrupted run's last episode can be counted by the simulator and never recorded).
        """
        self.finish_record(status, SimulationRecord.of(sim, [], extra or {}), totals=totals)

    def finish_record(self, status: str, record: SimulationRecord, totals: RunTotals | None = None) -> None:
        """:meth:`finish` with a run's :class:`SimulationRecord` (its episodes are appended by the caller)."""
        g = record.config.grid
        self.finish(
            extra=record.summary,
            status=status,
            totals=record.totals if totals is None else totals,
            q=record.q,
            visits=record.visits,
            ask_budget=record.ask_budget,
            give_budget=record.give_budget,
            roles=record.roles,
            grid_shape=(g.height, g.width),
        )

    def finish(
        self,
        *,
        status: str,
        totals: RunTotals,
        q: np.ndarray,
        visits: np.ndarray,
        ask_budget: np.ndarray,
        give_budget: np.ndarray,
        roles: list[str],
        grid_shape: tuple[int, int],
        extra: dict[str, Any] | None = None,
    ) -> None:
        """Write the final tables, heatmaps and the summary (last, so it marks completion)."""
        self._csv_file.close()
        h, w = grid_shape
        atomic_savez(
            RunLayout(self.path).qtables,
            q=q,
            visits=visits,
            ask_budget=ask_budget,
            give_budget=give_budget,
            roles=np.array(roles),
        )
        atomic_savez(RunLayout(self.path).heatmaps, visits=visits.reshape(visits.shape[0], h, w), roles=np.array(roles))
        summary: dict[str, Any] = {
            "status": status,
            "finished": _now(),
            "episodes": totals.episodes,
            "tg_seconds": totals.wall_s,
            "env_steps": totals.env_steps,
            "agent_steps": totals.agent_steps,
            "roles": roles,
        }
        if extra:
            summary.update(extra)
        atomic_write_json(RunLayout(self.path).summary, summary)


@dataclass(frozen=True)
class SimulationRecord:
    """Everything an in-process run leaves, held in memory: what a sweep's worker hands back for its driver to write.

    A worker (a local process, or a task on another machine) needs no access to the sweep's
    folder: :func:`write_simulation` writes the same run folder ``brnes sim`` writes.
    """

    config: RunConfig
    episodes: list[EpisodeMetrics]
    totals: RunTotals
    q: np.ndarray
    visits: np.ndarray
    ask_budget: np.ndarray
    give_budget: np.ndarray
    roles: list[str]
    summary: dict[str, Any]
    """More fields for ``summary.json`` (compiling, where the run ran)."""

    @classmethod
    def of(cls, sim: Simulator, episodes: list[EpisodeMetrics], summary: dict[str, Any]) -> SimulationRecord:
        """What ``sim`` learned and measured over ``episodes``."""
        st = sim.state
        return cls(
            config=sim.config,
            episodes=episodes,
            totals=sim.totals,
            q=st.q,
            visits=st.visits,
            ask_budget=st.ask_budget,
            give_budget=st.give_budget,
            roles=list(sim.roles),
            summary=summary,
        )


def write_simulation(path: Path, record: SimulationRecord, command: list[str], extra: dict[str, Any]) -> None:
    """Write ``record`` as a complete run folder at ``path`` (``extra``: more ``config.json`` fields); summary last."""
    folder = RunFolder.create(path, record.config, command, extra=extra)
    folder.append(record.episodes)
    folder.finish_record(STATUS_COMPLETE, record)


@dataclass
class RunRecord:
    """A run folder read back."""

    path: Path
    meta: dict[str, Any]
    summary: dict[str, Any]
    episodes: list[dict[str, str]]

    @property
    def config(self) -> RunConfig:
        """The run's resolved config."""
        return RunConfig.from_dict(self.meta["config"])

    @property
    def complete(self) -> bool:
        """Whether the run finished normally."""
        return self.summary.get("status") == STATUS_COMPLETE

    def qtables(self) -> dict[str, np.ndarray]:
        """Contents of ``qtables.npz``."""
        with np.load(RunLayout(self.path).qtables) as z:
            return {k: z[k] for k in z.files}


def read_run(path: Path) -> RunRecord:
    """Read a run folder; clear errors for anything missing or malformed."""
    path = Path(path)
    try:
        meta = json.loads(RunLayout(path).config.read_text())
        summary = json.loads(RunLayout(path).summary.read_text())
        with RunLayout(path).episodes.open(newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError as e:
        raise RunFolderError(f"{path}: not a run folder ({Path(e.filename).name} missing)") from e
    except json.JSONDecodeError as e:
        raise RunFolderError(f"{path}: malformed JSON ({e})") from e
    return RunRecord(path=path, meta=meta, summary=summary, episodes=rows)
