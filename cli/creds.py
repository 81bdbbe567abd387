"""``brnes creds``: a participant's credentials, issued by a swarm's certificate authority."""

from __future__ import annotations

from pathlib import Path

from brnes.cli import display
from brnes.daemons import security


def issue_creds(authority: Path, agent: int | None, name: str | None, out: Path | None, new: bool) -> int:
    """``brnes creds``: credentials for one participant, in a folder of their own to carry to its machine."""
    who = security.agent_name(agent) if agent is not None else security.check_name(str(name))
    if new:
        security.create_authority(authority)
    elif not (authority / security.CA_KEY).exists():
        raise security.CredentialError(
            f"{authority}: no authority here ({security.CA_KEY} missing); pass --new to create one"
        )
    dest = out or Path(f"creds-{who}")
    creds = security.issue(authority, who, dest)
    display.console.print(
        f"credentials for [bold]{who}[/] in {dest}: {creds.cert.name}, {creds.key.name} (secret), {creds.ca.name}",
        highlight=False,
    )
    if agent is not None:  # the id says which: agents are 0..N-1 of an N-agent swarm, guests N..N+guests-1
        join = f"--id {agent} --creds {dest} --swarm <swarm> --connect tls/<environment host>:<port>"
        display.console.print(
            f"  as an agent (ids 0..N-1 of an N-agent swarm):\n    brnes agent {join}\n"
            f"  as a guest (ids N..N+guests-1), e.g. a rogue:\n    brnes rogue {join}",
            highlight=False,
            soft_wrap=True,  # commands to paste: never broken across lines
        )
    return 0
