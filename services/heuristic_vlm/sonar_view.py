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

Steering (`assist`, the executor's only use of the sonar, called from policy.decide):
1. a forward step that would bring the hull within `margin_m` of an echo in its path becomes a turn
   towards the freer side: obstacles it can only hear (the margin is the collision guard's clearance);
2. a search rotation (nothing to go for in the camera's view) turns, or moves, towards the nearest
   compact echo beyond the camera's reach, when the mission goes to a pillar or a buoy: candidate
   targets out of camera range. It stops seeking an echo once within `seek_stop_m` of it (less for a
   buoy, whose goal radius is smaller), where the camera is to take over.
"""

from __future__ import annotations

import dataclasses
import math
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
    blank_m: float = 0.6  # ring-down: nothing is read closer than this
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
