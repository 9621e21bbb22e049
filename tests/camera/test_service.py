"""The camera service: decimation, encodings, real sources, and the process over a real router."""

from __future__ import annotations

import functools
import http.server
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.camera.service import Camera, CameraConfig, is_due
from services.camera.sources import SourceError, VideoSource, parse_source
from shared import keys
from shared.bus import MemoryBus, ZenohBus
from shared.clock import WallClock
from shared.config import ConfigError
from shared.frames import FrameError, decode_frame, encode_image
from shared.messages import CameraFrame, NavState
from tests.support import REPO, Router, bus_config, metric_value, start_service


def nav(seq: int, x: float = 0.0, yaw: float = 0.0) -> NavState:
    return NavState(
        stamp_ns=seq * 20_000_000,
        seq=seq,
        position_ned_m=(x, 0.0, 1.5),
        euler_rad=(0.0, 0.0, yaw),
        velocity_body_mps=(0.0, 0.0, 0.0),
        angular_velocity_body_radps=(0.0, 0.0, 0.0),
        depth_m=1.5,
    )


def small(**kw: object) -> CameraConfig:
    return CameraConfig(**{"width": 320, "height": 240, **kw})  # type: ignore[arg-type]


def test_is_due_follows_decimation_and_catches_up() -> None:
    assert [s for s in range(12) if is_due(s, -1, 5)] == [0, 5, 10]
    assert is_due(11, 5, 5)  # boundary 10 was missed in real time: render the newest state
    assert not is_due(7, 5, 5)
    assert not is_due(5, 5, 5)  # duplicate
    assert is_due(0, 40, 5)  # simulator restarted


def test_renders_on_decimated_states_with_matching_state_seq() -> None:
    bus = MemoryBus()
    frames = bus.subscribe(keys.CAMERA_RAW, depth=100)
    cam = Camera(small(jpeg_quality=80), bus, WallClock())
    published = []
    for k in range(0, 16):
        bus.publish(keys.NAV_STATE, nav(k, x=0.01 * k))
        out = cam.poll()
        if out is not None:
            published.append(out)
    assert [f.state_seq for f in published] == [0, 5, 10, 15]
    assert [f.seq for f in published] == [0, 1, 2, 3]
    assert cam.poll() is None  # nothing new: returns at once
    bus.publish(keys.NAV_STATE, nav(15, x=0.15))  # a simulator re-sending the state it waits on
    again = cam.poll()
    assert again is not None and again == published[-1]
    bus.publish(keys.NAV_STATE, nav(16, x=0.16))
    assert cam.poll() is None
    got = bus.sent_on(keys.CAMERA_RAW)
    assert [f.state_seq for f in got] == [0, 5, 10, 15, 15]
    f = got[1]
    assert (f.width, f.height, f.encoding) == (320, 240, "jpeg") and f.stamp_ns == 5 * 20_000_000
    assert f.source == "render:case_study"
    img = cv2.imdecode(np.frombuffer(f.data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (240, 320, 3)
    assert frames.last() is not None


def test_bgr8_and_png_encodings_round_trip() -> None:
    for enc in ("bgr8", "png"):
        bus = MemoryBus()
        cam = Camera(small(encoding=enc, decimation=1), bus, WallClock())
        bus.publish(keys.NAV_STATE, nav(3))
        frame = cam.poll()
        assert frame is not None and frame.encoding == enc
        img = decode_frame(frame)
        assert img.shape == (240, 320, 3)
        if enc == "bgr8":
            assert len(frame.data) == 320 * 240 * 3
        expected = cam.renderer.render(nav(3).position_ned_m, nav(3).euler_rad, 3)  # type: ignore[union-attr]
        assert np.array_equal(img, expected)  # lossless encodings give back the rendered pixels


def test_turbidity_override_and_bad_config() -> None:
    bus = MemoryBus()
    cam = Camera(small(turbidity_ntu=18.0), bus, WallClock())
    assert cam.renderer is not None and cam.renderer.optics.ntu == 18.0
    for bad in (
        {"decimation": 0},
        {"jpeg_quality": 0},
        {"source": "webcam"},
        {"source": "device:x"},
        {"turbidity_ntu": -3.0},
        {"fov_deg": 200.0},
    ):
        with pytest.raises(ConfigError):
            small(**bad)
    with pytest.raises(ConfigError, match="scenario"):
        Camera(small(scenario="no_such_world"), bus, WallClock())


def test_encode_and_decode_reject_mismatch() -> None:
    img = np.zeros((10, 20, 3), np.uint8)
    frame = CameraFrame(seq=0, width=30, height=10, encoding="bgr8", data=encode_image(img, "bgr8"))
    with pytest.raises(FrameError) as e:
        decode_frame(frame)
    assert e.value.reason == "shape_mismatch"


def write_video(path: Path, n: int, size: tuple[int, int] = (160, 120)) -> list[tuple[int, int, int]]:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, size)
    assert writer.isOpened()
    colours = [((40 * i) % 255, (200 - 30 * i) % 255, (60 + 25 * i) % 255) for i in range(n)]
    for c in colours:
        frame = np.zeros((size[1], size[0], 3), np.uint8)
        frame[:] = c
        writer.write(frame)
    writer.release()
    return colours


def test_video_file_source_relays_frames_then_reports_the_end(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    colours = write_video(path, 5)
    bus = MemoryBus()
    cam = Camera(small(source=f"file:{path}", width=160, height=120, fps=1000.0), bus, WallClock())
    frames: list[CameraFrame] = []
    deadline = time.monotonic() + 5
    while len(frames) < 5 and time.monotonic() < deadline:
        out = cam.poll()
        if out is not None:
            frames.append(out)
    assert len(frames) == 5
    assert all(f.state_seq == -1 and (f.width, f.height) == (160, 120) for f in frames)
    for f, c in zip(frames, colours, strict=True):
        mean = decode_frame(f).reshape(-1, 3).mean(axis=0)
        assert np.abs(mean - np.array(c)).max() < 12  # JPEG in the AVI and again on the bus
    time.sleep(0.002)
    with pytest.raises(SourceError, match="stopped after 5 frames"):
        cam.poll()
    cam.close()


def test_video_file_source_resizes_and_loops(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    write_video(path, 3)
    src = VideoSource(f"file:{path}", loop=True)
    try:
        shapes = [src.read().shape for _ in range(7)]
    finally:
        src.close()
    assert shapes == [(120, 160, 3)] * 7
    bus = MemoryBus()
    cam = Camera(small(source=f"file:{path}", fps=1000.0), bus, WallClock())
    frame = cam.read_real()
    assert (frame.width, frame.height) == (320, 240) and decode_frame(frame).shape == (240, 320, 3)
    cam.close()


def test_missing_or_broken_sources_are_config_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="no such video file"):
        small(source=f"file:{tmp_path / 'none.mp4'}")
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video at all" * 10)
    with pytest.raises(ConfigError, match="cannot open|no frames"):
        VideoSource(f"file:{junk}")
    assert parse_source("rtsp://10.0.0.2/stream") == ("url", "rtsp://10.0.0.2/stream")
    with pytest.raises(ConfigError):
        parse_source("file:")


def test_missing_video_file_exits_with_code_2(tmp_path: Path) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "services.camera", "--set", f'source="file:{tmp_path / "gone.mp4"}"'],
        cwd=REPO,
        capture_output=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert b"no such video file" in r.stderr


def test_camera_process_answers_decimated_states_over_the_router(
    router: Router, prefix: str, tmp_path: Path
) -> None:
    svc = start_service(
        "services.camera",
        router,
        prefix,
        tmp_path,
        args=[
            "--set",
            "width=320",
            "--set",
            "height=240",
            "--set",
            "decimation=5",
            "--set",
            "jpeg_quality=70",
        ],
    )
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            frames = bus.subscribe(keys.CAMERA_RAW)
            time.sleep(0.5)  # let the router learn the new subscription before the first state goes out
            got: list[CameraFrame] = []
            for k in range(0, 16):
                bus.publish(keys.NAV_STATE, nav(k, x=0.02 * k, yaw=0.01 * k))
                if k % 5 == 0:
                    # As a lockstep simulator would: wait for the frame of this step before going on.
                    deadline = time.monotonic() + 10
                    frame = None
                    while time.monotonic() < deadline:
                        frame = frames.wait(0.5)
                        if frame is not None and frame.state_seq == k:
                            break
                    assert frame is not None and frame.state_seq == k, f"no frame for step {k}"
                    got.append(frame)
                else:
                    time.sleep(0.01)
            assert [f.state_seq for f in got] == [0, 5, 10, 15]
            for f in got:
                img = cv2.imdecode(np.frombuffer(f.data, np.uint8), cv2.IMREAD_COLOR)
                assert img is not None and img.shape == (240, 320, 3)
                assert f.stamp_ns == f.state_seq * 20_000_000
            time.sleep(0.3)
            assert frames.take() is None  # no frames for non-decimated states
        assert metric_value(svc.metrics(), "uvla_camera_frames_total", source="render") == 4
    finally:
        assert svc.stop() == 0


def test_camera_process_with_a_video_that_ends_exits_nonzero(
    router: Router, prefix: str, tmp_path: Path
) -> None:
    path = tmp_path / "short.avi"
    write_video(path, 40)  # 2 s at 20 fps: outlives the readiness check, then ends
    svc = start_service(
        "services.camera",
        router,
        prefix,
        tmp_path,
        args=[
            "--set",
            f'source="file:{path}"',
            "--set",
            "fps=20",
            "--set",
            "width=160",
            "--set",
            "height=120",
        ],
    )
    try:
        svc.proc.wait(15)
    finally:
        code = svc.stop()
    assert code == 1
    assert "real source stopped" in svc.log() and "stopped after 40 frames" in svc.log()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 - the base class's name
        pass


def test_http_url_source_reads_a_served_video(tmp_path: Path) -> None:
    colours = write_video(tmp_path / "clip.avi", 6)
    handler = functools.partial(_QuietHandler, directory=str(tmp_path))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        src = VideoSource(f"http://127.0.0.1:{server.server_address[1]}/clip.avi", max_read_failures=2)
        try:
            means = [src.read().reshape(-1, 3).mean(axis=0) for _ in range(6)]
            with pytest.raises(SourceError):
                src.read()  # the stream ended
        finally:
            src.close()
        for m, c in zip(means, colours, strict=True):
            assert np.abs(m - np.array(c)).max() < 12
        with pytest.raises(ConfigError):
            VideoSource(f"http://127.0.0.1:{server.server_address[1]}/missing.avi")
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)


def test_same_states_give_bit_identical_frames() -> None:
    runs = []
    for _ in range(2):
        bus = MemoryBus()
        cam = Camera(small(), bus, WallClock())
        for k in range(0, 11):
            bus.publish(keys.NAV_STATE, nav(k, x=0.05 * k, yaw=0.02 * k))
            cam.poll()
        runs.append([f.data for f in bus.sent_on(keys.CAMERA_RAW)])
    assert len(runs[0]) == 3 and runs[0] == runs[1]
