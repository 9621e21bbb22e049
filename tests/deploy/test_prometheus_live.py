"""Prometheus for real: the local stack (`uvla up`) runs a short mission, a real Prometheus scrapes
it with deploy/prometheus/local.yml, and every expression of the Grafana dashboard returns data.

Faults are injected the way they happen in the field (a flaky, sometimes garbled model; bursts on
the link; undecodable messages), so the error panels have something to show too."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest

from shared import keys
from shared.bus import ZenohBus
from shared.config import BusConfig
from shared.messages import CameraFrame, ClockHold, Mission, PlanRequest
from shared.wire import encode
from tests.deploy.test_observability import dashboard_exprs
from tests.support import REPO, free_port, stop_process

pytestmark = pytest.mark.integration  # in `make test`, which installs Debian's prometheus for it
# What $__rate_interval becomes. Wider than Grafana would pick for a 1 s scrape on purpose: rate()
# needs two samples of a series inside the window, and on a loaded machine scrapes time out and
# counters appear late, so a short window can hold one sample only. The assertion is "data", not a
# rate's value, and the loop below waits for it with a deadline.
RATE_WINDOW = "5m"


def prom_query(port: int, expr: str) -> list[dict]:
    url = f"http://127.0.0.1:{port}/api/v1/query?" + urllib.parse.urlencode({"query": expr})
    with urllib.request.urlopen(url, timeout=5) as r:
        body = json.loads(r.read())
    assert body["status"] == "success", body
    return body["data"]["result"]  # type: ignore[no-any-return]


def wait_for(cond, timeout_s: float, what: str, proc: subprocess.Popen[bytes], log: Path) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return
        if proc.poll() is not None:
            break
        time.sleep(0.25)
    raise AssertionError(f"{what} (rc={proc.poll()}):\n{log.read_text(errors='replace')[-4000:]}")


def inject_faults(bus: ZenohBus, mission_over: bool, flood: bool = False) -> None:
    bus.publish_raw(bus.key(keys.NAV_STATE), b"\x00 not msgpack")  # every NavState reader rejects it
    if flood:
        # A burst of plan requests from another vehicle of the fleet: more than the gateway queues
        # for one vehicle, so some are turned away (answered busy, counted); nobody listens to the plans.
        requests = bus.publisher(keys.SHORE_PLAN_REQUEST, vehicle="probe")
        for i in range(30):
            requests.put(PlanRequest(request_id=i, mission="Go to the red pillar."))
    if mission_over:
        # A frame that does not decode. Only once the mission is over: in lockstep the simulator
        # waits for the camera's frame of each step, and this one would take its place.
        bus.publish(
            keys.CAMERA_RAW, CameraFrame(seq=10**9, width=64, height=48, data=b"not a jpeg", source="probe")
        )
    for _ in range(40):  # more than the acoustic modem's queue holds: the link drops the rest
        bus.publish_raw(bus.key(keys.UPLINK_TELEMETRY), b"\x01" * 2048)
    for i in range(20):  # more releases than the simulator's hold queue (depth 2 here) holds
        bus.publish(keys.SIM_HOLD, ClockHold(participant=f"probe{i}", hold=False, reason="probe"))


def test_every_dashboard_expression_returns_data_from_the_local_stack(tmp_path: Path) -> None:
    prometheus, promtool = shutil.which("prometheus"), shutil.which("promtool")
    assert prometheus and promtool, "Debian's prometheus package is needed (.ci/run installs it)"
    targets = tmp_path / "targets.json"
    config = tmp_path / "local.yml"
    config.write_text(
        (REPO / "deploy" / "prometheus" / "local.yml")
        .read_text()
        .replace("../../out/prometheus/targets.json", str(targets))
        .replace("scrape_interval: 5s", "scrape_interval: 1s")
    )
    shutil.copy(REPO / "deploy" / "prometheus" / "alerts.yml", tmp_path / "alerts.yml")
    check = subprocess.run([promtool, "check", "config", str(config)], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr

    router_port, vlm_port, prom_port = free_port(), free_port(), free_port()
    vlm_url = f'"http://127.0.0.1:{vlm_port}/v1"'
    sets = [
        f"heuristic_vlm.port={vlm_port}",
        "heuristic_vlm.faults.garbage_rate=0.3",  # some replies do not parse: bad replies, fallbacks
        "heuristic_vlm.faults.fail_rate=0.3",  # some calls fail: retries, failures
        f"cerebellum.vlm.base_url={vlm_url}",
        f"brain_gateway.vlm.base_url={vlm_url}",
        "cerebellum.vlm.retries=0",  # so that a failed call is a failure, not a retry
        "cerebellum.rules.max_steps=10",  # the mission ends within the test
        "sim.bus.queue_depth=2",
        # Real time, as the containers run (deploy/vehicle/config): the dashboard is for a running
        # vehicle, and the test then does not depend on the lockstep hand-over.
        'sim.mode="realtime"',
        "sim.wait_for_camera=false",
        "cerebellum.lockstep=false",
    ]
    up_log = tmp_path / "up.log"
    with up_log.open("wb") as log:
        up = subprocess.Popen(
            [
                sys.executable,
                "-c",
                "from services.cli import main; raise SystemExit(main())",
                "up",
                "--listen",
                f"tcp/127.0.0.1:{router_port}",
                "--prometheus-targets",
                str(targets),
                "--json",
                *[a for s in sets for a in ("--set", s)],
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            cwd=REPO,
        )
    prom_log = tmp_path / "prometheus.log"
    prom = None
    try:
        wait_for(targets.exists, 150, "the stack did not become ready", up, up_log)
        n_targets = len(json.loads(targets.read_text()))
        assert n_targets >= 9
        with prom_log.open("wb") as plog:
            prom = subprocess.Popen(
                [
                    prometheus,
                    f"--config.file={config}",
                    f"--storage.tsdb.path={tmp_path / 'tsdb'}",
                    f"--web.listen-address=127.0.0.1:{prom_port}",
                ],
                stdout=plog,
                stderr=subprocess.STDOUT,
                cwd=tmp_path,
            )
        with ZenohBus.open(BusConfig(connect=(f"tcp/127.0.0.1:{router_port}",))) as bus:
            text = "Reach the far yellow pillar, avoid the middle one."
            # The cerebellum's subscription must be known here first, or the mission is filtered out.
            missions = bus.session.declare_publisher(bus.key(keys.MISSION))
            wait_for(
                lambda: missions.matching_status.matching,
                30,
                "the cerebellum's mission subscription",
                up,
                up_log,
            )
            missions.put(encode(Mission(mission_id=1, text=text)))
            handed_out = 1

            def all_up() -> bool:
                try:
                    res = prom_query(prom_port, 'up{job!="prometheus"} == 1')
                except OSError:
                    return False
                return len(res) == n_targets

            wait_for(all_up, 60, "Prometheus did not scrape every service", prom, prom_log)
            # Template variables as Grafana fills them: the rate window, every vehicle.
            exprs = [
                (t, e.replace("$__rate_interval", RATE_WINDOW).replace("$vehicle", ".*"))
                for t, e in dashboard_exprs()
            ]
            empty: list[tuple[str, str]] = list(exprs)
            floods = 0
            deadline = time.monotonic() + 150
            while empty and time.monotonic() < deadline:
                ended = sum(
                    float(r["value"][1]) for r in prom_query(prom_port, "uvla_cerebellum_missions_total")
                )
                inject_faults(bus, ended > 0, flood=floods < 3)
                floods += 1
                if ended >= handed_out:  # the mission is over but some panel still waits: another one
                    handed_out += 1
                    missions.put(encode(Mission(mission_id=handed_out, text=text)))
                time.sleep(1.0)  # the poll interval of this wait (one scrape)
                empty = [(t, e) for t, e in empty if not prom_query(prom_port, e)]
                assert up.poll() is None, up_log.read_text(errors="replace")[-4000:]
            # Our labels came through as ours: none renamed to exported_* by a target label.
            series = prom_query(prom_port, "uvla_service_up")
            assert len(series) == n_targets, series
            for s in series:
                labels = s["metric"]
                assert not [k for k in labels if k.startswith("exported_")], labels
                assert labels["uvla_service"] == labels["job"], labels
        assert not empty, "dashboard expressions without data:\n" + "\n".join(f"  {t}: {e}" for t, e in empty)
        # The alert rules were loaded and evaluate.
        rules = json.loads(
            urllib.request.urlopen(f"http://127.0.0.1:{prom_port}/api/v1/rules", timeout=5).read()
        )
        assert sum(len(g["rules"]) for g in rules["data"]["groups"]) >= 8
    finally:
        if prom is not None:
            stop_process(prom, timeout_s=20)
        stop_process(up, timeout_s=60)
