"""The enhance service as a real process over a real Zenoh router: frames in, metrics out, bad input counted."""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2

from bench.bombs import jpeg_bomb, png_bomb
from shared import keys
from shared.bus import ZenohBus
from shared.messages import CameraFrame, EnhancedFrame, ImageEncoding
from tests.support import Router, ServiceProc, bus_config, metric_value, start_service
from tools.enhance_compare import synthetic_frame


def wait_for(inbox, pred, timeout_s: float = 15.0) -> EnhancedFrame | None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = inbox.wait(0.2)
        if msg is not None and pred(msg):
            return msg
    return None


def wait_rejected(svc: ServiceProc, reason: str, n: int, timeout_s: float = 15.0) -> None:
    """Until the service has counted `n` rejections for `reason` (or the deadline)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if metric_value(svc.metrics(), "uvla_enhance_frames_rejected_total", reason=reason) >= n:
            return
        time.sleep(0.05)


def test_enhance_process_over_router(router: Router, prefix: str, tmp_path: Path) -> None:
    svc = start_service(
        "services.enhance", router, prefix, tmp_path, args=["--config", "deploy/local/enhance.toml"]
    )
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            enhanced = bus.subscribe(keys.CAMERA_ENHANCED)
            raw = bus.publisher(keys.CAMERA_RAW)
            img, _ = synthetic_frame(10.0, 0.15, 0.5, 320, 240)
            ok, buf = cv2.imencode(".jpg", img)
            assert ok
            good = dict(width=320, height=240, encoding="jpeg", data=buf.tobytes())
            time.sleep(0.5)  # let the subscription reach the router

            def send(seq: int, **kw: object) -> None:
                raw.put(CameraFrame(stamp_ns=seq, seq=seq, state_seq=seq, **{**good, **kw}))  # type: ignore[arg-type]

            out = None
            for seq in range(1, 40):  # repeat until the service's own subscription is matched
                send(seq)
                out = wait_for(enhanced, lambda m: True, 0.5)
                if out is not None:
                    break
            assert out is not None, svc.log()[-2000:]
            assert out.width == 320 and out.height == 240 and out.pipeline == "udcp+color+stretch+unsharp"
            assert all(
                math.isfinite(v) for v in (out.uiqm_raw, out.uciqe_raw, out.uiqm, out.uciqe, out.process_ms)
            )
            assert out.uiqm > out.uiqm_raw

            bus.publish_raw(bus.key(keys.CAMERA_RAW), b"\x00garbage, not msgpack\xff")
            # Latest-only input: each bad frame's rejection is awaited before the next can supersede it.
            send(100, data=b"\xff\xd8\xff\xe0" + bytes(300))  # a valid message whose JPEG is undecodable
            wait_rejected(svc, "undecodable", 1)
            send(101, width=321)  # declared size does not match the image
            wait_rejected(svc, "shape_mismatch", 1)
            send(102)
            after = wait_for(enhanced, lambda m: m.seq == 102)
            assert after is not None and math.isfinite(after.uciqe)

            key = bus.key(keys.CAMERA_RAW)
            text = svc.metrics()
            assert metric_value(text, "uvla_messages_rejected_total", key=key) >= 1
            assert metric_value(text, "uvla_enhance_frames_rejected_total", reason="undecodable") == 1
            assert metric_value(text, "uvla_enhance_frames_rejected_total", reason="shape_mismatch") == 1
            assert metric_value(text, "uvla_enhance_frames_total") >= 2
            assert svc.proc.poll() is None
    finally:
        assert svc.stop() == 0


def peak_rss_mb(pid: int) -> float:
    """The process's peak resident set (VmHWM) so far, MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmHWM in /proc status")


def test_enhance_process_refuses_decompression_bombs(router: Router, prefix: str, tmp_path: Path) -> None:
    """Issue 21's bombs, declared 640x480, to the real service: counted as too_large, never decoded."""
    args = ["--config", "deploy/local/enhance.toml"]
    svc = start_service("services.enhance", router, prefix, tmp_path, args=args)
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            enhanced = bus.subscribe(keys.CAMERA_ENHANCED)
            raw = bus.publisher(keys.CAMERA_RAW)
            img, _ = synthetic_frame(10.0, 0.15, 0.5, 640, 480)
            ok, buf = cv2.imencode(".jpg", img)
            assert ok

            def send(seq: int, data: bytes, encoding: ImageEncoding = "jpeg") -> None:
                frame = dict(width=640, height=480, encoding=encoding, data=data)
                raw.put(CameraFrame(stamp_ns=seq, seq=seq, state_seq=seq, **frame))  # type: ignore[arg-type]

            out = None
            for seq in range(1, 40):  # repeat until the service's own subscription is matched
                send(seq, buf.tobytes())
                out = wait_for(enhanced, lambda m: True, 0.5)
                if out is not None:
                    break
            assert out is not None, svc.log()[-2000:]
            before_mb = peak_rss_mb(svc.proc.pid)
            # Latest-only input: wait for each bomb's rejection before the next frame can supersede it.
            send(100, png_bomb(), "png")  # 0.75 MB, really 16000x16000
            wait_rejected(svc, "too_large", 1)
            send(101, jpeg_bomb(), "jpeg")  # 0.75 MB, really 8000x8000
            wait_rejected(svc, "too_large", 2)
            text = svc.metrics()
            too_large = metric_value(text, "uvla_enhance_frames_rejected_total", reason="too_large")
            assert too_large == 2, svc.log()[-2000:]
            assert metric_value(text, "uvla_enhance_frames_rejected_total", reason="shape_mismatch") == 0
            send(102, buf.tobytes())
            after = wait_for(enhanced, lambda m: m.seq == 102)
            assert after is not None and (after.width, after.height) == (640, 480)  # still serving
            # Decoded, the PNG alone would take 768 MB (1.4 GB peak with OpenCV's buffers); the bound is wide
            # of any noise. The time and memory of a rejection are measured in bench/bench_frames.py.
            assert peak_rss_mb(svc.proc.pid) - before_mb < 100.0
            assert svc.proc.poll() is None
    finally:
        assert svc.stop() == 0
