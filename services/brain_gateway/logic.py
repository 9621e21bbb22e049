"""Brain gateway logic: plan replies sized for the link, refusals, and the answered-request cache. No I/O."""

from __future__ import annotations

import dataclasses
from collections import OrderedDict

from shared.messages import MAX_MISSION_TEXT, Plan, PlanRequest, SubTask
from shared.wire import encode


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
        SubTask(instruction=clip(s.instruction, limits.max_instruction_chars), done_when=clip(s.done_when, limits.max_done_when_chars))
        for s in plan.sub_tasks[: limits.max_sub_tasks]
    )
    out = dataclasses.replace(
        plan, sub_tasks=subs, reasoning=clip(plan.reasoning, limits.max_reasoning_chars), refusal=clip(plan.refusal, 600)
    )
    reasoning_chars = len(out.reasoning)
    while len(encode(out)) > limits.max_plan_bytes and reasoning_chars > 0:
        reasoning_chars = reasoning_chars // 2 if reasoning_chars > 16 else 0
        out = dataclasses.replace(out, reasoning=clip(plan.reasoning, reasoning_chars) if reasoning_chars else "")
    while len(encode(out)) > limits.max_plan_bytes and len(out.sub_tasks) > 1:
        # Still too big: drop the completion conditions, then the last sub-tasks (the vehicle re-plans).
        if any(s.done_when for s in out.sub_tasks):
            out = dataclasses.replace(out, sub_tasks=tuple(SubTask(instruction=s.instruction) for s in out.sub_tasks))
        else:
            out = dataclasses.replace(out, sub_tasks=out.sub_tasks[:-1])
    return out


def plan_from_reply(
    request: PlanRequest, *, reasoning: str, sub_tasks: tuple[SubTask, ...], refusal: str, model: str, stamp_ns: int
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
        stamp_ns=stamp_ns, request_id=request.request_id, mission=request.mission[:MAX_MISSION_TEXT],
        model=model[:256], ok=False, refusal=why, failed=True,  # not a refusal: the vehicle asks again
    )  # fmt: skip


class AnsweredCache:
    """Plans already sent, by (request_id, mission): a repeated request (the vehicle re-sends over a
    lossy link) gets the same plan again without a second model call. Bounded, oldest out first."""

    def __init__(self, size: int = 64) -> None:
        self.size = max(1, size)
        self._plans: OrderedDict[tuple[int, str], Plan] = OrderedDict()

    @staticmethod
    def key(request: PlanRequest) -> tuple[int, str]:
        return (request.request_id, request.mission)

    def get(self, request: PlanRequest) -> Plan | None:
        k = self.key(request)
        plan = self._plans.get(k)
        if plan is not None:
            self._plans.move_to_end(k)
        return plan

    def put(self, request: PlanRequest, plan: Plan) -> None:
        self._plans[self.key(request)] = plan
        self._plans.move_to_end(self.key(request))
        while len(self._plans) > self.size:
            self._plans.popitem(last=False)

    def __len__(self) -> int:
        return len(self._plans)
