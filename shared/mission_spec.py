"""Typed missions: what a mission in plain language asks, as a few small slots.

One definition for everything that reads or writes a mission's meaning: the planner's parser
(text -> `MissionSpec`), the compact plan that crosses an acoustic link, the executor's prompt,
the corpora that measure the parser (`tests/data/missions/`) and the benchmark's scenario
generators. The enumerations are small on purpose: an acoustic frame carries a few bytes of them,
never a sentence.

A mission is an ordered list of steps (what to do, to which object) plus constraints that hold for
the whole mission (what to keep clear of, and by how much):

    "Go through the gate, then stop at the second buoy from the left; don't touch the red pillar."
    -> steps:  pass_through gate; go_to buoy (rank leftmost, ordinal 2)
       avoid:  pillar colour red

Selectors combine a rank with an ordinal and a side filter: "the nearest pillar on the left" is
rank nearest, side left; "second from the right" is rank rightmost, ordinal 2; "the pillar furthest
to the left" is rank leftmost. Left and right are as seen by the vehicle from where it starts.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping
from typing import Any, Literal

from shared.wire import Struct, from_plain, spec, to_jsonable

Kind = Literal["pillar", "buoy", "board", "gate"]  # gate: also a tunnel, hoop or arch to pass through
Colour = Literal["", "red", "orange", "yellow", "green", "blue", "white", "black"]
Rank = Literal["", "nearest", "farthest", "leftmost", "rightmost", "middle"]
Side = Literal["", "left", "right"]
# go_to: approach and stop in front of it (find / reach / stop at); pass_through: through a gate;
# read: get close enough to read the letter on it and report the letter as the answer.
Action = Literal["go_to", "pass_through", "read"]

KINDS: tuple[Kind, ...] = ("pillar", "buoy", "board", "gate")
COLOURS: tuple[Colour, ...] = ("red", "orange", "yellow", "green", "blue", "white", "black")
RANKS: tuple[Rank, ...] = ("nearest", "farthest", "leftmost", "rightmost", "middle")
ACTIONS: tuple[Action, ...] = ("go_to", "pass_through", "read")
MAX_STEPS = 8
MAX_AVOID = 8


@dataclasses.dataclass(frozen=True, kw_only=True)
class TargetRef(Struct):
    """Which object: a kind, optionally narrowed by colour, letter, rank (+ ordinal) and side."""

    kind: Kind
    colour: Colour = ""
    letter: str = spec("", max_len=1, doc="A-Z: the board showing this letter")
    rank: Rank = ""
    ordinal: int = spec(1, ge=1, le=9, doc="with a rank: 1 = the most, 2 = the second (second-nearest, ...)")
    side: Side = spec("", doc="only the objects on this side of the vehicle's view from the start")

    def phrase(self) -> str:
        """English for prompts and reasoning: 'the second left-most red pillar on the right'."""
        rank = {"leftmost": "left-most", "rightmost": "right-most"}.get(self.rank, self.rank)
        nth = _ORDINAL_WORDS.get(self.ordinal, f"{self.ordinal}th") if self.rank and self.ordinal > 1 else ""
        words = ["the", nth, rank, self.colour, self.kind]
        if self.letter:
            words.append(f"with the letter {self.letter}")
        if self.side:
            words.append(f"on the {self.side}")
        return " ".join(w for w in words if w)


_ORDINAL_WORDS = {2: "second", 3: "third", 4: "fourth", 5: "fifth"}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Step(Struct):
    """One thing the mission asks for, in order."""

    action: Action
    target: TargetRef


@dataclasses.dataclass(frozen=True, kw_only=True)
class Avoid(Struct):
    """Keep clear of an object (or, with `every`, of every object that matches) for the whole mission."""

    target: TargetRef
    every: bool = spec(False, doc="all matching objects ('any pillar', 'the red buoys'), not one")
    clearance_m: float = spec(0.0, unit="m", ge=0.0, le=20.0, doc="0: the executor's default clearance")


@dataclasses.dataclass(frozen=True, kw_only=True)
class MissionSpec(Struct):
    """A mission as slots: ordered steps and mission-wide constraints."""

    steps: tuple[Step, ...] = spec(max_len=MAX_STEPS)
    avoid: tuple[Avoid, ...] = spec((), max_len=MAX_AVOID)

    def to_json(self) -> dict[str, Any]:
        return to_jsonable(self)

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> MissionSpec:
        """From `to_json()`'s shape; defaults may be left out. DecodeError names a bad field."""
        return from_plain(cls, data)


# --- scoring a parse against the expected mission (the corpus benchmark) -----------------------

TARGET_SLOTS = ("kind", "colour", "letter", "rank", "ordinal", "side")
STEP_SLOTS = ("action", *TARGET_SLOTS)
AVOID_SLOTS = (*TARGET_SLOTS, "every", "clearance_m")


def _step_slots(s: Step) -> tuple[Any, ...]:
    return (s.action, *(getattr(s.target, n) for n in TARGET_SLOTS))


def _avoid_slots(a: Avoid) -> tuple[Any, ...]:
    return (*(getattr(a.target, n) for n in TARGET_SLOTS), a.every, round(a.clearance_m, 2))


def _matches(xs: tuple[Any, ...], ys: tuple[Any, ...]) -> int:
    return sum(1 for x, y in zip(xs, ys, strict=True) if x == y)


def slot_score(expected: MissionSpec, got: MissionSpec | None) -> tuple[int, int]:
    """(slots right, slots in all) of a parse; a refusal (None) gets none right.

    Steps are compared in order; constraints in the best pairing (their order in the sentence is
    free). A missing or extra step or constraint costs all of its slots, so the total is taken over
    the larger of the two lists.
    """
    n_step, n_avoid = len(STEP_SLOTS), len(AVOID_SLOTS)
    if got is None:
        return 0, n_step * len(expected.steps) + n_avoid * len(expected.avoid)
    right = sum(
        _matches(_step_slots(e), _step_slots(g)) for e, g in zip(expected.steps, got.steps, strict=False)
    )
    total = n_step * max(len(expected.steps), len(got.steps))
    ea = [_avoid_slots(a) for a in expected.avoid]
    ga = [_avoid_slots(a) for a in got.avoid]
    small, large = (ea, ga) if len(ea) <= len(ga) else (ga, ea)
    best = 0
    if small:
        # At most MAX_AVOID constraints, in practice one to three: trying every pairing is cheap.
        for perm in itertools.permutations(range(len(large)), len(small)):
            best = max(best, sum(_matches(small[i], large[j]) for i, j in enumerate(perm)))
    return right + best, total + n_avoid * len(large)
