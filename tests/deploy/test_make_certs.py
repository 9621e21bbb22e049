"""deploy/make_certs.sh: a CA, router and client certificates that verify against it, one client
config per user, random passwords kept across runs, and nothing secret readable by others."""

from __future__ import annotations

import re
import stat
import subprocess
from pathlib import Path

import zenoh

from tests.deploy.conftest import make_secrets


def openssl(*args: str) -> str:
    return subprocess.run(["openssl", *args], capture_output=True, text=True, check=True).stdout


def test_certificates_chain_to_the_ca_and_name_their_owner(tmp_path: Path) -> None:
    s = make_secrets(tmp_path / "s", 17447, 17448)
    for name in ("vehicle-router", "shore-router", "vehicle", "shore", "link"):
        pem = s.root / f"{name}.pem"
        assert openssl("verify", "-CAfile", str(s.root / "ca.pem"), str(pem)).strip().endswith("OK")
        assert f"CN = {name}" in openssl("x509", "-in", str(pem), "-noout", "-subject")
        text = openssl("x509", "-in", str(pem), "-noout", "-text")
        assert "CA:FALSE" in text  # rustls refuses a leaf that is its own CA
    router = openssl("x509", "-in", str(s.root / "vehicle-router.pem"), "-noout", "-ext", "subjectAltName")
    assert "DNS:vehicle-router" in router and "IP Address:127.0.0.1" in router


def test_each_user_gets_a_parsable_client_config_and_a_random_password(tmp_path: Path) -> None:
    s = make_secrets(tmp_path / "s", 17447, 17448)
    for side in ("vehicle", "shore"):
        users = dict(line.split(":", 1) for line in (s.root / f"{side}-users.txt").read_text().split())
        assert "link_emu" in users and len(set(users.values())) == len(users)
        for user, pw in users.items():
            assert re.fullmatch(r"[0-9a-f]{32}", pw)
            client = s.client(side, user)
            zenoh.Config.from_file(str(client))
            text = client.read_text()
            assert f'user: "{user}", password: "{pw}"' in text
            cert = "link" if user == "link_emu" else side
            assert f"{s.root}/{cert}.pem" in text and "enable_mtls: true" in text


def test_a_second_run_keeps_the_ca_and_the_passwords(tmp_path: Path) -> None:
    out = tmp_path / "s"
    make_secrets(out, 17447, 17448)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    make_secrets(out, 17447, 17448)
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    for name in ("ca.pem", "ca.key", "vehicle-users.txt", "shore-users.txt", "link.pem"):
        assert before[name] == after[name], name


def test_secrets_are_not_world_readable(tmp_path: Path) -> None:
    s = make_secrets(tmp_path / "s", 17447, 17448)
    for p in [s.root, *s.root.rglob("*")]:
        mode = p.stat().st_mode
        assert not mode & stat.S_IROTH and not mode & stat.S_IWOTH, f"{p} is world-accessible"
    # A repo checkout never holds them: the default output folder is git-ignored by name.
    script = (Path(__file__).resolve().parents[2] / "deploy" / "make_certs.sh").read_text()
    assert '/secrets"' in script
