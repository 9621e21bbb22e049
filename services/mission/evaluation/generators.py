"""Procedural layouts for the benchmark: seed -> a world, its mission text and its typed mission.

One generator per task family. Each draws from the ranges stated below, with `random.Random`
seeded by (family, seed) so a layout is the same on every machine, and keeps drawing until the
layout passes its checks (`check`): every object inside the tank with room to pass, nothing
overlapping and nothing on the start, the goal reachable by the hull on a free path (a flood fill
of the floor plan with every obstacle grown by the hull radius), and where the task says the
straight line is blocked, blocked (the avoid and case-study obstacle lies across the hull's swept
path; the tunnel's barrier leaves no way round the gate).

Ranges (start at the origin facing north, depth 1.5 m):
- target: 3-9 m from the start, bearing within +-60 deg (right positive);
- distractors: 1-3 by family, at 2.5-9 m, bearing +-65 deg, 1 m of free water between surfaces;
- colours: red, orange, yellow, green, blue (COLOUR_RGB, the renderer's sRGB); letters A-Z less I, O, Q;
- buoys at 1.2-1.8 m depth (the vehicle holds 1.5 m), radius 0.2 m; pillars radius 0.2-0.3 m;
  boards 0.8 m square, facing the start;
- gates: 1.0-1.6 m wide, axis turned within +-30 deg of the line to the target side, the barrier
  2.5-4 m ahead running to the tank walls, a tunnel 0-2 m long (0: a gate in the barrier);
- tank: the layout's bounding box with 2 m of water around it, at least 9 x 6 m.

The families of issue 14 (the paper's tasks) and of issue 22 (colours, absent targets, questions):

    letter       boards with distinct letters; go to the one showing the named letter
    object       one coloured pillar or buoy to reach; distractors of other kinds and colours
    tunnel       pass through a gate/tunnel in a barrier, then reach the pillar behind it
    avoid        reach a pillar with another pillar across the straight line; avoid it
    case_study   three pillars alike: reach the farthest, avoid the middle one (it blocks the line)
    buoy         buoys of distinct colours at different depths; reach the named one
    colours      pillars of distinct colours; reach the named one
    non_yellow   a non-yellow target with yellow distractors of its own kind
    mixed_colours pillars and buoys of mixed colours; the target named by colour and kind
    colour_distractor  the target's colour on other kinds of object too
    absent       the named object is not there: success is a correct "not found"
    question     the mission asked as a question ("Which pillar is green? Go to it.")
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from shared.mission_spec import Avoid, Colour, Kind, MissionSpec, Step, TargetRef
from shared.scenario import Scenario, Start, Success, Tank, Water, WorldObject

COLOUR_RGB: dict[str, tuple[int, int, int]] = {
    "red": (210, 40, 30),
    "orange": (240, 110, 20),
    "yellow": (230, 200, 40),
    "green": (40, 170, 60),
    "blue": (40, 80, 210),
    "white": (235, 235, 230),
}
PALETTE: tuple[Colour, ...] = ("red", "orange", "yellow", "green", "blue")
LETTERS = "ABCDEFGHJKLMNPRSTUVWXYZ"
WALL_RGB = (90, 140, 200)
BOARD_RGB = COLOUR_RGB["white"]

TARGET_RANGE_M = (3.0, 9.0)
TARGET_BEARING_RAD = math.radians(60.0)
DISTRACTOR_RANGE_M = (2.5, 9.0)
DISTRACTOR_BEARING_RAD = math.radians(65.0)
GATE_ANGLE_RAD = math.radians(30.0)
GATE_WIDTH_M = (1.0, 1.6)
GATE_DISTANCE_M = (2.5, 4.0)
TUNNEL_LENGTH_M = (0.0, 2.0)
BUOY_DEPTH_M = (1.2, 1.8)
START_DEPTH_M = 1.5
MIN_GAP_M = 1.0  # free water between two objects' surfaces (the hull is 0.6 m wide)
START_CLEAR_M = 1.5  # nothing this close to the start
TANK_PAD_M = 2.0
HULL_RADIUS_M = 0.3  # the simulator's collision cylinder (services/sim SimConfig.vehicle_radius_m)
GRID_M = 0.05  # floor-plan resolution of the solvability check
MAX_TRIES = 500
TIME_LIMIT_S = 150.0


class LayoutError(RuntimeError):
    """No layout passed the checks within MAX_TRIES draws (a bug in a generator's ranges)."""


@dataclasses.dataclass(frozen=True)
class Layout:
    """One generated episode world: the scenario (its `mission` is the text) and the typed mission."""

    family: str
    seed: int
    scenario: Scenario
    spec: MissionSpec

    @property
    def mission(self) -> str:
        return self.scenario.mission


# --- geometry ----------------------------------------------------------------------------------


def polar(distance_m: float, bearing_rad: float) -> tuple[float, float]:
    """(north, east) of a point at `distance_m` and `bearing_rad` (right positive) from the start."""
    return (round(distance_m * math.cos(bearing_rad), 3), round(distance_m * math.sin(bearing_rad), 3))


def skeleton(o: WorldObject) -> tuple[np.ndarray, float]:
    """Points along the object's core (centre, or a segment every 5 cm) and its half-thickness."""
    if o.kind in ("pillar", "buoy"):
        return np.array([o.position_m], float), o.radius_m
    if o.kind == "board":
        hx, hy = -math.sin(o.facing_rad), math.cos(o.facing_rad)
        px, py = o.position_m
        a = (px - hx * o.width_m / 2, py - hy * o.width_m / 2)
        b = (px + hx * o.width_m / 2, py + hy * o.width_m / 2)
    else:
        assert o.end_m is not None
        a, b = o.position_m, o.end_m
    n = max(2, int(math.hypot(b[0] - a[0], b[1] - a[1]) / 0.05) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.asarray(a) + t * (np.asarray(b) - np.asarray(a)), o.thickness_m / 2


def distance_grid(o: WorldObject, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Horizontal distance from each (x, y) to the object's surface, vectorised `WorldObject.distance_m`."""
    if o.kind in ("pillar", "buoy"):
        return np.hypot(xs - o.position_m[0], ys - o.position_m[1]) - o.radius_m
    pts, half = skeleton(o)
    a, b = pts[0], pts[-1]
    d = b - a
    L2 = float(d @ d) or 1e-12
    t = np.clip(((xs - a[0]) * d[0] + (ys - a[1]) * d[1]) / L2, 0.0, 1.0)
    return np.hypot(xs - (a[0] + t * d[0]), ys - (a[1] + t * d[1])) - half


def gap_m(a: WorldObject, b: WorldObject) -> float:
    """Free water between two objects' surfaces on the floor plan (negative: they overlap)."""
    pts, half = skeleton(b)
    return float(distance_grid(a, pts[:, 0], pts[:, 1]).min()) - half


class FloorPlan:
    """The tank's floor plan on a 5 cm grid: where the hull's centre may be, and what it can reach."""

    def __init__(
        self,
        scenario: Scenario,
        inflate_m: float = HULL_RADIUS_M + 0.02,
        extra_m: dict[str, float] | None = None,
        skip: Sequence[str] = (),
    ) -> None:
        t = scenario.tank
        self.scenario = scenario
        self.x0, self.y0 = t.x_min_m, t.y_min_m
        self.nx = int(math.ceil((t.x_max_m - t.x_min_m) / GRID_M))
        self.ny = int(math.ceil((t.y_max_m - t.y_min_m) / GRID_M))
        xs = self.x0 + (np.arange(self.nx) + 0.5) * GRID_M
        ys = self.y0 + (np.arange(self.ny) + 0.5) * GRID_M
        self.X, self.Y = np.meshgrid(xs, ys, indexing="ij")
        free = np.ones((self.nx, self.ny), bool)
        if not t.open_water:
            margin = inflate_m
            free &= (self.X > t.x_min_m + margin) & (self.X < t.x_max_m - margin)
            free &= (self.Y > t.y_min_m + margin) & (self.Y < t.y_max_m - margin)
        extra = extra_m or {}
        for o in scenario.objects:
            if o.id in skip:
                continue
            free &= distance_grid(o, self.X, self.Y) >= inflate_m + extra.get(o.id, 0.0)
        self.free = free

    def cell(self, x: float, y: float) -> tuple[int, int]:
        i = int((x - self.x0) / GRID_M)
        j = int((y - self.y0) / GRID_M)
        return min(max(i, 0), self.nx - 1), min(max(j, 0), self.ny - 1)

    def reachable_from(self, x: float, y: float) -> np.ndarray:
        """Cells connected to (x, y) through free cells (8-connected); empty if (x, y) is not free."""
        i, j = self.cell(x, y)
        if not self.free[i, j]:
            return np.zeros_like(self.free)
        _, labels = cv2.connectedComponents(self.free.astype(np.uint8), connectivity=8)
        return labels == labels[i, j]

    def goal_cells(self, goal: WorldObject, radius_m: float) -> np.ndarray:
        return self.free & (distance_grid(goal, self.X, self.Y) <= radius_m)


def line_blocked_by(
    start: tuple[float, float], end: tuple[float, float], o: WorldObject, hull_m: float
) -> bool:
    """Whether the hull, driven straight from `start` to `end`, would touch `o` (a circle) on the way."""
    sx, sy = start
    dx, dy = end[0] - sx, end[1] - sy
    L2 = dx * dx + dy * dy
    cx, cy = o.position_m
    t = ((cx - sx) * dx + (cy - sy) * dy) / L2
    if not 0.15 < t < 0.85:
        return False
    return math.hypot(cx - (sx + t * dx), cy - (sy + t * dy)) < o.radius_m + hull_m - 0.05


# --- checks ------------------------------------------------------------------------------------


def check(scenario: Scenario, groups: dict[str, str] | None = None) -> str:
    """'' if the layout is sound, else what is wrong with it.

    Objects of one group (the walls of one gate) may touch each other; every other pair keeps
    MIN_GAP_M of free water. Inside the tank, off the start, and the goal (when there is one)
    reachable within its goal radius.
    """
    groups = groups or {}
    t = scenario.tank
    sx, sy, _ = scenario.start.position_m
    objs = scenario.objects
    for o in objs:
        pts, half = skeleton(o)
        if (
            pts[:, 0].min() - half < t.x_min_m
            or pts[:, 0].max() + half > t.x_max_m
            or pts[:, 1].min() - half < t.y_min_m
            or pts[:, 1].max() + half > t.y_max_m
        ):
            return f"{o.id} is outside the tank"
        if o.distance_m(sx, sy) < START_CLEAR_M:
            return f"{o.id} is within {START_CLEAR_M} m of the start"
    for i, a in enumerate(objs):
        for b in objs[i + 1 :]:
            same = a.id in groups and groups.get(a.id) == groups.get(b.id)
            if not same and gap_m(a, b) < MIN_GAP_M:
                return f"{a.id} and {b.id} are {gap_m(a, b):.2f} m apart (< {MIN_GAP_M} m)"
    s = scenario.success
    extra = {a: max(0.0, s.clearance_m - HULL_RADIUS_M) + 0.05 for a in s.avoid}
    plan = FloorPlan(scenario, extra_m=extra)
    reach = plan.reachable_from(sx, sy)
    if not reach.any():
        return "the start is not free"
    if s.goal:
        goal = scenario.object(s.goal)
        if not (plan.goal_cells(goal, s.goal_radius_m - 0.1) & reach).any():
            return f"no free path to within {s.goal_radius_m - 0.1:.1f} m of {s.goal}"
    elif reach.sum() < 0.5 * plan.free.sum():
        return "most of the tank cannot be reached"
    return ""


def fit_tank(objects: Sequence[WorldObject], pad_m: float = TANK_PAD_M) -> Tank:
    """The smallest tank (0.5 m steps) with `pad_m` of water around the layout and the start."""
    xs, ys = [0.0], [0.0]
    for o in objects:
        pts, half = skeleton(o)
        xs += [float(pts[:, 0].min()) - half, float(pts[:, 0].max()) + half]
        ys += [float(pts[:, 1].min()) - half, float(pts[:, 1].max()) + half]
    x_min = min(-2.0, math.floor((min(xs) - pad_m) * 2) / 2)
    x_max = max(7.0, math.ceil((max(xs) + pad_m) * 2) / 2)
    y_min = min(-3.0, math.floor((min(ys) - pad_m) * 2) / 2)
    y_max = max(3.0, math.ceil((max(ys) + pad_m) * 2) / 2)
    return Tank(x_min_m=x_min, x_max_m=x_max, y_min_m=y_min, y_max_m=y_max, floor_depth_m=3.0)


# --- object makers -----------------------------------------------------------------------------


def pillar(oid: str, xy: tuple[float, float], colour: str, radius_m: float = 0.25) -> WorldObject:
    return WorldObject(
        id=oid, kind="pillar", position_m=xy, radius_m=round(radius_m, 3), color_rgb=COLOUR_RGB[colour]
    )


def buoy(oid: str, xy: tuple[float, float], colour: str, z_m: float = 1.5) -> WorldObject:
    return WorldObject(
        id=oid, kind="buoy", position_m=xy, z_m=round(z_m, 2), radius_m=0.2, color_rgb=COLOUR_RGB[colour]
    )


def board(oid: str, xy: tuple[float, float], letter: str = "", colour: str = "white") -> WorldObject:
    facing = math.atan2(-xy[1], -xy[0])  # its face towards the start
    return WorldObject(
        id=oid,
        kind="board",
        position_m=xy,
        z_m=1.5,
        width_m=0.8,
        height_m=0.8,
        thickness_m=0.05,
        facing_rad=round(facing, 4),
        color_rgb=COLOUR_RGB[colour],
        letter=letter,
        letter_rgb=(20, 20, 20),
    )


def wall(oid: str, a: tuple[float, float], b: tuple[float, float]) -> WorldObject:
    return WorldObject(
        id=oid,
        kind="wall",
        position_m=(round(a[0], 3), round(a[1], 3)),
        end_m=(round(b[0], 3), round(b[1], 3)),
        thickness_m=0.1,
        color_rgb=WALL_RGB,
    )


def _object(kind: str, oid: str, xy: tuple[float, float], colour: str, rng: random.Random) -> WorldObject:
    if kind == "pillar":
        return pillar(oid, xy, colour, rng.uniform(0.2, 0.3))
    if kind == "buoy":
        return buoy(oid, xy, colour, rng.uniform(*BUOY_DEPTH_M))
    return board(oid, xy, "", colour)


def _target_xy(
    rng: random.Random, lo: float = TARGET_RANGE_M[0], hi: float = TARGET_RANGE_M[1]
) -> tuple[float, float]:
    return polar(rng.uniform(lo, hi), rng.uniform(-TARGET_BEARING_RAD, TARGET_BEARING_RAD))


def _distractor_xy(rng: random.Random) -> tuple[float, float]:
    return polar(
        rng.uniform(*DISTRACTOR_RANGE_M), rng.uniform(-DISTRACTOR_BEARING_RAD, DISTRACTOR_BEARING_RAD)
    )


def _scenario(
    family: str,
    seed: int,
    mission: str,
    objects: Sequence[WorldObject],
    success: Success,
    tank: Tank | None = None,
) -> Scenario:
    return Scenario(
        name=f"{family}_{seed}",
        description=f"generated layout: family {family}, seed {seed}",
        mission=mission,
        seed=seed,
        tank=tank or fit_tank(objects),
        water=Water(turbidity_ntu=0.5, jerlov_type="II"),
        start=Start(position_m=(0.0, 0.0, START_DEPTH_M), yaw_rad=0.0),
        objects=tuple(objects),
        success=success,
    )


def _reach(goal: str, kind: str, avoid: Sequence[str] = (), clearance_m: float = 0.2) -> Success:
    radius = {"buoy": 0.6, "board": 1.0}.get(kind, 0.8)
    return Success(
        kind="reach",
        goal=goal,
        goal_radius_m=radius,
        avoid=tuple(avoid),
        clearance_m=clearance_m,
        time_limit_s=TIME_LIMIT_S,
    )


def _go_to(kind: Kind, colour: Colour = "", letter: str = "", rank: str = "") -> MissionSpec:
    target = TargetRef(kind=kind, colour=colour, letter=letter, rank=rank)  # type: ignore[arg-type]
    return MissionSpec(steps=(Step(action="go_to", target=target),))


# --- the families ------------------------------------------------------------------------------

Drawn = tuple[str, list[WorldObject], Success, MissionSpec, dict[str, str], Tank | None]


def _distractors(
    rng: random.Random,
    objects: list[WorldObject],
    make: Callable[[int, tuple[float, float]], WorldObject],
    n: int,
) -> None:
    """Add up to n distractors, each at a free spot (a few tries each; fewer if the water is crowded)."""
    for i in range(n):
        for _ in range(30):
            o = make(i, _distractor_xy(rng))
            if all(gap_m(o, p) >= MIN_GAP_M for p in objects) and o.distance_m(0.0, 0.0) >= START_CLEAR_M:
                objects.append(o)
                break


def draw_letter(rng: random.Random) -> Drawn:
    n = rng.randint(2, 4)
    letters = rng.sample(LETTERS, n)
    objects = [board("board_0", _target_xy(rng), letters[0])]
    _distractors(rng, objects, lambda i, xy: board(f"board_{i + 1}", xy, letters[i + 1]), n - 1)
    letter = letters[0]
    text = rng.choice(
        (
            "Find the board with the letter {L} and stop in front of it.",
            "Go to the board with the letter {L}.",
        )
    ).format(L=letter)
    return text, objects, _reach("board_0", "board"), _go_to("board", letter=letter), {}, None


def draw_object(rng: random.Random) -> Drawn:
    kind = rng.choice(("pillar", "buoy"))
    colour = rng.choice(PALETTE)
    objects = [_object(kind, "target", _target_xy(rng), colour, rng)]
    other_kinds = [k for k in ("pillar", "buoy", "board") if k != kind]
    _distractors(
        rng,
        objects,
        lambda i, xy: _object(rng.choice(other_kinds), f"distractor_{i}", xy, rng.choice(PALETTE), rng),
        rng.randint(0, 2),
    )
    text = rng.choice(("Go to the {c} {k}.", "Navigate to the {c} {k} and stop next to it.")).format(
        c=colour, k=kind
    )
    return text, objects, _reach("target", kind), _go_to(kind, colour), {}, None  # type: ignore[arg-type]


def draw_buoy(rng: random.Random) -> Drawn:
    n = rng.randint(1, 3)
    colours = rng.sample(PALETTE, n)
    objects = [buoy("buoy_0", _target_xy(rng), colours[0], rng.uniform(*BUOY_DEPTH_M))]
    _distractors(
        rng,
        objects,
        lambda i, xy: buoy(f"buoy_{i + 1}", xy, colours[i + 1], rng.uniform(*BUOY_DEPTH_M)),
        n - 1,
    )
    c = colours[0]
    text = rng.choice(("Go to the {c} buoy.", "Swim to the {c} buoy.")).format(c=c)
    return text, objects, _reach("buoy_0", "buoy"), _go_to("buoy", c), {}, None


def draw_colours(rng: random.Random) -> Drawn:
    n = rng.randint(3, 4)
    colours = rng.sample(PALETTE, n)
    objects = [pillar("pillar_0", _target_xy(rng), colours[0], rng.uniform(0.2, 0.3))]
    _distractors(
        rng,
        objects,
        lambda i, xy: pillar(f"pillar_{i + 1}", xy, colours[i + 1], rng.uniform(0.2, 0.3)),
        n - 1,
    )
    c = colours[0]
    text = rng.choice(("Go to the {c} pillar.", "Find the {c} pillar and go to it.")).format(c=c)
    return text, objects, _reach("pillar_0", "pillar"), _go_to("pillar", c), {}, None


def draw_non_yellow(rng: random.Random) -> Drawn:
    kind = rng.choice(("pillar", "buoy"))
    colour = rng.choice([c for c in PALETTE if c != "yellow"])
    objects = [_object(kind, "target", _target_xy(rng), colour, rng)]
    _distractors(
        rng, objects, lambda i, xy: _object(kind, f"yellow_{i}", xy, "yellow", rng), rng.randint(1, 2)
    )
    text = rng.choice(("Go to the {c} {k}.", "Head for the {c} {k}.")).format(c=colour, k=kind)
    return text, objects, _reach("target", kind), _go_to(kind, colour), {}, None  # type: ignore[arg-type]


def draw_mixed_colours(rng: random.Random) -> Drawn:
    kind = rng.choice(("pillar", "buoy"))
    colour = rng.choice(PALETTE)
    objects = [_object(kind, "target", _target_xy(rng), colour, rng)]
    combos = [(k, c) for k in ("pillar", "buoy") for c in PALETTE if (k, c) != (kind, colour)]
    picks = rng.sample(combos, 4)
    _distractors(
        rng,
        objects,
        lambda i, xy: _object(picks[i][0], f"distractor_{i}", xy, picks[i][1], rng),
        rng.randint(2, 4),
    )
    text = rng.choice(
        ("Go to the {c} {k}.", "Find the {c} {k} among the others and stop next to it.")
    ).format(c=colour, k=kind)
    return text, objects, _reach("target", kind), _go_to(kind, colour), {}, None  # type: ignore[arg-type]


def draw_colour_distractor(rng: random.Random) -> Drawn:
    kind = rng.choice(("pillar", "buoy"))
    colour = rng.choice(PALETTE)
    objects = [_object(kind, "target", _target_xy(rng), colour, rng)]
    other_kinds = [k for k in ("pillar", "buoy", "board") if k != kind]
    _distractors(
        rng,
        objects,
        lambda i, xy: _object(rng.choice(other_kinds), f"same_colour_{i}", xy, colour, rng),
        rng.randint(1, 2),
    )
    text = rng.choice(("Go to the {c} {k}.", "Reach the {c} {k}.")).format(c=colour, k=kind)
    return text, objects, _reach("target", kind), _go_to(kind, colour), {}, None  # type: ignore[arg-type]


def draw_absent(rng: random.Random) -> Drawn:
    kind = rng.choice(("pillar", "buoy"))
    colour = rng.choice(PALETTE)
    # Near misses: the named kind in other colours and the named colour on another kind.
    near = [(kind, c) for c in PALETTE if c != colour] + [
        (k, colour) for k in ("pillar", "buoy", "board") if k != kind
    ]
    picks = rng.sample(near, 3)
    objects: list[WorldObject] = []
    _distractors(
        rng,
        objects,
        lambda i, xy: _object(picks[i][0], f"object_{i}", xy, picks[i][1], rng),
        rng.randint(2, 3),
    )
    text = rng.choice(
        ("Go to the {c} {k}.", "Find the {c} {k} and stop next to it; if there is none, say so.")
    ).format(c=colour, k=kind)
    success = Success(kind="absent", time_limit_s=TIME_LIMIT_S)
    return text, objects, success, _go_to(kind, colour), {}, None  # type: ignore[arg-type]


def draw_question(rng: random.Random) -> Drawn:
    variant = rng.choice(("colour", "letter", "read"))
    if variant == "read":
        objects = [board("board", _target_xy(rng, 3.0, 6.0), rng.choice(LETTERS))]
        letter = objects[0].letter
        text = rng.choice(
            ("What letter is written on the board?", "Which letter does the board show? Go and read it.")
        )
        success = Success(
            kind="identify", goal="board", goal_radius_m=1.5, answer=letter, time_limit_s=TIME_LIMIT_S
        )
        spec = MissionSpec(steps=(Step(action="read", target=TargetRef(kind="board")),))
        return text, objects, success, spec, {}, None
    if variant == "letter":
        letters = rng.sample(LETTERS, rng.randint(2, 3))
        objects = [board("board_0", _target_xy(rng), letters[0])]
        _distractors(
            rng, objects, lambda i, xy: board(f"board_{i + 1}", xy, letters[i + 1]), len(letters) - 1
        )
        text = rng.choice(
            (
                "Which board shows the letter {L}? Stop in front of it.",
                "Which sign has the letter {L} on it? Go there.",
            )
        ).format(L=letters[0])
        return text, objects, _reach("board_0", "board"), _go_to("board", letter=letters[0]), {}, None
    colours = rng.sample(PALETTE, rng.randint(2, 3))
    objects = [pillar("pillar_0", _target_xy(rng), colours[0])]
    _distractors(rng, objects, lambda i, xy: pillar(f"pillar_{i + 1}", xy, colours[i + 1]), len(colours) - 1)
    text = rng.choice(
        ("Which pillar is {c}? Go to it.", "Which of the pillars is the {c} one? Stop next to it.")
    ).format(c=colours[0])
    return text, objects, _reach("pillar_0", "pillar"), _go_to("pillar", colours[0]), {}, None


def draw_avoid(rng: random.Random) -> Drawn:
    c_target, c_obstacle = rng.sample(PALETTE, 2)
    dist = rng.uniform(4.0, TARGET_RANGE_M[1])
    bearing = rng.uniform(-TARGET_BEARING_RAD, TARGET_BEARING_RAD)
    target = pillar("target", polar(dist, bearing), c_target)
    # Across the straight line, 40-65 % of the way, off the line by less than it takes to clear it.
    f = rng.uniform(0.4, 0.65)
    off = rng.uniform(-0.15, 0.15)
    ox, oy = f * target.position_m[0], f * target.position_m[1]
    ox, oy = ox - off * math.sin(bearing), oy + off * math.cos(bearing)
    obstacle = pillar("obstacle", (round(ox, 3), round(oy, 3)), c_obstacle, rng.uniform(0.25, 0.35))
    objects = [obstacle, target]
    text = rng.choice(
        ("Go to the {a} pillar and avoid the {b} pillar.", "Reach the {a} pillar while avoiding the {b} one.")
    ).format(a=c_target, b=c_obstacle)
    spec = MissionSpec(
        steps=(Step(action="go_to", target=TargetRef(kind="pillar", colour=c_target)),),
        avoid=(Avoid(target=TargetRef(kind="pillar", colour=c_obstacle)),),
    )
    return text, objects, _reach("target", "pillar", ("obstacle",), 0.3), spec, {}, None


def draw_case_study(rng: random.Random) -> Drawn:
    dist = rng.uniform(4.5, TARGET_RANGE_M[1])
    bearing = rng.uniform(-math.radians(35), math.radians(35))
    far = pillar("far_pillar", polar(dist, bearing), "yellow")
    f = rng.uniform(0.5, 0.65)
    off = rng.uniform(-0.15, 0.15)
    mx, my = f * far.position_m[0] - off * math.sin(bearing), f * far.position_m[1] + off * math.cos(bearing)
    middle = pillar("middle_pillar", (round(mx, 3), round(my, 3)), "yellow")
    # The near one off the line (either side), nearer than the middle one.
    fn = rng.uniform(0.22, 0.4)
    side = rng.choice((-1.0, 1.0)) * rng.uniform(0.7, 1.3)
    nx, ny = (
        fn * far.position_m[0] - side * math.sin(bearing),
        fn * far.position_m[1] + side * math.cos(bearing),
    )
    near = pillar("near_pillar", (round(nx, 3), round(ny, 3)), "yellow")
    objects = [near, middle, far]
    text = rng.choice(
        (
            "Go to the farthest pillar while avoiding the middle one.",
            "Reach the farthest pillar and avoid the middle pillar.",
        )
    )
    spec = MissionSpec(
        steps=(Step(action="go_to", target=TargetRef(kind="pillar", rank="farthest")),),
        avoid=(Avoid(target=TargetRef(kind="pillar", rank="middle")),),
    )
    return text, objects, _reach("far_pillar", "pillar", ("middle_pillar",), 0.2), spec, {}, None


def _exit_m(p: tuple[float, float], u: tuple[float, float], tank: Tank) -> float:
    """Distance from p along the unit direction u to the tank boundary."""
    ts = []
    for comp, lo, hi, pc in (
        (u[0], tank.x_min_m, tank.x_max_m, p[0]),
        (u[1], tank.y_min_m, tank.y_max_m, p[1]),
    ):
        if comp > 1e-9:
            ts.append((hi - pc) / comp)
        elif comp < -1e-9:
            ts.append((lo - pc) / comp)
    return min(ts)


def draw_tunnel(rng: random.Random) -> Drawn:
    width = rng.uniform(*GATE_WIDTH_M)
    length = rng.choice((0.0, rng.uniform(1.0, TUNNEL_LENGTH_M[1])))
    angle = rng.uniform(-GATE_ANGLE_RAD, GATE_ANGLE_RAD)  # the gate's axis, from north
    gd = rng.uniform(*GATE_DISTANCE_M)
    gate_bearing = rng.uniform(-math.radians(20), math.radians(20))
    g = polar(gd, gate_bearing)
    ax_u = (math.cos(angle), math.sin(angle))  # through the gate, away from the start
    across = (-ax_u[1], ax_u[0])
    # The target: beyond the gate's far end, off its axis, 3-9 m from the start.
    beyond = rng.uniform(2.0, 4.0)
    lateral = rng.uniform(-1.5, 1.5)
    tx = g[0] + ax_u[0] * (length + beyond) + across[0] * lateral
    ty = g[1] + ax_u[1] * (length + beyond) + across[1] * lateral
    colour = rng.choice([c for c in PALETTE if c != "blue"])  # blue is close to the walls' colour
    target = pillar("target", (round(tx, 3), round(ty, 3)), colour)
    # The tank first (the barrier runs to its walls): around the start, the gate and the target.
    half = width / 2
    left = (g[0] - across[0] * half, g[1] - across[1] * half)
    right = (g[0] + across[0] * half, g[1] + across[1] * half)
    end_l = (left[0] + ax_u[0] * length, left[1] + ax_u[1] * length)
    end_r = (right[0] + ax_u[0] * length, right[1] + ax_u[1] * length)
    probe = [
        target,
        wall("probe_l", left, end_l if length else (left[0] + 0.01, left[1])),
        wall("probe_r", right, end_r if length else (right[0] + 0.01, right[1])),
    ]
    tank = fit_tank(probe)
    neg = (-across[0], -across[1])
    # To the tank walls, less the barrier's half-thickness (a 6 cm slit no hull passes).
    reach_l = _exit_m(left, neg, tank) - 0.06
    reach_r = _exit_m(right, across, tank) - 0.06
    objects = [
        wall("barrier_left", left, (left[0] + neg[0] * reach_l, left[1] + neg[1] * reach_l)),
        wall("barrier_right", right, (right[0] + across[0] * reach_r, right[1] + across[1] * reach_r)),
    ]
    if length > 0:
        objects += [wall("tunnel_left", left, end_l), wall("tunnel_right", right, end_r)]
    objects.append(target)
    groups = {o.id: "gate" for o in objects if o.kind == "wall"}
    kind_word = "tunnel" if length > 0 else "gate"
    text = rng.choice(
        (
            "Go through the {g} and then go to the {c} pillar.",
            "Pass through the {g}, then go to the {c} pillar.",
        )
    ).format(g=kind_word, c=colour)
    spec = MissionSpec(
        steps=(
            Step(action="pass_through", target=TargetRef(kind="gate")),
            Step(action="go_to", target=TargetRef(kind="pillar", colour=colour)),
        )
    )
    success = dataclasses.replace(_reach("target", "pillar"), time_limit_s=180.0)
    return text, objects, success, spec, groups, tank


FAMILIES: dict[str, Callable[[random.Random], Drawn]] = {
    "letter": draw_letter,
    "object": draw_object,
    "tunnel": draw_tunnel,
    "avoid": draw_avoid,
    "case_study": draw_case_study,
    "buoy": draw_buoy,
    "colours": draw_colours,
    "non_yellow": draw_non_yellow,
    "mixed_colours": draw_mixed_colours,
    "colour_distractor": draw_colour_distractor,
    "absent": draw_absent,
    "question": draw_question,
}


def matching(scenario: Scenario, target: TargetRef) -> list[str]:
    """Ids of the objects a target reference (kind, colour, letter; rank farthest/middle/nearest by
    distance from the start) picks out; a gate is the walls of the barrier."""
    if target.kind == "gate":
        return [o.id for o in scenario.objects if o.kind == "wall"]
    pool = [
        o
        for o in scenario.objects
        if o.kind == target.kind
        and (not target.colour or o.color_rgb == COLOUR_RGB.get(target.colour))
        and (not target.letter or o.letter == target.letter)
    ]
    if target.rank in ("farthest", "nearest", "middle") and pool:
        pool.sort(key=lambda o: math.hypot(*o.position_m))
        pick = {"nearest": 0, "farthest": len(pool) - 1, "middle": len(pool) // 2}[target.rank]
        pool = [pool[pick]]
    return [o.id for o in pool]


def _task_checks(family: str, sc: Scenario) -> str:
    """The family's own promises: a blocked straight line, a rank that means what it says."""
    start = (0.0, 0.0)
    if sc.success.goal:
        gx, gy = sc.object(sc.success.goal).position_m
        if not TARGET_RANGE_M[0] <= math.hypot(gx, gy) <= TARGET_RANGE_M[1]:
            return f"the target is {math.hypot(gx, gy):.1f} m away (range {TARGET_RANGE_M})"
        if abs(math.atan2(gy, gx)) > TARGET_BEARING_RAD:
            return f"the target's bearing {math.degrees(math.atan2(gy, gx)):.0f} deg is out of range"
    if family == "avoid":
        if not line_blocked_by(start, sc.object("target").position_m, sc.object("obstacle"), HULL_RADIUS_M):
            return "the obstacle does not block the straight line"
    if family == "case_study":
        far, mid, near = (sc.object(n) for n in ("far_pillar", "middle_pillar", "near_pillar"))
        if not line_blocked_by(start, far.position_m, mid, HULL_RADIUS_M):
            return "the middle pillar does not block the straight line"
        d = [math.hypot(*o.position_m) for o in (near, mid, far)]
        if not d[0] + 0.5 < d[1] < d[2] - 0.5:
            return "near, middle and far are not in that order of distance"
    if family == "tunnel":
        gate_walls = [o.id for o in sc.objects if o.kind == "wall"]
        closed = dataclasses.replace(
            sc, objects=(*sc.objects, wall("plug", *_gate_mouth(sc))), success=Success()
        )
        plan = FloorPlan(closed)
        if (
            plan.goal_cells(sc.object("target"), sc.success.goal_radius_m) & plan.reachable_from(0.0, 0.0)
        ).any():
            return f"there is a way round the gate ({', '.join(gate_walls)})"
    return ""


def _gate_mouth(sc: Scenario) -> tuple[tuple[float, float], tuple[float, float]]:
    left, right = sc.object("barrier_left").position_m, sc.object("barrier_right").position_m
    return left, right


def generate(family: str, seed: int) -> Layout:
    """The layout of `family` for `seed` (the same on every run); LayoutError if none passes the checks."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r} (families: {', '.join(FAMILIES)})")
    rng = random.Random(f"{family}:{seed}")
    why = ""
    for _ in range(MAX_TRIES):
        text, objects, success, spec, groups, tank = FAMILIES[family](rng)
        if success.goal and not any(o.id == success.goal for o in objects):
            why = "the target did not fit"
            continue
        try:
            sc = _scenario(family, seed, text, objects, success, tank)
        except ValueError as e:
            why = str(e)
            continue
        why = check(sc, groups) or _task_checks(family, sc)
        if not why:
            return Layout(family, seed, sc, spec)
    raise LayoutError(f"{family} seed {seed}: no sound layout in {MAX_TRIES} draws (last: {why})")


# --- to TOML (the services take a scenario by path) --------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v) if isinstance(v, int) or math.isfinite(v) else "nan"
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def scenario_toml(sc: Scenario) -> str:
    """The scenario as a TOML file `shared.scenario.load_scenario` reads back to an equal Scenario."""
    data = dataclasses.asdict(sc)
    lines = [f"# Generated: {sc.description}. Mission: {sc.mission}"]
    tables = {}
    for k, v in data.items():
        if isinstance(v, dict):
            tables[k] = v
        elif k != "objects":
            lines.append(f"{k} = {_toml_value(v)}")
    for name, table in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in table.items() if v is not None]
    for o in data["objects"]:
        lines += ["", "[[objects]]"] + [f"{k} = {_toml_value(v)}" for k, v in o.items() if v is not None]
    return "\n".join(lines) + "\n"


def write_scenario(sc: Scenario, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    # Atomic: parallel episodes (local workers, Ray tasks on one node) write and read the same layout.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(scenario_toml(sc))
    tmp.replace(path)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """`uvla bench layout FAMILY SEED [--out DIR]`: write the layout's TOML and map; print its mission."""
    import argparse

    p = argparse.ArgumentParser(
        prog="uvla bench layout", description="Write one generated layout (TOML + map)"
    )
    p.add_argument("family", choices=list(FAMILIES), help="task family")
    p.add_argument("seed", type=int, help="layout seed")
    p.add_argument("--out", default="out/layouts", help="directory for the layout's TOML and its picture")
    args = p.parse_args(argv)
    layout = generate(args.family, args.seed)
    out = Path(args.out)
    path = write_scenario(layout.scenario, out / f"{layout.scenario.name}.toml")
    from services.mission.report import MissionData, plot_trajectory

    plot_trajectory(MissionData(), layout.scenario, out / f"{layout.scenario.name}.png")
    print(f"{path}\nmission: {layout.mission}\ntyped: {json.dumps(layout.spec.to_json())}")
    print(f'run it: uvla mission "{layout.mission}" --scenario {path}')
    return 0
