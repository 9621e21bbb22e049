"""Typed sub-tasks in words, and the digest that stands for a mission's text on a narrow link.

The shore's planner writes its instructions with `render` and the vehicle renders a compact plan
with the same function, so the executor's prompt says the same whichever form crossed the link
(tests/heuristic_vlm/test_compact_plan.py compares both for every library mission). Pure: no I/O.
"""

from __future__ import annotations

import zlib

from shared.messages import MISSION_DIGEST_MAX, Plan, PlanCompact, SubTask, SubTaskSpec
from shared.mission_spec import Avoid, TargetRef
from shared.text import mission_text

_RANK_WORDS = {"leftmost": "left-most", "rightmost": "right-most"}


def mission_digest(text: str) -> int:
    """CRC-32 of the mission as the cerebellum keeps it (normalised): 4 bytes instead of the sentence."""
    return zlib.crc32(mission_text(text).encode("utf-8")) & MISSION_DIGEST_MAX


def avoid_phrase(a: Avoid) -> str:
    """'every red buoy (by at least 1.5 m)' / 'the middle pillar'."""
    t = a.target.phrase()
    if a.every:
        t = "every " + t.removeprefix("the ")
    return t + (f" (by at least {a.clearance_m:g} m)" if a.clearance_m else "")


def _metres(cm: int) -> str:
    return f"{cm / 100:g}"


def _instruction(s: SubTaskSpec) -> str:
    tp = s.target.phrase()
    obstacle = s.obstacle.target.phrase() if s.obstacle is not None else ""
    on_side = f" on its {s.side} side" if s.side else ""
    if s.action == "find":
        return f"Turn to find {tp}."
    if s.action == "approach":
        if s.done == "reported":
            return f"Approach {tp} until its letter is readable, and report the letter."
        if s.done == "readable":
            return f"Approach {tp} until its letter is readable."
        stop = f"stop within {_metres(s.distance_cm)} m of it" if s.distance_cm else "stop in front of it"
        return f"Approach {tp}, keeping it centred, and {stop} without touching it."
    if s.action == "read":
        return f"Read the letter on {tp} and report it as the answer."
    if s.action == "pass_through":
        return f"Go through {tp}, keeping to the middle of its opening."
    if s.action == "align_through":
        return f"Line up with the centre of {tp} and go through it."
    if s.action == "locate":
        if not obstacle:
            return f"Find the {s.target.kind}s and identify {tp}."
        return f"Find the {s.target.kind}s and identify {obstacle}; {tp} may be hidden behind it."
    clear = f"at least {_metres(s.distance_cm)} m" if s.distance_cm else "well"
    if s.action == "detour":
        what = obstacle or "the obstacle ahead"
        return f"Pass {what}{on_side}, staying {clear} clear of it, until {tp} is in clear view beyond it."
    # keep_clear
    what = avoid_phrase(s.obstacle) if s.obstacle is not None else tp
    return f"Keep {clear} clear of {what}{', passing it' + on_side if s.side else ''}."


def _done(s: SubTaskSpec) -> str:
    tp = s.target.phrase()
    ob: TargetRef | None = s.obstacle.target if s.obstacle is not None else None
    if s.done == "in_view":
        return f"{tp} is in view"
    if s.done == "close":
        return f"{tp} fills the centre of the view, about 0.5 m away"
    if s.done == "readable":
        return f"{tp} fills a third of the view"
    if s.done == "reported":
        return "the letter is reported"
    if s.done == "passed":
        return f"{tp} has been passed"
    if s.done == "identified":
        if ob is None:
            return f"{tp} is identified"
        which = f"the {_RANK_WORDS.get(ob.rank, ob.rank)} one" if ob.rank else ob.phrase()
        return f"at least two {s.target.kind}s are in view and {which} is identified"
    if s.done == "clear_path":
        return f"{tp} is visible with a clear path to it"
    # behind
    return f"{(ob or s.target).phrase()} is behind or beside the vehicle"


def render(spec: SubTaskSpec) -> SubTask:
    """The executor's instruction and completion condition for a typed sub-task."""
    return SubTask(instruction=_instruction(spec), done_when=_done(spec))


def plan_from_compact(c: PlanCompact, mission: str) -> Plan:
    """The vehicle's view of a compact plan as a `Plan` (rendered sub-tasks, no reasoning).

    ok -> the plan; refused -> a refusal; failed -> a planner failure (the vehicle asks again).
    unknown_mission and too_large are for the caller to act on before it gets here.
    """
    if c.status == "ok":
        return Plan(
            stamp_ns=c.stamp_ns,
            request_id=c.request_id,
            mission=mission,
            sub_tasks=tuple(render(s) for s in c.sub_tasks),
            ok=bool(c.sub_tasks),
            refusal="" if c.sub_tasks else "the planner returned no sub-tasks",
        )
    if c.status == "refused":
        return Plan(
            stamp_ns=c.stamp_ns,
            request_id=c.request_id,
            mission=mission,
            ok=False,
            refusal=c.refusal or "no reason crossed the link",
        )
    return Plan(
        stamp_ns=c.stamp_ns,
        request_id=c.request_id,
        mission=mission,
        ok=False,
        failed=True,
        refusal=c.refusal or f"the planner failed ({c.status})",
    )
