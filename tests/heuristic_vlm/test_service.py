"""The heuristic_vlm service as a real process: config, liveliness, HTTP, metrics, clean exit."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from shared.messages import SubTask
from shared.vlm.brains import Executor, Planner
from shared.vlm.client import VlmClient, VlmError
from shared.vlm.config import VlmConfig
from tests.support import REPO, Router, free_port, metric_value, start_service
from tests.vlm.helpers import MISSION, synthetic_view

pytestmark = pytest.mark.integration


def test_service_process_serves_both_brains(router: Router, prefix: str, tmp_path: Path) -> None:
    port = free_port()
    sp = start_service(
        "services.heuristic_vlm",
        router,
        prefix,
        tmp_path,
        args=["-c", str(REPO / "deploy/local/heuristic_vlm.toml"), "--set", f"port={port}"],
    )
    try:
        cfg = VlmConfig(base_url=f"http://127.0.0.1:{port}/v1", stream="on")
        with VlmClient(cfg, env={}) as client:
            plan, res = Planner(client).plan(MISSION, synthetic_view([(40, 100, 230), (150, 175, 150)]), "")
            assert len(plan.sub_tasks) == 3 and res.reasoning
            reply, _ = Executor(client).decide(
                MISSION,
                plan.sub_tasks[0],
                0,
                plan.sub_tasks,
                [],
                "depth 1.5 m",
                synthetic_view([(140, 180, 220)]),
            )
            assert "pillar" in reply.reasoning
        text = sp.metrics()
        assert metric_value(text, "uvla_heuristic_vlm_requests_total", role="planner", status="200") == 1
        assert metric_value(text, "uvla_heuristic_vlm_requests_total", role="executor", status="200") == 1
        assert '"listening"' in sp.log() and str(port) in sp.log()
    finally:
        assert sp.stop() == 0
    with VlmClient(VlmConfig(base_url=f"http://127.0.0.1:{port}/v1", retries=0), env={}) as client:
        with pytest.raises(VlmError) as e:
            client.chat("s", "u")
        assert e.value.kind == "connect"  # really gone


def test_fault_knobs_reach_the_server(router: Router, prefix: str, tmp_path: Path) -> None:
    port = free_port()
    sp = start_service(
        "services.heuristic_vlm",
        router,
        prefix,
        tmp_path,
        args=["--set", f"port={port}", "--set", "faults.fail_rate=1.0", "--set", "faults.error_status=503"],
    )
    try:
        with VlmClient(
            VlmConfig(base_url=f"http://127.0.0.1:{port}/v1", retries=1, backoff_s=0.01), env={}
        ) as c:
            with pytest.raises(VlmError) as e:
                Executor(c).decide(MISSION, SubTask(instruction="go"), 0, [], [], "", synthetic_view([]))
        assert e.value.status == 503
        assert metric_value(sp.metrics(), "uvla_heuristic_vlm_faults_total", kind="http_503") == 2
    finally:
        assert sp.stop() == 0


@pytest.mark.parametrize(
    "bad", ["faults.fail_rate=2.0", "faults.error_status=200", "fail_rate=0.5", "port=70000", "hfov_deg=5"]
)
def test_bad_config_exits_2(bad: str) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "services.heuristic_vlm", "--set", bad, "--print-config"],
        cwd=REPO,
        capture_output=True,
        timeout=60,
    )
    assert r.returncode == 2 and b"configuration error" in r.stderr
