"""Contacts out of the sonar fan as the executor receives it, and the two ways they steer it. Pure.

Input: the second image of an executor request (the fan drawn by shared/sonar_fan.py: seen from
above, forward up) and the geometry its one-line description in the prompt gives
(`shared.sonar_fan.parse_description`). Output: `Contact`s, each with its range (m, from the sonar
head), bearing (rad, + starboard), strength (peak grey, 0..255), width (m, across the beam) and a
guess of what it is: "wall" (long: a wall, a tunnel side, the tank) or "object" (compact: a pillar,
a buoy, a board).

How: the picture is resampled to bearing x range; what is the same at every bearing (the
transducer's ring-down, the floor's and the surface's arcs) is the per-range median and is taken
away; what stands out by `margin` and reaches `threshold` is an echo; echoes closed over a few
degrees (speckle breaks a wall into pieces) are grouped into connected components, one contact each.

The sonar-led search (used by policy._finish when the prompt carries the navigation): the echoes
remembered from step to step in the world frame (`EchoMemory`, written into the reply as "Echo goal
...; Echoes checked: ...", read back by `update_echoes`), so that the search closes in on each compact
echo once, and gives one up when it is checked, no longer heard where it should be (not when it is
in a nearer echo's acoustic shadow) or out of reach.

Steering (`assist`, called from policy.decide on every reply):
1. a forward step that would bring the hull within `margin_m` of an echo in its path becomes a turn
   towards the freer side: obstacles it can only hear (the margin is the collision guard's clearance);
2. without the navigation to remember echoes by, a search rotation (nothing to go for in the
   camera's view) turns, or moves, towards the nearest compact echo beyond the camera's reach, when
   the mission goes to a pillar or a buoy. It stops seeking an echo once within `seek_stop_m` of it
   (less for a buoy, whose goal radius is smaller), where the camera is to take over.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from typing import Literal

import cv2
import numpy as np

from shared.messages import ModelDecision
from shared.motion import VELOCITY_LEVELS, VelocityLevel, nominal_travel_m
from shared.sonar_fan import FanGeometry

ContactKind = Literal["wall", "object"]
SEARCHING = "rotating to search"  # what the policy's search rotations say (policy: the turn on the spot)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Contact:
    range_m: float  # nearest point of the echo, from the sonar head
    bearing_rad: float  # + starboard
    strength: int  # peak grey level
    width_m: float  # extent across the beam
    kind: ContactKind

    @property
    def x(self) -> float:
        return self.range_m * math.cos(self.bearing_rad)

    @property
    def y(self) -> float:
        return self.range_m * math.sin(self.bearing_rad)

    def describe(self) -> str:
        side = (
            "ahead"
            if abs(self.bearing_rad) < math.radians(3)
            else (
                f"{math.degrees(abs(self.bearing_rad)):.0f} deg {'right' if self.bearing_rad > 0 else 'left'}"
            )
        )
        return f"{'a wall' if self.kind == 'wall' else 'an object'} {self.range_m:.1f} m {side}"


@dataclasses.dataclass(frozen=True, kw_only=True)
class SonarParams:
    threshold: int = 120  # grey level an echo must reach
    margin: int = 45  # above the per-range median (floor, surface, ring-down)
    # Nothing is read closer than this. The per-range median takes the ring-down itself away, and
    # pings are drawn from where they were taken: an object heard from farther off stays in the
    # picture when the vehicle has closed in on it, inside the transducer's own 0.6 m blank.
    blank_m: float = 0.35
    bearing_step_deg: float = 1.0
    close_deg: float = 4.0  # gaps in an echo up to this wide are closed (speckle)
    min_pixels: int = 3
    wall_width_m: float = 1.2  # wider than this across the beam: a wall
    hull_radius_m: float = 0.3
    # A forward step must leave this between the hull and an echo (plus `overshoot_m` of braking):
    # the collision guard's own clearance, so that it has nothing left to refuse.
    margin_m: float = 0.2
    overshoot_m: float = 0.05
    seek_stop_m: float = 0.9  # from the head: close enough for the camera to tell what it is
    seek_max_m: float = 9.0


def find_contacts(image: np.ndarray, geometry: FanGeometry, p: SonarParams | None = None) -> list[Contact]:
    """The echoes in a fan picture (BGR or grey), nearest first."""
    p = p or SonarParams()
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    if grey.shape[1] != geometry.width_px:
        geometry = dataclasses.replace(geometry, width_px=grey.shape[1] - grey.shape[1] % 2)
    step = math.radians(p.bearing_step_deg)
    bearings = np.arange(-geometry.half_sector_rad, geometry.half_sector_rad + 1e-9, step)
    ranges = np.arange(0.0, geometry.range_m, geometry.m_per_px)
    if bearings.size < 3 or ranges.size < 3:
        return []
    bb, rr = np.meshgrid(bearings, ranges, indexing="ij")
    u, v = geometry.pixel_of(rr, bb)
    polar = cv2.remap(
        grey,
        u.astype(np.float32),
        v.astype(np.float32),
        cv2.INTER_NEAREST,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    background = np.median(polar, axis=0)
    mask = (polar >= p.threshold) & (polar.astype(np.int16) - background[None, :] >= p.margin)
    mask[:, ranges < p.blank_m] = False
    # Odd kernels: a closing with an even one shifts the picture by a pixel.
    k = 2 * max(1, int(round(p.close_deg / p.bearing_step_deg / 2))) + 1
    closed = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((k, 3), np.uint8))
    n, labels, _, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    out: list[Contact] = []
    for i in range(1, n):
        # Grouped by the closing, measured on the echoes themselves.
        bi, ri = np.nonzero((labels == i) & mask)
        if bi.size < p.min_pixels:
            continue
        rs = ranges[ri]
        near = float(rs.min())
        spread = float(bearings[bi].max() - bearings[bi].min()) + step
        # Across the beam: the angular extent at the echo's range, less the beam's own 2 degrees.
        width = max(0.0, (spread - math.radians(2.0))) * float(np.median(rs))
        weights = polar[bi, ri].astype(float)
        bearing = float(np.sum(bearings[bi] * weights) / max(np.sum(weights), 1.0))
        kind: ContactKind = "wall" if width > p.wall_width_m else "object"
        out.append(
            Contact(
                range_m=near, bearing_rad=bearing, strength=int(polar[bi, ri].max()), width_m=width, kind=kind
            )
        )
    out.sort(key=lambda c: c.range_m)
    return out


def blocked_ahead(
    contacts: Sequence[Contact], step_m: float, p: SonarParams, head_ahead_m: float = 0.15
) -> Contact | None:
    """The nearest echo that a straight step of `step_m` would bring within the hull's margin."""
    keep = p.hull_radius_m + p.margin_m
    worst: Contact | None = None
    for c in contacts:
        x, y = c.x + head_ahead_m, c.y  # echoes from the head; the hull is centred behind it
        t = min(max(x / step_m, 0.0), 1.0) if step_m > 0 else 0.0
        d = math.hypot(x - t * step_m, y)
        if d < keep and d < math.hypot(x, y) - 0.01 and (worst is None or c.range_m < worst.range_m):
            worst = c
    return worst


FORWARD_M = {
    level: nominal_travel_m(level) for level in VELOCITY_LEVELS
}  # one command's travel (shared/motion.py)


def _freer_side(contacts: Sequence[Contact]) -> str:
    """The side whose nearest echo (within 60 deg of the bow) is farther: where to turn."""

    def nearest(sign: float) -> float:
        return min(
            (c.range_m for c in contacts if 0 < sign * c.bearing_rad < math.radians(60)), default=math.inf
        )

    return "left" if nearest(-1.0) > nearest(1.0) else "right"


def assist(
    reply: ModelDecision,
    contacts: Sequence[Contact],
    p: SonarParams | None = None,
    *,
    seek: bool = False,
    seek_stop_m: float | None = None,
) -> ModelDecision:
    """The camera's decision, changed by what the sonar hears (see the module docstring)."""
    p = p or SonarParams()
    if seek_stop_m is not None:
        p = dataclasses.replace(p, seek_stop_m=seek_stop_m)
    if reply.mission_done or reply.decision == "hold" and reply.sub_task_done:
        return reply
    heard = "; ".join(c.describe() for c in contacts[:4]) or "nothing"
    if reply.decision == "forward":
        hit = blocked_ahead(contacts, FORWARD_M.get(reply.velocity, 0.52) + p.overshoot_m, p)
        if hit is not None:
            turn = _freer_side(contacts)
            return _changed(
                reply, turn, "low", f"Sonar: {hit.describe()} is in my way, so I turn {turn} instead."
            )
        return reply
    if seek and reply.decision in ("left", "right") and SEARCHING in reply.reasoning:
        candidates = [c for c in contacts if c.kind == "object" and p.seek_stop_m < c.range_m < p.seek_max_m]
        if not candidates:
            return reply
        c = candidates[0]
        if abs(c.bearing_rad) > math.radians(10):
            turn = "right" if c.bearing_rad > 0 else "left"
            velocity: VelocityLevel = "low" if abs(c.bearing_rad) < math.radians(30) else "medium"
            why = f"Sonar hears {heard}; I turn towards {c.describe()}, out of the camera's reach."
            return _changed(reply, turn, velocity, why)
        room = c.range_m - p.seek_stop_m
        velocity = "high" if room > 1.5 else "medium" if room > 0.6 else "low"
        if blocked_ahead(contacts, FORWARD_M[velocity] + p.overshoot_m, p) is not None:
            return reply
        return _changed(
            reply, "forward", velocity, f"Sonar hears {heard}; I close in on {c.describe()} to see it."
        )
    return reply


def _changed(reply: ModelDecision, decision: str, velocity: str, why: str) -> ModelDecision:
    # The camera's reasoning (its map included) stays: the next step reads it back with this decision.
    return dataclasses.replace(
        reply,
        decision=decision,  # type: ignore[arg-type]
        velocity=velocity,  # type: ignore[arg-type]
        reasoning=f"{why} {reply.reasoning}",
    )


# --- the echoes remembered across steps: where the sonar-led search has been -------------------------
# In the world frame (north, east) by the prompt's navigation, not by dead reckoning: an echo heard
# from 9 m away is still where it was after twenty steps. The reply carries it ("Echo goal ...;
# echoes checked ..."), as the camera's map is carried, and the next step reads it back.

ECHO_RADIUS_M = 0.25  # an echo's nearest point to the object's centre (pillars 0.2-0.3 m, buoys 0.2 m)
HEAD_AHEAD_M = 0.15  # the sonar head ahead of the body origin (shared/ping360.py SonarMount)
# An echo whose centre is this close to the operating area's edge is taken for its wall (a tank wall
# breaks into compact pieces in speckle); objects to look for are not laid this close to the edge.
AREA_INSET_M = 1.0
SAME_ECHO_M = 0.8  # two echo centres closer than this are one object
ECHO_MEMO = "Echoes checked:"  # the memory's mark in a reply
CANDIDATE_MIN_M = 0.6  # head to an echo: nearer, it is no candidate to close in on
MAX_UNHEARD = 3  # steps a goal in the fan's sector may go unheard before it is given up

# Steps near the goal (within STALL_NEAR_M) without getting 0.15 m closer before it is given up: what
# keeps it out of reach (a board's face, an object the camera misreads in the way) will not go away.
MAX_STALLED = 8
STALL_NEAR_M = 1.6
_GOAL = re.compile(
    r"Echo goal \((-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?)\), unheard (\d+), "
    r"closest (\d+(?:\.\d+)?) m, stalled (\d+)"
)
_CHECKED = re.compile(rf"{ECHO_MEMO}((?: \(-?\d+(?:\.\d+)?,-?\d+(?:\.\d+)?\))*)")
_POINT = re.compile(r"\((-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?)\)")

Pose = tuple[float, float, float]  # north m, east m, heading rad
Point = tuple[float, float]  # north m, east m


def to_body(pose: Pose, n: float, e: float) -> tuple[float, float]:
    """A world point in the body frame of `pose`: (forward, starboard), m."""
    dn, de = n - pose[0], e - pose[1]
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return c * dn + s * de, -s * dn + c * de


def to_world(pose: Pose, x: float, y: float) -> Point:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return pose[0] + c * x - s * y, pose[1] + s * x + c * y


def centre_body(c: Contact) -> tuple[float, float]:
    """The object's centre behind its nearest echo, in the body frame."""
    r = c.range_m + ECHO_RADIUS_M
    return HEAD_AHEAD_M + r * math.cos(c.bearing_rad), r * math.sin(c.bearing_rad)


def outline_body(c: Contact, spacing_m: float = 0.3) -> list[tuple[float, float]]:
    """Points along an echo's extent across the beam (a board, a wall piece), body frame: what to keep
    clear of. A compact echo is its centre."""
    x, y = centre_body(c)
    n = int(c.width_m / spacing_m)
    if n < 1:
        return [(x, y)]
    r = math.hypot(x - HEAD_AHEAD_M, y)
    ux, uy = -y / max(r, 1e-6), (x - HEAD_AHEAD_M) / max(r, 1e-6)  # across the beam
    half = c.width_m / 2.0
    return [(x + ux * t, y + uy * t) for t in np.linspace(-half, half, n + 1)]


def _inside(area: tuple[float, float, float, float] | None, pt: Point, inset_m: float) -> bool:
    if area is None:
        return True
    n0, n1, e0, e1 = area
    return n0 + inset_m <= pt[0] <= n1 - inset_m and e0 + inset_m <= pt[1] <= e1 - inset_m


@dataclasses.dataclass
class EchoMemory:
    """The sonar-led search's state: the echo it is closing in on and those it has been to."""

    goal: Point | None = None
    unheard: int = 0  # steps the goal was in the sector and not heard
    closest_m: float = math.inf  # the nearest it has come to the goal
    stalled: int = 0  # steps since it last came 0.15 m nearer
    checked: list[Point] = dataclasses.field(default_factory=list)
    # This step's compact echoes (world centre, contact) inside the area and not yet checked.
    candidates: list[tuple[Point, Contact]] = dataclasses.field(default_factory=list)
    heard: Sequence[Contact] = ()  # this step's echoes, all of them: what to keep clear of
    said: str = ""  # what changed this step, for the reasoning
    leading: bool = True  # the sonar leads the search (murky water); off, the camera does

    def is_checked(self, pt: Point) -> bool:
        return any(math.hypot(pt[0] - q[0], pt[1] - q[1]) < SAME_ECHO_M for q in self.checked)

    def check_goal(self, why: str) -> None:
        if self.goal is not None:
            self.checked.append(self.goal)
            self.said = f"{self.said} {why}".strip()
        self.goal, self.unheard, self.closest_m, self.stalled = None, 0, math.inf, 0
        self.candidates = [(pt, c) for pt, c in self.candidates if not self.is_checked(pt)]

    def text(self) -> str:
        goal = (
            f"Echo goal ({self.goal[0]:.2f},{self.goal[1]:.2f}), unheard {self.unheard}, "
            f"closest {min(self.closest_m, 99.0):.2f} m, stalled {self.stalled}. "
            if self.goal
            else ""
        )
        checked = "".join(f" ({n:.2f},{e:.2f})" for n, e in self.checked[-12:])
        return f"{goal}{ECHO_MEMO}{checked}."


def read_echoes(text: str) -> EchoMemory:
    g, k = _GOAL.search(text), _CHECKED.search(text)
    return EchoMemory(
        goal=(float(g[1]), float(g[2])) if g else None,
        unheard=int(g[3]) if g else 0,
        closest_m=float(g[4]) if g else math.inf,
        stalled=int(g[5]) if g else 0,
        checked=[(float(n), float(e)) for n, e in _POINT.findall(k[1])] if k else [],
    )


def _shadowed(contacts: Sequence[Contact], range_m: float, bearing_rad: float) -> bool:
    """Is a point behind a nearer echo on its bearing? Sound does not pass an object: what is behind
    it is in its acoustic shadow, unheard without being gone."""
    for c in contacts:
        half = max(math.radians(10.0), c.width_m / 2.0 / max(c.range_m, 0.1) + math.radians(5.0))
        off = abs(math.atan2(math.sin(c.bearing_rad - bearing_rad), math.cos(c.bearing_rad - bearing_rad)))
        if c.range_m < range_m - 0.3 and off < half:
            return True
    return False


def update_echoes(
    memory_text: str,
    contacts: Sequence[Contact],
    pose: Pose,
    area: tuple[float, float, float, float] | None,
    p: SonarParams | None = None,
) -> EchoMemory:
    """Last step's echo memory brought up to this step's fan: the goal follows its echo (or counts a
    step unheard while the sector covers it), and the compact echoes not yet checked are the
    candidates."""
    p = p or SonarParams()
    mem = read_echoes(memory_text)
    mem.heard = contacts
    for c in contacts:
        # Closer than the old ring-down blank an echo is the camera's to see (or the ring-down's own).
        if c.kind != "object" or not CANDIDATE_MIN_M < c.range_m < p.seek_max_m:
            continue
        pt = to_world(pose, *centre_body(c))
        if _inside(area, pt, AREA_INSET_M) and not mem.is_checked(pt):
            mem.candidates.append((pt, c))
    if mem.goal is not None:
        near = [
            pt
            for pt, _ in mem.candidates
            if math.hypot(pt[0] - mem.goal[0], pt[1] - mem.goal[1]) < SAME_ECHO_M
        ]
        if near:
            best = min(near, key=lambda pt: math.hypot(pt[0] - mem.goal[0], pt[1] - mem.goal[1]))  # type: ignore[index]
            mem.goal, mem.unheard = (0.5 * (mem.goal[0] + best[0]), 0.5 * (mem.goal[1] + best[1])), 0
        else:
            x, y = to_body(pose, *mem.goal)
            r, b = math.hypot(x - HEAD_AHEAD_M, y), math.atan2(y, x - HEAD_AHEAD_M)
            if (
                abs(b) < math.radians(75)
                and p.blank_m + 0.4 < r < p.seek_max_m
                and not _shadowed(contacts, r, b)
            ):
                mem.unheard += 1
            if mem.unheard >= MAX_UNHEARD:
                mem.check_goal("The echo I was closing in on is no longer heard; I leave it.")
    if mem.goal is not None:
        d = math.hypot(*to_body(pose, *mem.goal))
        if d < mem.closest_m - 0.15:
            mem.closest_m, mem.stalled = d, 0
        elif d < STALL_NEAR_M:
            mem.stalled += 1
        if mem.stalled >= MAX_STALLED:
            mem.check_goal(f"I have not got nearer the echo in {MAX_STALLED} steps; I leave it.")
    return mem
