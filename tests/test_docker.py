"""What the image and the compose files run are valid brnes command lines (``docker/ci.sh`` runs them for real)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
import typer
from swarmkit import BRNES

yaml = pytest.importorskip("yaml")

from brnes.cli.app import app  # noqa: E402
from brnes.cli.options import RunOptions  # noqa: E402
from brnes.daemons.zconf import check_endpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RUN_FIELDS = set(RunOptions.__dataclass_fields__) - {"seed"}


def compose(name: str) -> dict:  # type: ignore[type-arg]
    """A compose file with its ``${VAR:-default}`` variables at their defaults, as compose reads it with none set."""
    text = re.sub(r"\$\{\w+:-([^}]*)\}", r"\1", (ROOT / "docker" / name).read_text())
    return yaml.safe_load(text)  # type: ignore[no-any-return]


COMPOSE = compose("compose.yaml")
SECURE = compose("compose.secure.yaml")


def parse(args: list[str]) -> tuple[str, dict[str, object]]:
    """Parse ``brnes <args>`` exactly as the CLI would, without running it."""
    group = typer.main.get_command(app)
    ctx = group.make_context("brnes", list(args), resilient_parsing=False)
    name, cmd, rest = group.resolve_command(ctx, [*getattr(ctx, "_protected_args", []), *ctx.args])
    sub = cmd.make_context(name, rest, parent=ctx)
    return name, sub.params


@pytest.mark.parametrize("service", sorted(COMPOSE["services"]))
def test_every_compose_command_is_a_valid_brnes_command_line(service):
    args = COMPOSE["services"][service]["command"]
    assert all(isinstance(a, str) for a in args)
    name, params = parse(args)
    assert name in ("router", "env", "agent")
    for endpoint in [*(params.get("connect") or []), *(params.get("listen") or [])]:
        check_endpoint(endpoint, "--connect/--listen")
        assert endpoint.startswith("tcp/")  # Docker has no multicast: explicit tcp endpoints only
    if name == "env":
        RunOptions(**{k: v for k, v in params.items() if k in RUN_FIELDS}).to_config()  # the run options are valid
    if name in ("env", "agent"):
        assert params["swarm"] == "demo"


@pytest.mark.parametrize("service", sorted(SECURE["services"]))
def test_every_secured_compose_command_is_a_valid_brnes_command_line_over_tls_with_its_own_creds(service):
    args = SECURE["services"][service]["command"]
    name, params = parse(args)
    assert name in ("env", "agent") and params["swarm"] == "demo"
    endpoints = [*(params.get("connect") or []), *(params.get("listen") or [])]
    assert endpoints and all(check_endpoint(e, "--connect/--listen").startswith("tls/") for e in endpoints)
    # each container mounts one credentials volume, its own, where --creds points
    (own,) = [v for v in SECURE["services"][service]["volumes"] if v.endswith(":/own:ro")]
    assert own == ("brnes-env:/own:ro" if name == "env" else f"brnes-agent-{params['agent_id']}:/own:ro")
    assert str(params["creds"]) == "/own/creds"


def test_the_compose_variables_default_to_the_documented_run():
    text = (ROOT / "docker" / "compose.yaml").read_text()
    assert "${BRNES_EPISODES:-200}" in text and "${BRNES_RUNS:-../runs}:/runs" in text
    assert parse(COMPOSE["services"]["env"]["command"])[1]["episodes"] == 200


def test_the_compose_file_has_a_router_an_environment_and_distinct_agents():
    services = COMPOSE["services"]
    ids = [parse(s["command"])[1]["agent_id"] for s in services.values() if s["command"][0] == "agent"]
    assert "router" in services and "env" in services
    env_params = parse(services["env"]["command"])[1]
    agents = RunOptions(**{k: v for k, v in env_params.items() if k in RUN_FIELDS}).to_config().grid.agents
    assert sorted(ids) == list(range(agents))


def test_a_bad_command_line_is_caught_by_the_parser():
    with pytest.raises(Exception, match="No such option"):
        parse(["agent", "--id", "0", "--bogus"])


def test_the_dockerfile_installs_brnes_and_its_warm_up_runs(tmp_path):
    text = (ROOT / "docker" / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["brnes"]' in text and "pip install ." in text
    # every package folder of pyproject's package-dir goes into the image
    import tomllib

    folders = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"].values())
    assert folders >= {"brnes", "cli", "daemons", "records", "experiments"}
    for folder in folders:
        assert f"COPY {folder} ./{folder}" in text
    # the command the image runs at build time, run here (with our own --out)
    line = next(line for line in text.splitlines() if "brnes sim" in line)
    args = line.split("brnes", 1)[1].split(">")[0].split()
    args[args.index("--out") + 1] = str(tmp_path / "warm-up")
    r = subprocess.run([*BRNES, *args], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_ci_runs_the_container_script_and_it_parses():
    assert "\ndocker/ci.sh\n" in (ROOT / ".ci" / "run").read_text()  # the image built and both swarms run, in CI
    script = ROOT / "docker" / "ci.sh"
    r = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    text = script.read_text()
    for name in ("compose.yaml", "compose.secure.yaml", "check_run.py"):
        assert name in text and (ROOT / "docker" / name).exists()
