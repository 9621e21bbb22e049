"""systemd units of the vehicle's services (deploy/systemd): every service of the vehicle compose
file has one, and `systemd-analyze verify` accepts them with this venv's console scripts."""

from __future__ import annotations

import configparser
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.deploy.compose_support import COMPOSE_FILES, console_scripts, is_uvla
from tests.support import REPO

UNITS = REPO / "deploy" / "systemd"
INSTALLED_BIN = "/opt/uvla/venv/bin/"


def unit(path: Path) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(interpolation=None, strict=False)
    cp.optionxform = str  # type: ignore[assignment,method-assign]
    cp.read_string(path.read_text())
    return cp


def target_services() -> list[str]:
    wants = unit(UNITS / "uvla-vehicle.target")["Unit"]["Wants"].split()
    assert "uvla-router.service" in wants
    return sorted(w[len("uvla@") : -len(".service")] for w in wants if w.startswith("uvla@"))


def test_the_target_starts_every_vehicle_service_of_the_compose_file() -> None:
    compose = yaml.safe_load(COMPOSE_FILES["vehicle"].read_text())
    vehicle = sorted(n for n, s in compose["services"].items() if is_uvla(s))
    assert target_services() == vehicle


def test_each_instance_runs_a_console_script_with_an_existing_config() -> None:
    svc = unit(UNITS / "uvla@.service")["Service"]
    exec_start = svc["ExecStart"]
    assert exec_start.startswith(INSTALLED_BIN + "%i ")
    scripts = console_scripts()
    for name in target_services():
        assert name in scripts, name
        assert (REPO / "deploy" / "vehicle" / "config" / f"{name}.toml").is_file(), name
    for env_file in UNITS.glob("*.env"):
        assert env_file.stem in target_services(), f"{env_file.name} belongs to no service"
    assert svc["User"] == "uvla" and svc["KillSignal"] == "SIGTERM"
    assert "2" in svc["RestartPreventExitStatus"].split()  # config errors are not retried
    router = unit(UNITS / "uvla-router.service")["Service"]["ExecStart"]
    assert router.split()[0] == INSTALLED_BIN + "router" and "router" in scripts
    assert router.split()[-1] == "/etc/uvla/zenoh/vehicle.json5"


def test_systemd_analyze_verify_accepts_the_units(tmp_path: Path) -> None:
    exe = shutil.which("systemd-analyze")
    assert exe, "systemd-analyze is not installed"
    venv_bin = str(Path(sys.executable).parent) + "/"
    names = []
    for src in [*UNITS.glob("*.service"), *UNITS.glob("*.target")]:
        text = src.read_text().replace(INSTALLED_BIN, venv_bin)
        (tmp_path / src.name).write_text(text)
        names.append(src.name)
    template = (tmp_path / "uvla@.service").read_text()
    instances = []
    for name in target_services():
        (tmp_path / f"uvla@{name}.service").write_text(template)
        instances.append(f"uvla@{name}.service")
    files = [str(tmp_path / n) for n in ["uvla-router.service", "uvla-vehicle.target", *instances]]
    out = subprocess.run(
        [exe, "verify", "--man=no", *files], capture_output=True, text=True, cwd=tmp_path, timeout=60
    )
    ours = [
        line for line in (out.stdout + out.stderr).splitlines() if str(tmp_path) in line or "uvla" in line
    ]
    assert out.returncode == 0 and not ours, "\n".join(ours) or out.stderr
    # The check is real: a unit whose program does not exist is refused.
    (tmp_path / "uvla@nosuch.service").write_text(template)
    bad = subprocess.run(
        [exe, "verify", "--man=no", str(tmp_path / "uvla@nosuch.service")], capture_output=True, text=True
    )
    assert bad.returncode != 0


@pytest.mark.parametrize("name", ["uvla-router.service", "uvla@.service"])
def test_units_are_hardened(name: str) -> None:
    svc = unit(UNITS / name)["Service"]
    for key, value in (("NoNewPrivileges", "true"), ("ProtectSystem", "strict"), ("PrivateTmp", "true")):
        assert svc.get(key) == value, (name, key)


def directives(path: Path, section: str = "Service") -> dict[str, list[str]]:
    """Every value of each key in a section (systemd keys such as BindReadOnlyPaths repeat)."""
    out: dict[str, list[str]] = {}
    current = ""
    for line in path.read_text().splitlines():
        line = line.strip()
        if line.startswith("["):
            current = line.strip("[]")
        elif current == section and "=" in line and not line.startswith("#"):
            k, v = line.split("=", 1)
            out.setdefault(k, []).append(v)
    return out


SECRETS = "/etc/uvla/secrets"


def visible_secrets(d: dict[str, list[str]], instance: str) -> set[str]:
    assert d.get("TemporaryFileSystem") == [f"{SECRETS}:ro"], "the secrets folder must be masked"
    return {b.lstrip("-").replace("%i", instance) for b in d.get("BindReadOnlyPaths", [])}


def test_each_unit_sees_only_its_own_credentials() -> None:
    d = directives(UNITS / "uvla@.service")
    for name in target_services():
        seen = visible_secrets(d, name)
        assert seen == {f"{SECRETS}/vehicle/{name}", f"{SECRETS}/shore/{name}"}, (name, seen)
        # What it reads (its client files) lies inside what it sees.
        env_file = UNITS / f"{name}.env"
        wanted = [d["ExecStart"][0].replace("%i", name).split("bus.zenoh_config_file=")[1]]
        if env_file.exists():
            wanted += [
                line.split("=", 1)[1]
                for line in env_file.read_text().splitlines()
                if "ZENOH_CONFIG_FILE=" in line and not line.startswith("#")
            ]
        for path in wanted:
            assert any(path.startswith(s + "/") for s in seen), (name, path)
    # Only the link emulator has a shore identity, and the optional bind is what makes that work.
    assert any(b.startswith("-") and "/shore/" in b for b in d["BindReadOnlyPaths"])
    router = directives(UNITS / "uvla-router.service")
    assert visible_secrets(router, "") == {f"{SECRETS}/vehicle/router"}
    text = (REPO / "deploy" / "zenoh" / "vehicle.json5").read_text()
    assert f"{SECRETS}/vehicle/router/router.key" in text
