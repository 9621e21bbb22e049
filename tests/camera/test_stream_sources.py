"""The BlueROV2 camera: H.264 RTP/UDP (BlueOS's port 5600 stream) through an SDP file, with capture times.

The stream is made by Debian's ffmpeg on loopback (apt-get install ffmpeg), H.264 with its
parameter sets in-band, as BlueOS's GStreamer pipeline sends them; the camera service is a real
process publishing on a real router.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from services.camera.sources import CaptureClock, parse_source, sdp_for_rtp
from shared import keys
from shared.bus import ZenohBus
from shared.config import ConfigError
from tests.support import Router, bus_config, start_service

FFMPEG = shutil.which("ffmpeg")


def test_rtp_source_spec_and_the_sdp_the_receiver_writes() -> None:
    assert parse_source("rtp://0.0.0.0:5600") == ("rtp", "0.0.0.0:5600")
    with pytest.raises(ConfigError):
        parse_source("rtp://nowhere")
    sdp = sdp_for_rtp("0.0.0.0", 5600)
    assert "m=video 5600 RTP/AVP 96" in sdp and "a=rtpmap:96 H264/90000" in sdp


def test_capture_clock_follows_stream_time_and_never_stamps_after_arrival() -> None:
    c = CaptureClock(max_lag_s=0.5)
    assert c.stamp(1000.0, 10_000_000_000) == 10_000_000_000
    # Decoded 30 ms late: stamped by the stream's own clock, 100 ms after the first frame.
    assert c.stamp(1100.0, 10_130_000_000) == 10_100_000_000
    # A stream clock running ahead of arrival re-anchors instead of stamping in the future.
    assert c.stamp(1300.0, 10_150_000_000) == 10_150_000_000 and c.reanchored == 1
    assert c.stamp(0.0, 11_000_000_000) == 11_000_000_000  # no stream time: arrival


def _free_udp() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.integration
@pytest.mark.skipif(
    FFMPEG is None, reason="needs Debian's ffmpeg (apt-get install ffmpeg) to make the stream"
)
def test_camera_service_publishes_an_rtp_h264_stream_with_capture_times(
    router: Router, prefix: str, tmp_path: Path
) -> None:
    port = _free_udp()
    assert FFMPEG is not None
    sender = subprocess.Popen(
        [
            FFMPEG,
            "-hide_banner",
            "-loglevel",
            "error",
            "-re",
            "-f",
            "lavfi",
            "-i",
            "testsrc=size=320x240:rate=15",
            "-c:v",
            "libx264",
            "-preset",
            "ultrafast",
            "-tune",
            "zerolatency",
            "-pix_fmt",
            "yuv420p",
            "-x264-params",
            "repeat-headers=1:keyint=15",
            "-f",
            "rtp",
            f"rtp://127.0.0.1:{port}",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    cam = None
    try:
        t0 = time.time_ns()
        cam = start_service(
            "services.camera",
            router,
            prefix,
            tmp_path,
            [
                "--set",
                f'source="rtp://127.0.0.1:{port}"',
                "--set",
                "fps=10",
                "--set",
                "width=160",
                "--set",
                "height=120",
            ],
            timeout_s=60,
        )
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            frames = bus.subscribe(keys.CAMERA_RAW)
            got = []
            deadline = time.monotonic() + 20
            while len(got) < 8 and time.monotonic() < deadline:
                f = frames.wait(0.5)
                if f is not None:
                    got.append((f, time.time_ns()))
        assert len(got) >= 8, cam.log()[-2000:]
        for f, received in got:
            assert f.state_seq == -1 and (f.width, f.height) == (160, 120) and f.source.startswith("rtp://")
            assert t0 <= f.stamp_ns <= received  # a capture time: after the start, before we got it
        stamps = [f.stamp_ns for f, _ in got]
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    finally:
        if cam is not None:
            cam.stop()
        sender.terminate()
        sender.wait(5)
