"""The two model roles on top of the client: the executor (cerebellum) and the planner (cloud brain).

Each call renders the versioned prompts, asks for the schema as structured output, parses the
reply, and on a bad reply asks once more with the validation error fed back. A second bad reply
raises `BadReply`, a transport failure `VlmError`; the caller applies its safe fallback (hold).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from typing import Literal, TypeVar

from prometheus_client import Counter

from shared.messages import MAX_TEXT, ModelDecision, SubTask
from shared.text import mission_text, one_line, quoted
from shared.vlm.client import ChatResult, VlmClient, VlmError
from shared.vlm.prompts import load_template
from shared.vlm.replies import (
    DECISION_SCHEMA,
    PLAN_SCHEMA,
    BadReply,
    PlanReply,
    parse_decision,
    parse_plan,
)

log = logging.getLogger("uvla.vlm.brains")

BAD_REPLIES = Counter(
    "uvla_vlm_bad_replies_total", "Model replies that did not parse or validate", ["role", "kind"]
)
REPAIRS = Counter(
    "uvla_vlm_repair_retries_total", "Second calls made with the validation error fed back", ["role"]
)

R = TypeVar("R")
_REPLY_ECHO_MAX = 1500
MAX_HISTORY = 8


def _merge(a: ChatResult, b: ChatResult) -> ChatResult:
    """Both calls of a repaired step as one result: times and tokens add up."""
    return dataclasses.replace(
        b,
        latency_s=a.latency_s + b.latency_s,
        prompt_tokens=a.prompt_tokens + b.prompt_tokens,
        completion_tokens=a.completion_tokens + b.completion_tokens,
        retries=a.retries + b.retries + 1,
        server_s=a.server_s + b.server_s,
        reasoning=b.reasoning or a.reasoning,
    )


def _ask(
    client: VlmClient,
    role: str,
    system: str,
    user: str,
    images: Sequence[bytes],
    schema: dict[str, object],
    parse: Callable[[str], R],
) -> tuple[R, ChatResult]:
    first = client.chat(system, user, images, schema)
    try:
        return parse(first.content), first
    except BadReply as e:
        BAD_REPLIES.labels(role, e.kind).inc()
        REPAIRS.labels(role).inc()
        log.info("bad reply, asking again", extra={"role": role, "kind": e.kind, "error": e.message})
        repair = load_template("repair_user").render(error=str(e), reply=first.content[:_REPLY_ECHO_MAX])
        second = client.chat(system, user + "\n\n" + repair, images, schema)
        merged = _merge(first, second)
        try:
            return parse(second.content), merged
        except BadReply as e2:
            BAD_REPLIES.labels(role, e2.kind).inc()
            raise


# Text from outside the code (the operator's mission, the planner's sub-tasks, the model's own words)
# goes into a prompt as data: one line, quoted where it stands for itself, so that no newline or
# look-alike label in it can open a section of its own (a fake "Current sub-task:" line).
_FIELD_MAX = 1024


def _q(text: str) -> str:
    return quoted(one_line(text, _FIELD_MAX))


def _plan_text(plan: Sequence[SubTask], current: int) -> str:
    if not plan:
        return "(no plan)"
    lines = []
    for i, s in enumerate(plan):
        mark = "->" if i == current else ("ok" if i < current else "  ")
        done = f" (done when: {_q(s.done_when)})" if s.done_when else ""
        lines.append(f"{mark} {i + 1}. {_q(s.instruction)}{done}")
    return "\n".join(lines)


CAMERA_ONLY = "The attached image is the current forward camera view."


def images_text(sonar_note: str) -> str:
    """What the attached images are: the camera alone, or the camera and the sonar fan (its geometry)."""
    if not sonar_note:
        return CAMERA_ONLY
    return (
        "The first attached image is the current forward camera view; the second is the "
        f"{one_line(sonar_note, _FIELD_MAX)}."
    )


def _history_text(history: Sequence[str]) -> str:
    recent = list(history)[-MAX_HISTORY:]
    return "\n".join(f"- {one_line(h, _FIELD_MAX)}" for h in recent) if recent else "(none yet)"


_RESUMED = "\x00resumed"  # Executor._mission of a resumed run: its memory is kept for the next call


class Executor:
    """One decision per call from the current image. mode dbm: the current sub-task of a plan;
    sbm (single-brain baseline): the whole mission, no plan and no sub-task state."""

    def __init__(self, client: VlmClient, mode: Literal["dbm", "sbm"] = "dbm") -> None:
        if mode not in ("dbm", "sbm"):
            raise ValueError(f"mode must be dbm or sbm, got {mode!r}")
        self.client = client
        self.mode = mode
        prefix = "executor" if mode == "dbm" else "sbm"
        self.system_template = load_template(f"{prefix}_system")
        self.user_template = load_template(f"{prefix}_user")
        # The model's own last reply goes back into the next prompt (its short-term memory).
        self._last = ""
        self._mission = ""

    def reset(self) -> None:
        """Forget the last reply (a new mission or a new plan from scratch)."""
        self._last = ""

    @property
    def memory(self) -> str:
        """The last reply as the next prompt carries it (kept across a restart by the cerebellum)."""
        return self._last

    def restore(self, memory: str) -> None:
        """Take up the memory of a run that is resumed: kept for the next call, whatever its mission text."""
        self._last = memory
        self._mission = _RESUMED

    @property
    def prompt_id(self) -> str:
        return f"{self.system_template.id}+{self.user_template.id}"

    def user_prompt(
        self,
        mission: str,
        sub_task: SubTask | None,
        sub_task_index: int,
        plan: Sequence[SubTask],
        history: Sequence[str],
        state_text: str,
        sonar_note: str = "",
    ) -> str:
        last = one_line(self._last, 2 * MAX_TEXT) or "(none yet)"  # the model's memory: never cut
        images = images_text(sonar_note)
        state = one_line(state_text, _FIELD_MAX) or "(unknown)"
        mission_q = quoted(mission_text(mission))
        if self.mode == "sbm":
            return self.user_template.render(
                mission=mission_q, history=_history_text(history), state=state, last=last, images=images
            )
        task = sub_task or SubTask(instruction=mission, done_when="the mission is accomplished")
        return self.user_template.render(
            mission=mission_q,
            plan=_plan_text(plan, sub_task_index),
            number=sub_task_index + 1,
            count=max(len(plan), sub_task_index + 1),
            sub_task=_q(task.instruction),
            done_when=_q(task.done_when) if task.done_when else "(not given)",
            history=_history_text(history),
            state=state,
            last=last,
            images=images,
        )

    def overridden(self, decision: str, velocity: str, note: str) -> None:
        """The vehicle did not do what the model said (the collision guard held it): its memory says so."""
        if self._last:
            self._last = f"{decision} {velocity}: ({note}) " + self._last.split(": ", 1)[-1]

    def decide(
        self,
        mission: str,
        sub_task: SubTask | None,
        sub_task_index: int,
        plan: Sequence[SubTask],
        history: Sequence[str],
        state_text: str,
        image_jpeg: bytes,
        sonar_jpeg: bytes = b"",
        sonar_note: str = "",
    ) -> tuple[ModelDecision, ChatResult]:
        """`sonar_jpeg`: the sonar fan, sent as a second image after the camera's; `sonar_note` says
        what it is (shared/sonar_fan.py FanGeometry.describe and its age)."""
        if mission != self._mission:
            if self._mission is not _RESUMED:
                self._last = ""
            self._mission = mission
        with_sonar = bool(sonar_jpeg and image_jpeg)
        user = self.user_prompt(
            mission,
            sub_task,
            sub_task_index,
            plan,
            history,
            state_text,
            sonar_note=(sonar_note or "sonar fan") if with_sonar else "",
        )
        images = (image_jpeg, sonar_jpeg) if with_sonar else (image_jpeg,) if image_jpeg else ()
        try:
            reply, result = _ask(
                self.client,
                f"executor_{self.mode}",
                self.system_template.render(),
                user,
                images,
                DECISION_SCHEMA,
                parse_decision,
            )
        except (BadReply, VlmError):
            # The caller holds the vehicle: the model's memory must say so, not repeat the last motion.
            if self._last:
                self._last = "hold low: " + self._last.split(": ", 1)[-1]
            raise
        self._last = f"{reply.decision} {reply.velocity}: {' '.join(reply.reasoning.split())}"
        return reply, result


class Planner:
    """Mission + snapshot -> ordered sub-tasks with the chain-of-thought (or a refusal)."""

    def __init__(self, client: VlmClient) -> None:
        self.client = client
        self.system_template = load_template("planner_system")
        self.user_template = load_template("planner_user")

    @property
    def prompt_id(self) -> str:
        return f"{self.system_template.id}+{self.user_template.id}"

    def plan(self, mission: str, snapshot_jpeg: bytes, progress: str) -> tuple[PlanReply, ChatResult]:
        note = (
            "The attached image is the vehicle's current forward camera snapshot."
            if snapshot_jpeg
            else "No camera snapshot is available."
        )
        user = self.user_template.render(
            mission=quoted(mission_text(mission)),
            progress=_q(progress) if progress.strip() else "(just started)",
            snapshot_note=note,
        )
        images = (snapshot_jpeg,) if snapshot_jpeg else ()
        reply, result = _ask(
            self.client, "planner", self.system_template.render(), user, images, PLAN_SCHEMA, parse_plan
        )
        if not reply.reasoning and result.reasoning:
            # Streaming models (QVQ-Max) send the chain-of-thought apart from the answer.
            reply = dataclasses.replace(reply, reasoning=result.reasoning[-4096:])
        return reply, result
