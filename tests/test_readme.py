"""Every shell example of the README, run as written (issue 12, item 3): the README cannot drift.

Each fenced ``bash`` block is parsed into command lines (``#`` lines skipped, trailing comments
stripped and kept as the line's claim) and every line runs through a real ``bash -c`` in a fresh
copy of the repository (``clone``), with the test's own virtual environment as ``.venv`` and
first on ``PATH``. So that the whole file takes minutes, not hours, each command is first shrunk
by these mechanical rules, and by nothing else:

- ``--episodes N`` becomes ``--episodes min(N, EPISODES)``; ``brnes sim``/``swarm up``/``env``
  without ``--episodes`` get ``--episodes EPISODES`` (``--scale`` is kept);
- ``brnes bench paper [--quick]`` gets ``--episodes EPISODES --seeds 1`` (its inference swarms
  play no more episodes than that);
- ``python benchmarks/X.py`` gets ``--quick``, and ``--episodes EPISODES`` and ``--seeds 1`` where
  the script has those options;
- addresses: ``10.0.0.1:7447``, ``0.0.0.0:7447`` and ``127.0.0.1:7447`` become
  ``127.0.0.1:<a free port of the block>``, ``10.0.0.N:0`` becomes ``127.0.0.1:0``;
- an ``--id 0`` line in a block with a ``brnes env`` stands for every agent (its comment says
  "one such line each"): it runs once per id 0..N-1, with ``0`` and a ``-0`` suffix replaced;
- ``.venv/bin/pytest ...`` gets ``--collect-only -q`` (this file is part of that suite);
- ``python3 -m venv .venv`` is dropped (``.venv`` is this test's venv, made by ``.ci/run`` with
  the README's own line) and ``.venv/bin/pip install -e SPEC`` becomes a check that every
  requirement of SPEC (dependencies and extras, from ``pyproject.toml``) is installed;
- ``.ci/run`` (it deletes this venv and runs the whole suite, this test included) is checked by
  ``bash -n`` and by its install line being the README's;
- a lint or type-check command (``.venv/bin/ruff ...``, ``.ci/typecheck``) is checked to be one of
  ``.ci/run``'s own lines, which run it on this tree right after the suite (run here as well, mypy
  on a fresh clone was a minute of the suite for a verdict ``.ci/run`` gives anyway);
- ``--web`` and ``--serve`` lines get ``--port 0`` (any free port); a ``report --serve`` line runs
  in the background until its page answers, then gets Ctrl-C (exit 0);
- ``docker ...`` lines are skipped here: ``docker/ci.sh`` (run by ``.ci/run``) builds that
  Dockerfile and runs that compose file with podman, and checks the run folder.

Swarms: a block whose lines join a running swarm (``rogue``, ``spy``, ``watch``) gets one: the
block's own ``brnes swarm up`` if it has one, else a ``brnes swarm up`` the test starts (the
README says "with brnes swarm up going in one terminal"), in the background with
``--episodes BACKGROUND_EPISODES``, stopped with Ctrl-C (SIGINT, exit 130) once every guest
joined and the live view printed a line. A block with a ``brnes env`` runs it and its agents in
the background, the ``watch`` in the foreground, and expects all of them to end by themselves.

Each command must exit 0 (130 where the test stops it by design), and every ``runs/...`` folder a
command names (``--out`` or its comment) must exist afterwards, complete where it is a run. A
command no rule knows fails the test: extend the rules here with the README.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import pytest

from brnes.records.events import ENV_UP, GUEST, read_events

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
VENV = ROOT / ".venv" if (ROOT / ".venv" / "bin" / "python").exists() else Path(sys.executable).parents[1]
EPISODES = 2
BACKGROUND_EPISODES = 100_000  # a swarm that guests join runs until the test stops it
TIMEOUT = 900.0  # per command: a bound against hangs, never a pass/fail figure
AGENTS = {"small": 5, "medium": 10, "large": 20}
STOPPED = 130  # a process stopped with Ctrl-C


# -- the README's examples -------------------------------------------------------------------


@dataclass(frozen=True)
class Line:
    """One command line of a fenced block, as written (comment stripped) and its comment."""

    number: int
    command: str
    comment: str


@dataclass(frozen=True)
class Block:
    """One fenced block of the README."""

    lang: str
    number: int
    lines: tuple[Line, ...]

    @property
    def id(self) -> str:
        first = self.lines[0].command.split()[:3] if self.lines else []
        return f"L{self.number}-" + "-".join(re.sub(r"[^\w.]", "", w) for w in first)


def split_comment(text: str) -> tuple[str, str]:
    """``text`` without its shell comment (a ``#`` that starts a word outside quotes), and the comment."""
    quote = ""
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or text[i - 1].isspace()):
            return text[:i].rstrip(), text[i + 1 :].strip()
    return text.rstrip(), ""


def readme_blocks(text: str) -> list[Block]:
    """Every fenced block of ``text`` with its language."""
    blocks, lang, start, lines = [], None, 0, []
    for number, raw in enumerate(text.splitlines(), 1):
        fence = re.match(r"^```(\w*)\s*$", raw)
        if fence and lang is None:
            lang, start, lines = fence.group(1), number, []
        elif fence:
            blocks.append(Block(lang, start, tuple(lines)))
            lang = None
        elif lang is not None:
            command, comment = (raw, "") if lang != "bash" else split_comment(raw)
            if lang != "bash" or command.strip():
                lines.append(Line(number, command.strip() if lang == "bash" else raw, comment))
    return blocks


BLOCKS = readme_blocks(README.read_text())
SHELL = [b for b in BLOCKS if b.lang == "bash"]
PYTHON = [b for b in BLOCKS if b.lang == "python"]


# -- the shrink rules ------------------------------------------------------------------------

GUEST_COMMANDS = ("brnes rogue", "brnes spy", "brnes watch")


def words(command: str) -> list[str]:
    return shlex.split(command)


def option(command: str, flag: str) -> str | None:
    w = words(command)
    return w[w.index(flag) + 1] if flag in w[:-1] else None


def brnes(command: str) -> str:
    """``command``'s brnes subcommand (``"sim"``, ``"swarm up"``, ``"bench paper"``), or ``""``."""
    w = words(command)
    if not w or Path(w[0]).name != "brnes":
        return ""
    return " ".join(w[1:3]) if w[1:2] in (["swarm"], ["bench"]) else (w[1] if len(w) > 1 else "")


def shrink(command: str, port: int, *, background: bool = False) -> str:
    """``command`` after the module docstring's rules (not the set-up, pytest and .ci ones)."""
    addresses = {
        r"\b(10\.0\.0\.1|0\.0\.0\.0|127\.0\.0\.1):7447\b": f"127.0.0.1:{port}",
        r"\b10\.0\.0\.\d+:0\b": "127.0.0.1:0",
    }
    for pattern, new in addresses.items():
        command = re.sub(pattern, new, command)
    sub = brnes(command)
    episodes = BACKGROUND_EPISODES if background else EPISODES
    if sub in ("sim", "swarm up", "env", "bench paper", "sweep"):
        if "--episodes" in words(command):
            command = re.sub(r"--episodes (\d+)", lambda m: f"--episodes {min(int(m.group(1)), episodes)}", command)
            if background:
                command = re.sub(r"--episodes \d+", f"--episodes {episodes}", command)
        else:
            command += f" --episodes {episodes}"
    if ("--web" in words(command) or "--serve" in words(command)) and "--port" not in words(command):
        command += " --port 0"  # any free port: the README's 8765 may be taken on a machine running tests
    if sub in ("bench paper", "sweep") and "--seeds" not in words(command):
        command += " --seeds 1"
    bench = re.match(r"^(\.venv/bin/)?python3? (benchmarks/\w+\.py)\b", command)
    if bench and "--quick" not in command:
        command += " --quick"
    if bench and "--episodes" not in words(command) and takes(bench.group(2), "--episodes"):
        command += f" --episodes {EPISODES}"
    if bench and "--seeds" not in words(command) and takes(bench.group(2), "--seeds"):
        command += " --seeds 1"
    return command


def takes(script: str, flag: str) -> bool:
    """Whether the benchmark ``script`` has the option ``flag`` (its own argument parser says so)."""
    path = ROOT / script
    return path.exists() and re.search(rf'add_argument\(\s*"{re.escape(flag)}"', path.read_text()) is not None


def for_every_agent(command: str, agents: int) -> list[str]:
    """An ``--id 0`` line of a multi-machine block, once per agent id."""
    if option(command, "--id") != "0":
        return [command]
    return [re.sub(r"(--id |-)0\b", rf"\g<1>{k}", command) for k in range(agents)]


def agents_of(command: str) -> int:
    """How many agents a ``brnes env`` line's run has."""
    if option(command, "--agents"):
        return int(option(command, "--agents") or 0)
    return AGENTS[option(command, "--scale") or "small"]


def kind(block: Block) -> str:
    """How the test runs ``block``: a name of one of the runners below; a block no rule knows raises."""
    commands = [line.command for line in block.lines]
    subs = {brnes(c) for c in commands}
    if all(c.startswith("docker ") for c in commands):
        return "docker"
    if any("python3 -m venv" in c for c in commands):
        return "setup"
    if "env" in subs:
        return "machines"
    if any(c.startswith(GUEST_COMMANDS) for c in commands):
        return "guests"
    if any(serves(c) for c in commands):
        return "serve"
    for c in commands:
        if not known_foreground(c):
            raise AssertionError(
                f"README line {block.number}+: no rule of tests/test_readme.py knows how to run {c!r}; add one"
            )
    return "foreground"


def serves(command: str) -> bool:
    """Whether ``command`` serves a dashboard until Ctrl-C (``brnes report --serve``)."""
    return brnes(command) == "report" and "--serve" in words(command)


def known_foreground(command: str) -> bool:
    if brnes(command) in ("sim", "swarm up", "bench paper", "report", "creds", "sweep"):
        return True
    if re.match(r"^(\.venv/bin/)?python3? benchmarks/\w+\.py\b", command):
        return True
    if command in ("source .venv/bin/activate", ".ci/run"):
        return True
    parts = [p.strip() for p in command.split("&&")]
    return all(re.match(r"^(\.venv/bin/(pytest|ruff|mypy)\b|\.ci/typecheck$)", p) for p in parts)


# -- running ---------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_clone(dest: Path) -> Path:
    """A fresh copy of the repository's files (tracked and new, not ignored), with this test's venv as ``.venv``."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        check=False,
    )
    if listed.returncode == 0:
        files = [f for f in listed.stdout.decode().split("\0") if f]
    else:  # no git (a source archive): everything but what a run or an install leaves
        skip = {".venv", ".git", "runs", "__pycache__", ".mypy_cache", ".ruff_cache", ".pytest_cache"}
        files = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file() and not skip & set(p.parts)]
    for name in files:
        if (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    (dest / ".venv").symlink_to(VENV)
    return dest


def shell_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{VENV / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(VENV)
    env.pop("PYTHONPATH", None)
    return env


def run(clone: Path, command: str, expect: tuple[int, ...] = (0,)) -> str:
    """Run ``command`` in a shell in ``clone``; its exit code must be in ``expect``; returns its output.

    In a process group of its own, so that a hang is ended whole (workers included) at ``TIMEOUT``.
    """
    proc = subprocess.Popen(
        ["bash", "-c", command],
        cwd=clone,
        env=shell_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        process_group=0,
    )
    try:
        output, _ = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        output, _ = proc.communicate()
        raise AssertionError(f"{command!r} still ran after {TIMEOUT:.0f} s (a hang):\n{output[-3000:]}") from None
    assert proc.returncode in expect, f"{command!r} exited {proc.returncode}:\n{output[-3000:]}"
    return output


class Background:
    """Processes of one block in the background (each its own process group); every one is stopped at the end."""

    def __init__(self, clone: Path) -> None:
        self.clone = clone
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.logs: dict[int, Path] = {}

    def start(self, command: str) -> subprocess.Popen[str]:
        log = self.clone / f".background-{len(self.procs)}.log"
        with log.open("w") as f:
            proc = subprocess.Popen(
                ["bash", "-c", f"exec {command}"],
                cwd=self.clone,
                env=shell_env(),
                stdout=f,
                stderr=subprocess.STDOUT,
                text=True,
                process_group=0,
            )
        self.procs[command] = proc
        self.logs[proc.pid] = log
        return proc

    def output(self, proc: subprocess.Popen[str]) -> str:
        return self.logs[proc.pid].read_text()

    def finish(self, command: str, expect: tuple[int, ...], timeout: float = TIMEOUT) -> None:
        proc = self.procs[command]
        try:
            code: int | None = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            code = None
        assert code in expect, f"{command!r} exited {code}:\n{self.output(proc)[-3000:]}"

    def interrupt(self, command: str) -> None:
        """Ctrl-C, as a user stops it: exit 130 (or 0, for commands whose normal end Ctrl-C is)."""
        self.procs[command].send_signal(signal.SIGINT)
        self.finish(command, (STOPPED, 0), timeout=120)

    def wait_for(self, what: str, ready: Callable[[], bool], timeout: float = 300.0) -> None:
        """Wait until ``ready()``; fail at once if a process fails first, or after ``timeout`` (a hang, not a figure)."""
        end = time.monotonic() + timeout
        while not ready():
            for command, proc in self.procs.items():
                if proc.poll() is not None and proc.returncode != 0:
                    raise AssertionError(
                        f"{command!r} exited {proc.returncode} while waiting for {what}:\n{self.output(proc)[-3000:]}"
                    )
            assert time.monotonic() < end, f"no {what} after {timeout:.0f} s"
            time.sleep(0.5)

    def __enter__(self) -> Background:
        return self

    def __exit__(self, *exc: object) -> None:
        # Ctrl-C first: a swarm up stops its children (in groups of their own) only when it is let to.
        running = [proc for proc in reversed(self.procs.values()) if proc.poll() is None]
        for proc in running:
            proc.send_signal(signal.SIGINT)
        for proc in running:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()


def started(events: Path) -> Callable[[], bool]:
    """Whether the environment writing ``events`` is up."""
    return lambda: any(e["event"] == ENV_UP for e in read_events(events))


def check_outputs(clone: Path, line: Line, command: str, status: str | None = "complete") -> None:
    """Every ``runs/...`` folder the command names in ``--out`` or its comment exists (a run: with ``status``)."""
    named = re.findall(r"\b(runs/[\w.-]+(?:/[\w.-]+)*)", line.comment)
    out = option(command, "--out")
    for path in [*named, *([out] if out else [])]:
        folder = clone / path
        assert folder.exists(), f"README line {line.number}: {line.command!r} says it writes {path}; it does not"
        summary = folder / "summary.json"
        sub = brnes(command)
        if path == out and sub in ("sim", "swarm up", "env", "spy") and status is not None:
            assert summary.exists(), f"{path}: no summary.json"
            assert json.loads(summary.read_text())["status"] == status, summary.read_text()
        if path == out and sub == "rogue":
            assert (folder / "rogue.json").exists()
        if path == out and sub == "spy":
            assert (folder / "spy.csv").read_text().count("\n") >= 2  # a header and an episode
        if path == out and sub == "creds":
            assert sorted(p.suffix for p in folder.iterdir()) == [".key", ".pem", ".pem"], list(folder.iterdir())


def run_foreground(clone: Path, line: Line, command: str) -> None:
    """One command to completion, then its outputs; the README's stated folders and reports checked."""
    if command == ".ci/run":
        run(clone, "bash -n .ci/run")
        ci = (clone / ".ci" / "run").read_text()
        test_cmd = re.search(r'^TEST_CMD="(.*)"$', ci, re.M)
        assert test_cmd and test_cmd.group(1) in README.read_text(), "the README's test command is not .ci/run's"
        return
    parts = []
    for part in (p.strip() for p in command.split("&&")):
        if part == "python3 -m venv .venv":
            continue  # .venv is this test's venv, made by .ci/run with this very line
        install = re.match(r"^\.venv/bin/pip install -e '?\.(\[(\w+)\])?'?$", part)
        if install:
            check_installed(install.group(2))
            continue
        if re.match(r"^\.venv/bin/pytest\b", part):
            part += " --collect-only -q -p no:cacheprovider"
        if re.match(r"^(\.venv/bin/ruff\b|\.ci/typecheck$)", part):
            ci_lines = (ROOT / ".ci" / "run").read_text().splitlines()
            assert part in ci_lines, (
                f"README line {line.number}: {part!r} is not a line of .ci/run, which runs the lint"
            )
            continue
        parts.append(part)
    if not parts:
        return
    shrunk = shrink(" && ".join(parts), free_port())
    output = run(clone, shrunk)
    check_outputs(clone, line, shrunk)
    sub = brnes(shrunk)
    if sub == "sim" and not option(shrunk, "--out"):
        assert list((clone / "runs").glob("sim-*/summary.json")), "brnes sim without --out wrote no runs/sim-* folder"
    if sub == "bench paper":
        out = option(shrunk, "--out") or ("runs/paper-quick" if "--quick" in shrunk else "runs/paper")
        assert (clone / out / "report.md").exists(), output[-2000:]
    if sub == "sweep":
        assert "already done" in output and re.search(r"ran \d+ runs", output), output[-2000:]
    if sub == "report" and (clone / words(shrunk)[2] / "sweep.json").exists():
        folder = clone / words(shrunk)[2]
        assert (folder / "sweep.md").exists() and list(folder.glob("sweep_*.png")), output[-2000:]
    elif sub == "report":
        folder = clone / words(shrunk)[2]
        assert (folder / "report.md").exists()
        assert list(folder.glob("*.png")), f"brnes report drew no figure in {folder}:\n{output[-2000:]}"
    if sub == "creds" and option(shrunk, "--id") is not None:
        # The hint it prints must be a command that works for the id it issued (agent or guest).
        assert f"--id {option(shrunk, '--id')} --creds {option(shrunk, '--out')}" in output, output


def check_installed(extra: str | None) -> None:
    """Every requirement of ``pip install -e .[extra]`` is installed in this venv."""
    from packaging.requirements import Requirement

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    wanted = [*project["dependencies"], *(project["optional-dependencies"][extra] if extra else [])]
    for text in wanted:
        req = Requirement(text)
        try:
            version = metadata.version(req.name)
        except metadata.PackageNotFoundError:
            raise AssertionError(f"{req.name} (pip install -e .[{extra or ''}]) is not installed") from None
        assert req.specifier.contains(version, prereleases=True), (req, version)


def run_guests(clone: Path, block: Block) -> None:
    """Guests (rogue, spy, watch) joining a running swarm: the block's own ``swarm up``, or one the test starts."""
    port = free_port()
    serving = [line for line in block.lines if brnes(line.command) == "swarm up"]
    assert len(serving) <= 1, "one swarm per block"
    # Without one in the block: "with brnes swarm up going in one terminal", the default swarm on this machine.
    swarm_line = serving[0] if serving else Line(block.number, "brnes swarm up --out runs/for-guests", "")
    swarm_cmd = shrink(swarm_line.command, port, background=True)
    secure = "--secure" in words(swarm_cmd)
    swarm_cmd += f" --no-live --listen {'tls' if secure else 'tcp'}/127.0.0.1:{port}"
    if option(swarm_cmd, "--out") is None:
        swarm_cmd += " --out runs/swarm-of-the-block"
    events = clone / str(option(swarm_cmd, "--out")) / "events.jsonl"
    with Background(clone) as bg:
        bg.start(swarm_cmd)
        bg.wait_for(f"the swarm's env-up ({swarm_cmd})", started(events))
        guests, watchers = [], []
        for line in block.lines:
            if line is swarm_line:
                continue
            command = shrink(line.command, port)
            if serves(command):
                serve_then_stop(clone, command)  # e.g. report --serve of a run made by an earlier line
                continue
            if not line.command.startswith(GUEST_COMMANDS):
                run_foreground(clone, line, command)  # e.g. brnes creds: a guest's credentials first
                continue
            proc = bg.start(command)
            (watchers if brnes(command) == "watch" else guests).append((line, command, proc))
        n = len(guests)
        bg.wait_for(f"{n} guests in the swarm", lambda: sum(e["event"] == GUEST for e in read_events(events)) >= n)
        for _, _, proc in watchers:
            bg.wait_for("a line of the live view", lambda proc=proc: "episodes" in bg.output(proc))
        for _, command, _ in guests:
            if brnes(command) == "spy" and option(command, "--out"):  # "spy.csv ... has it per episode"
                csv = clone / str(option(command, "--out")) / "spy.csv"
                bg.wait_for("an episode in spy.csv", lambda csv=csv: csv.exists() and csv.read_text().count("\n") >= 2)
        for line, command, _ in guests + watchers:
            bg.interrupt(command)
            check_outputs(clone, line, command, status=None)
        bg.interrupt(swarm_cmd)
        check_outputs(clone, swarm_line, swarm_cmd, status="interrupted")


def run_serve(clone: Path, block: Block) -> None:
    """Foreground lines in turn; a ``report --serve`` in the background, its page fetched, then Ctrl-C (exit 0)."""
    for line in block.lines:
        command = shrink(line.command, 0)
        if serves(command):
            serve_then_stop(clone, command)
        else:
            run_foreground(clone, line, command)


def serve_then_stop(clone: Path, command: str) -> None:
    """A ``report --serve`` (it serves until Ctrl-C) in the background: its page fetched, then Ctrl-C (exit 0)."""
    with Background(clone) as bg:
        proc = bg.start(command)
        bg.wait_for("the dashboard's address", lambda proc=proc: "dashboard" in bg.output(proc))
        url = re.search(r"http://\S+/", bg.output(proc))
        assert url, bg.output(proc)
        with urllib.request.urlopen(url.group(0) + "api/state", timeout=30) as r:
            assert json.loads(r.read())["source"] == "record"
        bg.interrupt(command)


def run_machines(clone: Path, block: Block) -> None:
    """An environment, its agents and a live view as on separate machines: all on loopback, each its own process."""
    port = free_port()
    env_lines = [line for line in block.lines if brnes(line.command) == "env"]
    assert len(env_lines) == 1, "one environment per block"
    agents = agents_of(env_lines[0].command)
    with Background(clone) as bg:
        workers: list[tuple[Line, str]] = []
        for line in block.lines:
            for command in (shrink(c, port) for c in for_every_agent(line.command, agents)):
                sub = brnes(command)
                if sub == "env":
                    bg.start(command)
                    bg.wait_for(
                        "the environment's env-up", started(clone / str(option(command, "--out")) / "events.jsonl")
                    )
                    workers.append((line, command))
                elif sub == "agent":
                    bg.start(command)
                    workers.append((line, command))
                elif sub == "watch":
                    assert workers, "a watch line before its environment"
                    output = run(clone, command)  # it ends when the run ends
                    assert f"/{EPISODES} episodes" in output, output
                elif known_foreground(command):
                    run_foreground(clone, line, command)
                else:
                    raise AssertionError(f"README line {line.number}: no rule runs {line.command!r} here")
        for line, command in workers:
            bg.finish(command, (0,))
            check_outputs(clone, line, command)


def run_python(clone: Path, block: Block) -> None:
    code = re.sub(r"episodes=\d+", f"episodes={EPISODES}", "\n".join(line.command for line in block.lines))
    # -P: the installed package, not the clone's copy of the same files, whose new paths would
    # miss the kernel cache and compile every kernel again (~10 s) for a two-episode example.
    run(clone, f"python -P -c {shlex.quote(code)}")


# -- the tests -------------------------------------------------------------------------------

SLOW_KINDS = ("guests", "machines")


def _param(block: Block) -> object:
    try:
        how = kind(block)
    except AssertionError:
        how = "unknown"
    heavy = any(
        brnes(line.command) in ("swarm up", "bench paper") or "benchmarks/" in line.command for line in block.lines
    )
    marks = [pytest.mark.slow] if how in SLOW_KINDS or heavy else []
    return pytest.param(block, id=block.id, marks=marks)


def test_the_readme_has_shell_examples_and_the_test_knows_every_one():
    assert len(SHELL) >= 8 and PYTHON
    for block in SHELL:
        kind(block)  # raises, naming the line, for a command no rule knows


@pytest.mark.parametrize("block", [_param(b) for b in SHELL])
def test_a_readme_shell_block_runs_as_written(block: Block, tmp_path: Path):
    how = kind(block)
    if how == "docker":
        pytest.skip("a container engine's job: docker/ci.sh (in .ci/run) builds this image and runs this compose file")
    clone = make_clone(tmp_path / "clone")
    if how == "guests":
        run_guests(clone, block)
    elif how == "machines":
        run_machines(clone, block)
    elif how == "serve":
        run_serve(clone, block)
    else:
        for line in block.lines:
            run_foreground(clone, line, line.command)


@pytest.mark.parametrize("block", [pytest.param(b, id=b.id) for b in PYTHON])
def test_a_readme_python_example_runs(block: Block, tmp_path: Path):
    run_python(make_clone(tmp_path / "clone"), block)


def test_the_shrink_rules_do_what_the_docstring_says():
    assert shrink("brnes sim --episodes 300 --seed 1", 1) == f"brnes sim --episodes {EPISODES} --seed 1"
    assert shrink("brnes sim", 1) == f"brnes sim --episodes {EPISODES}"
    assert shrink("brnes bench paper --quick", 1) == f"brnes bench paper --quick --episodes {EPISODES} --seeds 1"
    assert shrink("python benchmarks/ledger.py", 1) == f"python benchmarks/ledger.py --quick --episodes {EPISODES}"
    assert shrink("python benchmarks/soak.py", 1) == "python benchmarks/soak.py --quick"  # it has no --episodes
    # An option written over several lines counts too (the formatter wraps a long help text).
    sharing = f"python benchmarks/sharing.py --quick --episodes {EPISODES} --seeds 1"
    assert shrink("python benchmarks/sharing.py", 1) == sharing
    defences = f"python benchmarks/defences.py --quick --episodes {EPISODES} --seeds 1"
    assert shrink("python benchmarks/defences.py", 1) == defences
    typed = f"python benchmarks/defences.py --seeds 2 --quick --episodes {EPISODES}"  # seeds given: kept
    assert shrink("python benchmarks/defences.py --seeds 2", 1) == typed
    assert shrink("brnes watch --connect tcp/10.0.0.1:7447 --listen tcp/10.0.0.2:0", 99) == (
        "brnes watch --connect tcp/127.0.0.1:99 --listen tcp/127.0.0.1:0"
    )
    assert (
        shrink("brnes swarm up --episodes 100", 1, background=True)
        == f"brnes swarm up --episodes {BACKGROUND_EPISODES}"
    )
    assert for_every_agent("brnes creds ca --id 0 --out creds-0", 2) == [
        "brnes creds ca --id 0 --out creds-0",
        "brnes creds ca --id 1 --out creds-1",
    ]
    assert split_comment("brnes sim   # small scale, 1000 episodes") == ("brnes sim", "small scale, 1000 episodes")
    assert split_comment("pip install -e '.[test]#x'") == ("pip install -e '.[test]#x'", "")
    with pytest.raises(AssertionError, match="no rule"):
        kind(Block("bash", 1, (Line(2, "make everything", ""),)))


def test_the_readmes_sweep_spec_is_the_example_file():
    toml = [b for b in BLOCKS if b.lang == "toml"]
    assert len(toml) == 1, "one TOML block: the sweep spec of examples/sweep.toml"
    assert "\n".join(line.command for line in toml[0].lines) == (ROOT / "examples" / "sweep.toml").read_text().strip()
