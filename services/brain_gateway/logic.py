"""Brain gateway logic: plan replies sized for the link, the form a plan crosses in, refusals, and the
answered-request cache. No I/O."""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from typing import Generic, Literal, TypeVar

from shared.messages import (
    MAX_MISSION_TEXT,
    LinkState,
    Plan,
    PlanCompact,
    PlanRequest,
    PlanRequestCompact,
    SubTask,
    SubTaskSpec,
)
from shared.plan_text import mission_digest
from shared.text import clip as clip_text
from shared.wire import encode

T = TypeVar("T")


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlanLimits:
    """What one plan may hold so it crosses an acoustic link in a few frames."""

    max_sub_tasks: int = 8
    max_instruction_chars: int = 160
    max_done_when_chars: int = 120
    max_reasoning_chars: int = 600
    max_plan_bytes: int = 2048  # encoded Plan message, envelope included


def clip(text: str, n: int) -> str:
    text = " ".join(text.split())  # newlines and runs of spaces cost bytes and say nothing
    return text if len(text) <= n else text[: max(0, n - 1)] + "…"


def fit_plan(plan: Plan, limits: PlanLimits) -> Plan:
    """The plan cut to the limits: fewer sub-tasks, shorter texts, then less reasoning until it fits.

    Sub-tasks are kept in order and never reworded; only the reasoning is sacrificed first, since
    the vehicle can act without it.
    """
    subs = tuple(
        SubTask(
            instruction=clip(s.instruction, limits.max_instruction_chars),
            done_when=clip(s.done_when, limits.max_done_when_chars),
        )
        for s in plan.sub_tasks[: limits.max_sub_tasks]
    )
    out = dataclasses.replace(
        plan,
        sub_tasks=subs,
        reasoning=clip(plan.reasoning, limits.max_reasoning_chars),
        refusal=clip(plan.refusal, 600),
    )
    reasoning_chars = len(out.reasoning)
    while len(encode(out)) > limits.max_plan_bytes and reasoning_chars > 0:
        reasoning_chars = reasoning_chars // 2 if reasoning_chars > 16 else 0
        out = dataclasses.replace(
            out, reasoning=clip(plan.reasoning, reasoning_chars) if reasoning_chars else ""
        )
    while len(encode(out)) > limits.max_plan_bytes and len(out.sub_tasks) > 1:
        # Still too big: drop the completion conditions, then the last sub-tasks (the vehicle re-plans).
        if any(s.done_when for s in out.sub_tasks):
            out = dataclasses.replace(
                out, sub_tasks=tuple(SubTask(instruction=s.instruction) for s in out.sub_tasks)
            )
        else:
            out = dataclasses.replace(out, sub_tasks=out.sub_tasks[:-1])
    return out


def plan_from_reply(
    request: PlanRequest,
    *,
    reasoning: str,
    sub_tasks: tuple[SubTask, ...],
    refusal: str,
    model: str,
    stamp_ns: int,
) -> Plan:
    """The Plan message for a planner reply (a refusal or an empty plan is ok=False)."""
    ok = bool(sub_tasks) and not refusal
    return Plan(
        stamp_ns=stamp_ns,
        request_id=request.request_id,
        mission=request.mission[:MAX_MISSION_TEXT],
        sub_tasks=sub_tasks if ok else (),
        reasoning=reasoning,
        model=model[:256],
        ok=ok,
        refusal="" if ok else (refusal or "the planner returned no sub-tasks"),
    )


def failed_plan(request: PlanRequest, why: str, model: str, stamp_ns: int) -> Plan:
    return Plan(
        stamp_ns=stamp_ns,
        request_id=request.request_id,
        mission=request.mission[:MAX_MISSION_TEXT],
        model=model[:256],
        ok=False,
        refusal=why,
        failed=True,  # not a refusal: the vehicle asks again
    )


class AnsweredCache(Generic[T]):
    """Plans already sent, by (request_id, mission): a repeated request (the vehicle re-sends over a
    lossy link) gets the same plan again without a second model call. Bounded, oldest out first."""

    def __init__(self, size: int = 64) -> None:
        self.size = max(1, size)
        self._plans: OrderedDict[tuple[int, str], T] = OrderedDict()

    @staticmethod
    def key(request: PlanRequest) -> tuple[int, str]:
        return (request.request_id, request.mission)

    def get(self, request: PlanRequest) -> T | None:
        k = self.key(request)
        plan = self._plans.get(k)
        if plan is not None:
            self._plans.move_to_end(k)
        return plan

    def put(self, request: PlanRequest, plan: T) -> None:
        self._plans[self.key(request)] = plan
        self._plans.move_to_end(self.key(request))
        while len(self._plans) > self.size:
            self._plans.popitem(last=False)

    def __len__(self) -> int:
        return len(self._plans)


# --- the form a plan crosses the link in -------------------------------------------------------

Form = Literal["full", "compact"]


@dataclasses.dataclass(frozen=True)
class Outgoing:
    """What to send for a plan: one message in one form, its size and expected delivery time.

    `reason` says why it is not what the planner made, in full: '' (it is), `narrow_link` (the
    compact form), `no_compact_form` (the planner gave prose only: it goes without its reasoning,
    or not at all), `too_large_for_link` (no form crosses within the deadline: a `too_large` answer).
    """

    form: Form
    message: Plan | PlanCompact
    size_b: int
    delivery_s: float
    reason: str = ""

    @property
    def refused_for_link(self) -> bool:
        return isinstance(self.message, PlanCompact) and self.message.status == "too_large"


def compact_plan(plan: Plan, specs: tuple[SubTaskSpec, ...] | None) -> PlanCompact | None:
    """The plan's compact form: typed sub-tasks, or the status of a plan that is not one; None if the
    plan has sub-tasks but not all of them typed (a planner that answered in prose only)."""
    digest = mission_digest(plan.mission)
    base = dict(stamp_ns=plan.stamp_ns, request_id=plan.request_id, mission_digest=digest)
    if plan.failed:
        return PlanCompact(**base, status="failed", refusal=clip_text(plan.refusal, 64))  # type: ignore[arg-type]
    if not plan.ok:
        return PlanCompact(**base, status="refused", refusal=clip_text(plan.refusal, 64))  # type: ignore[arg-type]
    if specs is None or len(specs) != len(plan.sub_tasks):
        return None
    return PlanCompact(**base, sub_tasks=specs[:16])  # type: ignore[arg-type]


def too_large(plan: Plan, size_b: int, delivery_s: float, profile: str) -> PlanCompact:
    why = f"{size_b} B, ~{delivery_s:.0f} s over {profile}" if math.isfinite(delivery_s) else f"{size_b} B"
    return PlanCompact(
        stamp_ns=plan.stamp_ns,
        request_id=plan.request_id,
        mission_digest=mission_digest(plan.mission),
        status="too_large",
        refusal=clip_text(why, 64),
    )


def unknown_mission(req: PlanRequestCompact, stamp_ns: int) -> PlanCompact:
    return PlanCompact(
        stamp_ns=stamp_ns,
        request_id=req.request_id,
        mission_digest=req.mission_digest,
        status="unknown_mission",
    )


def choose_form(
    plan: Plan,
    specs: tuple[SubTaskSpec, ...] | None,
    link: LinkState | None,
    *,
    assume_wide: bool,
    deadline_s: float,
) -> Outgoing:
    """The form `plan` crosses `link` in (the shore's latest `link/state`; None: none seen yet).

    A wide link gets the full plan; a narrow one the compact form, or, from a planner that gave
    prose only, the prose without its reasoning. Whatever is chosen must be delivered within
    `deadline_s` by the link's budget, or a `too_large` answer (a few bytes) goes instead. A link
    that is down in that direction (rate 0: waiting for a surface window) is no reason to refuse:
    the link emulator queues the plan for the window.
    """
    wide = link.wide if link is not None else assume_wide
    budget = link.down if link is not None else None
    profile = link.profile if link is not None else "the link"

    def fits(msg: Plan | PlanCompact) -> tuple[int, float, bool]:
        size = len(encode(msg))
        t = budget.delivery_s(size) if budget is not None else 0.0
        return size, t, (budget is not None and budget.rate_bps <= 0) or t <= deadline_s

    if wide:
        size, t, ok = fits(plan)
        if ok:
            return Outgoing("full", plan, size, t)
    compact = compact_plan(plan, specs)
    reason = "narrow_link" if not wide else "full_over_deadline"
    if compact is not None:
        c_size, c_t, ok = fits(compact)
        if ok:
            return Outgoing("compact", compact, c_size, c_t, reason)
        refusal = too_large(plan, c_size, c_t, profile)
        return Outgoing("compact", refusal, len(encode(refusal)), c_t, "too_large_for_link")
    prose = dataclasses.replace(plan, reasoning="")  # the chain-of-thought stays on shore
    p_size, p_t, ok = fits(prose)
    if ok:
        return Outgoing("full", prose, p_size, p_t, "no_compact_form")
    refusal = too_large(plan, p_size, p_t, profile)
    return Outgoing("compact", refusal, len(encode(refusal)), p_t, "no_compact_form")


class MissionTexts:
    """Mission texts the shore has seen, by digest: a compact plan request names its mission by it."""

    def __init__(self, size: int = 64) -> None:
        self.size = max(1, size)
        self._texts: OrderedDict[int, str] = OrderedDict()

    def remember(self, text: str) -> int:
        d = mission_digest(text)
        self._texts[d] = text
        self._texts.move_to_end(d)
        while len(self._texts) > self.size:
            self._texts.popitem(last=False)
        return d

    def get(self, digest: int) -> str | None:
        return self._texts.get(digest)


def expand_request(req: PlanRequestCompact, texts: MissionTexts) -> PlanRequest | None:
    """The full request a compact one stands for (no snapshot); None if its mission is not known here.

    A text that does not match its digest is not taken (a corrupted frame would plan another mission).
    """
    text = req.mission if req.mission and mission_digest(req.mission) == req.mission_digest else None
    if text is not None:
        texts.remember(text)
    else:
        text = texts.get(req.mission_digest)
    if text is None:
        return None
    progress = f"{req.steps} steps, {req.sub_tasks_done} sub-tasks of the last plan done" if req.steps else ""
    return PlanRequest(
        stamp_ns=req.stamp_ns,
        request_id=req.request_id,
        mission=text[:MAX_MISSION_TEXT],
        reason=req.reason,
        progress=progress,
    )
