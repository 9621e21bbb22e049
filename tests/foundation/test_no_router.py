"""Every service started with no router reachable: it serves its metrics (and the model server its
HTTP API), says it is waiting for the router, and stops at once on SIGTERM (shared/runtime.py)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.support import REPO, free_port

pytestmark = pytest.mark.integration

SERVICES = [
    "sim",
    "camera",
    "enhance",
    "mpc",
    "cerebellum",
    "brain_gateway",
    "heuristic_vlm",
    "link_emu",
    "recorder",
    "diag",
]
STOP_WITHIN_S = 2.0


def log_records(path: Path) -> list[dict]:
    out = []
    for line in path.read_text(errors="replace").splitlines():
        if line.startswith("{"):
            try:
                out.append(json.loads(line))
            except ValueError:
                pass  # a line being written
    return out


def get(url: str) -> str:
    with urllib.request.urlopen(url, timeout=5) as r:
        return str(r.read().decode())


def test_without_a_router_every_service_serves_says_it_waits_and_stops_on_sigterm(tmp_path: Path) -> None:
    nowhere = f"tcp/127.0.0.1:{free_port()}"  # nothing listens there
    procs: dict[str, tuple[subprocess.Popen[bytes], Path]] = {}
    try:
        for name in SERVICES:  # all at once: they only import and wait
            log = tmp_path / f"{name}.log"
            args = ["--set", f'bus.connect=["{nowhere}"]', "--set", "metrics_port=0"]
            if name == "heuristic_vlm":
                args += ["--set", "port=0"]
            with log.open("wb") as fh:
                procs[name] = (
                    subprocess.Popen(
                        [sys.executable, "-m", f"services.{name}", *args],
                        cwd=REPO,
                        stdout=fh,
                        stderr=subprocess.STDOUT,
                    ),
                    log,
                )
        deadline = time.monotonic() + 120
        waiting: dict[str, list[dict]] = {}
        while len(waiting) < len(procs) and time.monotonic() < deadline:
            for name, (proc, log) in procs.items():
                assert proc.poll() is None, (
                    f"{name} exited with {proc.returncode}:\n{log.read_text()[-2000:]}"
                )
                recs = log_records(log)
                if name not in waiting and any(r["msg"] == "waiting for the router" for r in recs):
                    waiting[name] = recs
            time.sleep(0.2)
        assert set(waiting) == set(procs), f"never said it waits for the router: {set(procs) - set(waiting)}"
        for name, recs in waiting.items():
            said = next(r for r in recs if r["msg"] == "waiting for the router")
            assert said["connect"] == [nowhere], said
            port = next(r["metrics_port"] for r in recs if r["msg"] == "starting")
            text = get(f"http://127.0.0.1:{port}/metrics")
            assert f'uvla_service_up{{uvla_service="{name}"}} 1.0' in text.splitlines(), name
        vlm = next(r for r in waiting["heuristic_vlm"] if r["msg"] == "listening")
        models = json.loads(get(f"http://127.0.0.1:{vlm['http_port']}/v1/models"))
        assert models["data"][0]["id"] == "uvla-heuristic"  # the brains can reach the model already
        for name, (proc, log) in procs.items():  # one at a time, so each has the CPU it needs to exit
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            try:
                code = proc.wait(STOP_WITHIN_S)
            except subprocess.TimeoutExpired:
                raise AssertionError(
                    f"{name} ignored SIGTERM for {STOP_WITHIN_S} s:\n{log.read_text()[-2000:]}"
                ) from None
            assert code == 0, f"{name} exited {code} after {time.monotonic() - t0:.2f} s"
            assert any(r["msg"] == "stopped while waiting for the router" for r in log_records(log)), name
    finally:
        for proc, _ in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)


def test_the_model_server_port_is_taken_is_a_config_error_even_without_a_router(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "services.heuristic_vlm",
                "--set",
                f"port={port}",
                "--set",
                f'bus.connect=["tcp/127.0.0.1:{free_port()}"]',
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert r.returncode == 2 and re.search(r"cannot listen on 127\.0\.0\.1:\d+", r.stderr), r.stderr[-2000:]
