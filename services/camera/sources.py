"""Real frame sources through OpenCV: a device index, a video file, an RTSP/HTTP stream, or RTP/UDP.

Source specs (config `source`): "device:0", "file:path/to/video.mp4", "rtsp://..." / "http(s)://...",
"rtp://0.0.0.0:5600" (BlueOS's default camera stream: H.264 over RTP/UDP, payload 96, port 5600).
OpenCV's FFmpeg backend reads RTSP directly and RTP/UDP only through an SDP file, which the
receiver writes itself here (`sdp_for_rtp`): it names the port and the codec, and the H.264
parameter sets come in-band (GStreamer's rtph264pay config-interval, as BlueOS sends them).
FFmpeg's options go in OPENCV_FFMPEG_CAPTURE_OPTIONS, the variable OpenCV reads when it opens a
capture (protocol whitelist for the SDP; RTSP over TCP unless `rtsp_transport` says udp).
Streams are read by a thread that keeps only the newest frame, with its capture time: the wall
clock at its arrival, refined by the stream's own timestamps (`CaptureClock`), so a frame is
published with when it was taken, not when the service got round to it.
Opening a source that does not exist or does not deliver a first frame is a `ConfigError` (the
service exits with code 2); a source that stops mid-run is a `SourceError` after
`max_read_failures` consecutive failed reads (files: at the end, unless `loop`).
"""

from __future__ import annotations

import os
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from shared.config import ConfigError


class SourceError(RuntimeError):
    """A real source stopped delivering frames."""


def parse_source(spec: str) -> tuple[str, str]:
    """("render" | "device" | "file" | "url", argument); ConfigError on anything else."""
    if spec == "render":
        return "render", ""
    if spec.startswith("device:"):
        arg = spec[len("device:") :]
        if not arg.isdigit():
            raise ConfigError(f"source: device index must be a non-negative integer, got {spec!r}")
        return "device", arg
    if spec.startswith("file:"):
        arg = spec[len("file:") :]
        if not arg:
            raise ConfigError("source: file: needs a path")
        return "file", arg
    if spec.startswith(("rtsp://", "http://", "https://")):
        return "url", spec
    if spec.startswith("rtp://"):
        host, _, port = spec[len("rtp://") :].rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"source: expected rtp://HOST:PORT (BlueOS: rtp://0.0.0.0:5600), got {spec!r}")
        return "rtp", spec[len("rtp://") :]
    raise ConfigError(
        f"source: expected 'render', 'device:N', 'file:PATH', an rtsp/http URL or rtp://HOST:PORT, got {spec!r}"
    )


def sdp_for_rtp(host: str, port: int, payload: int = 96) -> str:
    """The SDP a receiver needs for an H.264 RTP/UDP stream to `port` (parameter sets in-band)."""
    addr = "0.0.0.0" if host in ("", "*") else host
    return (
        "v=0\r\no=- 0 0 IN IP4 127.0.0.1\r\ns=uvla camera\r\n"
        f"c=IN IP4 {addr}\r\nt=0 0\r\nm=video {port} RTP/AVP {payload}\r\n"
        f"a=rtpmap:{payload} H264/90000\r\na=fmtp:{payload} packetization-mode=1\r\n"
    )


class CaptureClock:
    """Stream timestamps (ms) -> capture times (wall ns), anchored to arrival, never later than it.

    The first frame anchors the stream clock to its arrival; later frames are stamped by their
    stream time from there (decode and scheduling jitter do not show). A stamp that would be after
    the frame's arrival, or more than `max_lag_s` before it, re-anchors (a sender restart, drift).
    """

    def __init__(self, max_lag_s: float = 0.5) -> None:
        self.max_lag_ns = int(max_lag_s * 1e9)
        self.anchor: tuple[float, int] | None = None  # (stream ms, wall ns)
        self.reanchored = 0

    def stamp(self, stream_ms: float, arrival_ns: int) -> int:
        if stream_ms is None or not np.isfinite(stream_ms) or stream_ms <= 0:
            return arrival_ns  # the stream has no timestamps: arrival is the best we know
        if self.anchor is None:
            self.anchor = (stream_ms, arrival_ns)
            return arrival_ns
        t = self.anchor[1] + int((stream_ms - self.anchor[0]) * 1e6)
        if t > arrival_ns or arrival_ns - t > self.max_lag_ns:
            self.anchor = (stream_ms, arrival_ns)
            self.reanchored += 1
            return arrival_ns
        return t


def _ffmpeg_options(kind: str, rtsp_transport: str) -> str:
    if kind == "rtp":
        return "protocol_whitelist;file,rtp,udp|fflags;nobuffer"
    return f"rtsp_transport;{rtsp_transport}|fflags;nobuffer"


class VideoSource:
    """Frames from cv2.VideoCapture, BGR uint8."""

    def __init__(
        self,
        spec: str,
        loop: bool = False,
        max_read_failures: int = 10,
        rtsp_transport: str = "tcp",
        open_timeout_s: float = 10.0,
    ) -> None:
        kind, arg = parse_source(spec)
        if kind == "render":
            raise ConfigError("source: 'render' is not a video source")
        self.spec = spec
        self.kind = kind
        self.loop = loop and kind == "file"
        self.max_read_failures = 1 if kind == "file" and not loop else max_read_failures
        if kind == "file" and not Path(arg).is_file():
            raise ConfigError(f"source: no such video file {arg!r}")
        target: int | str = int(arg) if kind == "device" else arg
        self._sdp: Path | None = None
        self.stream = kind == "rtp" or (kind == "url" and spec.startswith("rtsp://"))
        if kind == "rtp":
            host, _, port = arg.rpartition(":")
            fd, name = tempfile.mkstemp(prefix="uvla_camera_", suffix=".sdp")
            with os.fdopen(fd, "w") as fh:
                fh.write(sdp_for_rtp(host, int(port)))
            self._sdp = Path(name)
            target = name
        if self.stream:
            # OpenCV reads FFmpeg's options from the environment when it opens the capture.
            os.environ["OPENCV_FFMPEG_CAPTURE_OPTIONS"] = _ffmpeg_options(kind, rtsp_transport)
            self.cap = cv2.VideoCapture(
                target,
                cv2.CAP_FFMPEG,
                [
                    cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
                    int(open_timeout_s * 1000),
                    cv2.CAP_PROP_READ_TIMEOUT_MSEC,
                    int(open_timeout_s * 1000),
                ],
            )
        else:
            self.cap = cv2.VideoCapture(target)
        if not self.cap.isOpened():
            self.cap.release()
            raise ConfigError(f"source: cannot open {spec!r}")
        ok, first = self.cap.read()
        if not ok or first is None:
            self.cap.release()
            raise ConfigError(f"source: {spec!r} opened but delivers no frames")
        self._pending: np.ndarray | None = first
        self.frames_read = 1
        self._failures = 0
        self.clock = CaptureClock()
        self.capture_ns = self.clock.stamp(self.cap.get(cv2.CAP_PROP_POS_MSEC), time.time_ns())
        self._latest: tuple[np.ndarray, int] | None = None
        self._cond = threading.Condition()
        self._error: str = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if self.stream:
            self._latest = (first, self.capture_ns)
            self._pending = None
            self._thread = threading.Thread(target=self._grab, daemon=True, name="camera-grab")
            self._thread.start()

    def _grab(self) -> None:
        """Stream reader: keep only the newest frame (no latency builds up in OpenCV's buffer)."""
        failures = 0
        while not self._stop.is_set():
            ok, frame = self.cap.read()
            arrival = time.time_ns()
            if not ok or frame is None:
                failures += 1
                if failures >= self.max_read_failures:
                    with self._cond:
                        self._error = f"source {self.spec!r} stopped after {self.frames_read} frames"
                        self._cond.notify_all()
                    return
                continue
            failures = 0
            stamp = self.clock.stamp(self.cap.get(cv2.CAP_PROP_POS_MSEC), arrival)
            with self._cond:
                self._latest = (frame, stamp)
                self.frames_read += 1
                self._cond.notify_all()

    def read_stamped(self, timeout_s: float = 5.0) -> tuple[np.ndarray, int]:
        """The next frame and its capture time (wall ns); SourceError when the source has stopped."""
        if not self.stream:
            img = self.read()
            return img, time.time_ns()
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None and not self._error:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise SourceError(f"source {self.spec!r}: no frame for {timeout_s:g} s")
                self._cond.wait(left)
            if self._latest is None:
                raise SourceError(self._error)
            (img, stamp), self._latest = self._latest, None
        self.capture_ns = stamp
        return img, stamp

    def read(self) -> np.ndarray:
        """The next frame; SourceError when the source has stopped."""
        if self.stream:
            return self.read_stamped()[0]
        if self._pending is not None:
            frame, self._pending = self._pending, None
            return frame
        while True:
            ok, frame = self.cap.read()
            if ok and frame is not None:
                self._failures = 0
                self.frames_read += 1
                return frame
            if self.loop:
                self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok, frame = self.cap.read()
                if ok and frame is not None:
                    self.frames_read += 1
                    return frame
            self._failures += 1
            if self._failures >= self.max_read_failures:
                raise SourceError(f"source {self.spec!r} stopped after {self.frames_read} frames")

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.cap.release()
        if self._sdp is not None:
            self._sdp.unlink(missing_ok=True)
