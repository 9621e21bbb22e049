"""Cerebellum logic: one mission's plan and progress, and the step cycle as a pure machine. No I/O.

`MissionRun` turns what the executor model said (or that it failed) into the step's `Decision`
record and the `MotionCmd` to send, and decides when the mission ends.

`StepMachine` is the whole step cycle: inputs (what the bus brought since the last call), a clock
(sim or wall time, for everything measured in mission time) and a wall-time source (for the waits
that must not depend on the simulator: a pause ack, a frame) go in; actions come out, in the order
they must happen: messages to publish, one model question (`AskModel`, answered by `answer()`),
notes to count and log, and the state to keep for a restart. The service around it only does I/O.

Step cycle: hold the sim clock (lockstep) -> wait for the pause ack -> pick the newest frame
rendered at or before the paused step (and, with a sonar, the newest fan) -> ask the executor
model -> release the clock -> let `think_latency_s` of clock time pass -> the collision guard
(guard.py) checks the command against the sonar's returns and replaces it by hold if it would come
too close -> publish the decision and the motion command -> wait for the MPC to report it done
(or a timeout) -> next step. A brain that fails is asked again with
backoff while the vehicle holds station; after `brain_outage_abort_s` of clock time without one
good answer the mission ends as a failure that names the brain, the endpoint and the error.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import typing
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np

from services.cerebellum.config import CerebellumConfig, Rules
from services.cerebellum.guard import CollisionGuard
from shared import frames, lockstep
from shared.clock import Clock
from shared.frames import FrameError as FrameError  # re-exported: the service catches it from here
from shared.messages import (
    MAX_TEXT,
    BrainMode,
    CameraFrame,
    Decision,
    EnhancedFrame,
    FrameRequest,
    LinkState,
    Mission,
    MissionState,
    MissionStatus,
    ModelDecision,
    MotionCmd,
    MotionStatus,
    NavState,
    Plan,
    PlanCompact,
    PlanReason,
    PlanRequest,
    PlanRequestCompact,
    RunState,
    SimClock,
    SonarImage,
    SonarPing,
    SonarSummary,
    SubTask,
    Telemetry,
    TelemetryCompact,
    VehicleStatus,
)
from shared.motion import DIRECTIONS, VELOCITY_LEVELS
from shared.plan_text import mission_digest, plan_from_compact
from shared.text import clip, mission_text
from shared.wire import Message, Struct, encode, spec

RunStatus = Literal["planning", "running", "success", "failure"]
PlanSource = Literal["none", "cloud", "fallback", "sbm"]
CMD_ID_GAP = 1000  # after a restart: ids jump past any command sent after the last save
# Sizes a plan answer is taken to have when timing a re-request (the case study's: 61 B and 1.3 kB).
PLAN_COMPACT_TYPICAL_B = 128
PLAN_FULL_TYPICAL_B = 1400
NEWEST = 2**62  # pick_frame's limit for "any state": the newest frame


@dataclasses.dataclass(frozen=True, kw_only=True)
class StepContext:
    """Facts of the step that do not come from the model."""

    stamp_ns: int
    cmd_id: int
    frame_seq: int = -1
    model: str = ""
    latency_ms: float = 0.0
    sonar_image_seq: int = -1


@dataclasses.dataclass(frozen=True, kw_only=True)
class StepResult:
    decision: Decision
    motion: MotionCmd
    ended: bool = False
    replan_reason: str = ""  # non-empty: ask the cloud brain for a new plan


@dataclasses.dataclass(frozen=True, kw_only=True)
class SavedRun(Struct):
    """What a restarted cerebellum needs to go on with its mission (kept as JSON by state.py)."""

    identity: str = spec(max_len=512, doc="vehicle and key prefix: a file of another stack is not resumed")
    mode: BrainMode = "dbm"
    mission: Mission
    status: RunStatus = "planning"
    end_reason: str = spec("", max_len=MAX_TEXT)
    plan: tuple[SubTask, ...] = spec((), max_len=64)
    plan_source: PlanSource = "none"
    plan_reasoning: str = spec("", max_len=MAX_TEXT)
    sub_task_index: int = spec(0, ge=-1)
    steps: int = spec(0, ge=0)
    steps_in_sub_task: int = spec(0, ge=0)
    history: tuple[str, ...] = spec(
        (), max_len=MAX_TEXT, doc="recent step lines (each at most 200 characters)"
    )
    consecutive_fallbacks: int = spec(0, ge=0)
    fallbacks: int = spec(0, ge=0)
    replans: int = spec(0, ge=0)
    answer: str = spec("", max_len=256)
    budget_replanned_for: int = spec(-1, ge=-1)
    cmd_id: int = spec(0, ge=0)
    request_id: int = spec(0, ge=0)
    accept_from_id: int = spec(1, ge=0)
    pending_request: int = spec(-1, ge=-1, doc="request_id of the plan waited for, -1 none")
    waiting_for_plan: bool = False
    # The executor's last reply as its next prompt carries it (its short-term memory: the embedded
    # brain keeps its map there); set by the service from its executor, given back on a resume.
    executor_memory: str = spec("", max_len=2 * MAX_TEXT)
    plan_reason: str = spec("start", max_len=64)
    mission_started_ns: int = spec(0, unit="ns", ge=0)


class MissionRun:
    """One mission from its arrival to its end."""

    def __init__(self, mission: Mission, rules: Rules) -> None:
        self.mission = mission
        self.rules = rules
        self.plan: tuple[SubTask, ...] = ()
        self.plan_source: PlanSource = "none"
        self.plan_reasoning = ""
        self.sub_task_index = 0
        self.steps = 0
        self.steps_in_sub_task = 0
        self.history: deque[str] = deque(maxlen=max(1, rules.history_len))
        self.consecutive_fallbacks = 0
        self.fallbacks = 0
        self.replans = 0
        self.answer = ""
        self.end_reason = ""
        self.status: RunStatus = "planning"
        self._budget_replanned_for = -1
        if rules.mode == "sbm":
            self.plan_source = "sbm"
            self.sub_task_index = -1
            self.status = "running"

    # -- plans
    @property
    def ended(self) -> bool:
        return self.status in ("success", "failure")

    def accept_plan(self, plan: Plan) -> str:
        """Install a plan from the cloud brain; returns '' or why it was not taken."""
        if self.ended or self.rules.mode == "sbm":
            return "not_needed"
        if plan.mission != self.mission.text:
            return "other_mission"
        if plan.failed:
            return "failed"
        if not plan.ok:
            return "refused"
        tasks = tuple(t for t in plan.sub_tasks if t.instruction.strip())
        if not tasks:
            return "empty"
        self.plan = tasks
        self.plan_source = "cloud"
        self.plan_reasoning = plan.reasoning
        self.sub_task_index = 0
        self.steps_in_sub_task = 0
        self.status = "running"
        return ""

    def fallback_plan(self) -> None:
        """No plan could be had: execute the mission as one sub-task (safe: same executor rules)."""
        self.plan = (
            SubTask(instruction=clip(self.mission.text, 1024), done_when="the mission is accomplished"),
        )
        self.plan_source = "fallback"
        self.plan_reasoning = ""
        self.sub_task_index = 0
        self.steps_in_sub_task = 0
        if not self.ended:
            self.status = "running"

    def current_sub_task(self) -> SubTask | None:
        if self.rules.mode == "sbm" or not 0 <= self.sub_task_index < len(self.plan):
            return None
        return self.plan[self.sub_task_index]

    @property
    def plan_exhausted(self) -> bool:
        return (
            self.rules.mode == "dbm" and self.plan_source != "none" and self.sub_task_index >= len(self.plan)
        )

    def progress_text(self) -> str:
        """What the vehicle has done so far, for a re-plan request (short: it crosses the link)."""
        parts = [f"{self.steps} steps"]
        if self.plan:
            done = [t.instruction for t in self.plan[: max(0, self.sub_task_index)]]
            parts.append("done: " + ("; ".join(done) if done else "nothing"))
        if self.history:
            parts.append("last: " + " | ".join(list(self.history)[-3:]))
        return clip(", ".join(parts), 1000)

    # -- steps
    def on_model(self, reply: ModelDecision, ctx: StepContext) -> StepResult:
        """The executor answered: record it, advance the sub-task, decide the motion."""
        if reply.decision not in DIRECTIONS or reply.velocity not in VELOCITY_LEVELS:
            return self.on_failure("invalid_reply", ctx)  # a brain that bypassed the parser
        self.consecutive_fallbacks = 0
        sub_task = self.current_sub_task()
        index = self.sub_task_index
        self.steps += 1
        self.steps_in_sub_task += 1
        if reply.answer:
            self.answer = clip(reply.answer, 256)
        motion = MotionCmd(
            stamp_ns=ctx.stamp_ns, cmd_id=ctx.cmd_id, direction=reply.decision, velocity=reply.velocity
        )
        replan = ""
        if reply.mission_done:
            self._end("success", "the model closed the mission")
        elif self.rules.mode == "dbm" and reply.sub_task_done:
            self.sub_task_index += 1
            self.steps_in_sub_task = 0
            if self.plan_exhausted:
                if self.replans < self.rules.max_replans:
                    self.replans += 1
                    replan = "plan_exhausted"
                else:
                    self._end("success", "all sub-tasks done")
        if not self.ended and not replan:
            replan = self._budget_check()
        if self.ended:
            motion = dataclasses.replace(
                motion, direction="hold", velocity="low"
            )  # over: stop, whatever was said
        self.history.append(
            self._history_line(reply.decision, reply.velocity, reply.sub_task_done, reply.reasoning)
        )
        return StepResult(
            decision=self._decision(ctx, sub_task, index, reply),
            motion=motion,
            ended=self.ended,
            replan_reason=replan,
        )

    def on_failure(self, reason: str, ctx: StepContext, *, unreachable: bool = False) -> StepResult:
        """The model failed after its retry, or there was nothing to see: a safe hold, counted.

        An unreachable model (`unreachable`) is timed as an outage by the caller, not counted
        among the consecutive fallbacks (which are for answers that were there but unusable).
        """
        sub_task = self.current_sub_task()
        index = self.sub_task_index
        self.steps += 1
        self.steps_in_sub_task += 1
        self.fallbacks += 1
        if not unreachable:
            self.consecutive_fallbacks += 1
            if self.consecutive_fallbacks >= self.rules.max_consecutive_fallbacks:
                self._end("failure", f"{self.consecutive_fallbacks} consecutive fallbacks (last: {reason})")
        self.history.append(self._history_line("hold", "low", False, f"fallback: {reason}"))
        hold = ModelDecision(reasoning=f"safe hold: {reason}", decision="hold", velocity="low")
        return StepResult(
            decision=self._decision(ctx, sub_task, index, hold, fallback_reason=reason),
            motion=MotionCmd(stamp_ns=ctx.stamp_ns, cmd_id=ctx.cmd_id, direction="hold", velocity="low"),
            ended=self.ended,
        )

    def guarded(self, result: StepResult, reason: str) -> StepResult:
        """The collision guard replaced this step's motion by a hold: the record and the history say so."""
        d = result.decision
        if self.history:
            self.history[-1] = self._history_line(
                "hold", "low", d.sub_task_done, f"collision guard: {reason}"
            )
        return dataclasses.replace(
            result,
            decision=dataclasses.replace(
                d, decision="hold", velocity="low", guard_reason=clip(reason, MAX_TEXT)
            ),
            motion=dataclasses.replace(result.motion, direction="hold", velocity="low"),
        )

    def check_limits(self, elapsed_s: float, time_limit_s: float) -> bool:
        """Before a step: end the run (failure) on its step budget or time limit. True if ended now."""
        if self.ended:
            return False
        if self.steps >= self.rules.max_steps:
            self._end("failure", f"step budget of {self.rules.max_steps} spent")
            return True
        if time_limit_s > 0 and elapsed_s >= time_limit_s:
            self._end("failure", f"time limit of {time_limit_s:g} s reached")
            return True
        return False

    def stop(self, reason: str) -> None:
        self._end("failure", reason)

    # -- a restart
    def saved(self, identity: str) -> SavedRun:
        """The run's part of a `SavedRun` (the step machine adds its own)."""
        return SavedRun(
            identity=identity,
            mode=self.rules.mode,
            mission=self.mission,
            status=self.status,
            end_reason=clip(self.end_reason, MAX_TEXT),
            plan=self.plan,
            plan_source=self.plan_source,
            plan_reasoning=clip(self.plan_reasoning, MAX_TEXT),
            sub_task_index=self.sub_task_index,
            steps=self.steps,
            steps_in_sub_task=self.steps_in_sub_task,
            history=tuple(self.history),
            consecutive_fallbacks=self.consecutive_fallbacks,
            fallbacks=self.fallbacks,
            replans=self.replans,
            answer=self.answer,
            budget_replanned_for=self._budget_replanned_for,
        )

    @classmethod
    def restore(cls, s: SavedRun, rules: Rules) -> MissionRun:
        run = cls(s.mission, rules)
        run.status, run.end_reason = s.status, s.end_reason
        run.plan, run.plan_source, run.plan_reasoning = s.plan, s.plan_source, s.plan_reasoning
        run.sub_task_index, run.steps, run.steps_in_sub_task = s.sub_task_index, s.steps, s.steps_in_sub_task
        run.history.extend(s.history)
        run.consecutive_fallbacks, run.fallbacks, run.replans = (
            s.consecutive_fallbacks,
            s.fallbacks,
            s.replans,
        )
        run.answer, run._budget_replanned_for = s.answer, s.budget_replanned_for
        return run

    # -- helpers
    def _end(self, status: RunStatus, reason: str) -> None:
        if not self.ended:
            self.status = status
            self.end_reason = reason

    def _budget_check(self) -> str:
        budget = self.rules.sub_task_max_steps
        if (
            self.rules.mode == "dbm"
            and budget > 0
            and self.steps_in_sub_task >= budget
            and self._budget_replanned_for != self.sub_task_index
            and self.replans < self.rules.max_replans
        ):
            self._budget_replanned_for = self.sub_task_index
            self.replans += 1
            return "sub_task_budget"
        return ""

    def _history_line(self, decision: str, velocity: str, sub_task_done: bool, reasoning: str) -> str:
        done = ", sub-task done" if sub_task_done else ""
        return clip(f"step {self.steps}: {decision} {velocity}{done} ({clip(reasoning, 80)})", 200)

    def _decision(
        self,
        ctx: StepContext,
        sub_task: SubTask | None,
        index: int,
        reply: ModelDecision,
        fallback_reason: str = "",
    ) -> Decision:
        """The record of the step: the model's decision (or the safe hold) plus the step's context."""
        return Decision(
            stamp_ns=ctx.stamp_ns,
            step=self.steps,
            mode=self.rules.mode,
            sub_task_index=-1 if self.rules.mode == "sbm" else index,
            sub_task=clip(sub_task.instruction, MAX_TEXT) if sub_task else "",
            reasoning=clip(reply.reasoning, MAX_TEXT),
            decision=reply.decision,
            velocity=reply.velocity,
            sub_task_done=reply.sub_task_done,
            mission_done=reply.mission_done,
            answer=clip(reply.answer, 256),
            latency_ms=max(0.0, ctx.latency_ms) if math.isfinite(ctx.latency_ms) else 0.0,
            model=clip(ctx.model, 256),
            fallback=bool(fallback_reason),
            fallback_reason=clip(fallback_reason, MAX_TEXT),
            frame_seq=max(-1, ctx.frame_seq),
            cmd_id=ctx.cmd_id,
            sonar_image_seq=max(-1, ctx.sonar_image_seq),
        )


# --- the step cycle -----------------------------------------------------------------------------


class Phase(enum.Enum):
    IDLE = "idle"  # no mission
    RESUMING = "resuming"  # restarted with a saved mission: time runs until a fresh frame is there
    PLAN_WAIT = "plan_wait"  # plan requested; holding station
    BRAIN_WAIT = "brain_wait"  # the executor model failed; holding station until the next try
    READY = "ready"  # the next step may start
    PAUSING = "pausing"  # ClockHold sent; waiting for the simulator's pause ack
    FRAME_WAIT = "frame_wait"  # clock held; waiting for the wanted frame
    THINKING = "thinking"  # the model was asked (AskModel); waiting for answer()
    LATENCY = "latency"  # decided; charging think_latency_s before sending the command
    EXECUTING = "executing"  # command sent; waiting for motion/status done
    DONE = "done"  # mission over; holding


Output = Literal[
    "hold",
    "motion",
    "decision",
    "plan_request",
    "plan_request_compact",
    "telemetry",
    "telemetry_compact",
    "status",
    "sonar_summary",
    "frame_request",
]
_PLAN_REASONS: frozenset[str] = frozenset(typing.get_args(PlanReason))
Level = Literal["debug", "info", "warning", "error"]


@dataclasses.dataclass(frozen=True)
class Send:
    """Publish `msg` on one of the cerebellum's outputs."""

    out: Output
    msg: Message


@dataclasses.dataclass(frozen=True)
class AskModel:
    """Ask the executor model; the service answers with `StepMachine.answer()` before the next poll."""

    mission: str
    sub_task: SubTask | None
    sub_task_index: int
    plan: tuple[SubTask, ...]
    history: tuple[str, ...]
    state_text: str
    image_jpeg: bytes
    frame_seq: int
    sonar_jpeg: bytes = b""  # the sonar fan, the second image ('' = none)
    sonar_note: str = ""  # what the prompt says of it (its geometry and age)
    sonar_image_seq: int = -1


@dataclasses.dataclass(frozen=True)
class Overridden:
    """The command the model chose was replaced (the collision guard): tell the model's memory."""

    decision: str
    velocity: str
    note: str


@dataclasses.dataclass(frozen=True)
class Note:
    """Something to log and, where `count` names a metric, to count (label `label`)."""

    msg: str
    level: Level = "info"
    count: str = ""
    label: str = ""
    fields: Mapping[str, object] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class RejectFrame:
    """A camera frame that cannot be used (counted as a rejected input of the frame topic)."""

    reason: str
    detail: str


@dataclasses.dataclass(frozen=True)
class Save:
    """Keep this state for a restart (written atomically by the service)."""

    state: SavedRun


@dataclasses.dataclass(frozen=True)
class StepTime:
    """Wall time of one step's thinking and of its model call (for the histograms)."""

    step_s: float
    model_s: float


Action = Send | AskModel | Note | RejectFrame | Save | StepTime | Overridden


@dataclasses.dataclass(frozen=True)
class Answer:
    """The model's answer to `AskModel`: a decision, or why there is none.

    `failure` labels a fallback (model_http, bad_reply_schema, executor_error, ...); `unreachable`
    is set when the model could not be reached at all (for the outage rule) and says how, for a
    person ("HTTP 500 from http://127.0.0.1:8100/v1").
    """

    decision: ModelDecision | None = None
    failure: str = ""
    unreachable: str = ""
    model: str = ""
    latency_ms: float = 0.0


@dataclasses.dataclass(frozen=True)
class Inputs:
    """What the bus brought since the last poll (frames and nav: the newest; the rest in order)."""

    frames: Sequence[AnyFrame] = ()
    nav: NavState | None = None
    missions: Sequence[Mission] = ()
    shore_missions: Sequence[Mission] = ()  # from shore, over the link (the shore has their text)
    plans: Sequence[Plan] = ()
    compact_plans: Sequence[PlanCompact] = ()
    link: LinkState | None = None
    clock: Sequence[SimClock] = ()
    statuses: Sequence[MotionStatus] = ()
    sonar_pings: Sequence[SonarPing] = ()
    sonar_images: Sequence[SonarImage] = ()
    vehicle: VehicleStatus | None = None  # the newest, from a vehicle bridge (wait_for_vehicle)


# Phases in which the cerebellum itself holds no clock (a step's hold starts in READY, ends after LATENCY).
_NOT_HOLDING = frozenset(
    {Phase.IDLE, Phase.RESUMING, Phase.PLAN_WAIT, Phase.BRAIN_WAIT, Phase.EXECUTING, Phase.DONE}
)


def s_to_ns(s: float) -> int:
    return int(round(s * 1e9))


class StepMachine:
    """The cerebellum's step cycle: `poll(inputs)` and `answer(answer)` return the actions to take.

    `clock` is mission time (sim time in lockstep); `wall_ns` is a monotonic wall time in ns, for
    the waits on other processes that must end even when sim time stands still.
    """

    def __init__(
        self, config: CerebellumConfig, clock: Clock, wall_ns: Callable[[], int], identity: str = ""
    ) -> None:
        self.config = config
        self.clock = clock
        self.wall_ns = wall_ns
        self.identity = identity
        self.phase = Phase.IDLE
        self.current: MissionRun | None = None
        self.recent_frames: deque[AnyFrame] = deque(maxlen=config.frames_kept)
        self.nav: NavState | None = None
        self.holding_clock = False
        self.mission_wall_ns = 0
        self.latency_target_step = -1
        self.cmd_id = 0
        self.request_id = 0
        self.pending_request: int | None = None  # request_id of the plan we wait for
        # Only answers to the current round of requests (the first one and its re-sends) are taken.
        self.accept_from_id = 1
        self.plan_attempts = 0
        self.plan_started_ns = 0
        self.plan_wall_started_ns = 0
        self.next_plan_request_ns = 0
        self.plan_reason = "start"
        self.next_hold_ns = 0
        self.mission_started_ns = 0
        self.next_telemetry_ns = 0
        self.paused_step = -1
        self.vehicle: VehicleStatus | None = None
        self.vehicle_wait_since_ns: int | None = None  # wall: a step waits for the vehicle's preflight
        self.step_started_ns = (
            0  # clock time the step started (real time: the think latency counts from here)
        )
        self.wait_started_wall_ns = 0
        self.pending: StepResult | None = None
        self.send_at_ns = 0
        self.motion_deadline_ns = 0
        self.last_model_s = 0.0
        self.last_step_s = 0.0
        self.decisions_sent = 0
        # A brain outage: when the current run of failures began (clock ns, None: no outage) and the last error.
        self.executor_down_since: int | None = None
        self.executor_error = ""
        self.executor_failures = 0
        self.next_model_try_ns = 0
        self.planner_down_since: int | None = None
        self.planner_failures = 0
        self.planner_error = ""
        self._resume: SavedRun | None = None
        self._announced: tuple[object, ...] | None = None
        self._out: list[Action] = []
        self._clock_in: list[SimClock] = []
        self._status_in: list[MotionStatus] = []
        self._think_started_wall_ns = 0
        self._thinking_ctx: StepContext | None = None
        self._poll_now = 0
        # Sonar: the guard's returns, the newest ping (its schedule says when the next is due), the fans.
        self.guard = CollisionGuard(config.guard)
        self.last_ping: SonarPing | None = None
        self.sonar_images: deque[SonarImage] = deque(maxlen=4)
        self.paused_ns = 0  # clock time of the paused step (its pause ack's stamp)
        self.latency_acked = False
        self.guard_interventions = 0
        self._frame_req: tuple[int, int] | None = None  # (state_seq, max_state_seq) last asked for
        self._frame_req_attempt = 0
        self._frame_req_wall_ns = 0
        self.clock_step = -1  # the newest step a SimClock named (the current view when nav lags)
        self.link: LinkState | None = None
        self.shore_has_mission = (
            False  # the shore knows the mission's text: a compact request names it by digest
        )

    # -- the two entry points
    def poll(self, inputs: Inputs) -> list[Action]:
        """One non-blocking pass: take the inputs, advance the cycle as far as it goes."""
        self._out = []
        if self.phase is Phase.THINKING:
            raise RuntimeError("poll() while the model question is unanswered: call answer() first")
        self._clock_in = list(inputs.clock)
        for c in self._clock_in:
            self.clock_step = c.step
        self._status_in = list(inputs.statuses)
        self._take_inputs(inputs)
        for plan in inputs.plans:
            self._on_plan(plan)
        for compact in inputs.compact_plans:
            self._on_compact_plan(compact)
        now = self._poll_now = self._now()
        if self.phase in (Phase.RESUMING, Phase.PLAN_WAIT, Phase.BRAIN_WAIT, Phase.DONE, Phase.IDLE):
            done = [st for st in self._take_statuses() if st.done]
            if done:
                # The MPC holds the clock for us when a motion ends; we are not deciding now, so let it
                # run. Stamped at least at the motion's end: a hold that reaches the simulator after
                # this release (it rides on the MPC's thruster answer) is then known as answered.
                self._hold_clock(False, "not deciding", stamp_ns=max(st.stamp_ns for st in done))
        if self.current is not None:
            if self.phase is Phase.RESUMING:
                self._poll_resuming()
            if self.phase is Phase.PLAN_WAIT:
                self._poll_plan_wait(now)
            if self.phase is Phase.BRAIN_WAIT:
                self._poll_brain_wait(now)
            if self.phase is Phase.READY:
                self._start_step(now)
            if self.phase is Phase.PAUSING:
                self._poll_pausing()
            if self.phase is Phase.FRAME_WAIT:
                self._poll_frame_wait(now)
            if self.phase is Phase.THINKING:
                return self._flush()  # the rest of this pass runs in answer()
        return self._tail(now)

    def answer(self, a: Answer) -> list[Action]:
        """The model answered the last `AskModel` (or failed): finish the step's thinking, go on."""
        if self.phase is not Phase.THINKING or self._thinking_ctx is None:
            raise RuntimeError("answer() without a model question")
        self._out = []
        ctx = dataclasses.replace(self._thinking_ctx, model=a.model, latency_ms=a.latency_ms)
        self._thinking_ctx = None
        run = self.current
        assert run is not None
        if a.decision is not None:
            self._brain_answered("executor")
            result = run.on_model(a.decision, ctx)
        else:
            result = run.on_failure(a.failure or "model_failed", ctx, unreachable=bool(a.unreachable))
            if a.unreachable:
                self._executor_failed(a.unreachable, ctx.stamp_ns)
                # Past the outage limit the run ends now; this step's record and hold still go out.
                self._outage_over("executor", ctx.stamp_ns, finish=False)
        self._decided(ctx.stamp_ns, result, model_s=max(0.0, a.latency_ms) / 1000.0)
        return self._tail(self._poll_now)

    def resume(self, saved: SavedRun) -> bool:
        """A saved mission to go on with after a restart (taken up on the next poll); False if not ours."""
        if (
            saved.identity != self.identity
            or saved.mode != self.config.mode
            or saved.status in ("success", "failure")
        ):
            return False
        self._resume = saved
        return True

    # -- helpers
    def _now(self) -> int:
        return self.clock.now_ns()

    def _emit(self, action: Action) -> None:
        self._out.append(action)

    def _note(
        self, msg: str, level: Level = "info", count: str = "", label: str = "", **fields: object
    ) -> None:
        self._emit(Note(msg, level, count, label, fields))

    def _flush(self) -> list[Action]:
        out, self._out = self._out, []
        return out

    def _take_clock(self) -> list[SimClock]:
        out, self._clock_in = self._clock_in, []
        return out

    def _take_statuses(self) -> list[MotionStatus]:
        out, self._status_in = self._status_in, []
        return out

    def _next_cmd_id(self) -> int:
        self.cmd_id += 1
        return self.cmd_id

    def _hold_clock(self, hold: bool, reason: str, stamp_ns: int | None = None) -> None:
        # A release is always sent: the clock may be held on our behalf by others (the simulator
        # starts held for us, the MPC holds when a motion ends), not only by our own hold.
        if not self.config.lockstep:
            # Real time: the one hold is the simulator's start hold (sim time starts with the
            # mission); it is released once, when the mission starts (or its first plan request goes out).
            if not hold and self.holding_clock:
                self._emit(Send("hold", lockstep.release(self.config.participant, reason, self._now())))
                self.holding_clock = False
            return
        if hold and self.holding_clock:
            return
        who = self.config.participant
        now = self._now() if stamp_ns is None else max(self._now(), stamp_ns)
        msg = lockstep.hold(who, reason, now) if hold else lockstep.release(who, reason, now)
        self._emit(Send("hold", msg))
        self.holding_clock = hold

    def _hand_to_link(self) -> None:
        if self.config.lockstep and self.config.link_participant:
            self._emit(
                Send("hold", lockstep.hold(self.config.link_participant, "uplink message", self._now()))
            )

    def _send_hold_motion(self) -> None:
        self._emit(
            Send(
                "motion",
                MotionCmd(stamp_ns=self._now(), cmd_id=self._next_cmd_id(), direction="hold", velocity="low"),
            )
        )

    def _request_frame(self, state_seq: int, max_state_seq: int) -> None:
        """Lockstep: ask the camera for this frame; again every frame_request_resend_s (wall) while wanted."""
        if not self.config.lockstep:
            return
        want = (max(0, state_seq), max(0, max_state_seq))
        wall = self.wall_ns()
        if want == self._frame_req:
            if wall - self._frame_req_wall_ns < s_to_ns(self.config.frame_request_resend_s):
                return
            self._frame_req_attempt += 1
        else:
            # Before any frame has arrived, the one wanted may have been published before this service
            # subscribed (the recorder's frame of step 0, rendered while the stack started): ask for it
            # as a re-send (attempt 1), which the camera answers even for a frame it already published.
            self._frame_req, self._frame_req_attempt = want, 0 if self.recent_frames else 1
        self._frame_req_wall_ns = wall
        self._emit(
            Send(
                "frame_request",
                FrameRequest(
                    stamp_ns=self._now(),
                    state_seq=want[0],
                    max_state_seq=want[1],
                    attempt=self._frame_req_attempt,
                ),
            )
        )

    def _current_view(self) -> tuple[int, int]:
        """(the last camera step, the current step): the frame that shows what the vehicle sees now."""
        step = max(self.nav.seq if self.nav else 0, self.clock_step)
        return wanted_frame_seq(
            step, self.config.frame_decimation_steps, self.config.frame_max_age_steps
        ), step

    def _has_view(self, view: tuple[int, int]) -> bool:
        """A frame of the current view is in (lockstep); any frame at all otherwise."""
        if not self.config.lockstep:
            return bool(self.recent_frames)
        return any(view[0] <= f.state_seq <= view[1] or f.state_seq < 0 for f in self.recent_frames)

    def _tail(self, now: int) -> list[Action]:
        if self.current is not None:
            if self.phase is Phase.LATENCY:
                self._poll_latency(self._now())
            if self.phase is Phase.EXECUTING:
                self._poll_executing(self._now())
        self._telemetry(now)
        self._announce()
        return self._flush()

    # -- inputs
    def _take_inputs(self, inputs: Inputs) -> None:
        if self._resume is not None:
            saved, self._resume = self._resume, None
            if not any(
                m.mission_id != saved.mission.mission_id or mission_text(m.text) != saved.mission.text
                for m in (*inputs.missions, *inputs.shore_missions)
            ):  # another mission arrived: it replaces the saved one
                self._restore(saved)
        for frame in inputs.frames:
            # Frames arrive at camera rate: only a header check here; the decode is done on the one used.
            problem = frame_header_problem(frame)
            if problem:
                self._emit(RejectFrame(problem, f"frame seq {frame.seq}"))
                continue
            self.recent_frames.append(frame)
        if inputs.nav is not None:
            self.nav = inputs.nav
        for p in inputs.sonar_pings:
            self.guard.add(p)
            if self.last_ping is None or p.seq >= self.last_ping.seq or p.seq == 0:
                self.last_ping = p
        for img in inputs.sonar_images:
            if self.config.sonar_image != "off":
                self.sonar_images.append(img)
        if inputs.link is not None:
            self.link = inputs.link
        if inputs.vehicle is not None:
            self.vehicle = inputs.vehicle
        for m in inputs.missions:
            self._start_mission(m)
        for m in inputs.shore_missions:
            self._start_mission(m)
            self.shore_has_mission = True

    def _start_mission(self, mission: Mission) -> None:
        text = mission_text(mission.text)
        run = self.current
        if (
            run is not None
            and not run.ended
            and run.mission.mission_id == mission.mission_id
            and run.mission.text == text
        ):
            # The same mission again (the runner re-sends it to a restarted cerebellum): go on with it.
            self._note(
                "mission already running",
                count="state_events",
                label="duplicate_mission",
                mission_id=mission.mission_id,
            )
            return
        if run is not None and not run.ended:
            self._end_run(f"replaced by mission {mission.mission_id}")
        mission = dataclasses.replace(mission, text=text)
        if not self.config.lockstep and run is None:
            self.holding_clock = True  # real time: the simulator waits at step 0 for our first mission
        if not (self.config.link_participant and self.config.mode == "dbm"):
            self._hold_clock(False, "new mission")
        else:
            # The simulator started held for us: the first plan request (with the step-0 snapshot)
            # goes out before time runs. A release follows it, or the frame wait below gives up.
            self.holding_clock = True
            self.mission_wall_ns = self.wall_ns()
        self.current = MissionRun(mission, self.config.rules)
        self.accept_from_id = self.request_id + 1
        self.mission_started_ns = self._now()
        self.pending = None
        self.plan_attempts = 0
        self.shore_has_mission = False
        self._brain_answered("executor")
        self._brain_answered("planner")
        self._note("mission", mission_id=mission.mission_id, mode=self.config.mode, text=text[:300])
        if not text:
            self.current.stop("the mission text is empty (nothing is left after removing control characters)")
            self._finish()
            return
        if self.config.mode == "sbm":
            self.phase = Phase.READY
        else:
            self._begin_plan_wait("start")
        self._save()

    def _begin_plan_wait(self, reason: str) -> None:
        self.phase = Phase.PLAN_WAIT
        self.plan_reason = reason
        self.plan_started_ns = self._now()
        self.plan_wall_started_ns = self.wall_ns()
        self.plan_attempts = 0
        self.next_plan_request_ns = self.plan_started_ns
        self.next_hold_ns = self.plan_started_ns
        self.pending_request = None

    # -- plans
    def narrow_link(self) -> bool:
        """Send the compact forms: by config, or by the newest link state (none seen: the full ones)."""
        form = self.config.uplink_form
        if form != "auto":
            return form == "compact"
        return self.link is not None and not self.link.wide

    def _round_trip_s(self, request_b: int) -> float:
        """Expected time for the request to cross and a plan to come back, by the link's budget: asking
        again sooner only queues copies on a slow modem (lost ones are asked for again after it)."""
        link = self.link
        if (
            link is None
            or link.up is None
            or link.down is None
            or link.up.rate_bps <= 0
            or link.down.rate_bps <= 0
        ):
            return 0.0  # not known, or waiting for a window: the configured backoff
        plan_b = PLAN_COMPACT_TYPICAL_B if self.narrow_link() else PLAN_FULL_TYPICAL_B
        return 1.5 * (link.up.delivery_s(request_b) + link.down.delivery_s(plan_b))

    def _link_unknown(self) -> bool:
        return self.config.uplink_form == "auto" and self.link is None

    def _send_plan_request(self, reason: str) -> int:
        """Ask for a plan in the form the link takes; returns the request's size in bytes."""
        assert self.current is not None
        self.request_id += 1
        if reason != "retry":
            self.accept_from_id = self.request_id
        if self.narrow_link():
            return self._send_compact_request(reason)
        frame = self.recent_frames[-1] if self.recent_frames else None
        snapshot, w, h = b"", 0, 0
        if frame is not None:
            try:
                snapshot = make_snapshot(
                    frame,
                    self.config.snapshot_width_px,
                    self.config.snapshot_height_px,
                    self.config.snapshot_quality,
                )
                w, h = self.config.snapshot_width_px, self.config.snapshot_height_px
            except FrameError as e:
                self._note("snapshot not made", "debug", count="frames_rejected", label=e.reason)
        nav = self.nav
        req = PlanRequest(
            stamp_ns=self._now(),
            request_id=self.request_id,
            mission=self.current.mission.text,
            reason=reason,
            snapshot=snapshot,
            snapshot_width=w,
            snapshot_height=h,
            position_ned_m=nav.position_ned_m if nav else (0.0, 0.0, 0.0),
            yaw_rad=yaw_of(nav) if nav else 0.0,
            progress=self.current.progress_text(),
        )
        return self._plan_request_sent("plan_request", req, reason, snapshot_bytes=len(snapshot))

    def _plan_request_sent(
        self, output: Output, req: PlanRequest | PlanRequestCompact, reason: str, **extra: Any
    ) -> int:
        """Hand a plan request (either form) to the link, noted and saved; returns its size in bytes."""
        self._hand_to_link()
        self._emit(Send(output, req))
        if self.plan_attempts == 0:
            self._hold_clock(False, "plan requested")  # the link emulator holds it now
        self.pending_request = self.request_id
        self._note(
            "plan requested",
            count="plan_requests",
            label=reason,
            request_id=self.request_id,
            reason=reason,
            **extra,
        )
        self._save()
        return len(encode(req))

    def _send_compact_request(self, reason: str) -> int:
        """One acoustic frame: the mission by digest (its text only while the shore may lack it), no snapshot."""
        run = self.current
        assert run is not None
        text = run.mission.text
        req = PlanRequestCompact(
            stamp_ns=self._now(),
            request_id=self.request_id,
            mission_digest=mission_digest(text),
            reason=reason if reason in _PLAN_REASONS else "start",  # type: ignore[arg-type]
            steps=run.steps,
            sub_tasks_done=max(0, min(run.sub_task_index, len(run.plan))),
            mission="" if self.shore_has_mission else text,
        )
        return self._plan_request_sent(
            "plan_request_compact", req, reason, form="compact", with_text=bool(req.mission)
        )

    def _on_compact_plan(self, c: PlanCompact) -> None:
        run = self.current
        if (
            run is None
            or run.ended
            or self.config.mode == "sbm"
            or c.mission_digest != mission_digest(run.mission.text)
        ):
            self._note("plan not expected", "debug", count="plans", label="unexpected")
        elif c.status == "unknown_mission":
            if self.accept_from_id <= c.request_id <= self.request_id:
                # The shore has no text for our digest (a restarted gateway): the next request carries it.
                self._note(
                    "the shore lacks the mission text; sending it",
                    count="plans",
                    label="unknown_mission",
                    request_id=c.request_id,
                )
                self.shore_has_mission = False
                if self.phase is Phase.PLAN_WAIT:
                    self.next_plan_request_ns = self._now()
                else:
                    self._send_plan_request("retry")
        elif c.status == "too_large":
            self.shore_has_mission = True
            if self.phase is Phase.PLAN_WAIT and self.accept_from_id <= c.request_id <= self.request_id:
                # No plan crosses this link in time: go on without one rather than wait for a surface window.
                self._note(
                    "the shore cannot send a plan over this link in time",
                    "warning",
                    count="plans",
                    label="too_large",
                    request_id=c.request_id,
                    why=c.refusal,
                )
                self._brain_answered("planner")
                self._plan_fallback("too_large_for_link")
            else:
                self._note(
                    "plan too large for the link; keeping the current plan",
                    "debug",
                    count="plans",
                    label="too_large",
                )
        else:
            self.shore_has_mission = True
            self._take_plan(plan_from_compact(c, run.mission.text))
        self._after_delivery()

    def _on_plan(self, plan: Plan) -> None:
        if self.current is not None and plan.mission == self.current.mission.text:
            self.shore_has_mission = True
        self._take_plan(plan)
        self._after_delivery()

    def _after_delivery(self) -> None:
        """In lockstep the link holds the clock for us with each delivery (an immediate hold in our name)."""
        if self.phase in _NOT_HOLDING:
            # A plan that does not start a step now (a failure to ask again about, a late or repeated
            # answer) must let time run, or the retry (or the running motion) waits for ever.
            self._hold_clock(False, "plan handled")

    def _take_plan(self, plan: Plan) -> None:
        run = self.current
        if run is None or run.ended or self.config.mode == "sbm":
            self._note("plan not expected", "debug", count="plans", label="unexpected")
            return
        if not self.accept_from_id <= plan.request_id <= self.request_id:
            # An answer to an earlier round or mission, or not ours.
            self._note("plan not expected", "debug", count="plans", label="unexpected")
            return
        if self.pending_request is None and run.plan_source != "fallback":
            # An answer to a re-sent request: the first one was taken.
            self._note("plan already taken", "debug", count="plans", label="duplicate")
            return
        why = run.accept_plan(plan)
        if why == "failed":
            self._note(
                "the planner failed",
                "warning",
                count="plans",
                label="failed",
                request_id=plan.request_id,
                error=plan.refusal[:300],
            )
            if self.phase is Phase.PLAN_WAIT:
                self._planner_failed(plan.refusal)
            return
        if why in ("refused", "empty"):
            self._note(
                "plan refused",
                "warning",
                count="plans",
                label=why,
                request_id=plan.request_id,
                refusal=plan.refusal[:300],
            )
            self.pending_request = None
            if self.phase is Phase.PLAN_WAIT:
                # A mission the planner will not or cannot plan is not run blind: it ends here, with the reason.
                self._brain_answered("planner")
                refusal = plan.refusal.strip() or "no reason given"
                run.stop(
                    clip(
                        f"the planner refused the mission: {refusal}"
                        if why == "refused"
                        else "the planner returned no usable sub-tasks",
                        MAX_TEXT,
                    )
                )
                self._finish()
            return
        if why:
            self._note("plan not taken", "debug", count="plans", label=why)
            return
        self._brain_answered("planner")
        self._note(
            "plan",
            count="plans",
            label="accepted",
            request_id=plan.request_id,
            model=plan.model,
            sub_tasks=[t.instruction for t in plan.sub_tasks],
        )
        self.pending_request = None
        if self.phase is Phase.PLAN_WAIT:
            self.phase = Phase.READY
        self._save()

    def _plan_fallback(self, why: str) -> None:
        assert self.current is not None
        self._note(
            "no plan: executing the mission as one sub-task",
            "warning",
            count="plans",
            label=f"fallback_{why}",
            why=why,
        )
        self.current.fallback_plan()
        self.pending_request = None
        self.phase = Phase.READY
        self._save()

    def _poll_plan_wait(self, now: int) -> None:
        assert self.current is not None
        if now >= self.next_hold_ns:
            self._send_hold_motion()  # hold station while the plan is on its way
            self.next_hold_ns = now + s_to_ns(self.config.hold_refresh_s)
        if self._outage_over("planner", now):
            return
        if now - self.plan_started_ns >= s_to_ns(self.config.plan_timeout_s):
            self._plan_fallback("timeout")
            return
        view = self._current_view()
        has_view = self.plan_attempts > 0 or self._has_view(view)
        if not has_view:
            self._request_frame(*view)  # the snapshot of what the vehicle sees now
        # The first request waits a little for a frame (the cloud brain plans better from a snapshot)
        # and for the link state (which form to send: a snapshot over an acoustic modem takes minutes).
        unready = not self.recent_frames or self._link_unknown()
        if (
            self.plan_attempts == 0
            and self.holding_clock
            and unready
            and self.wall_ns() - self.mission_wall_ns > s_to_ns(self.config.snapshot_wait_wall_s)
        ):
            self._hold_clock(
                False, "no frame for the snapshot"
            )  # let time run; plan without waiting for ever
        if now >= self.next_plan_request_ns:
            if (
                self.plan_attempts == 0
                and unready
                and now - self.plan_started_ns < s_to_ns(self.config.snapshot_wait_s)
            ):
                return
            # Lockstep, older frames only: the current view's is on its way (asked for), up to frame_wait_s wall.
            if (
                not has_view
                and self.recent_frames
                and self.wall_ns() - self.plan_wall_started_ns < s_to_ns(self.config.frame_wait_s)
            ):
                return
            size = self._send_plan_request(self.plan_reason if self.plan_attempts == 0 else "retry")
            retry_s = backoff_s(self.plan_attempts, self.config.plan_retry_s, self.config.plan_retry_max_s)
            self.next_plan_request_ns = now + s_to_ns(max(retry_s, self._round_trip_s(size)))
            self.plan_attempts += 1

    # -- a brain that fails
    def _brain_answered(self, brain: Literal["executor", "planner"]) -> None:
        if brain == "executor":
            self.executor_down_since, self.executor_failures, self.next_model_try_ns = None, 0, 0
        else:
            self.planner_down_since, self.planner_failures = None, 0

    def _executor_failed(self, error: str, now: int) -> None:
        if self.executor_down_since is None:
            self.executor_down_since = now
        self.executor_error = error
        self.next_model_try_ns = now + s_to_ns(
            backoff_s(self.executor_failures, self.config.brain_retry_s, self.config.brain_retry_max_s)
        )
        self.executor_failures += 1

    def _planner_failed(self, error: str) -> None:
        now = self._now()
        if self.planner_down_since is None:
            self.planner_down_since = now
        self.planner_error = error
        # Ask again after the brain backoff (not the link's: the answer came back, the link works).
        retry = backoff_s(self.planner_failures, self.config.brain_retry_s, self.config.brain_retry_max_s)
        self.next_plan_request_ns = min(self.next_plan_request_ns, now + s_to_ns(retry))
        self.planner_failures += 1
        self.pending_request = None
        self._outage_over("planner", now)

    def _outage_over(self, brain: Literal["executor", "planner"], now: int, finish: bool = True) -> bool:
        """End the run once the brain has failed for brain_outage_abort_s; True if it ended now."""
        since = self.executor_down_since if brain == "executor" else self.planner_down_since
        run = self.current
        if since is None or run is None or run.ended:
            return False
        down_s = (now - since) / 1e9
        if down_s < self.config.brain_outage_abort_s:
            return False
        error = self.executor_error if brain == "executor" else self.planner_error
        run.stop(clip(f"{brain} model unreachable for {down_s:.0f} s: {error}", MAX_TEXT))
        if finish:
            self._finish()
        return True

    def _poll_brain_wait(self, now: int) -> None:
        if now >= self.next_hold_ns:
            self._send_hold_motion()  # hold station until the model is asked again
            self.next_hold_ns = now + s_to_ns(self.config.hold_refresh_s)
        if self._outage_over("executor", now):
            return
        if now >= self.next_model_try_ns:
            self.phase = Phase.READY

    # -- a restart
    def _restore(self, s: SavedRun) -> None:
        self.current = MissionRun.restore(s, self.config.rules)
        self.cmd_id = s.cmd_id + CMD_ID_GAP
        self.request_id = s.request_id
        self.accept_from_id = s.accept_from_id
        self.pending_request = s.pending_request if s.pending_request >= 0 else None
        self.mission_started_ns = s.mission_started_ns
        self.plan_reason = s.plan_reason
        self.phase = Phase.RESUMING
        self.wait_started_wall_ns = self.wall_ns()
        self.recent_frames.clear()  # only frames from after the restart count as a fresh view
        self._note(
            "mission resumed",
            mission_id=s.mission.mission_id,
            step=s.steps,
            sub_task_index=s.sub_task_index,
            plan_source=s.plan_source,
        )
        self._hold_clock(False, "resuming")  # the clock may be held for us (the MPC does at a motion's end)
        self._send_hold_motion()

    def _poll_resuming(self) -> None:
        run = self.current
        assert run is not None
        waited = self.wall_ns() - self.wait_started_wall_ns >= s_to_ns(self.config.frame_wait_s)
        if not self.recent_frames and not waited:
            self._request_frame(*self._current_view())
            return
        if self.config.mode == "dbm" and (run.plan_source == "none" or run.plan_exhausted):
            reason = self.plan_reason
            pending = self.pending_request
            self._begin_plan_wait(reason)
            if pending is not None:
                # The request sent before the restart is still answered: asking again is a re-send
                # of the same round, so that answer (or the re-send's) is taken.
                self.pending_request = pending
                self.plan_attempts = 1
        else:
            self.phase = Phase.READY

    def _save(self) -> None:
        run = self.current
        if run is None or not self.config.state_dir:
            return
        waiting = self.phase is Phase.PLAN_WAIT or (self.config.mode == "dbm" and run.plan_source == "none")
        self._emit(
            Save(
                dataclasses.replace(
                    run.saved(self.identity),
                    cmd_id=self.cmd_id,
                    request_id=self.request_id,
                    accept_from_id=self.accept_from_id,
                    pending_request=-1 if self.pending_request is None else self.pending_request,
                    waiting_for_plan=waiting,
                    plan_reason=self.plan_reason[:64],
                    mission_started_ns=max(0, self.mission_started_ns),
                )
            )
        )

    # -- steps
    def _start_step(self, now: int) -> None:
        run = self.current
        assert run is not None
        if run.check_limits((now - self.mission_started_ns) / 1e9, self.config.time_limit_s):
            self._finish()
            return
        if run.plan_exhausted:
            self._begin_plan_wait("plan_exhausted")
            return
        if now < self.next_model_try_ns:
            # The model failed just now: hold station (time runs) until it is asked again.
            self.phase = Phase.BRAIN_WAIT
            self.next_hold_ns = now
            self._hold_clock(False, "waiting to ask the model again")
            self._poll_brain_wait(now)
            return
        if self.config.wait_for_vehicle and not self._vehicle_ready():
            return  # READY again next poll: no motion while the vehicle would not carry it out
        self.step_started_ns = now
        if self.config.lockstep:
            self._take_clock()  # only an ack that comes after our hold counts
            self._hold_clock(True, "thinking")
            self.wait_started_wall_ns = self.wall_ns()
            self.phase = Phase.PAUSING
        else:
            self.paused_step = self.nav.seq if self.nav else -1
            self.paused_ns = now
            self.wait_started_wall_ns = self.wall_ns()
            self.phase = Phase.FRAME_WAIT

    def _vehicle_ready(self) -> bool:
        """A real vehicle carries a motion out only after its preflight (mode, arming): a step sent before
        it is a 1 s motion the MPC counts as done while the vehicle stood still, and the plan drifts."""
        v = self.vehicle
        if v is not None and v.ready_for_mission:
            if self.vehicle_wait_since_ns is not None:
                self._note(
                    "vehicle ready; steps go on",
                    mode=v.mode,
                    waited_s=round((self.wall_ns() - self.vehicle_wait_since_ns) / 1e9, 2),
                )
                self.vehicle_wait_since_ns = None
            return True
        wall = self.wall_ns()
        if self.vehicle_wait_since_ns is None:
            self.vehicle_wait_since_ns = wall
            self._note(
                "waiting for the vehicle's preflight", mode=v.mode if v else "", armed=bool(v and v.armed)
            )
        elif wall - self.vehicle_wait_since_ns >= s_to_ns(self.config.vehicle_ready_timeout_s):
            why = (
                (v.error or f"mode {v.mode or '?'}, armed {v.armed}")
                if v
                else "no vehicle/status from a bridge"
            )
            self.vehicle_wait_since_ns = None
            assert self.current is not None
            self.current.stop(
                f"vehicle not ready for the mission after {self.config.vehicle_ready_timeout_s:g} s: {why}"
            )
            self._finish()
        return False

    def _poll_pausing(self) -> None:
        ack = None
        for c in self._take_clock():  # read only here: a pause ack must not be consumed elsewhere
            if c.paused:
                ack = c
        if ack is None:
            if self.wall_ns() - self.wait_started_wall_ns < s_to_ns(self.config.pause_ack_timeout_s):
                return
            self._note("no pause ack from the simulator; thinking anyway", "warning", count="pause_timeouts")
            self.paused_step = self.nav.seq if self.nav else -1
            self.paused_ns = self._now()
        else:
            self.paused_step = ack.step
            self.paused_ns = ack.stamp_ns
        self.wait_started_wall_ns = self.wall_ns()
        self.phase = Phase.FRAME_WAIT
        self._request_wanted_frame()

    def _request_wanted_frame(self) -> None:
        if self.paused_step >= 0:
            want = wanted_frame_seq(
                self.paused_step, self.config.frame_decimation_steps, self.config.frame_max_age_steps
            )
            self._request_frame(want, self.paused_step)

    def _poll_frame_wait(self, now: int) -> None:
        image = b""
        t0 = self.wall_ns()
        while True:
            frames = list(self.recent_frames)
            if self.config.lockstep:  # the paused step's view, exactly; else the last to arrive
                frame = (
                    pick_frame(frames, self.paused_step)
                    if self.paused_step >= 0
                    else (frames[-1] if frames else None)
                )
            else:
                # Real time: the newest view. One rendered after the step started is fresher still
                # (under load the camera renders the newest state, not each decimation step).
                frame = pick_frame(frames, NEWEST)
            if frame is None:
                break
            try:
                image = frame_to_jpeg(frame)
                break
            except FrameError as e:  # decide on the last good one instead
                self.recent_frames.remove(frame)
                self._emit(RejectFrame(e.reason, str(e)))
        want = wanted_frame_seq(
            self.paused_step, self.config.frame_decimation_steps, self.config.frame_max_age_steps
        )
        fresh = frame is not None and (self.paused_step < 0 or frame.state_seq < 0 or frame.state_seq >= want)
        # The state text must be the paused step's too (nav/state may trail the motion status).
        fresh = fresh and (self.nav is None or self.paused_step < 0 or self.nav.seq >= self.paused_step)
        waited = self.wall_ns() - self.wait_started_wall_ns >= s_to_ns(self.config.frame_wait_s)
        if not fresh and not waited:
            self._request_wanted_frame()  # re-sent after frame_request_resend_s (a camera that restarted)
            return
        sonar, sonar_ready = self._sonar_image()
        if not sonar_ready and self.wall_ns() - self.wait_started_wall_ns < s_to_ns(self.config.sonar_wait_s):
            return
        if frame is not None and not fresh:
            self._note("stale frame", "debug", count="stale_frames")
            too_old = 0 <= frame.state_seq < self.paused_step - self.config.frame_max_age_steps
            if too_old:
                # Never act on an old view of the world (the camera or enhance is down): hold instead.
                self._note(
                    "newest frame too old; holding",
                    "warning",
                    frame_step=frame.state_seq,
                    paused_step=self.paused_step,
                )
                frame = None
        self._think(now, None if frame is None else (frame, image), started_wall_ns=t0, sonar=sonar)

    # -- sonar
    def _sonar_image(self) -> tuple[SonarImage | None, bool]:
        """The fan to show with this step (the newest drawn at or before the paused step, not too old),
        and whether it is final: in lockstep the fan of the paused step may still be on its way (its
        predecessor says when it is due), so the step waits for it as it does for the camera frame."""
        if self.config.sonar_image == "off":
            return None, True
        step = self.paused_step
        usable = [i for i in self.sonar_images if step < 0 or i.state_seq <= step]
        best = max(usable, key=lambda i: (i.state_seq, i.seq), default=None)
        if best is not None and self.paused_ns - best.stamp_ns > s_to_ns(self.config.sonar_image_max_age_s):
            best = None
        if not self.config.lockstep or step < 0:
            return best, True
        if best is None:
            return None, self.config.sonar_image != "on"
        return best, best.next_image_ns == 0 or best.next_image_ns > self.paused_ns

    def _pings_complete(self, at_ns: int) -> bool:
        """Lockstep: every ping due by `at_ns` is in (the newest says when the next is due)."""
        if not self.config.lockstep or not self.guard.active:
            return True
        p = self.last_ping
        if p is None:
            return self.config.guard.enabled != "on"
        return p.next_ping_ns == 0 or p.next_ping_ns > at_ns

    def _think(
        self,
        now: int,
        frame: tuple[AnyFrame, bytes] | None,
        started_wall_ns: int,
        sonar: SonarImage | None = None,
    ) -> None:
        run = self.current
        assert run is not None
        self._think_started_wall_ns = (
            started_wall_ns  # the step's cost includes checking and encoding its frame
        )
        cmd_id = self._next_cmd_id()
        if frame is None:
            self._decided(
                now, run.on_failure("no_frame", StepContext(stamp_ns=now, cmd_id=cmd_id)), model_s=0.0
            )
            return
        sonar_note = ""
        if sonar is not None:
            age_s = max(0.0, (self.paused_ns - sonar.stamp_ns) / 1e9)
            sonar_note = f"{sonar.description} ({age_s:.1f} s old)"
        self._thinking_ctx = StepContext(
            stamp_ns=now,
            cmd_id=cmd_id,
            frame_seq=frame[0].seq,
            sonar_image_seq=sonar.seq if sonar is not None else -1,
        )
        self.phase = Phase.THINKING
        self._emit(
            AskModel(
                mission=run.mission.text,
                sub_task=run.current_sub_task(),
                sub_task_index=run.sub_task_index,
                plan=run.plan,
                history=tuple(run.history),
                state_text=state_text(self.nav, self.config.guard.fence_ned_m),
                image_jpeg=frame[1],
                frame_seq=frame[0].seq,
                sonar_jpeg=sonar.data if sonar is not None else b"",
                sonar_note=sonar_note,
                sonar_image_seq=sonar.seq if sonar is not None else -1,
            )
        )

    def _decided(self, now: int, result: StepResult, model_s: float) -> None:
        """The step is decided: charge the think latency (a hold at an exact step, or clock time)."""
        self.latency_target_step = -1
        self.latency_acked = False
        latency_steps = round(self.config.think_latency_s / self.config.step_s)
        if self.config.lockstep and self.config.exact_latency and self.paused_step >= 0 and latency_steps > 0:
            # Charge the think time exactly: time runs for `latency_steps` steps and stops again,
            # then the command goes out (a release followed by a timed wait would land on any step).
            self.latency_target_step = self.paused_step + latency_steps
            self.wait_started_wall_ns = self.wall_ns()
            self._take_clock()
            self._emit(
                Send(
                    "hold",
                    lockstep.hold(
                        self.config.participant, "think latency", now, at_step=self.latency_target_step
                    ),
                )
            )
        else:
            self._hold_clock(False, "decided")
        step_s = (self.wall_ns() - self._think_started_wall_ns) / 1e9
        self._emit(StepTime(step_s, model_s))
        self.last_model_s, self.last_step_s = model_s, step_s
        self.pending = result
        if self.config.lockstep:
            self.send_at_ns = self._now() + s_to_ns(self.config.think_latency_s)
        else:
            # Real time: the model's time has passed for real; think_latency_s is the least a step's
            # thinking takes (a fast model emulating a slow one), not an extra wait on top of a slow one.
            self.send_at_ns = max(self._now(), self.step_started_ns + s_to_ns(self.config.think_latency_s))
        self.phase = Phase.LATENCY
        if result.replan_reason == "sub_task_budget" and self.config.mode == "dbm":
            self._send_plan_request(result.replan_reason)  # keep executing the current plan meanwhile
        # plan_exhausted: nothing left to execute; the next step start waits for the plan (holding).

    def _poll_latency(self, now: int) -> None:
        if self.pending is None:
            return
        if self.latency_target_step >= 0:
            if not self.latency_acked:
                clocks = self._take_clock()
                ack = next((c for c in clocks if c.paused and c.step >= self.latency_target_step), None)
                if ack is None:
                    if any(c.paused for c in clocks):
                        # Time stopped short of the think-latency step. A hold in our name (the MPC's when a
                        # hold-station motion ends, the link's with a delivery) replaced ours: set it again.
                        self._emit(
                            Send(
                                "hold",
                                lockstep.hold(
                                    self.config.participant,
                                    "think latency",
                                    now,
                                    at_step=self.latency_target_step,
                                ),
                            )
                        )
                    if self.wall_ns() - self.wait_started_wall_ns < s_to_ns(self.config.pause_ack_timeout_s):
                        return
                    self._note(
                        "no pause ack at the end of the think time; sending anyway",
                        "warning",
                        count="pause_timeouts",
                    )
                self.latency_acked = True
                self.paused_ns = ack.stamp_ns if ack is not None else now
                self.wait_started_wall_ns = self.wall_ns()
            # The guard judges on every ping up to this step: wait (bounded) for the last of them.
            if not self._pings_complete(self.paused_ns) and (
                self.wall_ns() - self.wait_started_wall_ns < s_to_ns(self.config.sonar_wait_s)
            ):
                return
            self.latency_target_step = -1
            self.latency_acked = False
            self._send_decision(now)
            self._hold_clock(False, "think time charged")
            return
        if now < self.send_at_ns:
            return
        self._send_decision(now)

    def _send_decision(self, now: int) -> None:
        assert self.pending is not None
        result = self.pending
        self.pending = None
        stamp = self._now()
        verdict = self.guard.check(result.motion.direction, result.motion.velocity, self.nav, stamp)
        if not verdict.allowed and self.current is not None:
            m = result.motion
            result = self.current.guarded(result, verdict.reason)
            self.guard_interventions += 1
            self._note(
                "collision guard: motion replaced by hold",
                "warning",
                count="guard",
                label=m.direction,
                direction=m.direction,
                velocity=m.velocity,
                reason=verdict.reason,
                step=result.decision.step,
            )
            self._emit(Overridden("hold", "low", f"collision guard: {verdict.reason}"))
        self.motion_deadline_ns = now + s_to_ns(self.config.motion_timeout_s)
        self.phase = Phase.EXECUTING
        # Saved before it goes out: a kill between the two costs this step's record, never a step number twice.
        self._save()
        self._emit(Send("decision", dataclasses.replace(result.decision, stamp_ns=stamp)))
        self.decisions_sent += 1
        self._take_statuses()  # statuses of earlier commands are of no interest now
        self._emit(Send("motion", dataclasses.replace(result.motion, stamp_ns=stamp)))

    def _poll_executing(self, now: int) -> None:
        done = False
        for st in self._take_statuses():
            if st.cmd_id != self.cmd_id:
                continue
            if st.phase in ("rejected", "fault"):
                self._note(
                    "motion command aborted",
                    "warning",
                    count="motion_aborted",
                    label=st.phase,
                    cmd_id=st.cmd_id,
                    phase=st.phase,
                    reason=st.reason,
                )
                done = True
            elif st.done:
                done = True
        if not done and now >= self.motion_deadline_ns:
            self._note(
                "motion command not done in time", "warning", count="motion_timeouts", cmd_id=self.cmd_id
            )
            done = True
        if done:
            assert self.current is not None
            if self.current.ended:
                self._finish()
            else:
                self.phase = Phase.READY

    def _finish(self) -> None:
        run = self.current
        assert run is not None
        self._hold_clock(False, "mission over")
        self._send_hold_motion()
        self.phase = Phase.DONE
        self._note(
            "mission ended",
            count="missions",
            label=run.status,
            mission_id=run.mission.mission_id,
            status=run.status,
            reason=run.end_reason,
            steps=run.steps,
            fallbacks=run.fallbacks,
            answer=run.answer,
        )
        self._telemetry(self._now(), force=True)
        self._save()

    def _end_run(self, reason: str) -> None:
        run = self.current
        assert run is not None
        run.stop(reason)
        self._note(
            "mission ended",
            count="missions",
            label="failure",
            mission_id=run.mission.mission_id,
            status="failure",
            reason=reason,
        )
        self._announce()

    def _announce(self) -> None:
        """A MissionStatus whenever what it says changes."""
        run = self.current
        if run is None:
            return
        status: MissionState = (
            "success" if run.status == "success" else "failure" if run.status == "failure" else "running"
        )
        key = (run.mission.mission_id, status, run.end_reason, run.sub_task_index, run.answer)
        if key == self._announced:
            return
        self._announced = key
        self._emit(
            Send(
                "status",
                MissionStatus(
                    stamp_ns=self._now(),
                    mission_id=run.mission.mission_id,
                    status=status,
                    reason=clip(run.end_reason, MAX_TEXT),
                    step=run.steps,
                    sub_task_index=run.sub_task_index,
                    answer=run.answer,
                ),
            )
        )

    def _telemetry(self, now: int, force: bool = False) -> None:
        if not force and now < self.next_telemetry_ns:
            return
        if self.narrow_link():
            self._telemetry_compact(now)
            return
        self.next_telemetry_ns = now + s_to_ns(self.config.telemetry_period_s)
        run = self.current
        nav = self.nav
        status = self.phase.value if run is None else f"{self.phase.value}/{run.status}"
        if run is not None and run.end_reason:
            status = f"{status}: {run.end_reason}"
        msg = Telemetry(
            stamp_ns=now,
            position_ned_m=nav.position_ned_m if nav else (0.0, 0.0, 0.0),
            yaw_rad=yaw_of(nav) if nav else 0.0,
            step=run.steps if run else 0,
            sub_task_index=run.sub_task_index if run else 0,
            status=clip(status, 256),
        )
        self._hand_to_link()
        self._emit(Send("telemetry", msg))
        if self.guard.pings:
            # 8 bytes of nearest returns per sector: what shore can know of the sonar over an acoustic link.
            self._hand_to_link()
            self._emit(
                Send("sonar_summary", SonarSummary(stamp_ns=now, nearest_dm=self.guard.summary(nav, now)))
            )

    def _telemetry_compact(self, now: int) -> None:
        self.next_telemetry_ns = now + s_to_ns(self.config.telemetry_compact_period_s)
        run = self.current
        nav = self.nav
        x, y, z = nav.position_ned_m if nav else (0.0, 0.0, 0.0)
        yaw = math.degrees(math.atan2(math.sin(yaw_of(nav)), math.cos(yaw_of(nav)))) if nav else 0.0
        run_state: RunState = "none" if run is None else run.status
        msg = TelemetryCompact(
            stamp_ns=now,
            position_ned_dm=(_dm(x), _dm(y), _dm(z)),
            yaw_deg=max(-180, min(180, round(yaw))),
            step=run.steps if run else 0,
            sub_task_index=run.sub_task_index if run else 0,
            phase=self.phase.value,  # TelemetryPhase names the phases: a test keeps them equal
            run=run_state,
            fallbacks=run.fallbacks if run else 0,
            executor_ok=self.executor_down_since is None,
            planner_ok=self.planner_down_since is None,
            sonar_nearest_dm=self.guard.summary(nav, now) if self.guard.pings and nav is not None else b"",
        )
        self._hand_to_link()
        self._emit(Send("telemetry_compact", msg))


def _dm(m: float) -> int:
    """Metres to decimetres for compact telemetry, within the field's range (a NaN position reads 0)."""
    return max(-(10**9), min(10**9, round(m * 10))) if math.isfinite(m) else 0


# --- frames and state --------------------------------------------------------------------------


AnyFrame = CameraFrame | EnhancedFrame

# The frame functions are shared/frames.py's (one codec, one error type for every service).


def frame_header_problem(frame: AnyFrame) -> str:
    """A cheap check on arrival ('' if plausible): the encoded header's real size against the declared
    one and the pixel limit; the full decode waits until the frame is used."""
    return frames.frame_problem(frame)


def frame_image(frame: AnyFrame) -> np.ndarray:
    """The frame as a BGR array; FrameError if it is over the pixel limit or unlike its declared size."""
    return frames.decode_frame(frame)


def frame_to_jpeg(frame: AnyFrame, quality: int = 90) -> bytes:
    """JPEG bytes for the model (a JPEG frame is passed on as it is, after a decode check)."""
    return frames.frame_to_jpeg(frame, quality)


def make_snapshot(frame: AnyFrame, width: int, height: int, quality: int) -> bytes:
    """A small JPEG of the frame for a plan request (it crosses an acoustic link)."""
    return frames.snapshot(frame, width, height, quality)


def yaw_of(nav: NavState) -> float:
    return nav.euler_rad[2]


def state_text(nav: NavState | None, area_ned_m: Sequence[float] = ()) -> str:
    """The vehicle state as the executor prompt reads it, with the operating area (the guard's
    geofence) when one is set: a model can tell a detection beyond it from an object."""
    if nav is None:
        return "vehicle state unknown"
    x, y, _ = nav.position_ned_m
    u, v, _ = nav.velocity_body_mps
    yaw_deg = math.degrees(math.atan2(math.sin(yaw_of(nav)), math.cos(yaw_of(nav))))
    text = (
        f"position north {x:.2f} m, east {y:.2f} m; depth {nav.depth_m:.2f} m; "
        f"heading {yaw_deg:.1f} deg; speed {math.hypot(u, v):.2f} m/s"
    )
    if len(area_ned_m) == 4:
        n0, n1, e0, e1 = area_ned_m
        text += f"; operating area north {n0:g} to {n1:g} m, east {e0:g} to {e1:g} m"
    return text


def pick_frame(frames: list[AnyFrame], max_state_seq: int) -> AnyFrame | None:
    """The newest frame rendered at or before `max_state_seq` (-1 stamps, real cameras, always qualify)."""
    best: AnyFrame | None = None
    for f in frames:
        if f.state_seq <= max_state_seq and (
            best is None or (f.state_seq, f.seq) > (best.state_seq, best.seq)
        ):
            best = f
    return best


def wanted_frame_seq(paused_step: int, decimation: int, max_age_steps: int) -> int:
    """The oldest state_seq a frame may have to count as fresh for a step paused at `paused_step`.

    With the camera's decimation known, exactly the last rendered step (deterministic in lockstep).
    """
    if decimation > 0:
        return paused_step - paused_step % decimation
    return paused_step - max_age_steps


def backoff_s(attempt: int, first_s: float, max_s: float) -> float:
    """Plan re-request interval: doubles each attempt, capped."""
    return float(min(max_s, first_s * (2 ** max(0, attempt))))
