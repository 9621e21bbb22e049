"""The gateway and the cerebellum as real processes with the real embedded model server, over a real router."""

from __future__ import annotations

import re
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from shared import keys
from shared.bus import ZenohBus
from shared.messages import Mission, Plan, PlanRequest
from tests.cerebellum.vehicle_peer import VehiclePeer
from tests.support import Router, ServiceProc, bus_config, metric_value, start_service

pytestmark = pytest.mark.integration

CASE = "go to the farthest pillar and avoid the middle one"


def start_model(router: Router, prefix: str, tmp_path: Path) -> tuple[ServiceProc, str]:
    sp = start_service("services.heuristic_vlm", router, prefix, tmp_path, args=["--set", "port=0"])
    m = re.search(r'"http_port": (\d+)', sp.log())
    assert m, sp.log()[-2000:]
    return sp, f"http://127.0.0.1:{m.group(1)}/v1"


def snapshot() -> bytes:
    img = np.full((120, 160, 3), (95, 75, 25), np.uint8)
    for cx, hw, top in ((35, 10, 10), (82, 6, 28), (105, 4, 40)):
        cv2.rectangle(img, (cx - hw, top), (cx + hw, 120 - top // 2), (20, 200, 230), -1)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 40])
    assert ok
    return bytes(buf.tobytes())


def wait_plans(inbox: object, n: int, timeout_s: float = 20.0) -> list[Plan]:
    out: list[Plan] = []
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        p = inbox.wait(0.2)  # type: ignore[attr-defined]
        if p is not None:
            out.append(p)
    return out


def test_gateway_plans_with_the_embedded_model(router: Router, prefix: str, tmp_path: Path) -> None:
    model, url = start_model(router, prefix, tmp_path)
    gw = start_service(
        "services.brain_gateway", router, prefix, tmp_path, args=["--set", f"vlm.base_url={url}"]
    )
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            plans = bus.subscribe(keys.SHORE_PLAN)
            time.sleep(0.3)
            bus.publish_raw(
                bus.key(keys.SHORE_PLAN_REQUEST), b"\xc1garbage"
            )  # dropped and counted, not fatal
            req = PlanRequest(
                request_id=11, mission=CASE, snapshot=snapshot(), snapshot_width=160, snapshot_height=120
            )
            bus.publish(keys.SHORE_PLAN_REQUEST, req)
            bus.publish(keys.SHORE_PLAN_REQUEST, req)  # re-sent over a lossy link
            bus.publish(
                keys.SHORE_PLAN_REQUEST, PlanRequest(request_id=12, mission="sing a song about the sea")
            )
            got = wait_plans(plans, 3)
        assert len(got) == 3, gw.log()[-3000:]
        first, again, odd = got
        assert first.ok and first.request_id == 11 and first.model == "uvla-heuristic" and first.sub_tasks
        assert again.sub_tasks == first.sub_tasks and again.reasoning == first.reasoning and again.ok
        assert any("pillar" in s.instruction.lower() for s in first.sub_tasks) and first.reasoning
        assert not odd.ok and odd.refusal and odd.request_id == 12
        text = gw.metrics()
        assert metric_value(text, "uvla_brain_gateway_plans_total", outcome="ok") == 1
        assert metric_value(text, "uvla_brain_gateway_plans_total", outcome="repeat") == 1
        assert metric_value(text, "uvla_brain_gateway_plans_total", outcome="refused") == 1
        assert metric_value(text, "uvla_brain_gateway_plan_bytes_sum") <= 3 * 2048
        assert metric_value(text, "uvla_messages_rejected_total") == 1
    finally:
        assert gw.stop() == 0
        assert model.stop() == 0


def test_cerebellum_steps_with_the_embedded_model(router: Router, prefix: str, tmp_path: Path) -> None:
    model, url = start_model(router, prefix, tmp_path)
    gw = start_service(
        "services.brain_gateway", router, prefix, tmp_path, args=["--set", f"vlm.base_url={url}"]
    )
    cb = start_service(
        "services.cerebellum",
        router,
        prefix,
        tmp_path,
        args=[
            "--set",
            f"vlm.base_url={url}",
            "--set",
            "think_latency_s=0.05",
            "--set",
            "frame_decimation_steps=5",
            "--set",
            "snapshot_wait_s=0.5",
        ],
    )
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            peer = VehiclePeer(bus)
            peer.run_until(lambda p: False, 0.3)
            bus.publish(keys.MISSION, Mission(mission_id=1, text=CASE))
            assert peer.run_until(lambda p: len(p.decisions) >= 3, 30.0), cb.log()[-3000:]
        assert peer.plans and peer.plans[0].ok, gw.log()[-2000:]
        ds = peer.decisions
        assert all(not d.fallback and d.model == "uvla-heuristic" and d.reasoning for d in ds), ds
        assert all(d.sub_task == peer.plans[0].sub_tasks[d.sub_task_index].instruction for d in ds)
    finally:
        assert cb.stop() == 0
        assert gw.stop() == 0
        assert model.stop() == 0
