"""Cerebellum logic: one mission's plan, sub-task progress, decision history and step rules. No I/O.

A `MissionRun` turns what the executor model said (or that it failed) into the step's `Decision`
record and the `MotionCmd` to send, and decides when the mission ends. The service around it
does the bus, the clock and the model calls.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Literal

import numpy as np

from shared import frames
from shared.frames import FrameError as FrameError  # re-exported: the service catches it from here
from shared.messages import (
    MAX_TEXT,
    BrainMode,
    CameraFrame,
    Decision,
    EnhancedFrame,
    Mission,
    MotionCmd,
    NavState,
    Plan,
    SubTask,
)
from shared.motion import DIRECTIONS, VELOCITY_LEVELS

RunStatus = Literal["planning", "running", "success", "failure"]
PlanSource = Literal["none", "cloud", "fallback", "sbm"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Rules:
    """The limits of one mission run (from the service config)."""

    mode: BrainMode = "dbm"
    max_steps: int = 200
    max_consecutive_fallbacks: int = 5
    history_len: int = 5
    max_replans: int = 1
    sub_task_max_steps: int = 0  # 0: no per-sub-task budget


@dataclasses.dataclass(frozen=True, kw_only=True)
class ModelDecision:
    """What the executor model answered for one step (a validated DecisionReply)."""

    reasoning: str
    decision: str
    velocity: str
    sub_task_done: bool = False
    mission_done: bool = False
    answer: str = ""


@dataclasses.dataclass(frozen=True, kw_only=True)
class StepContext:
    """Facts of the step that do not come from the model."""

    stamp_ns: int
    cmd_id: int
    frame_seq: int = -1
    model: str = ""
    latency_ms: float = 0.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class StepResult:
    decision: Decision
    motion: MotionCmd
    ended: bool = False
    replan_reason: str = ""  # non-empty: ask the cloud brain for a new plan


def clip(text: str, n: int) -> str:
    return text if len(text) <= n else text[: max(0, n - 1)] + "…"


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
        self.plan = (SubTask(instruction=clip(self.mission.text, 1024), done_when="the mission is accomplished"),)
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
        return self.rules.mode == "dbm" and self.plan_source != "none" and self.sub_task_index >= len(self.plan)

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
            return self.on_failure("invalid_reply", ctx)
        self.consecutive_fallbacks = 0
        sub_task = self.current_sub_task()
        index = self.sub_task_index
        self.steps += 1
        self.steps_in_sub_task += 1
        if reply.answer:
            self.answer = clip(reply.answer, 256)
        direction, velocity = reply.decision, reply.velocity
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
            direction, velocity = "hold", "low"  # the mission is over: stop, whatever the last step said
        self.history.append(self._history_line(reply.decision, reply.velocity, reply.sub_task_done, reply.reasoning))
        decision = self._decision(
            ctx, sub_task, index, reasoning=reply.reasoning, decision=reply.decision, velocity=reply.velocity,
            sub_task_done=reply.sub_task_done, mission_done=reply.mission_done, answer=reply.answer,
        )  # fmt: skip
        return StepResult(
            decision=decision,
            motion=MotionCmd(stamp_ns=ctx.stamp_ns, cmd_id=ctx.cmd_id, direction=direction, velocity=velocity),
            ended=self.ended,
            replan_reason=replan,
        )

    def on_failure(self, reason: str, ctx: StepContext) -> StepResult:
        """The model failed after its retry, or there was nothing to see: a safe hold, counted."""
        sub_task = self.current_sub_task()
        index = self.sub_task_index
        self.steps += 1
        self.steps_in_sub_task += 1
        self.fallbacks += 1
        self.consecutive_fallbacks += 1
        if self.consecutive_fallbacks >= self.rules.max_consecutive_fallbacks:
            self._end("failure", f"{self.consecutive_fallbacks} consecutive fallbacks (last: {reason})")
        self.history.append(self._history_line("hold", "low", False, f"fallback: {reason}"))
        decision = self._decision(
            ctx, sub_task, index, reasoning=f"safe hold: {reason}", decision="hold", velocity="low",
            sub_task_done=False, mission_done=False, answer="", fallback=True, fallback_reason=reason,
        )  # fmt: skip
        return StepResult(
            decision=decision,
            motion=MotionCmd(stamp_ns=ctx.stamp_ns, cmd_id=ctx.cmd_id, direction="hold", velocity="low"),
            ended=self.ended,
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
        self, ctx: StepContext, sub_task: SubTask | None, index: int, *, reasoning: str, decision: str,
        velocity: str, sub_task_done: bool, mission_done: bool, answer: str, fallback: bool = False,
        fallback_reason: str = "",
    ) -> Decision:  # fmt: skip
        return Decision(
            stamp_ns=ctx.stamp_ns,
            step=self.steps,
            mode=self.rules.mode,
            sub_task_index=-1 if self.rules.mode == "sbm" else index,
            sub_task=clip(sub_task.instruction, MAX_TEXT) if sub_task else "",
            reasoning=clip(reasoning, MAX_TEXT),
            decision=decision,  # type: ignore[arg-type]
            velocity=velocity,  # type: ignore[arg-type]
            sub_task_done=sub_task_done,
            mission_done=mission_done,
            answer=clip(answer, 256),
            latency_ms=max(0.0, ctx.latency_ms) if math.isfinite(ctx.latency_ms) else 0.0,
            model=clip(ctx.model, 256),
            fallback=fallback,
            fallback_reason=clip(fallback_reason, MAX_TEXT),
            frame_seq=max(-1, ctx.frame_seq),
            cmd_id=ctx.cmd_id,
        )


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


def state_text(nav: NavState | None) -> str:
    """The vehicle state as the executor prompt reads it."""
    if nav is None:
        return "vehicle state unknown"
    x, y, _ = nav.position_ned_m
    u, v, _ = nav.velocity_body_mps
    yaw_deg = math.degrees(math.atan2(math.sin(yaw_of(nav)), math.cos(yaw_of(nav))))
    return (
        f"position north {x:.2f} m, east {y:.2f} m; depth {nav.depth_m:.2f} m; "
        f"heading {yaw_deg:.0f} deg; speed {math.hypot(u, v):.2f} m/s"
    )


def pick_frame(frames: list[AnyFrame], max_state_seq: int) -> AnyFrame | None:
    """The newest frame rendered at or before `max_state_seq` (-1 stamps, real cameras, always qualify)."""
    best: AnyFrame | None = None
    for f in frames:
        if f.state_seq <= max_state_seq and (best is None or (f.state_seq, f.seq) > (best.state_seq, best.seq)):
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
