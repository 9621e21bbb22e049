"""Fixtures for the deployment tests: secrets from deploy/make_certs.sh, routers from deploy/zenoh."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support import REPO, free_port, stop_process

DEPLOY = REPO / "deploy"
MOUNT = "/etc/uvla/secrets"  # where the committed configs expect the secrets


@dataclass
class Secrets:
    root: Path  # what make_certs.sh wrote: ca/ (stays on the certificate machine) and deploy/
    vehicle_endpoint: str
    shore_endpoint: str

    @property
    def deployed(self) -> Path:
        """What is deployed: deploy/<side>/<identity>/ bundles, mounted at MOUNT in the configs."""
        return self.root / "deploy"

    def bundle(self, side: str, identity: str) -> Path:
        return self.deployed / side / identity

    def client(self, side: str, identity: str) -> Path:
        return self.bundle(side, identity) / "zenoh.json5"


def make_secrets(
    out: Path,
    vehicle_port: int,
    shore_port: int,
    timeout_ms: int = 1500,
    vehicles: str = "",
    vehicle_endpoint: str = "",
) -> Secrets:
    """Runs the real deploy/make_certs.sh into `out`, with endpoints on loopback (`vehicles`: a fleet's
    ids, VEHICLES; `vehicle_endpoint` may hold {v} for each vehicle's router)."""
    v_ep, s_ep = vehicle_endpoint or f"tls/localhost:{vehicle_port}", f"tls/localhost:{shore_port}"
    env = dict(
        os.environ,
        UVLA_SECRETS_MOUNT=str(out / "deploy"),
        VEHICLE_ROUTER_ENDPOINT=v_ep,
        SHORE_ROUTER_ENDPOINT=s_ep,
        CONNECT_TIMEOUT_MS=str(timeout_ms),
        VEHICLES=vehicles,
    )
    subprocess.run(
        ["bash", str(DEPLOY / "make_certs.sh"), str(out)], env=env, check=True, capture_output=True
    )
    return Secrets(out, v_ep, s_ep)


def router_config_for(template: Path, secrets: Path, out: Path) -> Path:
    """The committed router config with its secrets folder moved to where the test wrote them
    (`secrets`: the deployed folder, Secrets.deployed)."""
    text = template.read_text()
    assert MOUNT in text, f"{template} does not read its secrets from {MOUNT}"
    out.write_text(text.replace(MOUNT, str(secrets)))
    return out


class RouterProc:
    def __init__(self, config: Path, listen: str, log: Path) -> None:
        self.log_path = log
        self._log = log.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.router", "--config", str(config), "--listen", listen],
            stdout=self._log,
            stderr=subprocess.STDOUT,
            cwd=REPO,
        )
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if b"ROUTER_READY" in log.read_bytes():
                return
            if self.proc.poll() is not None:
                break
            time.sleep(0.05)
        self.stop()
        raise RuntimeError(f"router with {config} did not start:\n{log.read_text(errors='replace')}")

    def stop(self) -> int:
        try:
            return stop_process(self.proc)
        finally:
            self._log.close()


@pytest.fixture(scope="module")
def secure_routers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Secrets]:
    """A vehicle and a shore router from deploy/zenoh/{vehicle,shore}.json5 with fresh secrets."""
    tmp = tmp_path_factory.mktemp("secure")
    v_port, s_port = free_port(), free_port()
    secrets = make_secrets(tmp / "secrets", v_port, s_port)
    routers = []
    try:
        for side, port in (("vehicle", v_port), ("shore", s_port)):
            cfg = router_config_for(
                DEPLOY / "zenoh" / f"{side}.json5", secrets.deployed, tmp / f"{side}.json5"
            )
            routers.append(RouterProc(cfg, f"tls/127.0.0.1:{port}", tmp / f"{side}-router.log"))
        yield secrets
    finally:
        for r in routers:
            r.stop()
