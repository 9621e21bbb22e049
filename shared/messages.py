"""Every message that crosses the bus, defined once: fields with units, frames and ranges.

Conventions (as PX4's msg/ folder): positions in a local NED frame (x north, y east, z down, m);
body velocities (u forward, v starboard, w down); angles in rad; `stamp_ns` is the system clock
(sim time when a simulator drives the clock). A change of meaning is a new SCHEMA or VERSION.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Literal

# A compact plan names objects as the typed mission does.
from shared.mission_spec import Avoid, Side, TargetRef
from shared.motion import Direction, VelocityLevel  # the meaning of a decision lives in shared/motion.py
from shared.wire import Message, Struct, spec

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)


# Text limits keep one message of model output within what an acoustic link can carry.
MAX_TEXT = 4096
MAX_MISSION_TEXT = 8192
MAX_IMAGE_BYTES = 32 * 1024 * 1024
BIG = 1e9


# --- navigation and simulation -------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class NavState(Message):
    """Vehicle state at 50 Hz from the simulator or, on a real vehicle, its navigation bridge."""

    SCHEMA = "uvla.NavState"
    seq: int = spec(ge=0, doc="state index; a lockstep controller answers with it")
    position_ned_m: Vec3 = spec(unit="m", ge=-BIG, le=BIG)
    euler_rad: Vec3 = spec(unit="rad", ge=-100.0, le=100.0, doc="roll, pitch, yaw")
    velocity_body_mps: Vec3 = spec(unit="m/s", ge=-100.0, le=100.0, doc="u, v, w")
    angular_velocity_body_radps: Vec3 = spec(unit="rad/s", ge=-100.0, le=100.0, doc="p, q, r")
    acceleration_body_mps2: Vec3 = spec(
        ZERO3, unit="m/s^2", ge=-1e4, le=1e4, doc="d(u,v,w)/dt, gravity excluded"
    )
    angular_acceleration_body_radps2: Vec3 = spec(ZERO3, unit="rad/s^2", ge=-1e4, le=1e4)
    depth_m: float = spec(unit="m", ge=-BIG, le=BIG)


ClockMode = Literal[
    "realtime", "lockstep", "follow"
]  # follow: the vehicle's own time (services/sim/follow.py)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SimClock(Message):
    """Sim time, published every step; services in sim-clock mode read time from it."""

    SCHEMA = "uvla.SimClock"
    step: int = spec(ge=0)
    mode: ClockMode = "realtime"
    paused: bool = spec(False, doc="a participant holds the clock")
    rtf: float = spec(0.0, ge=0.0, le=1e6, doc="sim time / wall time over the last second")


EpisodeStatus = Literal["running", "success", "failure"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Episode(Message):
    """Episode status as judged by the simulator against the scenario's success criterion."""

    SCHEMA = "uvla.Episode"
    scenario: str = spec("", max_len=256)
    status: EpisodeStatus = "running"
    reason: str = spec("", max_len=MAX_TEXT)
    collisions: int = spec(0, ge=0)
    elapsed_s: float = spec(0.0, unit="s", ge=0.0)
    distance_to_goal_m: float | None = spec(None, unit="m", ge=0.0)
    path_length_m: float = spec(0.0, unit="m", ge=0.0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ClockHold(Message):
    """Lockstep only: a participant stops sim time while it thinks (hold) and releases it."""

    SCHEMA = "uvla.ClockHold"
    participant: str = spec(max_len=64)
    hold: bool = True
    reason: str = spec("", max_len=256)
    at_step: int = spec(
        -1,
        ge=-1,
        doc="hold once the simulator reaches this step (-1: now); replaces this participant's earlier hold",
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class ThrusterCmd(Message):
    """Per-thruster forces for the actuators, answering one NavState (`state_seq`).

    The rule every actuator path applies (the simulator; a vehicle bridge must do the same, with
    `shared.vehicle.answers_current_state`): when about to act from state k (the newest NavState
    it published), use a command only if `k - 1 <= state_seq <= k` (it answers the current state
    or the one before) and it arrived less
    than the staleness timeout ago; otherwise zero the thrusters. An answer to an older state (a
    controller working through a backlog after a freeze) is rejected, counted, never applied; a
    state_seq above k is rejected too. state_seq = -1 answers no state: only all-zero forces (a
    stop) are accepted that way. Lockstep is stricter: step k is integrated only with an answer
    with state_seq == k. Forces are clipped to the vehicle's limits (shared/vehicle.ThrustLimits),
    counted; the +-1e4 N below is a sanity bound of the wire, not a vehicle's.
    """

    SCHEMA = "uvla.ThrusterCmd"
    forces_n: tuple[float, ...] = spec(unit="N", ge=-1e4, le=1e4, max_len=32)
    state_seq: int = spec(
        -1, ge=-1, doc="NavState.seq this answers; -1: none (accepted only as an all-zero stop)"
    )
    source: str = spec("", max_len=32, doc="mpc, pid, brake, safety")
    hold_for: str = spec(
        "",
        max_len=64,
        doc="lockstep: hold the sim clock for this participant once this "
        "step is taken (the controller's motion ended; the thinker decides next)",
    )


# --- camera ---------------------------------------------------------------------------------

ImageEncoding = Literal["jpeg", "png", "bgr8", "mono8"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class CameraFrame(Message):
    """One camera frame: a small header plus the encoded image bytes (never base64)."""

    SCHEMA = "uvla.CameraFrame"
    seq: int = spec(ge=0)
    state_seq: int = spec(-1, ge=-1, doc="NavState.seq the frame was rendered from, -1 for a real camera")
    width: int = spec(ge=1, le=16384)
    height: int = spec(ge=1, le=16384)
    encoding: ImageEncoding = "jpeg"
    data: bytes = spec(max_len=MAX_IMAGE_BYTES)
    source: str = spec("", max_len=256)


@dataclasses.dataclass(frozen=True, kw_only=True)
class FrameRequest(Message):
    """Lockstep: the frame a decision is about to use (a camera that renders on demand renders it).

    The frame of NavState `state_seq` (the last camera step at or before the paused step), or, when
    the camera no longer has that state (it restarted), of its newest state up to `max_state_seq`.
    `attempt` > 0 marks a re-sent request: the frame is published again even if it already was.
    """

    SCHEMA = "uvla.FrameRequest"
    state_seq: int = spec(ge=0)
    max_state_seq: int = spec(ge=0)
    attempt: int = spec(0, ge=0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class EnhancedFrame(Message):
    """An enhanced frame with image-quality metrics of the raw and the enhanced image."""

    SCHEMA = "uvla.EnhancedFrame"
    seq: int = spec(ge=0)
    state_seq: int = spec(-1, ge=-1)
    width: int = spec(ge=1, le=16384)
    height: int = spec(ge=1, le=16384)
    encoding: ImageEncoding = "jpeg"
    data: bytes = spec(max_len=MAX_IMAGE_BYTES)
    pipeline: str = spec("", max_len=256)
    uiqm_raw: float = spec(0.0, ge=-1e6, le=1e6)
    uciqe_raw: float = spec(0.0, ge=-1e6, le=1e6)
    uiqm: float = spec(0.0, ge=-1e6, le=1e6)
    uciqe: float = spec(0.0, ge=-1e6, le=1e6)
    process_ms: float = spec(0.0, unit="ms", ge=0.0)
    dropped_frames: int = spec(0, ge=0, doc="raw frames skipped since start (newest-only processing)")


# --- sonar --------------------------------------------------------------------------------

SONAR_MAX_SAMPLES = 2048  # a Ping360 sends 200..1200 (shared/ping360.py); the wire allows some room


@dataclasses.dataclass(frozen=True, kw_only=True)
class SonarPing(Message):
    """One ping of the scanning sonar (Ping360 class) as the device reported it, with the vehicle's pose.

    `data[i]` is the echo intensity (0..255) at one-way range (i + 0.5) * range_m / len(data); the
    settings are in the device's own units (shared/ping360.py). Bearings are in the body frame
    (0 ahead, + starboard), the head's mounting applied.
    """

    SCHEMA = "uvla.SonarPing"
    seq: int = spec(ge=0, doc="ping number since the sonar service started")
    state_seq: int = spec(
        -1, ge=-1, doc="NavState.seq of the pose below (the state the ping was taken at); -1: none"
    )
    angle_grad: int = spec(ge=0, le=399, doc="head angle as the device reported it (400 a turn)")
    bearing_rad: float = spec(
        unit="rad", ge=-7.0, le=7.0, doc="beam direction in the body frame, + starboard"
    )
    step_grad: int = spec(1, ge=1, le=10, doc="the scan's step between pings: the angle one ping stands for")
    gain: int = spec(1, ge=0, le=2, doc="0 low, 1 normal, 2 high")
    transmit_duration_us: int = spec(unit="us", ge=1, le=1000)
    sample_period_ticks: int = spec(unit="25 ns", ge=80, le=40000)
    transmit_frequency_khz: int = spec(unit="kHz", ge=500, le=1000)
    range_m: float = spec(
        unit="m", ge=0.0, le=1000.0, doc="one-way range of the last sample at speed_of_sound_mps"
    )
    speed_of_sound_mps: float = spec(1500.0, unit="m/s", ge=1300.0, le=1700.0)
    data: bytes = spec(max_len=SONAR_MAX_SAMPLES, doc="number_of_samples intensities, nearest first")
    pose_valid: bool = spec(False, doc="position_ned_m and yaw_rad hold the vehicle's pose at the ping")
    position_ned_m: Vec3 = spec(
        ZERO3, unit="m", ge=-BIG, le=BIG, doc="the vehicle's (NavState), not the head's"
    )
    yaw_rad: float = spec(0.0, unit="rad", ge=-100.0, le=100.0)
    head_frd_m: Vec3 = spec(
        ZERO3, unit="m", ge=-100.0, le=100.0, doc="where the head sits on the vehicle (body FRD)"
    )
    next_ping_ns: int = spec(
        0, unit="ns", ge=0, doc="clock time of the next ping (a simulated sonar's schedule); 0: unknown"
    )
    source: str = spec("", max_len=256)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SonarImage(Message):
    """The scan so far as a picture (shared/sonar_fan.py): seen from above in the body frame at the
    newest ping, forward up, head at the bottom centre (centre beyond 180 deg), grey = intensity;
    each ping drawn from where it was taken when the pings carry the vehicle's pose."""

    SCHEMA = "uvla.SonarImage"
    seq: int = spec(ge=0)
    ping_seq: int = spec(-1, ge=-1, doc="the newest ping drawn")
    state_seq: int = spec(-1, ge=-1, doc="that ping's NavState.seq")
    width: int = spec(ge=1, le=16384)
    height: int = spec(ge=1, le=16384)
    encoding: ImageEncoding = "jpeg"
    data: bytes = spec(max_len=MAX_IMAGE_BYTES)
    range_m: float = spec(unit="m", ge=0.5, le=1000.0, doc="the fan's radius")
    half_sector_rad: float = spec(unit="rad", ge=0.0, le=3.2, doc="the fan spans +-this from ahead")
    yaw_rad: float = spec(0.0, unit="rad", ge=-100.0, le=100.0, doc="the vehicle heading it is drawn for")
    pings: int = spec(0, ge=0, doc="pings drawn since start")
    next_image_ns: int = spec(
        0, unit="ns", ge=0, doc="clock time of the ping that makes the next image; 0: unknown"
    )
    description: str = spec("", max_len=512, doc="the geometry in one line (FanGeometry.describe)")


SONAR_SECTORS = 8  # SonarSummary: sectors of 45 deg, the first centred ahead, clockwise


@dataclasses.dataclass(frozen=True, kw_only=True)
class SonarSummary(Message):
    """Vehicle -> shore: the nearest sonar return per sector, 8 bytes of payload (an acoustic frame).

    `nearest_dm[i]`: sector i covers body bearings i x 45 deg +- 22.5 deg (0 ahead, 2 starboard, 4
    astern, 6 port); the nearest return there in decimetres (1..254), 255 = nothing within the
    sonar's range, 0 = not scanned recently."""

    SCHEMA = "uvla.SonarSummary"
    nearest_dm: bytes = spec(b"", max_len=SONAR_SECTORS, doc="one byte per sector, see above")


# --- motion interface between the cerebellum and the MPC ----------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class MotionCmd(Message):
    """One discrete decision to execute: exactly one second of motion, then braking."""

    SCHEMA = "uvla.MotionCmd"
    cmd_id: int = spec(ge=0)
    direction: Direction = "hold"
    velocity: VelocityLevel = "low"


MotionPhase = Literal["idle", "accelerate", "cruise", "decelerate", "braking", "holding", "rejected", "fault"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class MotionStatus(Message):
    """Progress of the running motion command, from the controller."""

    SCHEMA = "uvla.MotionStatus"
    cmd_id: int = spec(ge=-1)
    phase: MotionPhase = "idle"
    done: bool = False
    residual_speed_mps: float = spec(0.0, unit="m/s", ge=0.0)
    residual_yaw_rate_radps: float = spec(0.0, unit="rad/s", ge=0.0)
    tracking_error: float = spec(0.0, ge=0.0, doc="m/s for translation, rad for rotation")
    energy_j: float = spec(0.0, unit="J", ge=0.0, doc="thruster energy spent on this command")
    reason: str = spec("", max_len=MAX_TEXT, doc="why a command was rejected or faulted")


# --- the brains ---------------------------------------------------------------------------

BrainMode = Literal["dbm", "sbm"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ModelDecision(Struct):
    """What an executor decided for one step: the JSON reply the model gives, validated and typed.

    The one decision type: the reply parser (shared/vlm/replies.py) returns it, every brain answers
    with it, and the step's `Decision` record is it plus its context.
    """

    reasoning: str = spec("", max_len=MAX_TEXT)
    decision: Direction = "hold"
    velocity: VelocityLevel = "low"
    sub_task_done: bool = False
    mission_done: bool = False
    answer: str = spec("", max_len=256, doc="what the mission asked to identify, e.g. a letter")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Decision(Message, ModelDecision):
    """One step of the cerebellum: the model's decision plus its context, for the record."""

    SCHEMA = "uvla.Decision"
    VERSION = 2  # v2: guard_reason, sonar_image_seq
    step: int = spec(ge=0)
    mode: BrainMode = "dbm"
    sub_task_index: int = spec(0, ge=-1)
    sub_task: str = spec("", max_len=MAX_TEXT)
    latency_ms: float = spec(0.0, unit="ms", ge=0.0)
    model: str = spec("", max_len=256)
    fallback: bool = spec(False, doc="the model failed and a safe hold replaced its decision")
    fallback_reason: str = spec("", max_len=MAX_TEXT)
    frame_seq: int = spec(-1, ge=-1)
    cmd_id: int = spec(-1, ge=-1)
    guard_reason: str = spec(
        "",
        max_len=MAX_TEXT,
        doc="the collision guard replaced the motion by a hold, and why; decision/velocity then say hold",
    )
    sonar_image_seq: int = spec(
        -1, ge=-1, doc="SonarImage.seq the model was shown as its second image; -1: none"
    )


MissionState = Literal["running", "success", "failure"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class MissionStatus(Message):
    """Cerebellum -> runner, operator, recorder: the mission as the vehicle sees it, sent on every change.

    `failure` is final (the reason says why: a brain unreachable, a refused mission, a budget
    spent); `success` means the vehicle believes it is done (the simulator still judges).
    """

    SCHEMA = "uvla.MissionStatus"
    mission_id: int = spec(ge=0)
    status: MissionState = "running"
    reason: str = spec("", max_len=MAX_TEXT)
    step: int = spec(0, ge=0, doc="decisions taken so far")
    sub_task_index: int = spec(0, ge=-1, doc="-1 in single-brain mode")
    answer: str = spec("", max_len=256)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SubTask(Struct):
    """One step of a plan: an instruction for the executor and how to tell it is done."""

    instruction: str = spec(max_len=1024)
    done_when: str = spec("", max_len=1024)


# What a typed sub-task asks (shared/plan_text.py renders each as the executor's instruction):
# find: turn until the target is in view; approach: go to it keeping it centred (stop within
# distance_cm; done `close`), or until its letter can be read (`readable`, `reported`); read: read
# its letter and report it; pass_through: go through it keeping to the middle of its opening;
# align_through: line up with its centre, then go through it; locate: find the objects of the
# target's kind and identify the obstacle (the target may be hidden behind it); detour: pass the
# obstacle on `side`, at least distance_cm clear, until the target is in clear view; keep_clear:
# keep at least distance_cm clear of the obstacle (every one that matches, with `every`), passing
# it on `side`.
TaskAction = Literal[
    "find", "approach", "read", "pass_through", "align_through", "locate", "detour", "keep_clear"
]
# How the executor tells the sub-task is done, from the camera: the target is in view; fills the
# centre of the view (about 0.5 m away); fills a third of the view; the letter is reported; the
# target has been passed; two or more of the obstacle's kind are in view and the obstacle is
# identified; the target is visible with a clear path to it; the obstacle is behind or beside.
DoneWhen = Literal["in_view", "close", "readable", "reported", "passed", "identified", "clear_path", "behind"]
TASK_ACTIONS: tuple[TaskAction, ...] = typing.get_args(TaskAction)
DONE_CONDITIONS: tuple[DoneWhen, ...] = typing.get_args(DoneWhen)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SubTaskSpec(Struct):
    """A sub-task as typed fields, for a narrow link: small enumerations and the typed mission's targets."""

    action: TaskAction
    target: TargetRef
    done: DoneWhen
    distance_cm: int = spec(
        0, unit="cm", ge=0, le=5000, doc="approach: stop within; detour, keep_clear: clearance"
    )
    side: Side = spec("", doc="detour, keep_clear: pass the obstacle on this side of it")
    obstacle: Avoid | None = spec(None, doc="locate, detour, keep_clear: what to keep clear of")


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlanRequest(Message):
    """Vehicle -> shore: ask the cloud brain for a plan (crosses the link; keep it small)."""

    SCHEMA = "uvla.PlanRequest"
    request_id: int = spec(ge=0)
    mission: str = spec(max_len=MAX_MISSION_TEXT)
    reason: str = spec("start", max_len=256)
    snapshot: bytes = spec(b"", max_len=MAX_IMAGE_BYTES, doc="JPEG sized for the link")
    snapshot_width: int = spec(0, ge=0, le=16384)
    snapshot_height: int = spec(0, ge=0, le=16384)
    position_ned_m: Vec3 = spec(ZERO3, unit="m", ge=-BIG, le=BIG)
    yaw_rad: float = spec(0.0, unit="rad", ge=-100.0, le=100.0)
    progress: str = spec("", max_len=MAX_TEXT, doc="what the vehicle has done so far")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Plan(Message):
    """Shore -> vehicle: the mission decomposed into ordered sub-tasks, with the reasoning."""

    SCHEMA = "uvla.Plan"
    request_id: int = spec(ge=0)
    mission: str = spec(max_len=MAX_MISSION_TEXT)
    sub_tasks: tuple[SubTask, ...] = spec((), max_len=64)
    reasoning: str = spec("", max_len=MAX_TEXT)
    model: str = spec("", max_len=256)
    ok: bool = True
    refusal: str = spec("", max_len=MAX_TEXT, doc="why no plan was made")
    failed: bool = spec(
        False,
        doc="ok=False because the planner failed (unreachable, no valid reply), not because "
        "it declined the mission: the vehicle asks again",
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Mission(Message):
    """A mission in plain language, from an operator on shore or the local runner."""

    SCHEMA = "uvla.Mission"
    mission_id: int = spec(ge=0)
    text: str = spec(max_len=MAX_MISSION_TEXT)


PlanStatus = Literal["ok", "refused", "failed", "unknown_mission", "too_large"]
PlanReason = Literal["start", "retry", "plan_exhausted", "sub_task_budget", "resume"]
MISSION_DIGEST_MAX = 2**32 - 1


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlanCompact(Message):
    """Shore -> vehicle over a narrow link: the plan as typed sub-tasks, a few frames of an acoustic modem.

    The prose and the chain-of-thought stay on shore (`brain/plan`); the vehicle renders each
    sub-task into its executor's instruction (shared/plan_text.py). `status`: ok (sub_tasks), refused
    (the planner declined; `refusal` is the start of its reason), failed (the planner could not
    plan: ask again), unknown_mission (the shore has no text for this digest: send it), too_large
    (no form of the plan fits the link within the shore's deadline: the vehicle goes on without one).
    """

    SCHEMA = "uvla.PlanCompact"
    WIRE_ID = 1
    request_id: int = spec(ge=0)
    mission_digest: int = spec(
        ge=0, le=MISSION_DIGEST_MAX, doc="shared.plan_text.mission_digest of the mission"
    )
    status: PlanStatus = "ok"
    sub_tasks: tuple[SubTaskSpec, ...] = spec((), max_len=16)
    refusal: str = spec("", max_len=64, doc="refused: the first words of the planner's reason")


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlanRequestCompact(Message):
    """Vehicle -> shore over a narrow link: a plan request in one acoustic frame (no snapshot).

    The mission goes by its digest; its text only while the shore may not have it yet (the first
    request of a mission that came from the vehicle's own runner, or after `unknown_mission`).
    """

    SCHEMA = "uvla.PlanRequestCompact"
    WIRE_ID = 2
    request_id: int = spec(ge=0)
    mission_digest: int = spec(ge=0, le=MISSION_DIGEST_MAX)
    reason: PlanReason = "start"
    steps: int = spec(0, ge=0, doc="decisions taken so far")
    sub_tasks_done: int = spec(0, ge=0, doc="of the current plan")
    mission: str = spec("", max_len=MAX_MISSION_TEXT, doc="the mission text, only when the shore may lack it")


TelemetryPhase = Literal[
    "idle",
    "resuming",
    "plan_wait",
    "brain_wait",
    "ready",
    "pausing",
    "frame_wait",
    "thinking",
    "latency",
    "executing",
    "done",
]
RunState = Literal["none", "planning", "running", "success", "failure"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class TelemetryCompact(Message):
    """Vehicle -> shore over a narrow link: position, sub-task and health in one acoustic frame (~30 B)."""

    SCHEMA = "uvla.TelemetryCompact"
    WIRE_ID = 3
    position_ned_dm: tuple[int, int, int] = spec((0, 0, 0), unit="dm", ge=-(10**9), le=10**9)
    yaw_deg: int = spec(0, unit="deg", ge=-180, le=180)
    step: int = spec(0, ge=0)
    sub_task_index: int = spec(0, ge=-1)
    phase: TelemetryPhase = "idle"
    run: RunState = "none"
    fallbacks: int = spec(0, ge=0)
    executor_ok: bool = spec(True, doc="the executor model answers")
    planner_ok: bool = spec(True, doc="the planner answers")
    # The sonar summary (SonarSummary.nearest_dm: the nearest return per 45-degree sector), b"": no sonar.
    sonar_nearest_dm: bytes = spec(b"", max_len=SONAR_SECTORS, doc="as SonarSummary.nearest_dm")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Telemetry(Message):
    """Vehicle -> shore: a compact status report (fits a few acoustic frames)."""

    SCHEMA = "uvla.Telemetry"
    position_ned_m: Vec3 = spec(ZERO3, unit="m", ge=-BIG, le=BIG)
    yaw_rad: float = spec(0.0, unit="rad", ge=-100.0, le=100.0)
    step: int = spec(0, ge=0)
    sub_task_index: int = spec(0, ge=-1)
    status: str = spec("", max_len=256)


# --- link --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class LinkBudget(Struct):
    """One direction of the active link as a sender sizes a message for it (the link model's figures)."""

    rate_bps: float = spec(0.0, unit="bit/s", ge=0.0, le=1e12, doc="0: no link in this direction now")
    mtu_b: int = spec(0, unit="B", ge=0, doc="payload bytes per frame; 0: a message is one frame")
    header_b: int = spec(0, unit="B", ge=0, doc="bytes on air per frame beyond the payload")
    preamble_s: float = spec(0.0, unit="s", ge=0.0, le=1e6, doc="airtime overhead per frame")
    arq_wait_s: float = spec(0.0, unit="s", ge=0.0, le=1e6, doc="acknowledgement wait per frame (ARQ)")
    one_way_s: float = spec(0.0, unit="s", ge=0.0, le=1e6)
    jitter_s: float = spec(
        0.0, unit="s", ge=0.0, le=1e6, doc="extra delay per message, uniform in [0, jitter_s]"
    )
    frame_loss: float = spec(0.0, ge=0.0, le=1.0, doc="mean fraction of frames lost")
    retransmit_max: int = spec(
        0, ge=0, le=1000, doc="ARQ retries per frame; 0: a lost frame loses the message"
    )

    def frames(self, size_b: int) -> int:
        return max(1, -(-size_b // self.mtu_b)) if self.mtu_b > 0 else 1

    def delivery_s(self, size_b: int) -> float:
        """Expected one-way time of a lone message of size_b bytes on an idle link (inf: no link)."""
        if self.rate_bps <= 0:
            return math.inf
        n = self.frames(size_b)
        payload = [self.mtu_b] * (n - 1) + [size_b - self.mtu_b * (n - 1)] if self.mtu_b > 0 else [size_b]
        airtime = [self.preamble_s + 8 * (b + self.header_b) / self.rate_bps for b in payload]
        # With ARQ a lost frame is sent again after the acknowledgement wait: expected retries per frame.
        retries = sum(self.frame_loss**k for k in range(1, self.retransmit_max + 1))
        busy = sum(airtime) + (n - 1) * self.arq_wait_s + retries * sum(a + self.arq_wait_s for a in airtime)
        return busy + self.one_way_s + self.jitter_s / 2


@dataclasses.dataclass(frozen=True, kw_only=True)
class LinkState(Message):
    """State of the vehicle-shore link, from the link emulator (on both sides: `link/state`).

    v2: `wide` and the budget of each direction, so each side picks the form of what it sends
    (a wide link carries the prose, the chain-of-thought and the snapshot; a narrow one the compact forms).
    """

    SCHEMA = "uvla.LinkState"
    VERSION = 2
    profile: str = spec(max_len=64)
    surfaced: bool = False
    up_queue_depth: int = spec(0, ge=0)
    down_queue_depth: int = spec(0, ge=0)
    bytes_in_flight: int = spec(0, ge=0)
    next_window_s: float | None = spec(None, unit="s", ge=0.0, doc="sim seconds to the next surface window")
    delivered_total: int = spec(0, ge=0)
    dropped_total: int = spec(0, ge=0)
    wide: bool = spec(False, doc="the active profile carries the full forms (surface radio, tether)")
    up: LinkBudget | None = spec(None, doc="vehicle -> shore, as the active profile has it")
    down: LinkBudget | None = spec(None, doc="shore -> vehicle")


# --- vehicle bridge ---------------------------------------------------------------------------

VehicleOutput = Literal["off", "neutral", "active"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class VehicleStatus(Message):
    """The real (or emulated) vehicle's autopilot as its bridge sees it: mode, arming, battery, failsafes, link."""

    SCHEMA = "uvla.VehicleStatus"
    autopilot: str = spec("", max_len=64, doc="e.g. ardusub; empty before the first HEARTBEAT")
    mode: str = spec(
        "", max_len=32, doc="the autopilot's mode by name (ALT_HOLD, MANUAL, ...), or UNKNOWN(n)"
    )
    custom_mode: int = spec(-1, ge=-1, doc="HEARTBEAT.custom_mode, -1 before the first HEARTBEAT")
    armed: bool = False
    link_ok: bool = spec(False, doc="a message from the autopilot within the bridge's link timeout")
    link_age_s: float = spec(
        -1.0, unit="s", ge=-1.0, doc="since the last message from the autopilot, -1: never"
    )
    battery_voltage_v: float = spec(-1.0, unit="V", ge=-1.0, le=1000.0, doc="-1: unknown")
    battery_remaining_pct: float = spec(-1.0, unit="%", ge=-1.0, le=100.0, doc="-1: unknown")
    failsafes: tuple[str, ...] = spec((), max_len=32, doc="active failsafes the vehicle reports (names)")
    status_text: str = spec("", max_len=256, doc="the last STATUSTEXT")
    position_source: bool = spec(
        False, doc="LOCAL_POSITION_NED arrives (DVL, USBL, visual odometry, emulator)"
    )
    output: VehicleOutput = spec(
        "off", doc="what the bridge sends: nothing, neutral input, or the stack's commands"
    )
    stale_commands: int = spec(0, ge=0, doc="thruster commands ignored: answering an older NavState, or none")
    clipped_commands: int = spec(0, ge=0, doc="thruster commands clipped to the vehicle's limits")
    error: str = spec("", max_len=MAX_TEXT, doc="the last refusal or error (COMMAND_ACK, mode, failsafe)")
    mission_aborted: bool = spec(False, doc="the bridge gave the mission up (MAVLink link lost too long)")
    ready_for_mission: bool = spec(
        False, doc="the mission's preflight passed (mode set, armed): commands reach the thrusters"
    )


# --- diagnostics ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class Ping(Message):
    """Bus round-trip probe: `uvla ping` sends it, the diag service echoes it as a Pong."""

    SCHEMA = "uvla.Ping"
    seq: int = spec(ge=0)
    sent_ns: int = spec(ge=0, unit="ns", doc="sender's wall clock")
    payload: bytes = spec(b"", max_len=MAX_IMAGE_BYTES)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Pong(Message):
    SCHEMA = "uvla.Pong"
    seq: int = spec(ge=0)
    sent_ns: int = spec(ge=0, unit="ns")
    payload: bytes = spec(b"", max_len=MAX_IMAGE_BYTES)
    responder: str = spec("", max_len=64)


ALL_MESSAGES: tuple[type[Message], ...] = (
    NavState,
    SimClock,
    Episode,
    ClockHold,
    ThrusterCmd,
    CameraFrame,
    EnhancedFrame,
    MotionCmd,
    MotionStatus,
    Decision,
    MissionStatus,
    PlanRequest,
    Plan,
    Mission,
    Telemetry,
    LinkState,
    Ping,
    Pong,
    VehicleStatus,
    SonarPing,
    SonarImage,
    SonarSummary,
    FrameRequest,
    PlanCompact,
    PlanRequestCompact,
    TelemetryCompact,
)
# Packed messages (shared/wire.py): each WIRE_ID stands for one schema name, so a number is never reused.
PACKED_MESSAGES: tuple[type[Message], ...] = tuple(m for m in ALL_MESSAGES if m.WIRE_ID)
