"""Camera: renders the forward camera from the scenario and the vehicle state, or relays a real camera.

Consumes `nav/state` and `sim/clock` (rendered source); produces `camera/raw` (CameraFrame, JPEG by
default). Rendered frames are stamped with the state's sim time and `state_seq = seq`, and published
as soon as the render is done.

Which states are rendered:
- lockstep (`sim/clock` says so, or a `camera/request` came) with `lockstep_frames = "demand"`:
  only what is consumed. The cerebellum asks (FrameRequest) for the frame it is about to decide on,
  with the clock held: the last camera step at or before the paused step, k - k % decimation; plus,
  for the recorder, one frame every `record_frame_period_s` of sim time (0: none). A frame is a pure
  function of the state and its seq, so this is the very frame a 10 Hz camera would have made, and
  each state is rendered at most once (a re-sent request, `attempt` > 0, gets it published again).
  States, clocks and requests are taken in their arrival order (one queue), so the set and order of
  frames is the same on every run.
- otherwise (real time, or `lockstep_frames = "every"`): on every NavState with
  seq % decimation == 0 (10 Hz at 50 Hz state with the default 5). In real time, when the newest
  state has already passed a decimation boundary that was not rendered, the newest state is
  rendered instead (counted as a skip). A re-sent state (same seq as the last render) gets the same
  frame again, so a simulator that re-sends after a lost message does not stall.
Real sources (device, file, URL through OpenCV) publish at `fps` with `state_seq = -1`.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from prometheus_client import Counter, Histogram

from services.camera.render import Renderer, RenderParams
from services.camera.sources import SourceError, VideoSource, parse_source
from shared import keys
from shared.bus import Bus
from shared.clock import Clock
from shared.config import ConfigError, ServiceConfig
from shared.frames import encode_image
from shared.messages import CameraFrame, FrameRequest, NavState, SimClock
from shared.runtime import RateLoop, run_service
from shared.scenario import ScenarioError, load_scenario
from shared.sched import SchedulingConfig, raise_priority

log = logging.getLogger("uvla.camera")

FRAMES = Counter("uvla_camera_frames_total", "Camera frames published", ["source"])
SOURCE_ERRORS = Counter("uvla_camera_source_errors_total", "Real sources that stopped delivering frames")
REPUBLISHED = Counter("uvla_camera_republished_total", "Frames sent again for a re-sent NavState")
SKIPPED = Counter("uvla_camera_skipped_total", "Decimation boundaries passed without a render (real time)")
RENDER_SECONDS = Histogram(
    "uvla_camera_render_seconds",
    "Time to render one frame",
    buckets=(0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32),
)
ENCODE_SECONDS = Histogram(
    "uvla_camera_encode_seconds", "Time to encode one frame", buckets=(0.001, 0.002, 0.005, 0.01, 0.02, 0.05)
)

Encoding = Literal["jpeg", "png", "bgr8"]
LockstepFrames = Literal["demand", "every"]
# Camera-step states kept for a requested frame (the clock stops at most a decimation after its step),
# and frames kept for a re-sent request.
RING_STATES = 16
FRAMES_KEPT = 8
Arrival = NavState | SimClock | FrameRequest


@dataclasses.dataclass(frozen=True, kw_only=True)
class CameraConfig(ServiceConfig):
    scenario: str = "case_study"  # built-in name or path to a TOML file
    source: str = "render"  # "render" | "device:N" | "file:PATH" | rtsp/http URL
    turbidity_ntu: float = -1.0  # -1: the scenario's water
    width: int = 640
    height: int = 480
    fov_deg: float = 80.0
    max_render_width: int = 320  # ray-cast at most this wide, then upscale
    decimation: int = 5  # render on NavState seq % decimation == 0
    encoding: Encoding = "jpeg"
    jpeg_quality: int = 85
    seed: int = -1  # sensor noise seed; -1: the scenario's seed
    noise: bool = True
    fps: float = 10.0  # real sources: publish rate
    loop: bool = False  # file source: start again at the end instead of stopping
    motion_blur: bool = True  # blur rendered frames by the vehicle's turn rates over the exposure
    irradiance_scale: float = (
        1.0  # scales the scenario's daylight (< 1: dusk, a covered tank; the benchmark's low light)
    )
    # Lockstep: "demand" renders only the frames a decision uses (the clock stopped) plus the recorder's;
    # "every": every decimation step, as in real time.
    lockstep_frames: LockstepFrames = "demand"
    record_frame_period_s: float = (
        0.0  # lockstep demand: a frame for the recorder every this much sim time (0: none)
    )
    # The decision path under load: ahead of background work, behind the control loop (shared/sched.py).
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)

    def __post_init__(self) -> None:
        # Checked here, before the service connects: a bad file is exit code 2 at once.
        if self.source == "render":
            try:
                load_scenario(self.scenario)
            except ScenarioError as e:
                raise ConfigError(f"scenario: {e}") from None
        kind, arg = parse_source(self.source)
        if kind == "file" and not Path(arg).is_file():
            raise ConfigError(f"source: no such video file {arg!r}")
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ConfigError("width/height: must be in [16, 8192]")
        if not 10.0 <= self.fov_deg <= 170.0:
            raise ConfigError("fov_deg: must be in [10, 170]")
        if self.decimation < 1:
            raise ConfigError("decimation: must be >= 1")
        if not 0.0 <= self.irradiance_scale <= 10.0:
            raise ConfigError("irradiance_scale: must be in [0, 10]")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError("jpeg_quality: must be in [1, 100]")
        if self.turbidity_ntu != -1.0 and not 0.0 <= self.turbidity_ntu <= 1000.0:
            raise ConfigError("turbidity_ntu: -1 (scenario's) or in [0, 1000]")
        if not 0.1 <= self.fps <= 1000.0:
            raise ConfigError("fps: must be in [0.1, 1000]")
        if self.max_render_width < 16:
            raise ConfigError("max_render_width: must be >= 16")
        if not 0.0 <= self.record_frame_period_s <= 3600.0:
            raise ConfigError("record_frame_period_s: must be in [0, 3600] (0: no recorder frames)")


def render_params(cfg: CameraConfig, scenario_seed: int) -> RenderParams:
    return RenderParams(
        width=cfg.width,
        height=cfg.height,
        fov_deg=cfg.fov_deg,
        max_render_width=cfg.max_render_width,
        turbidity_ntu=cfg.turbidity_ntu,
        seed=scenario_seed if cfg.seed < 0 else cfg.seed,
        noise=cfg.noise,
    )


def is_due(seq: int, last_seq: int, decimation: int) -> bool:
    """Render this state? On a decimation boundary, or when one was passed since the last render."""
    if seq <= last_seq:
        return seq < last_seq and seq % decimation == 0  # a restarted simulator counts from 0 again
    return seq % decimation == 0 or (last_seq >= 0 and seq // decimation > last_seq // decimation)


class Camera:
    """Renders (or relays) frames; `poll()` is the non-blocking step, `run()` the process loop."""

    def __init__(self, config: CameraConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.clock = clock
        self.kind, _ = parse_source(config.source)
        self.frames = bus.publisher(keys.CAMERA_RAW)
        self.seq = 0
        self.last_state_seq = -1
        self.last_frame: CameraFrame | None = None
        self.video: VideoSource | None = None
        self.renderer: Renderer | None = None
        self._next_ns = 0
        self._period_ns = int(1e9 / config.fps)
        # Lockstep demand mode (decided by the first lockstep clock seen).
        self.on_demand = False
        self._ring: deque[NavState] = deque(maxlen=RING_STATES)  # recent camera-step states
        self._newest: NavState | None = None
        self._pending: FrameRequest | None = None  # a request whose state has not arrived yet
        self._recent: dict[int, CameraFrame] = {}  # state seq -> its frame (the last FRAMES_KEPT)
        self._record_period_ns = int(round(config.record_frame_period_s * 1e9))
        self._last_record_slot = -1
        self.rendered = 0
        if self.kind == "render":
            try:
                scenario = load_scenario(config.scenario)
            except ScenarioError as e:
                raise ConfigError(f"scenario: {e}") from None
            if config.irradiance_scale != 1.0:
                water = dataclasses.replace(
                    scenario.water,
                    surface_irradiance=scenario.water.surface_irradiance * config.irradiance_scale,
                )
                scenario = dataclasses.replace(scenario, water=water)
            self.renderer = Renderer(scenario, render_params(config, scenario.seed))
            # One queue for states and clocks, in arrival order: which frames a lockstep run renders
            # then depends only on the order the simulator published them in.
            self._inbox: deque[Arrival] = deque(maxlen=4096)
            self._inbox_cond = threading.Condition()
            bus.on_message(keys.NAV_STATE, self._arrive)
            bus.on_message(keys.SIM_CLOCK, self._arrive)
            bus.on_message(keys.CAMERA_REQUEST, self._arrive)
            self.source_name = f"render:{scenario.name}"
        else:
            self.video = VideoSource(config.source, loop=config.loop)
            self.source_name = config.source[:256]

    # rendered source ----------------------------------------------------------------------------------

    def _arrive(self, msg: Arrival) -> None:
        # On the receive thread: queue only (rendering happens in poll/step).
        with self._inbox_cond:
            self._inbox.append(msg)
            self._inbox_cond.notify_all()

    def _take_inbox(self, timeout_s: float = 0.0, stop: threading.Event | None = None) -> list[Arrival]:
        end = time.monotonic() + timeout_s
        with self._inbox_cond:
            while not self._inbox and timeout_s > 0:
                left = end - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    break
                self._inbox_cond.wait(min(left, 0.05))
            out = list(self._inbox)
            self._inbox.clear()
        return out

    def handle_inputs(self, items: Sequence[Arrival]) -> CameraFrame | None:
        """States, clocks and requests in arrival order; returns the last frame published, if any."""
        out: CameraFrame | None = None
        newest: NavState | None = None
        for item in items:
            if isinstance(item, NavState):
                if self.on_demand:
                    out = self._note_state(item) or out
                else:
                    newest = item
                continue
            lockstep = item.mode == "lockstep" if isinstance(item, SimClock) else True
            if lockstep and not self.on_demand and self.config.lockstep_frames == "demand":
                self.on_demand = True
                log.info(
                    "lockstep: rendering on demand",
                    extra={"record_frame_period_s": self.config.record_frame_period_s},
                )
            if isinstance(item, FrameRequest) and self.on_demand:
                out = self._serve(item) or out
        if newest is not None:  # every-decimation mode: the newest state only (latest-only semantics)
            out = self.handle_state(newest) or out
        return out

    def _note_state(self, state: NavState) -> CameraFrame | None:
        """Demand mode: keep camera-step states; render the recorder's frame and a pending request."""
        if self._newest is not None and state.seq < self._newest.seq:
            self._ring.clear()  # a restarted simulator counts from 0 again
            self._recent.clear()
            self._last_record_slot = -1
        self._newest = state
        out = None
        if state.seq % self.config.decimation == 0:
            if not self._ring or self._ring[-1].seq != state.seq:
                self._ring.append(state)
            if self._record_period_ns > 0:
                slot = state.stamp_ns // self._record_period_ns
                if slot > self._last_record_slot:
                    self._last_record_slot = slot
                    out = self._render_once(state)
        req = self._pending
        if req is not None and (state.seq == req.state_seq or req.state_seq < state.seq <= req.max_state_seq):
            self._pending = None
            out = self._render_once(state)
        return out

    def _serve(self, req: FrameRequest) -> CameraFrame | None:
        """The frame of the requested state (once; again for a re-sent request)."""
        state = next((s for s in reversed(self._ring) if s.seq == req.state_seq), None)
        if (
            state is None
            and self._newest is not None
            and req.state_seq <= self._newest.seq <= req.max_state_seq
        ):
            state = (
                self._newest
            )  # started after that step (a restart): the newest state still counts as fresh
        if state is None:
            self._pending = req  # its state has not arrived yet
            return None
        self._pending = None
        frame = self._recent.get(state.seq)
        if frame is None:
            return self._render(state)
        if req.attempt > 0:  # the first one may have been lost: send it again
            self.frames.put(frame)
            REPUBLISHED.inc()
            return frame
        return None  # already published (the recorder's frame of that step)

    def _render_once(self, state: NavState) -> CameraFrame | None:
        return None if state.seq in self._recent else self._render(state)

    def handle_state(self, state: NavState) -> CameraFrame | None:
        """Render and publish for this state if it is due; returns the published frame."""
        if state.seq == self.last_state_seq and self.last_frame is not None:
            # The simulator re-sent a state it is still waiting on: the frame may have been lost.
            self.frames.put(self.last_frame)
            REPUBLISHED.inc()
            return self.last_frame
        if not is_due(state.seq, self.last_state_seq, self.config.decimation):
            return None
        if state.seq % self.config.decimation != 0:
            SKIPPED.inc()
        return self._render(state)

    def _render(self, state: NavState) -> CameraFrame:
        assert self.renderer is not None
        t0 = time.perf_counter()
        img = self.renderer.render(
            state.position_ned_m,
            state.euler_rad,
            state.seq,
            angular_velocity_body_radps=state.angular_velocity_body_radps
            if self.config.motion_blur
            else None,
        )
        RENDER_SECONDS.observe(time.perf_counter() - t0)
        self.rendered += 1
        self.last_state_seq = state.seq
        self.last_frame = self._publish(img, state.seq, state.stamp_ns)
        self._recent[state.seq] = self.last_frame
        if len(self._recent) > FRAMES_KEPT:
            del self._recent[next(iter(self._recent))]
        return self.last_frame

    def _publish(self, img: np.ndarray, state_seq: int, stamp_ns: int) -> CameraFrame:
        cfg = self.config
        t0 = time.perf_counter()
        data = encode_image(img, cfg.encoding, cfg.jpeg_quality)
        ENCODE_SECONDS.observe(time.perf_counter() - t0)
        h, w = img.shape[:2]
        frame = CameraFrame(
            stamp_ns=stamp_ns,
            seq=self.seq,
            state_seq=state_seq,
            width=w,
            height=h,
            encoding=cfg.encoding,
            data=data,
            source=self.source_name,
        )
        self.frames.put(frame)
        self.seq += 1
        FRAMES.labels(self.kind).inc()
        return frame

    # real source ---------------------------------------------------------------------------------------

    def read_real(self) -> CameraFrame:
        """Read, resize to the configured size and publish one frame from the real source."""
        assert self.video is not None
        img, captured_ns = self.video.read_stamped()
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        if img.shape[:2] != (self.config.height, self.config.width):
            img = cv2.resize(img, (self.config.width, self.config.height), interpolation=cv2.INTER_AREA)
        # Streams carry their capture time (sources.CaptureClock); devices and files: the read time.
        return self._publish(img, -1, captured_ns if self.video.stream else self.clock.now_ns())

    # steps ------------------------------------------------------------------------------------------------

    def poll(self) -> CameraFrame | None:
        """Non-blocking: handle the newest state (rendered) or a frame that is due (real); never waits."""
        if self.video is not None:
            now = self.clock.now_ns()
            if now < self._next_ns:
                return None
            self._next_ns = (
                max(self._next_ns + self._period_ns, now) if self._next_ns else now + self._period_ns
            )
            return self.read_real()
        items = self._take_inbox()
        return self.handle_inputs(items) if items else None

    def _relay_one(self) -> None:
        self.read_real()

    def step(self, timeout_s: float, stop: threading.Event) -> CameraFrame | None:
        """Wait up to `timeout_s` for states or clocks, then handle them (rendered source)."""
        items = self._take_inbox(timeout_s, stop)
        return self.handle_inputs(items) if items else None

    def run(self, stop: threading.Event) -> None:
        raise_priority(self.config.scheduling, "camera")
        if self.video is not None:
            log.info("relaying a real source", extra={"source": self.config.source, "fps": self.config.fps})
            try:
                RateLoop("camera", self.config.fps, self.clock).run(self._relay_one, stop)
            except SourceError as e:
                # The process exits non-zero, so its liveliness token goes and the launcher sees it.
                SOURCE_ERRORS.inc()
                log.error("real source stopped", extra={"source": self.config.source, "error": str(e)})
                raise
            return
        while not stop.is_set():
            self.step(0.5, stop)

    def close(self) -> None:
        if self.video is not None:
            self.video.close()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("camera", CameraConfig, Camera, argv)
