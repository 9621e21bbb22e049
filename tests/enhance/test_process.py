"""The enhance service as a real process over a real Zenoh router: frames in, metrics out, bad input counted."""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2

from shared import keys
from shared.bus import ZenohBus
from shared.messages import CameraFrame, EnhancedFrame
from tests.support import Router, bus_config, metric_value, start_service
from tools.enhance_compare import synthetic_frame


def wait_for(inbox, pred, timeout_s: float = 15.0) -> EnhancedFrame | None:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        msg = inbox.wait(0.2)
        if msg is not None and pred(msg):
            return msg
    return None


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
            send(100, data=b"\xff\xd8\xff\xe0" + bytes(300))  # a valid message whose JPEG is undecodable
            send(101, width=321)  # declared size does not match the image
            time.sleep(0.5)
            send(102)
            after = wait_for(enhanced, lambda m: m.seq == 102)
            assert after is not None and math.isfinite(after.uciqe)

            key = bus.key(keys.CAMERA_RAW)
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:
                text = svc.metrics()
                if (
                    metric_value(text, "uvla_messages_rejected_total", key=key) >= 1
                    and metric_value(text, "uvla_enhance_frames_rejected_total", reason="undecodable") >= 1
                    and metric_value(text, "uvla_enhance_frames_rejected_total", reason="shape_mismatch") >= 1
                ):
                    break
                time.sleep(0.2)
            assert metric_value(text, "uvla_messages_rejected_total", key=key) >= 1
            assert metric_value(text, "uvla_enhance_frames_rejected_total", reason="undecodable") == 1
            assert metric_value(text, "uvla_enhance_frames_rejected_total", reason="shape_mismatch") == 1
            assert metric_value(text, "uvla_enhance_frames_total") >= 2
            assert svc.proc.poll() is None
    finally:
        assert svc.stop() == 0
