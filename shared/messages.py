"""Every message that crosses the bus, defined once: fields with units, frames and ranges.

Conventions (as PX4's msg/ folder): positions in a local NED frame (x north, y east, z down, m);
body velocities (u forward, v starboard, w down); angles in rad; `stamp_ns` is the system clock
(sim time when a simulator drives the clock). A change of meaning is a new SCHEMA or VERSION.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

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
    acceleration_body_mps2: Vec3 = spec(ZERO3, unit="m/s^2", ge=-1e4, le=1e4, doc="d(u,v,w)/dt, gravity excluded")
    angular_acceleration_body_radps2: Vec3 = spec(ZERO3, unit="rad/s^2", ge=-1e4, le=1e4)
    depth_m: float = spec(unit="m", ge=-BIG, le=BIG)


ClockMode = Literal["realtime", "lockstep"]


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
    at_step: int = spec(-1, ge=-1, doc="hold once the simulator reaches this step (-1: now); replaces this "
                        "participant's earlier hold")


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
    state_seq: int = spec(-1, ge=-1, doc="NavState.seq this answers; -1: none (accepted only as an all-zero stop)")
    source: str = spec("", max_len=32, doc="mpc, pid, brake, safety")
    hold_for: str = spec("", max_len=64, doc="lockstep: hold the sim clock for this participant once this "
                         "step is taken (the controller's motion ended; the thinker decides next)")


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
    failed: bool = spec(False, doc="ok=False because the planner failed (unreachable, no valid reply), not because "
                        "it declined the mission: the vehicle asks again")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Mission(Message):
    """A mission in plain language, from an operator on shore or the local runner."""

    SCHEMA = "uvla.Mission"
    mission_id: int = spec(ge=0)
    text: str = spec(max_len=MAX_MISSION_TEXT)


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
class LinkState(Message):
    """State of the vehicle-shore link, from the link emulator."""

    SCHEMA = "uvla.LinkState"
    profile: str = spec(max_len=64)
    surfaced: bool = False
    up_queue_depth: int = spec(0, ge=0)
    down_queue_depth: int = spec(0, ge=0)
    bytes_in_flight: int = spec(0, ge=0)
    next_window_s: float | None = spec(None, unit="s", ge=0.0, doc="sim seconds to the next surface window")
    delivered_total: int = spec(0, ge=0)
    dropped_total: int = spec(0, ge=0)


# --- vehicle bridge ---------------------------------------------------------------------------

VehicleOutput = Literal["off", "neutral", "active"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class VehicleStatus(Message):
    """The real (or emulated) vehicle's autopilot as its bridge sees it: mode, arming, battery, failsafes, link."""

    SCHEMA = "uvla.VehicleStatus"
    autopilot: str = spec("", max_len=64, doc="e.g. ardusub; empty before the first HEARTBEAT")
    mode: str = spec("", max_len=32, doc="the autopilot's mode by name (ALT_HOLD, MANUAL, ...), or UNKNOWN(n)")
    custom_mode: int = spec(-1, ge=-1, doc="HEARTBEAT.custom_mode, -1 before the first HEARTBEAT")
    armed: bool = False
    link_ok: bool = spec(False, doc="a message from the autopilot within the bridge's link timeout")
    link_age_s: float = spec(-1.0, unit="s", ge=-1.0, doc="since the last message from the autopilot, -1: never")
    battery_voltage_v: float = spec(-1.0, unit="V", ge=-1.0, le=1000.0, doc="-1: unknown")
    battery_remaining_pct: float = spec(-1.0, unit="%", ge=-1.0, le=100.0, doc="-1: unknown")
    failsafes: tuple[str, ...] = spec((), max_len=32, doc="active failsafes the vehicle reports (names)")
    status_text: str = spec("", max_len=256, doc="the last STATUSTEXT")
    position_source: bool = spec(False, doc="LOCAL_POSITION_NED arrives (DVL, USBL, visual odometry, emulator)")
    output: VehicleOutput = spec("off", doc="what the bridge sends: nothing, neutral input, or the stack's commands")
    stale_commands: int = spec(0, ge=0, doc="thruster commands ignored: answering an older NavState, or none")
    clipped_commands: int = spec(0, ge=0, doc="thruster commands clipped to the vehicle's limits")
    error: str = spec("", max_len=MAX_TEXT, doc="the last refusal or error (COMMAND_ACK, mode, failsafe)")
    mission_aborted: bool = spec(False, doc="the bridge gave the mission up (MAVLink link lost too long)")
    ready_for_mission: bool = spec(False, doc="the mission's preflight passed (mode set, armed): commands reach the thrusters")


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
    NavState, SimClock, Episode, ClockHold, ThrusterCmd, CameraFrame, EnhancedFrame, MotionCmd,
    MotionStatus, Decision, MissionStatus, PlanRequest, Plan, Mission, Telemetry, LinkState, Ping, Pong,
    VehicleStatus,
)  # fmt: skip
