"""Rule-based cloud brain: mission text (+ snapshot) -> ordered sub-tasks with the reasoning.

The mission is read by the grammar (`grammar.py`) into a typed `MissionSpec`; the sub-tasks are
derived from its steps and constraints, and the reasoning starts with the typed mission. A mission
the grammar cannot read is refused, naming what it did not understand, rather than guessed at.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from services.heuristic_vlm.grammar import Resolver, compact, parse, parse_mission
from services.heuristic_vlm.vision import CameraModel, Scene, decode_image, describe, detect
from shared.messages import SubTaskSpec
from shared.mission_spec import Avoid, MissionSpec, Step, TargetRef
from shared.plan_text import avoid_phrase, render

__all__ = ["MissionSpec", "PlanStep", "RulePlan", "make_plan", "parse_mission"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlanStep:
    instruction: str
    done_when: str
    spec: SubTaskSpec | None = None  # the typed form (what a narrow link carries); the text is its rendering


def _typed(spec: SubTaskSpec) -> PlanStep:
    sub = render(spec)
    return PlanStep(instruction=sub.instruction, done_when=sub.done_when, spec=spec)


@dataclasses.dataclass(frozen=True, kw_only=True)
class RulePlan:
    reasoning: str
    steps: tuple[PlanStep, ...]
    refusal: str = ""


def _snapshot_text(scene: Scene | None) -> tuple[str, Literal["left", "right"]]:
    """What the snapshot shows, and the side to pass an obstacle ahead on ('right' by default)."""
    if scene is None:
        return "There is no usable snapshot, so the executor will have to search by rotating.", "right"
    pillars = sorted(scene.pillars(), key=lambda d: d.range_m)
    if not pillars:
        return (
            "The snapshot shows no object against the water; the executor will search by rotating.",
            "right",
        )
    seen = "; ".join(describe(d) for d in pillars)
    ahead = max(pillars, key=lambda d: d.range_m)
    others = [d for d in pillars if d is not ahead]
    # Pass on the side away from the other pillars so the detour stays in open water.
    side: Literal["left", "right"] = "right"
    if others:
        mean_other = sum(d.bearing_rad for d in others) / len(others)
        side = "right" if mean_other <= ahead.bearing_rad else "left"
    return f"In the snapshot I see {len(pillars)} pillar(s): {seen}.", side


DEFAULT_CAMERA = CameraModel()


_avoid_phrase = avoid_phrase  # the words the rendered sub-tasks use
APPROACH_CM = 80  # stop within 0.8 m of the goal


_DOING = {"go_to": "go to", "pass_through": "pass through", "read": "read the letter on"}


def _leg(step: Step) -> list[PlanStep]:
    """Sub-tasks of a step that is not the last one."""
    t = step.target
    if step.action == "pass_through":
        return [_typed(SubTaskSpec(action="pass_through", target=t, done="passed"))]
    if step.action == "read":
        return [_typed(SubTaskSpec(action="approach", target=t, done="reported"))]
    return [_typed(SubTaskSpec(action="approach", target=t, done="close", distance_cm=APPROACH_CM))]


def make_plan(
    mission: str, snapshot: bytes | None, cam: CameraModel = DEFAULT_CAMERA, resolve: Resolver | None = None
) -> RulePlan:
    """`resolve`: an optional reader of words the lexicon lacks (`encoder.NearestWord`)."""
    parsed = parse(mission, resolve=resolve)
    spec = parsed.spec
    if spec is None:
        why = parsed.refusal
        return RulePlan(reasoning=f"I cannot plan this: {why}.", steps=(), refusal=f"Cannot plan: {why}.")
    img = decode_image(snapshot) if snapshot else None
    scene = detect(img, cam) if img is not None else None
    seen, side = _snapshot_text(scene)
    last = spec.steps[-1]
    target: TargetRef = last.target
    tp = target.phrase()
    thoughts = [f"Mission as I read it: {compact(spec)}."]
    if parsed.notes:
        thoughts.append(f"(I read {', '.join(parsed.notes)}.)")
    for s in spec.steps[:-1]:
        thoughts.append(f"First I {_DOING[s.action]} {s.target.phrase()}.")
    thoughts.append(f"The mission asks me to {_DOING[last.action]} {tp}.")
    steps: list[PlanStep] = [leg for s in spec.steps[:-1] for leg in _leg(s)]
    avoid = [a for a in spec.avoid]
    if avoid:
        thoughts.append(
            f"It must keep clear of {'; '.join(_avoid_phrase(a) for a in avoid)}; "
            f"all {target.kind}s are obstacles anyway."
        )
    thoughts.append(seen)
    middle = next(
        (a for a in avoid if a.target.kind == "pillar" and a.target.rank == "middle"),
        avoid[0] if avoid else None,
    )
    if (
        last.action == "go_to"
        and target.kind == "pillar"
        and target.rank == "farthest"
        and middle is not None
    ):
        ap = middle.target.phrase()
        margin = max(0.6, middle.clearance_m)
        n = len(scene.pillars()) if scene else 0
        if n < 3:
            thoughts.append(
                f"Fewer than three pillars are visible, so {tp} is probably hidden behind {ap}, "
                "which is the farthest one I can see; the straight line to the goal runs through it."
            )
        thoughts.append(
            f"So: first find the pillars, then detour around {ap} on its {side} side with a safe margin "
            f"until {tp} comes into clear view, then approach it and stop within 0.8 m."
        )
        obstacle = Avoid(target=middle.target)
        steps += [
            _typed(SubTaskSpec(action="locate", target=target, done="identified", obstacle=obstacle)),
            _typed(
                SubTaskSpec(
                    action="detour",
                    target=target,
                    done="clear_path",
                    distance_cm=round(margin * 100),
                    side=side,
                    obstacle=obstacle,
                )
            ),
            _typed(SubTaskSpec(action="approach", target=target, done="close", distance_cm=APPROACH_CM)),
        ]
    elif last.action == "read":
        thoughts.append(f"I need to get close enough to {tp} to read its letter, then report it.")
        steps += [
            _typed(SubTaskSpec(action="find", target=target, done="in_view")),
            _typed(SubTaskSpec(action="approach", target=target, done="readable")),
            _typed(SubTaskSpec(action="read", target=target, done="reported")),
        ]
    elif last.action == "pass_through":
        thoughts.append(f"I need to line up with {tp} and pass through its centre.")
        steps += [
            _typed(SubTaskSpec(action="find", target=target, done="in_view")),
            _typed(SubTaskSpec(action="align_through", target=target, done="passed")),
        ]
    else:
        thoughts.append(f"I need to find {tp}, then approach it while keeping clear of every other obstacle.")
        steps.append(_typed(SubTaskSpec(action="find", target=target, done="in_view")))
        for a in avoid:
            steps.append(
                _typed(
                    SubTaskSpec(
                        action="keep_clear",
                        target=target,
                        done="behind",
                        distance_cm=round(max(0.6, a.clearance_m) * 100),
                        side=side,
                        obstacle=a,
                    )
                )
            )
        steps.append(
            _typed(SubTaskSpec(action="approach", target=target, done="close", distance_cm=APPROACH_CM))
        )
    return RulePlan(reasoning=" ".join(thoughts), steps=tuple(steps))
