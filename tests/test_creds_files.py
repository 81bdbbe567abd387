"""Credentials on disk: ``brnes creds`` never writes through a link, nor into a folder others may write to.

A participant's folder is often one it was handed (a shared mount, a folder made by a script):
a ``ca.pem`` there that is a symbolic link must be replaced, not followed (following it let
``brnes creds`` overwrite any file its user can write, with a certificate); and a folder whose
group or everyone may write to it lets them swap the key or the certificate, so it is refused
before anything is written.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from swarmkit import BRNES

from brnes.daemons import security


@pytest.fixture
def authority(tmp_path: Path) -> Path:
    folder = tmp_path / "ca"
    security.create_authority(folder)
    return folder


def test_a_ca_pem_that_is_a_link_is_replaced_and_its_target_left_alone(tmp_path, authority):
    target = tmp_path / "precious.txt"
    target.write_text("not a certificate\n")
    out = tmp_path / "creds-3"
    out.mkdir(mode=0o700)
    (out / security.CA_CERT).symlink_to(target)

    creds = security.issue(authority, "agent-3", out)

    assert target.read_text() == "not a certificate\n"  # the link's target is untouched ...
    assert not creds.ca.is_symlink()  # ... the link itself replaced by a file of its own
    assert creds.ca.read_bytes() == (authority / security.CA_CERT).read_bytes()
    assert creds.ca.stat().st_mode & 0o777 == 0o644
    security.load(out, "agent-3")  # and the folder is whole


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o702], ids=["0777", "0770", "0702"])
def test_a_folder_others_may_write_to_is_refused_before_anything_is_written(tmp_path, authority, mode):
    out = tmp_path / "shared"
    out.mkdir()
    os.chmod(out, mode)  # chmod, not mkdir's mode: the umask would clear the bits
    with pytest.raises(security.CredentialError, match=f"{out} has mode {mode:04o}.*chmod 700 {out}"):
        security.issue(authority, "agent-5", out)
    assert list(out.iterdir()) == []


def test_a_new_authority_in_a_world_writable_folder_is_refused(tmp_path):
    folder = tmp_path / "ca"
    folder.mkdir()
    os.chmod(folder, 0o777)
    with pytest.raises(security.CredentialError, match="mode 0777"):
        security.create_authority(folder)
    assert list(folder.iterdir()) == []


def test_brnes_creds_says_so_in_one_line(tmp_path, authority):
    out = tmp_path / "shared"
    out.mkdir()
    os.chmod(out, 0o777)
    r = subprocess.run(
        [*BRNES, "creds", str(authority), "--id", "5", "--out", str(out)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 1, r  # the CLI's exit code for every user error
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"credentials folder {out} has mode 0777" in lines[0] and f"chmod 700 {out}" in lines[0]
    assert list(out.iterdir()) == []
