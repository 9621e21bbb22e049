"""Real frame sources through OpenCV: a device index, a video file, or an RTSP/HTTP stream.

Source specs (config `source`): "device:0", "file:path/to/video.mp4", "rtsp://..." / "http(s)://...".
Opening a source that does not exist or does not deliver a first frame is a `ConfigError` (the
service exits with code 2); a source that stops mid-run is a `SourceError` after
`max_read_failures` consecutive failed reads (files: at the end, unless `loop`).
"""

from __future__ import annotations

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
    raise ConfigError(f"source: expected 'render', 'device:N', 'file:PATH' or an rtsp/http URL, got {spec!r}")


class VideoSource:
    """Frames from cv2.VideoCapture, BGR uint8."""

    def __init__(self, spec: str, loop: bool = False, max_read_failures: int = 10) -> None:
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

    def read(self) -> np.ndarray:
        """The next frame; SourceError when the source has stopped."""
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
        self.cap.release()
