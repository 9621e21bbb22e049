"""Helpers for tests that run real processes over a real Zenoh router on loopback."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from shared.bus import ZenohBus
from shared.config import BusConfig

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def unique_prefix() -> str:
    return "t" + uuid.uuid4().hex[:8]


@dataclass
class Router:
    endpoint: str
    proc: subprocess.Popen[bytes]

    def stop(self) -> int:
        try:
            return stop_process(self.proc)
        finally:
            if self.proc.stdout is not None:
                self.proc.stdout.close()


def start_router(port: int | None = None, extra: Sequence[str] = ()) -> Router:
    port = port or free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.router", "--listen", endpoint, *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        cwd=REPO,
    )
    deadline = time.monotonic() + 20
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if b"ROUTER_READY" in line:
            os.set_blocking(proc.stdout.fileno(), False)
            return Router(endpoint, proc)
    proc.kill()
    raise RuntimeError("router did not start")


def stop_process(proc: subprocess.Popen[bytes], sig: int = signal.SIGINT, timeout_s: float = 15.0) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
            raise AssertionError(f"process {proc.args} did not stop within {timeout_s} s") from None
    return proc.returncode


def bus_config(router: Router, prefix: str, vehicle: str = "auv0") -> BusConfig:
    return BusConfig(connect=(router.endpoint,), key_prefix=prefix, vehicle_id=vehicle)


def service_args(router: Router, prefix: str, vehicle: str = "auv0") -> list[str]:
    return [
        "--set",
        f'bus.connect=["{router.endpoint}"]',
        "--set",
        f'bus.key_prefix="{prefix}"',
        "--set",
        f'bus.vehicle_id="{vehicle}"',
        "--set",
        "metrics_port=0",
    ]


@dataclass
class ServiceProc:
    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path
    metrics_port: int | None = None
    extra: dict[str, str] = field(default_factory=dict)
    log_file: IO[bytes] | None = None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def metrics(self) -> str:
        assert self.metrics_port, f"{self.name} serves no metrics"
        with urllib.request.urlopen(f"http://127.0.0.1:{self.metrics_port}/metrics", timeout=5) as r:
            return str(r.read().decode())

    def stop(self, sig: int = signal.SIGINT) -> int:
        try:
            return stop_process(self.proc, sig)
        finally:
            self.close_log()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        self.close_log()

    def close_log(self) -> None:
        if self.log_file is not None and not self.log_file.closed:
            self.log_file.close()


def start_service(
    module: str,
    router: Router,
    prefix: str,
    tmp: Path,
    args: Sequence[str] = (),
    vehicle: str = "auv0",
    wait_token: str | None = None,
    env: dict[str, str] | None = None,
    timeout_s: float = 30.0,
) -> ServiceProc:
    """Start `python -m <module>` against the router; ready when its health token appears."""
    name = wait_token or module.rsplit(".", 1)[-1]
    log_path = tmp / f"{name}-{uuid.uuid4().hex[:6]}.log"
    fh = open(log_path, "wb")  # noqa: SIM115 - kept open for the child's lifetime
    proc = subprocess.Popen(
        [sys.executable, "-m", module, *service_args(router, prefix, vehicle), *args],
        stdout=fh,
        stderr=subprocess.STDOUT,
        cwd=REPO,
        env={**os.environ, **(env or {})},
    )
    sp = ServiceProc(name, proc, log_path, log_file=fh)
    try:
        wait_ready(sp, router, prefix, vehicle, timeout_s)
    except BaseException:
        sp.kill()
        raise
    return sp


def wait_ready(sp: ServiceProc, router: Router, prefix: str, vehicle: str, timeout_s: float) -> None:
    with ZenohBus.open(bus_config(router, prefix, vehicle)) as bus:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if sp.proc.poll() is not None:
                raise AssertionError(f"{sp.name} exited with {sp.proc.returncode}:\n{sp.log()[-3000:]}")
            if sp.name in bus.alive_services(0.5):
                break
            time.sleep(0.1)
        else:
            sp.proc.kill()
            raise AssertionError(f"{sp.name} not ready within {timeout_s} s:\n{sp.log()[-3000:]}")
    # The "starting" line carries the config (metrics_port 0 = pick one) and then the port picked.
    ports = [int(p) for p in re.findall(r'"metrics_port": (\d+)', sp.log()) if p != "0"]
    sp.metrics_port = ports[-1] if ports else None


def metric_value(text: str, name: str, **labels: str) -> float:
    """Sum of the samples of `name` whose labels include `labels` (Prometheus text format)."""
    total = 0.0
    for line in text.splitlines():
        if not line.startswith(name):
            continue
        m = re.match(r"([a-zA-Z_:][\w:]*)(\{(.*)\})?\s+(\S+)", line)
        if not m or m.group(1) != name:
            continue
        got = dict(re.findall(r'(\w+)="((?:[^"\\]|\\.)*)"', m.group(3) or ""))
        if all(got.get(k) == v for k, v in labels.items()):
            total += float(m.group(4))
    return total
