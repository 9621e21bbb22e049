"""Enhance: camera/raw frames in, enhanced JPEG frames with quality metrics out.

Consumes `camera/raw` (latest-only: a slow stage never builds a backlog; frames superseded before
they are processed are counted as dropped) and publishes `camera/enhanced` with UIQM/UCIQE before
and after enhancement (computed on a copy downscaled to `metric_width_px`, for speed, and at most
once per `metrics_period_s` of the frames' own time: the first frame of each period has them, the
others carry 0.0) and the processing time. Frames are decoded by shared/frames.py, which reads the
real size from the encoded header first, so a decompression bomb is refused undecoded. Bad frames
(empty, undecodable, over `max_pixels` or unlike their declared size) are counted in
`uvla_enhance_frames_rejected_total{reason}` and skipped; single-colour frames, and any frame a
stage fails on, are passed through unenhanced and counted in `uvla_enhance_frames_passthrough_total{reason}`.
The colour stage balances each frame on gray-world means that follow the water over
`params.wb_time_constant_s` of frame time (pipeline.WhiteBalance), as a camera's auto white balance
does, so an object that fills the view keeps its colour.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Sequence

import cv2
import numpy as np
from prometheus_client import Counter, Gauge, Histogram

from services.enhance import metrics
from services.enhance.pipeline import (
    DEFAULT_STAGES,
    PipelineParams,
    WhiteBalance,
    enhance,
    pipeline_name,
    validate_stages,
)
from shared import frames, keys
from shared.bus import Bus
from shared.clock import Clock
from shared.config import ConfigError, ServiceConfig
from shared.messages import CameraFrame, EnhancedFrame
from shared.runtime import run_service
from shared.sched import SchedulingConfig, raise_priority

log = logging.getLogger("uvla.enhance")

FRAMES = Counter("uvla_enhance_frames_total", "Frames published on camera/enhanced")
UIQM = Gauge("uvla_enhance_uiqm", "UIQM of the last enhanced frame")
UCIQE = Gauge("uvla_enhance_uciqe", "UCIQE of the last enhanced frame")
REJECTED = Counter("uvla_enhance_frames_rejected_total", "Raw frames rejected (not published)", ["reason"])
PASSTHROUGH = Counter("uvla_enhance_frames_passthrough_total", "Frames published unenhanced", ["reason"])
DROPPED = Counter("uvla_enhance_frames_dropped_total", "Raw frames superseded before they were processed")
PROCESS_SECONDS = Histogram(
    "uvla_enhance_process_seconds",
    "Decode + enhance + metrics + encode time of one frame",
    buckets=(0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0),
)


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnhanceConfig(ServiceConfig):
    stages: tuple[str, ...] = DEFAULT_STAGES  # in order; empty = off (pass frames through)
    params: PipelineParams = dataclasses.field(default_factory=PipelineParams)
    jpeg_quality: int = 90
    quality_metrics: bool = True  # UIQM/UCIQE before and after (0.0 when off)
    # Metrics are for people watching, not for decisions: on the first frame of each period of frame
    # time (sim time in lockstep, so the same frames get them on every run); 0: on every frame.
    metrics_period_s: float = 1.0
    metric_width_px: int = 320  # metrics run on a copy this wide (area-downscaled); <= 0: full size
    flat_range_dn: int = 2  # a frame whose values span at most this is a single colour: passed through
    max_pixels: int = frames.DEFAULT_MAX_PIXELS  # real (header) size; larger frames are rejected undecoded
    # The decision path under load: ahead of background work, behind the control loop (shared/sched.py).
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)

    def __post_init__(self) -> None:
        validate_stages(self.stages)
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError("jpeg_quality: must be in 1..100")
        if self.flat_range_dn < 0:
            raise ConfigError("flat_range_dn: must be >= 0")
        if self.max_pixels < 1:
            raise ConfigError("max_pixels: must be >= 1")
        if not 0.0 <= self.metrics_period_s <= 3600.0:
            raise ConfigError("metrics_period_s: must be in [0, 3600] (0: every frame)")


def quality(bgr: np.ndarray, metric_width_px: int) -> tuple[float, float]:
    """(UIQM, UCIQE) on the downscaled copy; finite by construction, 0.0 as a last resort."""
    small = metrics.downscale(bgr, metric_width_px)

    def safe(v: float) -> float:
        return v if math.isfinite(v) and abs(v) < 1e6 else 0.0

    return safe(metrics.uiqm(small)), safe(metrics.uciqe(small))


class Enhancer:
    """Frame logic without bus I/O: one CameraFrame in, one EnhancedFrame out (or frames.FrameError)."""

    def __init__(self, config: EnhanceConfig) -> None:
        self.config = config
        self.name = pipeline_name(config.stages)
        self._logged: set[tuple[str, str]] = set()
        self._metrics_period_ns = int(round(config.metrics_period_s * 1e9))
        self._last_metrics_slot: int | None = None
        self.metrics_computed = 0
        tc = config.params.wb_time_constant_s
        self.white_balance = WhiteBalance(tc) if tc > 0.0 else None

    def metrics_due(self, stamp_ns: int) -> bool:
        """UIQM/UCIQE for a frame of this stamp? The first one in each period (any other period counts as new)."""
        if not self.config.quality_metrics:
            return False
        if self._metrics_period_ns <= 0:
            return True
        slot = stamp_ns // self._metrics_period_ns
        if slot == self._last_metrics_slot:
            return False
        self._last_metrics_slot = slot
        return True

    def note(self, kind: str, reason: str, detail: str) -> None:
        # Log the first occurrence of each reason; the counters carry the rest.
        if (kind, reason) not in self._logged:
            self._logged.add((kind, reason))
            log.warning(f"frame {kind}", extra={"reason": reason, "detail": detail[:300]})

    def process(self, frame: CameraFrame, dropped_frames: int) -> EnhancedFrame:
        t0 = time.perf_counter()
        cfg = self.config
        raw = frames.decode_frame(frame, cfg.max_pixels)
        name = self.name
        if int(raw.max()) - int(raw.min()) <= cfg.flat_range_dn:
            out, name = raw, "passthrough:flat"
            PASSTHROUGH.labels("flat").inc()
        elif not cfg.stages:
            out = raw
        else:
            try:
                out = enhance(raw, cfg.stages, cfg.params, self.white_balance, frame.stamp_ns * 1e-9)
            except (cv2.error, ValueError, ArithmeticError) as e:
                out, name = raw, "passthrough:error"
                PASSTHROUGH.labels("error").inc()
                self.note("passthrough", "error", repr(e))
        if out is raw and frame.encoding == "jpeg":
            data = frame.data  # unchanged frame: forward the camera's JPEG as is
        else:
            data = frames.encode_jpeg(out, cfg.jpeg_quality)
        uiqm_raw = uciqe_raw = uiqm = uciqe = 0.0
        if self.metrics_due(frame.stamp_ns):
            self.metrics_computed += 1
            uiqm_raw, uciqe_raw = quality(raw, cfg.metric_width_px)
            uiqm, uciqe = (uiqm_raw, uciqe_raw) if out is raw else quality(out, cfg.metric_width_px)
        process_s = time.perf_counter() - t0
        PROCESS_SECONDS.observe(process_s)
        return EnhancedFrame(
            stamp_ns=frame.stamp_ns,
            seq=frame.seq,
            state_seq=frame.state_seq,
            width=out.shape[1],
            height=out.shape[0],
            encoding="jpeg",
            data=data,
            pipeline=name,
            uiqm_raw=uiqm_raw,
            uciqe_raw=uciqe_raw,
            uiqm=uiqm,
            uciqe=uciqe,
            process_ms=process_s * 1e3,
            dropped_frames=dropped_frames,
        )


class EnhanceService:
    """camera/raw -> camera/enhanced, newest frame only. `poll()` never blocks."""

    def __init__(self, config: EnhanceConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.enhancer = Enhancer(config)
        self.raw = bus.subscribe(keys.CAMERA_RAW)
        self.out = bus.publisher(keys.CAMERA_ENHANCED)
        self.taken = 0
        self.rejected = 0
        self.published = 0
        self._dropped_seen = 0

    @property
    def dropped_frames(self) -> int:
        """Raw frames received but overwritten in the latest-only inbox before they were taken."""
        return max(0, self.raw.received - self.taken - len(self.raw))

    def handle(self, frame: CameraFrame) -> EnhancedFrame | None:
        self.taken += 1
        dropped = self.dropped_frames
        if dropped > self._dropped_seen:
            DROPPED.inc(dropped - self._dropped_seen)
            self._dropped_seen = dropped
        try:
            msg = self.enhancer.process(frame, dropped)
        except frames.FrameError as e:
            self.rejected += 1
            REJECTED.labels(e.reason).inc()
            self.enhancer.note("rejected", e.reason, str(e))
            return None
        self.out.put(msg)
        self.published += 1
        FRAMES.inc()
        UIQM.set(msg.uiqm)
        UCIQE.set(msg.uciqe)
        return msg

    def poll(self) -> EnhancedFrame | None:
        """Process the newest waiting raw frame, if any; returns what was published."""
        frame = self.raw.take()
        return None if frame is None else self.handle(frame)

    def step(self) -> bool:
        return self.poll() is not None

    def run(self, stop: threading.Event) -> None:
        raise_priority(self.config.scheduling, "enhance")
        while not stop.is_set():
            frame = self.raw.wait(0.5, stop)
            if frame is not None:
                self.handle(frame)


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("enhance", EnhanceConfig, EnhanceService, argv)
