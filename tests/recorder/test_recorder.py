"""The recorder as a real process: every valid message lands in the MCAP and decisions in JSONL;
garbage is counted; a crash (SIGKILL) loses at most the last flush interval."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.recorder.mcap_log import read_mcap
from shared import keys
from shared.bus import ZenohBus
from shared.messages import CameraFrame, Decision, MotionStatus, NavState
from tests.support import Router, bus_config, metric_value, start_service

pytestmark = pytest.mark.integration


def nav(seq: int) -> NavState:
    return NavState(
        stamp_ns=seq * 20_000_000,
        seq=seq,
        position_ned_m=(0.1 * seq, 0.0, 1.5),
        euler_rad=(0.0, 0.0, 0.0),
        velocity_body_mps=(0.1, 0.0, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.0),
        depth_m=1.5,
    )


def jpeg() -> bytes:
    ok, buf = cv2.imencode(".jpg", np.full((24, 32, 3), 120, np.uint8))
    assert ok
    return buf.tobytes()


def publish_mission(bus: ZenohBus, n: int) -> None:
    for i in range(n):
        bus.publish(keys.NAV_STATE, nav(i))
        bus.publish(keys.DECISION, Decision(stamp_ns=i, step=i, reasoning=f"step {i}", decision="forward"))
        bus.publish(keys.MOTION_STATUS, MotionStatus(stamp_ns=i, cmd_id=i, phase="cruise"))
    bus.publish(keys.CAMERA_RAW, CameraFrame(seq=1, width=32, height=24, data=jpeg()))


def wait_count(path: Path, n: int, timeout_s: float = 10.0) -> list[dict[str, object]]:
    """The JSON lines of `path` once it has n of them (or what it has at the deadline)."""
    deadline = time.monotonic() + timeout_s
    lines: list[dict[str, object]] = []
    while time.monotonic() < deadline:
        lines = [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []
        if len(lines) >= n:
            break
        time.sleep(0.1)
    return lines


def test_records_everything_and_counts_garbage(router: Router, prefix: str, tmp_path: Path) -> None:
    rec = start_service(
        "services.recorder",
        router,
        prefix,
        tmp_path,
        args=["--set", f'out_dir="{tmp_path}"', "--set", 'name="m1"'],
    )
    with ZenohBus.open(bus_config(router, prefix)) as bus:
        time.sleep(0.5)
        publish_mission(bus, 20)
        bus.publish_raw(bus.key(keys.DECISION), b"\x00garbage")
        lines = wait_count(tmp_path / "m1.decisions.jsonl", 20)
        assert [d["step"] for d in lines] == list(range(20))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if metric_value(rec.metrics(), "uvla_messages_rejected_total") >= 1:
                break
            time.sleep(0.1)
        assert metric_value(rec.metrics(), "uvla_messages_rejected_total") >= 1
    assert rec.stop() == 0
    records = list(read_mcap(tmp_path / "m1.mcap"))
    by_topic: dict[str, int] = {}
    for r in records:
        by_topic[r.topic] = by_topic.get(r.topic, 0) + 1
    assert by_topic["/uvla/auv0/nav/state"] == 20
    assert by_topic["/uvla/auv0/decision"] == 20
    assert by_topic["/uvla/auv0/motion/status"] == 20
    assert by_topic["/uvla/auv0/camera/raw/image"] == 1
    img = next(r for r in records if r.topic.endswith("/image"))
    assert img.schema == "foxglove.CompressedImage" and img.data["format"] == "jpeg"


def test_sigkill_loses_at_most_the_last_flush(router: Router, prefix: str, tmp_path: Path) -> None:
    rec = start_service(
        "services.recorder",
        router,
        prefix,
        tmp_path,
        args=["--set", f'out_dir="{tmp_path}"', "--set", 'name="m2"', "--set", "flush_interval_s=0.2"],
    )
    with ZenohBus.open(bus_config(router, prefix)) as bus:
        time.sleep(0.5)
        publish_mission(bus, 30)
        wait_count(tmp_path / "m2.decisions.jsonl", 30)
        time.sleep(1.0)  # more than a flush interval
        rec.proc.send_signal(signal.SIGKILL)
        rec.proc.wait(10)
        rec.close_log()
    records = list(read_mcap(tmp_path / "m2.mcap"))
    assert sum(r.topic.endswith("/decision") for r in records) == 30
    jsonl = (tmp_path / "m2.decisions.jsonl").read_text().splitlines()
    assert len(jsonl) == 30


def test_a_restarted_recorder_starts_a_new_segment(router: Router, prefix: str, tmp_path: Path) -> None:
    from services.recorder.mcap_log import read_recording, segments

    args = ["--set", f'out_dir="{tmp_path}"', "--set", 'name="m3"']
    for run in range(2):
        rec = start_service("services.recorder", router, prefix, tmp_path, args=args)
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            time.sleep(0.5)
            publish_mission(bus, 5)
            wait_count(tmp_path / "m3.decisions.jsonl", 5 * (run + 1))
        assert rec.stop() == 0
    assert [p.name for p in segments(tmp_path / "m3.mcap")] == ["m3.mcap", "m3.1.mcap"]
    assert sum(r.topic.endswith("/decision") for r in read_recording(tmp_path / "m3.mcap")) == 10
