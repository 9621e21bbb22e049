"""Rule-based cloud brain: mission text (+ snapshot) -> ordered sub-tasks with the reasoning.

It understands a small closed vocabulary (objects, selectors, avoid/through/identify) and says so
with a refusal when a mission falls outside it, rather than guessing.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Literal

from services.heuristic_vlm.vision import CameraModel, Scene, decode_image, describe, detect

ObjectKind = Literal["pillar", "board", "buoy", "gate"]
Selector = Literal["farthest", "nearest", "leftmost", "rightmost", "middle", ""]
Goal = Literal["reach", "identify", "through"]

_OBJECTS: tuple[tuple[str, ObjectKind], ...] = (
    (r"pillars?|columns?|posts?|poles?|piles?", "pillar"),
    (r"boards?|signs?|panels?|placards?", "board"),
    (r"buoys?|balls?|spheres?|markers?|targets?", "buoy"),
    (r"tunnels?|gates?|hoops?|rings?|arch(?:es)?", "gate"),
)
_SELECTORS: tuple[tuple[str, Selector], ...] = (
    (r"farthest|furthest|most distant|far(?:thest)? away|far one|last", "farthest"),
    (r"nearest|closest|first", "nearest"),
    (r"left[- ]?most|on the left", "leftmost"),
    (r"right[- ]?most|on the right", "rightmost"),
    (r"middle|cent(?:er|re)|central|second", "middle"),
)
_COLOURS = ("red", "yellow", "green", "blue", "orange", "white", "black")
_VERBS = r"\b(go|reach|approach|move|navigate|head|swim|drive|get|find|read|identify|tell|pass|touch|visit|locate)\b"


@dataclasses.dataclass(frozen=True, kw_only=True)
class Target:
    kind: ObjectKind
    selector: Selector = ""
    colour: str = ""
    letter: str = ""  # a board named by its letter ("the board with the letter R")

    def phrase(self) -> str:
        words = {"farthest": "farthest", "nearest": "nearest", "leftmost": "left-most", "rightmost": "right-most",
                 "middle": "middle", "": ""}[self.selector]  # fmt: skip
        tail = f"with the letter {self.letter}" if self.letter else ""
        return " ".join(w for w in ("the", words, self.colour, self.kind, tail) if w)


@dataclasses.dataclass(frozen=True, kw_only=True)
class MissionSpec:
    goal: Goal
    target: Target
    avoid: tuple[Target, ...] = ()
    via: Target | None = None  # "go through the tunnel and then ...": a gate to pass first


def _find_object(text: str) -> ObjectKind | None:
    hits = []
    for pattern, kind in _OBJECTS:
        m = re.search(rf"\b(?:{pattern})\b", text)
        if m:
            hits.append((m.start(), kind))
    return min(hits)[1] if hits else None


def _find_selector(text: str) -> Selector:
    hits = []
    for pattern, sel in _SELECTORS:
        m = re.search(rf"\b(?:{pattern})\b", text)
        if m:
            hits.append((m.start(), sel))
    return min(hits)[1] if hits else ""


def _find_colour(text: str) -> str:
    m = re.search(rf"\b({'|'.join(_COLOURS)})\b", text)
    return m.group(1) if m else ""


def parse_mission(text: str) -> MissionSpec | str:
    """The mission's structure, or a string saying why it cannot be understood."""
    t = " ".join(text.lower().split())
    if not t:
        return "the mission is empty"
    if not re.search(_VERBS, t) and not re.search(r"\b(which|what) letter\b", t):
        return "the mission names no action I know (go to, reach, approach, find, read, pass through)"
    # "Go through the tunnel and then go to the red pillar": a gate to pass, then the real target.
    seq = re.search(r"^(.*\bthrough\b.*?)[,;]?\s*\b(?:and\s+)?then\b(.*)$", t)
    if seq and _find_object(seq.group(1)) == "gate" and seq.group(2).strip():
        rest = parse_mission(seq.group(2))
        if isinstance(rest, str):
            return rest
        return dataclasses.replace(rest, via=Target(kind="gate", colour=_find_colour(seq.group(1))))
    # "X while avoiding Y" / "X and avoid Y" / "X but stay clear of Y"
    m = re.search(r"\b(avoid(?:ing)?|stay(?:ing)? clear of|keep(?:ing)? away from|without touching|steer(?:ing)? clear of)\b", t)
    main, avoid_text = (t[: m.start()], t[m.end() :]) if m else (t, "")
    kind = _find_object(main)
    if kind is None:
        return "the mission names no object I can recognise (pillar, board, buoy, gate)"
    goal: Goal = "reach"
    named = re.search(r"\bletters?\s+\"?'?([a-z])\b", t)
    letter = named.group(1).upper() if named else ""  # a single letter, not a word ("the letter is")
    if letter:
        kind = "board"  # "find the board with the letter R and stop in front of it": a reach
    elif re.search(r"\b(which|what) letter\b|\bread\b|\bidentify\b|\bletter\b", t):
        goal = "identify"
        if kind != "board" and re.search(r"\bletter\b", t):
            kind = "board"
    elif re.search(r"\bthrough\b", main):
        goal = "through"
    target = Target(kind=kind, selector=_find_selector(main), colour=_find_colour(main), letter=letter)
    avoid: list[Target] = []
    if avoid_text:
        akind = _find_object(avoid_text)
        asel = _find_selector(avoid_text)
        if akind is None and re.search(r"\bones?\b|\bit\b", avoid_text):
            akind = kind  # "avoid the middle one"
        if akind is None:
            return "the mission asks to avoid something I cannot recognise"
        avoid.append(Target(kind=akind, selector=asel, colour=_find_colour(avoid_text)))
    return MissionSpec(goal=goal, target=target, avoid=tuple(avoid))


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlanStep:
    instruction: str
    done_when: str


@dataclasses.dataclass(frozen=True, kw_only=True)
class RulePlan:
    reasoning: str
    steps: tuple[PlanStep, ...]
    refusal: str = ""


def _snapshot_text(scene: Scene | None) -> tuple[str, str]:
    """What the snapshot shows, and the side to pass an obstacle ahead on ('right' by default)."""
    if scene is None:
        return "There is no usable snapshot, so the executor will have to search by rotating.", "right"
    pillars = sorted(scene.pillars(), key=lambda d: d.range_m)
    if not pillars:
        return "The snapshot shows no object against the water; the executor will search by rotating.", "right"
    seen = "; ".join(describe(d) for d in pillars)
    ahead = max(pillars, key=lambda d: d.range_m)
    others = [d for d in pillars if d is not ahead]
    # Pass on the side away from the other pillars so the detour stays in open water.
    side = "right"
    if others:
        mean_other = sum(d.bearing_rad for d in others) / len(others)
        side = "right" if mean_other <= ahead.bearing_rad else "left"
    return f"In the snapshot I see {len(pillars)} pillar(s): {seen}.", side


DEFAULT_CAMERA = CameraModel()


def make_plan(mission: str, snapshot: bytes | None, cam: CameraModel = DEFAULT_CAMERA) -> RulePlan:
    spec = parse_mission(mission)
    if isinstance(spec, str):
        return RulePlan(reasoning=f"I cannot plan this mission: {spec}.", steps=(), refusal=f"Cannot plan: {spec}.")
    img = decode_image(snapshot) if snapshot else None
    scene = detect(img, cam) if img is not None else None
    seen, side = _snapshot_text(scene)
    tp = spec.target.phrase()
    thoughts = [f"The mission asks me to {spec.goal} {tp}."]
    steps: list[PlanStep] = []
    if spec.avoid:
        ap = spec.avoid[0].phrase()
        thoughts.append(f"It must avoid {ap}; all {spec.target.kind}s are obstacles anyway.")
    thoughts.append(seen)
    if spec.target.kind == "pillar" and spec.target.selector == "farthest" and spec.avoid:
        ap = spec.avoid[0].phrase()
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
        steps = [
            PlanStep(
                instruction=f"Find the pillars and identify {ap}; {tp} may be hidden behind it.",
                done_when="at least two pillars are in view and the middle one is identified",
            ),
            PlanStep(
                instruction=f"Pass {ap} on its {side} side, staying at least 0.6 m clear of it, until {tp} is in clear view beyond it.",
                done_when=f"{tp} is visible with a clear path to it",
            ),
            PlanStep(
                instruction=f"Approach {tp}, keeping it centred, and stop within 0.8 m of it without touching it.",
                done_when=f"{tp} fills the centre of the view, about 0.5 m away",
            ),
        ]
    elif spec.goal == "identify":
        thoughts.append(f"I need to get close enough to {tp} to read its letter, then report it.")
        steps = [
            PlanStep(instruction=f"Turn to find {tp}.", done_when=f"{tp} is in view"),
            PlanStep(instruction=f"Approach {tp} until its letter is readable.", done_when=f"{tp} fills a third of the view"),
            PlanStep(instruction=f"Read the letter on {tp} and report it as the answer.", done_when="the letter is reported"),
        ]
    elif spec.goal == "through":
        thoughts.append(f"I need to line up with {tp} and pass through its centre.")
        steps = [
            PlanStep(instruction=f"Turn to find {tp}.", done_when=f"{tp} is in view"),
            PlanStep(instruction=f"Line up with the centre of {tp} and go through it.", done_when=f"{tp} has been passed"),
        ]
    else:
        thoughts.append(f"I need to find {tp}, then approach it while keeping clear of every other obstacle.")
        steps = [PlanStep(instruction=f"Turn to find {tp}.", done_when=f"{tp} is in view")]
        for a in spec.avoid:
            steps.append(
                PlanStep(
                    instruction=f"Keep at least 0.6 m clear of {a.phrase()}, passing it on its {side} side.",
                    done_when=f"{a.phrase()} is behind or beside the vehicle",
                )
            )
        steps.append(
            PlanStep(
                instruction=f"Approach {tp}, keeping it centred, and stop within 0.8 m of it without touching it.",
                done_when=f"{tp} fills the centre of the view, about 0.5 m away",
            )
        )
    if spec.via is not None:
        vp = spec.via.phrase()
        thoughts.insert(1, f"First it must pass through {vp}: line up with its opening and keep to the middle of it.")
        steps.insert(0, PlanStep(instruction=f"Go through {vp}, keeping to the middle of its opening.",
                                 done_when=f"{vp} has been passed"))  # fmt: skip
    return RulePlan(reasoning=" ".join(thoughts), steps=tuple(steps))
