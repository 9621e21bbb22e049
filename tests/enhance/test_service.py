"""Enhance service logic on a MemoryBus: metrics on every frame, newest-only processing, bad input."""

from __future__ import annotations

import dataclasses
import math
import threading

import cv2
import numpy as np
import pytest

from bench.bombs import jpeg_bomb, png_bomb
from services.enhance.service import REJECTED, EnhanceConfig, EnhanceService
from shared import keys
from shared.bus import MemoryBus
from shared.clock import WallClock
from shared.config import ConfigError
from shared.frames import decode_frame
from shared.messages import CameraFrame, EnhancedFrame
from tools.enhance_compare import clean_scene, degrade


def jpeg(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def hazy(w: int = 160, h: int = 120) -> np.ndarray:
    j, d, _ = clean_scene(w, h, 0.3, 0.5)
    return degrade(j, d, 5.0)


def frame(seq: int, img: np.ndarray | None = None, **kw: object) -> CameraFrame:
    img = hazy() if img is None else img
    args: dict[str, object] = dict(
        seq=seq, state_seq=seq, width=img.shape[1], height=img.shape[0], data=jpeg(img)
    )
    args.update(kw)
    return CameraFrame(stamp_ns=1000 + seq, **args)  # type: ignore[arg-type]


def make(**cfg: object) -> tuple[MemoryBus, EnhanceService]:
    bus = MemoryBus()
    cfg = {"metrics_period_s": 0.0, **cfg}  # metrics on every frame here (their rate has its own test)
    return bus, EnhanceService(EnhanceConfig(**cfg), bus, WallClock())  # type: ignore[arg-type]


def rejected(reason: str) -> float:
    return REJECTED.labels(reason)._value.get()


def test_frame_in_enhanced_frame_out_with_finite_metrics() -> None:
    bus, svc = make()
    assert svc.poll() is None  # nothing waiting: returns at once
    bus.publish(keys.CAMERA_RAW, frame(3))
    out = svc.poll()
    assert isinstance(out, EnhancedFrame)
    assert bus.sent_on(keys.CAMERA_ENHANCED) == [out]
    assert (out.seq, out.state_seq, out.stamp_ns, out.width, out.height) == (3, 3, 1003, 160, 120)
    assert out.pipeline == "udcp+color+stretch+unsharp" and out.encoding == "jpeg"
    for v in (out.uiqm_raw, out.uciqe_raw, out.uiqm, out.uciqe, out.process_ms):
        assert math.isfinite(v)
    assert out.uiqm > out.uiqm_raw and out.uciqe > out.uciqe_raw
    img = cv2.imdecode(np.frombuffer(out.data, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (120, 160, 3)


def test_only_the_newest_frame_is_processed_and_the_rest_counted() -> None:
    bus, svc = make()
    for k in range(5):
        bus.publish(keys.CAMERA_RAW, frame(k))
    out = svc.poll()
    assert out is not None and out.seq == 4 and out.dropped_frames == 4
    assert svc.poll() is None
    bus.publish(keys.CAMERA_RAW, frame(5))
    out = svc.poll()
    assert out is not None and out.dropped_frames == 4


def test_off_forwards_the_camera_jpeg_unchanged() -> None:
    bus, svc = make(stages=())
    f = frame(1)
    bus.publish(keys.CAMERA_RAW, f)
    out = svc.poll()
    assert out is not None and out.pipeline == "off" and out.data == f.data
    assert out.uiqm == out.uiqm_raw and out.uciqe == out.uciqe_raw


@pytest.mark.parametrize("stages", [("fusion",), ("clahe", "gamma"), ("udcp",)])
def test_other_pipelines_run(stages: tuple[str, ...]) -> None:
    bus, svc = make(stages=stages)
    bus.publish(keys.CAMERA_RAW, frame(1))
    out = svc.poll()
    assert out is not None and out.pipeline == "+".join(stages) and math.isfinite(out.uiqm)


def test_raw_encodings_are_accepted() -> None:
    img = hazy()
    ok, png = cv2.imencode(".png", img)
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    for enc, data in (("png", png.tobytes()), ("bgr8", img.tobytes()), ("mono8", gray.tobytes())):
        out = decode_frame(frame(0, encoding=enc, data=data), 10**8)
        assert out.shape == (120, 160, 3)


@pytest.mark.parametrize(
    ("kw", "reason"),
    [
        ({"data": b""}, "empty"),
        ({"data": b"\xff\xd8\xff\xe0 not really a jpeg" * 10}, "undecodable"),
        ({"data": jpeg(hazy())[:200]}, "undecodable"),  # truncated JPEG
        ({"width": 161}, "shape_mismatch"),
        ({"encoding": "bgr8"}, "shape_mismatch"),  # JPEG bytes declared as raw BGR
        ({"encoding": "mono8", "data": bytes(100)}, "shape_mismatch"),
        ({"width": 5000, "height": 5000}, "too_large"),
        ({"encoding": "png"}, "encoding"),  # JPEG bytes declared as PNG
        # Decompression bombs declared 640x480: the header's real size is read before any decode.
        ({"width": 640, "height": 480, "encoding": "png", "data": png_bomb()}, "too_large"),  # 16000x16000
        ({"width": 640, "height": 480, "data": jpeg_bomb()}, "too_large"),  # really 8000x8000
        ({"width": 640, "height": 480, "data": jpeg_bomb(2000, 2000)}, "shape_mismatch"),  # under the limit
    ],
)
def test_bad_frames_are_counted_and_the_service_keeps_working(kw: dict[str, object], reason: str) -> None:
    bus, svc = make(max_pixels=4000 * 4000)
    before = rejected(reason)
    bus.publish(keys.CAMERA_RAW, frame(1, **kw))
    assert svc.poll() is None
    assert rejected(reason) == before + 1
    assert bus.sent_on(keys.CAMERA_ENHANCED) == []
    bus.publish(keys.CAMERA_RAW, frame(2))
    out = svc.poll()
    assert out is not None and out.seq == 2


@pytest.mark.parametrize("value", [0, 255, 37])
def test_single_colour_frames_pass_through_with_finite_metrics(value: int) -> None:
    bus, svc = make()
    img = np.full((48, 64, 3), value, np.uint8)
    img[:, :, 0] = min(255, value + 1)
    bus.publish(keys.CAMERA_RAW, frame(1, img))
    out = svc.poll()
    assert out is not None and out.pipeline == "passthrough:flat"
    assert all(math.isfinite(v) for v in (out.uiqm_raw, out.uciqe_raw, out.uiqm, out.uciqe))


def test_tiny_frames_are_enhanced_without_error() -> None:
    bus, svc = make()
    for k, (h, w) in enumerate([(1, 1), (2, 3), (9, 7)]):
        img = np.random.default_rng(k).integers(0, 256, (h, w, 3), dtype=np.uint8)
        bus.publish(keys.CAMERA_RAW, frame(k, img))
        out = svc.poll()
        assert out is not None and (out.width, out.height) == (w, h) and math.isfinite(out.uiqm)


def test_run_processes_until_stopped() -> None:
    bus, svc = make()
    stop = threading.Event()
    t = threading.Thread(target=svc.run, args=(stop,))
    t.start()
    try:
        bus.publish(keys.CAMERA_RAW, frame(7))
        for _ in range(100):
            if bus.sent_on(keys.CAMERA_ENHANCED):
                break
            stop.wait(0.05)
    finally:
        stop.set()
        t.join(5)
    assert not t.is_alive()
    assert [m.seq for m in bus.sent_on(keys.CAMERA_ENHANCED)] == [7]


def test_config_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match="jpeg_quality"):
        EnhanceConfig(jpeg_quality=0)
    with pytest.raises(ConfigError, match="unknown stage"):
        EnhanceConfig(stages=("dehaze",))


def test_quality_metrics_come_once_per_period_of_frame_time() -> None:
    bus, svc = make(metrics_period_s=1.0)
    outs = []
    for i, stamp_s in enumerate((0.0, 0.5, 0.99, 1.0, 1.7, 3.2, 3.3)):
        bus.publish(keys.CAMERA_RAW, dataclasses.replace(frame(i), stamp_ns=int(stamp_s * 1e9)))
        out = svc.poll()
        assert out is not None
        outs.append(out)
    with_metrics = [o.seq for o in outs if o.uiqm_raw != 0.0]
    assert with_metrics == [0, 3, 5]  # the first frame of seconds 0, 1 and 3
    assert all(o.uiqm == o.uciqe == 0.0 for o in outs if o.seq not in with_metrics)
    assert svc.enhancer.metrics_computed == 3
    with pytest.raises(ConfigError):
        EnhanceConfig(metrics_period_s=-1.0)


def test_a_yellow_pillar_filling_the_view_in_murky_water_stays_near() -> None:
    """Rendered: 10 NTU, a yellow pillar's surface 0.2 m ahead (case_study layout 1001, where the
    vehicle drove into it). Balanced on its own means the frame turns into white lamp glow and the
    pillar reads about 1.6 m away; with the means following the water it reads as near as it is."""
    from services.camera.render import Renderer, RenderParams
    from services.heuristic_vlm import vision
    from services.mission.evaluation.generators import generate

    r = Renderer(generate("case_study", 1001).scenario, RenderParams(turbidity_ntu=10.0, noise=True, seed=3))
    yaw = math.radians(-160.0)
    pose = (3.43, 0.21, 1.5)
    back = (pose[0] - 1.5 * math.cos(yaw), pose[1] - 1.5 * math.sin(yaw), 1.5)
    frames_in = [r.render(back, (0.0, 0.0, yaw), 0), r.render(pose, (0.0, 0.0, yaw), 0)]

    def nearest_pillar_m(time_constant_s: float) -> float:
        cfg = EnhanceConfig(
            metrics_period_s=0.0,
            params=dataclasses.replace(EnhanceConfig().params, wb_time_constant_s=time_constant_s),
        )
        bus = MemoryBus()
        svc = EnhanceService(cfg, bus, WallClock())
        out = None
        for i, img in enumerate(frames_in):
            bus.publish(
                keys.CAMERA_RAW,
                CameraFrame(
                    stamp_ns=i * 1_000_000_000, seq=i, state_seq=i, width=640, height=480, data=jpeg(img)
                ),
            )
            out = svc.poll()
        assert isinstance(out, EnhancedFrame)
        dets = vision.detect(decode_frame(out)).detections
        return min((d.range_m for d in dets), default=math.inf)

    assert nearest_pillar_m(3.0) < 0.9  # the centre is 0.45 m from the camera
    assert nearest_pillar_m(0.0) > 1.2  # per frame: the wash-out this guards against
