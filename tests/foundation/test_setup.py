"""The README's set-up is `make test` alone: it installs the Debian packages the tests use (root with
apt-get) or stops before any test with the one command to run; CI runs exactly that."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.support import REPO

FAKE_DEP = "uvla-test-missing-tool"  # a command no machine has, "installed" by the package of that name


def make(*args: str, path_prefix: Path | None = None) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("make")
    assert exe, "make is not installed"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MAKE", "MFLAGS"))}
    if path_prefix is not None:
        env["PATH"] = f"{path_prefix}:{env['PATH']}"
    return subprocess.run(
        [exe, "-s", "-C", str(REPO), *args], capture_output=True, text=True, env=env, timeout=300
    )


def fake_apt_get(bin_dir: Path) -> Path:
    """An apt-get that logs its arguments and 'installs' a package by putting its command on PATH."""
    bin_dir.mkdir()
    apt = bin_dir / "apt-get"
    apt.write_text(
        "#!/bin/sh\n"
        f'echo "$@" >> "{bin_dir}/calls.log"\n'
        'if [ "$1" = install ]; then\n'
        '  for a in "$@"; do case "$a" in -*|install) ;; *)\n'
        f'    printf "#!/bin/sh\\n" > "{bin_dir}/$a"; chmod +x "{bin_dir}/$a";;\n'
        "  esac; done\n"
        "fi\n"
    )
    apt.chmod(0o755)
    return apt


def test_without_a_way_to_install_make_test_stops_before_any_test(tmp_path: Path) -> None:
    # apt-get is where APT_GET points, and nothing is there: make cannot install the missing package.
    r = make(
        "test",
        f"SYSTEM_DEPS={FAKE_DEP}:{FAKE_DEP}",
        f"APT_GET={tmp_path}/no-apt-get",
        "PYTEST_ARGS=tests/foundation/test_config.py",
    )
    assert r.returncode != 0
    assert f"apt-get install -y --no-install-recommends {FAKE_DEP}" in r.stderr, r.stderr
    assert "apt-get update &&" in r.stderr  # one command line that works on a fresh machine
    assert "passed" not in r.stdout + r.stderr and "test session starts" not in r.stdout, "a test ran"


def test_not_root_make_test_stops_with_the_sudo_command(tmp_path: Path) -> None:
    """A real unprivileged user (nobody) with the real apt-get: it cannot install, so it says how."""
    setpriv = shutil.which("setpriv")
    if os.geteuid() == 0:
        assert setpriv, "setpriv (util-linux) is needed to drop to an unprivileged user"
        prefix = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"]
    else:
        prefix = []  # already unprivileged
    exe = shutil.which("make")
    assert exe
    r = subprocess.run(
        [
            *prefix,
            exe,
            "-s",
            "-C",
            str(REPO),
            "test",
            f"SYSTEM_DEPS={FAKE_DEP}:{FAKE_DEP}",
            "PYTEST_ARGS=tests/foundation/test_config.py",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert r.returncode != 0
    assert f"sudo apt-get update && sudo apt-get install -y --no-install-recommends {FAKE_DEP}" in r.stderr, (
        r.stderr
    )
    assert "passed" not in r.stdout + r.stderr, "a test ran"


def test_as_root_with_apt_get_it_installs_only_what_is_missing(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    apt = fake_apt_get(bin_dir)
    args = ("system-deps", f"SYSTEM_DEPS=openssl:openssl {FAKE_DEP}:{FAKE_DEP}", f"APT_GET={apt}")
    first = make(*args, path_prefix=bin_dir)
    calls = bin_dir / "calls.log"
    if os.geteuid() != 0:  # the other branch of the same rule: no root, no install, one command
        assert first.returncode != 0 and f"--no-install-recommends {FAKE_DEP}" in first.stderr
        assert not calls.exists()
        return
    assert first.returncode == 0, first.stdout + first.stderr
    lines = calls.read_text().splitlines()
    assert lines[0].startswith("update") and lines[1].split()[0] == "install"
    assert lines[1].split()[-1] == FAKE_DEP and "openssl" not in lines[1]  # openssl is already there
    second = make(*args, path_prefix=bin_dir)
    assert second.returncode == 0 and calls.read_text().splitlines() == lines  # nothing to do: no apt-get


def test_a_package_that_installs_no_such_command_is_an_error(tmp_path: Path) -> None:
    if os.geteuid() != 0:
        pytest.skip("the install branch runs only as root")
    bin_dir = tmp_path / "bin"
    apt = fake_apt_get(bin_dir)
    r = make("system-deps", f"SYSTEM_DEPS=uvla-not-made:{FAKE_DEP}", f"APT_GET={apt}", path_prefix=bin_dir)
    assert r.returncode != 0 and "uvla-not-made is not on PATH" in r.stderr


def test_ci_is_make_test_and_the_readme_names_what_it_installs() -> None:
    ci = [
        line for line in (REPO / ".ci" / "run").read_text().splitlines() if line and not line.startswith("#")
    ]
    assert ci[-1] == "exec make test" and not any(re.search(r"\b(apt-get|pip) ", line) for line in ci), ci
    makefile = (REPO / "Makefile").read_text()
    deps = re.search(r"^SYSTEM_DEPS \?= ((?:.*\\\n)*.*)$", makefile, re.M)
    assert deps
    packages = {d.split(":")[1] for d in deps.group(1).replace("\\\n", " ").split()}
    assert {"prometheus", "docker-compose", "openssl", "systemd"} <= packages
    two_commands = (REPO / "README.md").read_text().split("## Two commands", 1)[1].split("\n## ", 1)[0]
    for pkg in packages:
        assert f"`{pkg}`" in two_commands, f"README's set-up does not say make test installs {pkg}"
    assert re.search(r"^test: system-deps .*\n\t.*--durations=15", makefile, re.M)
