"""Cerebellum configuration: the mission rules (nested), the step cycle's timing, the model endpoint."""

from __future__ import annotations

import dataclasses
from typing import Literal

from services.cerebellum.guard import GuardConfig, Toggle
from shared.config import ConfigError, ServiceConfig
from shared.lockstep import CEREBELLUM, OptionalParticipant, Participant
from shared.messages import BrainMode
from shared.sched import SchedulingConfig
from shared.vlm.config import VlmConfig


@dataclasses.dataclass(frozen=True, kw_only=True)
class Rules:
    """The limits of one mission run (`[cerebellum.rules]`)."""

    mode: BrainMode = "dbm"  # dbm: plan from the cloud brain + executor; sbm: the single-brain baseline
    max_steps: int = 200
    max_consecutive_fallbacks: int = (
        5  # bad replies or missing frames in a row; an unreachable model has its own limit
    )
    history_len: int = 5
    max_replans: int = 1
    sub_task_max_steps: int = 0  # a sub-task that takes this many steps triggers a re-plan; 0 = never

    def __post_init__(self) -> None:
        if self.max_steps < 1 or self.max_consecutive_fallbacks < 1 or self.history_len < 1:
            raise ConfigError("max_steps, max_consecutive_fallbacks, history_len: must be >= 1")
        if self.max_replans < 0 or self.sub_task_max_steps < 0:
            raise ConfigError("max_replans, sub_task_max_steps: must be >= 0")


@dataclasses.dataclass(frozen=True, kw_only=True)
class CerebellumConfig(ServiceConfig):
    rules: Rules = dataclasses.field(default_factory=Rules)
    vlm: VlmConfig = dataclasses.field(default_factory=VlmConfig)
    participant: Participant = CEREBELLUM  # name in ClockHold
    # Lockstep with the link emulator gating the clock: hold the clock for it before each uplink
    # message, so it schedules the delivery at the exact sim step (see services/link_emu).
    link_participant: OptionalParticipant = ""
    # Lockstep: charge the think time as a clock hold at (paused step + think_latency_s / step_s),
    # so the command goes out on an exact step; off: release, then wait think_latency_s of clock time.
    exact_latency: bool = False
    step_s: float = 0.02  # the simulator's step
    snapshot_wait_wall_s: float = (
        15.0  # lockstep, clock held at the start: wall time to wait for the first frame
    )
    lockstep: bool = True  # hold the sim clock while the model thinks
    frame_topic: Literal["enhanced", "raw"] = "enhanced"
    frame_decimation_steps: int = 0  # the camera's decimation; > 0 makes the wanted frame exact (determinism)
    frame_max_age_steps: int = (
        25  # a frame older than this is stale (decimation 0) and, past the wait, not used
    )
    frame_wait_s: float = 1.0  # wall: how long to wait for a fresh frame before using an older one
    # Lockstep: ask the camera for the frame a decision (or a plan snapshot) will use (FrameRequest),
    # again after this much wall time without it (a camera that renders on demand renders nothing else).
    frame_request_resend_s: float = 0.5
    frames_kept: int = 8
    pause_ack_timeout_s: float = 5.0  # wall: give up waiting for SimClock(paused) and think anyway
    think_latency_s: float = 0.5  # clock time charged for thinking before the command goes out
    motion_timeout_s: float = 3.0  # clock time: a command not done by then is given up (counted)
    time_limit_s: float = 0.0  # clock time per mission; 0 = none
    plan_timeout_s: float = 60.0  # clock time without a plan (link down): run the mission as one sub-task
    plan_retry_s: float = 5.0  # first re-request interval; doubles up to plan_retry_max_s
    plan_retry_max_s: float = 20.0
    # A brain that fails (the executor's endpoint, or the planner behind the link): hold, ask again
    # after brain_retry_s (doubling up to brain_retry_max_s), and end the mission as a failure once
    # it has failed for brain_outage_abort_s of clock time without one good answer.
    brain_retry_s: float = 1.0
    brain_retry_max_s: float = 8.0
    brain_outage_abort_s: float = 30.0
    snapshot_wait_s: float = 2.0  # clock time to wait for a first frame before planning without a snapshot
    snapshot_width_px: int = 160
    snapshot_height_px: int = 120
    snapshot_quality: int = 40
    hold_refresh_s: float = (
        1.0  # while waiting (plan, model retry), re-send hold this often (each lasts one motion)
    )
    telemetry_period_s: float = 5.0
    # What crosses the uplink: "auto" picks by `link/state` (a narrow link gets the compact plan
    # request, without snapshot, and compact telemetry; the full forms before any link state is seen),
    # "full" or "compact" always. Compact telemetry goes at its own, slower period: one ~30 B frame
    # every 30 s is 12 % of an 80 bit/s modem's time.
    uplink_form: Literal["auto", "full", "compact"] = "auto"
    telemetry_compact_period_s: float = 30.0
    idle_wait_s: float = 0.02  # wall: run-loop wait for bus activity between polls
    # Plan and progress survive a restart here (state.json, written atomically); '' = not kept.
    state_dir: str = ""
    # Sonar: the fan as the executor's second image (auto: whenever a sonar publishes one; on: wait
    # for it in lockstep, as for the camera frame; off: camera only), and the collision guard.
    sonar_image: Toggle = "auto"
    sonar_image_max_age_s: float = 3.0  # clock: an older fan is not shown
    sonar_wait_s: float = (
        2.0  # wall, lockstep: how long to wait for the sonar's picture or pings of the paused step
    )
    guard: GuardConfig = dataclasses.field(default_factory=GuardConfig)
    # A real vehicle (a bridge in the simulator's place): a step starts only while the bridge reports the
    # mission's preflight passed (vehicle/status ready_for_mission); past the timeout the mission fails.
    wait_for_vehicle: bool = False
    vehicle_ready_timeout_s: float = (
        30.0  # wall: how long a step waits for the preflight before the mission fails
    )
    # The decision path under load: ahead of background work, behind the control loop (shared/sched.py).
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)

    def __post_init__(self) -> None:
        positive = (
            "frame_wait_s",
            "frame_request_resend_s",
            "pause_ack_timeout_s",
            "sonar_image_max_age_s",
            "sonar_wait_s",
            "motion_timeout_s",
            "plan_timeout_s",
            "plan_retry_s",
            "plan_retry_max_s",
            "hold_refresh_s",
            "telemetry_period_s",
            "idle_wait_s",
            "brain_retry_s",
            "telemetry_compact_period_s",
            "vehicle_ready_timeout_s",
            "brain_retry_max_s",
            "brain_outage_abort_s",
            "step_s",
        )
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be > 0")
        for name in ("think_latency_s", "time_limit_s", "snapshot_wait_s"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: must be >= 0")
        if self.frames_kept < 1:
            raise ConfigError("frames_kept: must be >= 1")
        if self.frame_decimation_steps < 0:
            raise ConfigError("frame_decimation_steps: must be >= 0")
        if not (16 <= self.snapshot_width_px <= 1280 and 16 <= self.snapshot_height_px <= 960):
            raise ConfigError("snapshot_width_px/height_px: 16..1280 x 16..960")
        if not 1 <= self.snapshot_quality <= 100:
            raise ConfigError("snapshot_quality: must be in 1..100")

    @property
    def mode(self) -> BrainMode:
        return self.rules.mode
