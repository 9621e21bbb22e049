"""deploy/make_certs.sh: a CA that stays where it was made, and one bundle per identity (its own
certificate, its CA copy, its Zenoh client config) that verifies against it; kept across runs,
nothing secret readable by others, nothing of one identity in another's bundle."""

from __future__ import annotations

import re
import stat
import subprocess
from pathlib import Path

import zenoh

from tests.deploy.conftest import DEPLOY, make_secrets

VEHICLE = {
    "sim",
    "camera",
    "enhance",
    "mpc",
    "cerebellum",
    "heuristic_vlm",
    "link_emu",
    "recorder",
    "diag",
    "operator",
    "mavlink_bridge",
    "ros2_bridge",
    "foxglove_live",
    "sonar",
}
SHORE = {"brain_gateway", "heuristic_vlm", "link_emu", "recorder", "operator"}


def openssl(*args: str) -> str:
    return subprocess.run(["openssl", *args], capture_output=True, text=True, check=True).stdout


def test_each_identity_gets_its_own_certificate_that_chains_to_the_ca(tmp_path: Path) -> None:
    s = make_secrets(tmp_path / "s", 17447, 17448)
    for side, ids in (("vehicle", VEHICLE), ("shore", SHORE)):
        assert {p.name for p in (s.deployed / side).iterdir()} == ids | {"router"}
        for name in [*ids, "router"]:
            b = s.bundle(side, name)
            pem = b / ("router.pem" if name == "router" else "cert.pem")
            assert (b / "ca.pem").read_bytes() == (s.root / "ca" / "ca.pem").read_bytes()
            assert openssl("verify", "-CAfile", str(b / "ca.pem"), str(pem)).strip().endswith("OK")
            assert f"CN = {side}.{name}" in openssl("x509", "-in", str(pem), "-noout", "-subject")
            assert "CA:FALSE" in openssl(
                "x509", "-in", str(pem), "-noout", "-text"
            )  # rustls refuses a leaf CA
    router = openssl(
        "x509", "-in", str(s.bundle("vehicle", "router") / "router.pem"), "-noout", "-ext", "subjectAltName"
    )
    assert "DNS:vehicle-router" in router and "IP Address:127.0.0.1" in router
    keys = {p.read_bytes() for p in s.deployed.rglob("*.key")}
    assert len(keys) == len(VEHICLE) + len(SHORE) + 2  # no key is shared by two identities


def test_a_bundle_holds_only_its_own_identity_and_its_client_config_points_inside_it(tmp_path: Path) -> None:
    s = make_secrets(tmp_path / "s", 17447, 17448)
    for side, ids in (("vehicle", VEHICLE), ("shore", SHORE)):
        for name in ids:
            b = s.bundle(side, name)
            assert {p.name for p in b.iterdir()} == {"ca.pem", "cert.pem", "cert.key", "zenoh.json5"}
            client = b / "zenoh.json5"
            zenoh.Config.from_file(str(client))
            text = client.read_text()
            paths = set(re.findall(r'"(/[^"]+)"', text))
            assert paths == {str(b / f) for f in ("ca.pem", "cert.pem", "cert.key")}, paths
            assert "enable_mtls: true" in text and "password" not in text
    routers = {p.name for p in s.bundle("vehicle", "router").iterdir()}
    assert routers == {"ca.pem", "router.pem", "router.key"}


def test_the_ca_key_and_nothing_else_secret_is_outside_what_is_deployed(tmp_path: Path) -> None:
    s = make_secrets(tmp_path / "s", 17447, 17448)
    assert {p.name for p in s.root.iterdir()} == {"ca", "deploy"}
    assert {p.name for p in (s.root / "ca").iterdir()} <= {"ca.key", "ca.pem", "ca.srl"}
    assert not list(s.deployed.rglob("ca.key")) and not list(s.deployed.rglob("*users*"))
    ca_key = (s.root / "ca" / "ca.key").read_bytes()
    for p in s.deployed.rglob("*"):
        assert not p.is_file() or ca_key not in p.read_bytes(), p


def test_a_second_run_keeps_the_ca_and_the_certificates(tmp_path: Path) -> None:
    out = tmp_path / "s"
    make_secrets(out, 17447, 17448)
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    make_secrets(out, 17447, 17448)
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert set(before) == set(after)
    for p in before:
        if p.suffix in (".key", ".pem"):
            assert before[p] == after[p], p


def test_the_old_layout_is_moved_and_its_shared_secrets_removed(tmp_path: Path) -> None:
    """Secrets made before per-identity bundles: the CA is kept, shared keys and passwords go."""
    out = tmp_path / "s"
    out.mkdir()
    subprocess.run(
        [
            "openssl",
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-keyout",
            str(out / "ca.key"),
            "-out",
            str(out / "ca.pem"),
            "-days",
            "2",
            "-subj",
            "/CN=old-ca",
            "-addext",
            "basicConstraints=critical,CA:TRUE",
            "-addext",
            "keyUsage=critical,keyCertSign,cRLSign",
        ],
        check=True,
        capture_output=True,
    )
    old_ca = (out / "ca.pem").read_bytes()
    (out / "vehicle").mkdir()
    for name in ("vehicle-users.txt", "vehicle.key", "link.pem", "vehicle/mpc.json5"):
        (out / name).write_text("old secret\n")
    make_secrets(out, 17447, 17448)
    assert (out / "ca" / "ca.pem").read_bytes() == old_ca
    assert {p.name for p in out.iterdir()} == {"ca", "deploy"}
    issuer = openssl("x509", "-in", str(out / "deploy" / "vehicle" / "mpc" / "cert.pem"), "-noout", "-issuer")
    assert "CN = old-ca" in issuer  # the new bundles are signed by the kept CA


def test_secrets_are_not_world_readable_and_the_ca_is_the_owners_alone(tmp_path: Path) -> None:
    s = make_secrets(tmp_path / "s", 17447, 17448)
    for p in [s.root, *s.root.rglob("*")]:
        mode = p.stat().st_mode
        assert not mode & stat.S_IROTH and not mode & stat.S_IWOTH, f"{p} is world-accessible"
    for p in (s.root / "ca").iterdir():
        assert not p.stat().st_mode & (stat.S_IRGRP | stat.S_IWGRP), f"{p} is readable by the group"
    # A repo checkout never holds them: the default output folder is git-ignored by name.
    assert '/secrets"' in (DEPLOY / "make_certs.sh").read_text()
