"""Brain benchmarks: what the cerebellum costs per step on top of its model, and one cloud plan.

Both brains run in-process on a MemoryBus against the embedded model server
(`python -m services.heuristic_vlm`, a real HTTP process on a free port):
- cerebellum_step_overhead_ms_p50: one step's thinking time (frame check, JPEG, prompt inputs,
  records) minus the model call's own latency, measured in the same step;
- cerebellum_model_ms_p50: that model call (the baseline the overhead is set against);
- gateway_plan_ms_p50: plan request in -> Plan published, the embedded planner included;
- gateway_plan_message_bytes: the encoded case-study plan as it goes over the link.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from bench.common import median, record
from services.brain_gateway.service import BrainGateway, BrainGatewayConfig
from services.cerebellum.service import Cerebellum, CerebellumConfig, Phase, Rules
from shared import keys
from shared.bus import MemoryBus
from shared.clock import SimClock, WallClock
from shared.messages import (
    ClockHold,
    EnhancedFrame,
    Mission,
    MotionCmd,
    MotionStatus,
    NavState,
    Plan,
    PlanRequest,
    SubTask,
)
from shared.messages import SimClock as SimClockMsg
from shared.vlm.config import VlmConfig

REPO = Path(__file__).resolve().parents[1]
MISSION = "go to the farthest pillar and avoid the middle one"
STEPS = 40
PLANS = 15


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_router(port: int) -> subprocess.Popen[bytes]:
    """The embedded model server is a service like any other: it needs a Zenoh router to start."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.router", "--listen", f"tcp/127.0.0.1:{port}"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if b"ROUTER_READY" in line:
            proc.stdout.close()
            return proc
    stop(proc)
    raise RuntimeError("router did not start")


def start_model_server(router_port: int, port: int) -> subprocess.Popen[bytes]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.heuristic_vlm",
            "--set",
            f"port={port}",
            "--set",
            f'bus.connect=["tcp/127.0.0.1:{router_port}"]',
            "--set",
            "log_level=WARNING",
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=dict(os.environ),
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"heuristic_vlm exited with {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return proc
        except OSError:
            time.sleep(0.1)
    stop(proc)
    raise RuntimeError("heuristic_vlm did not open its port")


def stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def pillars_jpeg(w: int = 640, h: int = 480) -> bytes:
    """A murky-water view with three yellow pillars (near left, middle, far right)."""
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = (95, 75, 25)
    for cx, half_w, top in ((140, 40, 40), (330, 24, 110), (420, 14, 160)):
        cv2.rectangle(img, (cx - half_w, top), (cx + half_w, h - top // 2), (20, 200, 230), -1)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert ok
    return bytes(buf.tobytes())


def bench_cerebellum(base_url: str) -> tuple[list[float], list[float]]:
    bus, clock = MemoryBus(), SimClock(start_ns=1_000_000_000)
    seq = 0

    def on_hold(h: ClockHold) -> None:
        if h.hold:
            bus.publish(keys.SIM_CLOCK, SimClockMsg(step=seq, mode="lockstep", paused=True))

    def on_cmd(c: MotionCmd) -> None:
        bus.publish(keys.MOTION_STATUS, MotionStatus(cmd_id=c.cmd_id, phase="idle", done=True))

    def on_request(r: PlanRequest) -> None:  # the link and the cloud brain, answering at once
        bus.publish(
            keys.DOWNLINK_PLAN,
            Plan(
                request_id=r.request_id,
                mission=MISSION,
                sub_tasks=(
                    SubTask(instruction="turn to face the farthest pillar", done_when="it is centred"),
                    SubTask(
                        instruction="go to the farthest pillar, keeping clear of the middle one",
                        done_when="it fills the view",
                    ),
                ),
            ),
        )

    bus.on_message(keys.UPLINK_PLAN_REQUEST, on_request)
    bus.on_message(keys.SIM_HOLD, on_hold)
    bus.on_message(keys.MOTION_CMD, on_cmd)
    cfg = CerebellumConfig(
        vlm=VlmConfig(base_url=base_url, retries=0),
        think_latency_s=0.5,
        snapshot_wait_s=0.0,
        rules=Rules(max_steps=10_000),
    )
    c = Cerebellum(cfg, bus, clock)
    jpeg = pillars_jpeg()
    overhead_ms: list[float] = []
    model_ms: list[float] = []
    mission_id = 0
    try:
        while len(overhead_ms) < STEPS:
            if c.current is None or c.phase is Phase.DONE:
                mission_id += 1
                bus.publish(keys.MISSION, Mission(mission_id=mission_id, text=MISSION))
            seq += 1
            clock.advance(20_000_000)
            bus.publish(
                keys.NAV_STATE,
                NavState(
                    seq=seq,
                    position_ned_m=(0.0, 0.0, 1.5),
                    euler_rad=(0.0, 0.0, 0.0),
                    velocity_body_mps=(0.0, 0.0, 0.0),
                    angular_velocity_body_radps=(0.0, 0.0, 0.0),
                    depth_m=1.5,
                ),
            )
            bus.publish(
                keys.CAMERA_ENHANCED, EnhancedFrame(seq=seq, state_seq=seq, width=640, height=480, data=jpeg)
            )
            before = c.decisions_sent
            if c.poll() is Phase.LATENCY:
                overhead_ms.append(max(0.0, c.last_step_s - c.last_model_s) * 1e3)
                model_ms.append(c.last_model_s * 1e3)
                clock.advance(500_000_000)
                c.poll()
                assert c.decisions_sent == before + 1
                c.poll()
    finally:
        c.close()
    return overhead_ms, model_ms


def bench_gateway(base_url: str) -> tuple[list[float], int]:
    bus = MemoryBus()
    gw = BrainGateway(BrainGatewayConfig(vlm=VlmConfig(base_url=base_url, retries=0)), bus, WallClock())
    img = cv2.imdecode(np.frombuffer(pillars_jpeg(), np.uint8), cv2.IMREAD_COLOR)
    assert img is not None
    ok, buf = cv2.imencode(
        ".jpg", cv2.resize(img, (160, 120), interpolation=cv2.INTER_AREA), [cv2.IMWRITE_JPEG_QUALITY, 40]
    )
    assert ok
    snapshot = bytes(buf.tobytes())
    times_ms: list[float] = []
    try:
        for i in range(PLANS):
            req = PlanRequest(
                request_id=i + 1, mission=MISSION, snapshot=snapshot, snapshot_width=160, snapshot_height=120
            )
            t0 = time.perf_counter()
            bus.publish(keys.SHORE_PLAN_REQUEST, req)
            gw.poll()
            times_ms.append((time.perf_counter() - t0) * 1e3)
        plan = bus.sent_on(keys.SHORE_PLAN)[-1]
        if not plan.ok:
            raise RuntimeError(f"the embedded planner refused the case study: {plan.refusal}")
    finally:
        gw.close()
    return times_ms, gw.last_plan_bytes


def main() -> None:
    router_port = free_port()
    router = start_router(router_port)
    try:
        port = free_port()
        server = start_model_server(router_port, port)
        url = f"http://127.0.0.1:{port}/v1"
        try:
            overhead_ms, model_ms = bench_cerebellum(url)
            plan_ms, plan_bytes = bench_gateway(url)
        finally:
            stop(server)
    finally:
        stop(router)
    record(
        {
            "cerebellum_step_overhead_ms_p50": (median(overhead_ms), "ms"),
            "cerebellum_model_ms_p50": (median(model_ms), "ms"),
            "cerebellum_overhead_over_model_ratio": (
                median(overhead_ms) / max(1e-9, median(model_ms)),
                "ratio",
            ),
            "gateway_plan_ms_p50": (median(plan_ms), "ms"),
            "gateway_plan_message_bytes": (float(plan_bytes), "bytes"),
        }
    )


if __name__ == "__main__":
    main()
