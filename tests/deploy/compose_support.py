"""Reading the compose files the way the tools do: the installed Compose schema, `docker-compose
config` for interpolation and merging, and the repo's console scripts for the commands."""

from __future__ import annotations

import functools
import importlib.metadata
import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import yaml

from tests.support import REPO

DEPLOY = REPO / "deploy"
COMPOSE_FILES = {
    "full": DEPLOY / "compose.yaml",
    "vehicle": DEPLOY / "vehicle" / "compose.yaml",
    "shore": DEPLOY / "shore" / "compose.yaml",
}
UVLA_PREFIX = "UVLA_"


def docker_compose() -> str:
    exe = shutil.which("docker-compose")
    assert exe, "docker-compose is not installed (Debian package docker-compose; .ci/run installs it)"
    return exe


@functools.cache
def compose_schema() -> dict[str, Any]:
    """The Compose Specification schema shipped with the installed docker-compose."""
    exe = docker_compose()
    first = Path(exe).read_text(errors="replace").splitlines()[0]
    python = first[2:].strip() if first.startswith("#!") else "python3"
    out = subprocess.run(
        [*python.split(), "-c", "import compose.config, os; print(os.path.dirname(compose.config.__file__))"],
        capture_output=True,
        text=True,
        check=True,
    )
    path = Path(out.stdout.strip()) / "compose_spec.json"
    return json.loads(path.read_text())  # type: ignore[no-any-return]


def resolved(file: Path, env_file: Path | None = None, env: dict[str, str] | None = None) -> dict[str, Any]:
    """`docker-compose config`: the file validated, interpolated and with paths made absolute."""
    cmd = [docker_compose(), "--project-directory", str(file.parent), "-f", str(file)]
    if env_file is not None:
        cmd += ["--env-file", str(env_file)]
    # Only the variables a test sets: the developer's own UVLA_* or COMPOSE_* must not leak in.
    base = {k: v for k, v in os.environ.items() if not k.startswith(("UVLA_", "COMPOSE_", "DASHSCOPE"))}
    proc = subprocess.run(
        [*cmd, "config"], capture_output=True, text=True, env={**base, **(env or {})}, cwd=REPO
    )
    assert proc.returncode == 0, f"docker-compose config {file} failed:\n{proc.stderr}"
    return yaml.safe_load(proc.stdout)  # type: ignore[no-any-return]


@functools.cache
def console_scripts() -> dict[str, str]:
    """name -> 'module:function' for the installed underwater-vla distribution."""
    dist = importlib.metadata.distribution("underwater-vla")
    return {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}


def is_uvla(service: dict[str, Any]) -> bool:
    return "build" in service or str(service.get("image", "")).startswith("uvla")


def container_to_host(service: dict[str, Any], path: str) -> Path | None:
    """Where a path inside the container comes from, through the service's bind mounts."""
    best: tuple[int, Path] | None = None
    for vol in service.get("volumes", []):
        if isinstance(vol, str):
            parts = vol.split(":")
            src, dst = parts[0], parts[1]
            kind = "bind" if src.startswith(("/", ".")) else "volume"
        else:
            src, dst, kind = vol.get("source", ""), vol["target"], vol.get("type", "volume")
        if kind != "bind":
            continue
        if path == dst or path.startswith(dst.rstrip("/") + "/"):
            if best is None or len(dst) > best[0]:
                best = (len(dst), Path(src) / os.path.relpath(path, dst))
    return best[1] if best else None


def env_of(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(e.split("=", 1) for e in env)
    return {k: "" if v is None else str(v) for k, v in env.items()}
