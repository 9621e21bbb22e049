"""What a discrete decision means as motion: directions, velocity levels and the one-second cycle.

The contract between every brain and the controller. A decision is a direction and a velocity
level; the MPC turns it into exactly one second of motion following the paper's trapezoid
profile, then brakes actively; a brain that plans ahead (the embedded executor, a map) takes the
nominal travel of one cycle from here too, so the meaning of "forward medium" lives in one place.

Pure functions of profile time t (seconds of sim time since the command started):
shape(t) = min(5t, 1) for t < 0.2, 1 until 0.5, max(1 - 2(t - 0.5), 0) until 1.0, then 0.
Translation (forward/backward) follows v_ref = v_cmd * shape(t) along surge; rotation
(left/right) follows r_ref = r_cmd * shape(t) with theta_ref its integral. Body frame: r > 0
turns right (clockwise seen from above), so "left" is a negative yaw rate.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

Direction = Literal["forward", "backward", "left", "right", "hold"]
VelocityLevel = Literal["low", "medium", "high"]
DIRECTIONS: tuple[Direction, ...] = ("forward", "backward", "left", "right", "hold")
VELOCITY_LEVELS: tuple[VelocityLevel, ...] = ("low", "medium", "high")

CYCLE_S = 1.0
RAMP_UP_END_S = 0.2
CRUISE_END_S = 0.5
SHAPE_AREA_S = 0.65  # integral of shape over the cycle: 0.1 + 0.3 + 0.25

TRANSLATION_MPS: dict[VelocityLevel, float] = {"low": 0.2, "medium": 0.5, "high": 0.8}
ROTATION_RADPS: dict[VelocityLevel, float] = {"low": 0.5, "medium": 1.0, "high": 1.5}


def nominal_travel_m(level: VelocityLevel) -> float:
    """Distance one forward or backward cycle covers on the reference (m)."""
    return TRANSLATION_MPS[level] * SHAPE_AREA_S


def nominal_turn_rad(level: VelocityLevel) -> float:
    """Angle one left or right cycle turns on the reference (rad)."""
    return ROTATION_RADPS[level] * SHAPE_AREA_S


Axis = Literal["surge", "yaw", "none"]
ProfilePhase = Literal["accelerate", "cruise", "decelerate", "braking", "holding"]


def shape(t_s: float) -> float:
    """Normalised speed of the profile at t (0 before the start and after the cycle)."""
    if t_s < 0.0 or t_s >= CYCLE_S:
        return 0.0
    if t_s < RAMP_UP_END_S:
        return min(5.0 * t_s, 1.0)
    if t_s < CRUISE_END_S:
        return 1.0
    return max(1.0 - 2.0 * (t_s - CRUISE_END_S), 0.0)


def shape_integral(t_s: float) -> float:
    """Integral of shape from 0 to t (the normalised distance or angle)."""
    if t_s <= 0.0:
        return 0.0
    if t_s < RAMP_UP_END_S:
        return 2.5 * t_s * t_s
    if t_s < CRUISE_END_S:
        return 0.1 + (t_s - RAMP_UP_END_S)
    if t_s < CYCLE_S:
        tau = t_s - CRUISE_END_S
        return 0.4 + tau - tau * tau
    return SHAPE_AREA_S


def phase_at(t_s: float) -> ProfilePhase:
    if t_s < RAMP_UP_END_S:
        return "accelerate"
    if t_s < CRUISE_END_S:
        return "cruise"
    if t_s < CYCLE_S:
        return "decelerate"
    return "braking"


@dataclasses.dataclass(frozen=True, kw_only=True)
class Profile:
    """One command's reference: which axis moves, with what signed peak rate."""

    direction: Direction
    level: VelocityLevel
    axis: Axis
    peak: float  # signed: m/s for surge, rad/s for yaw, 0 for hold

    def rate(self, t_s: float) -> float:
        """v_ref (m/s) or r_ref (rad/s) at t."""
        return self.peak * shape(t_s)

    def travel(self, t_s: float) -> float:
        """Distance (m) or angle theta_ref (rad) the reference has covered by t."""
        return self.peak * shape_integral(t_s)

    @property
    def total_travel(self) -> float:
        return self.peak * SHAPE_AREA_S

    def phase(self, t_s: float) -> ProfilePhase:
        if self.axis == "none":
            return "holding"
        return phase_at(t_s)


def make_profile(direction: Direction, level: VelocityLevel) -> Profile:
    if direction == "forward":
        return Profile(direction=direction, level=level, axis="surge", peak=TRANSLATION_MPS[level])
    if direction == "backward":
        return Profile(direction=direction, level=level, axis="surge", peak=-TRANSLATION_MPS[level])
    if direction == "right":
        return Profile(direction=direction, level=level, axis="yaw", peak=ROTATION_RADPS[level])
    if direction == "left":
        return Profile(direction=direction, level=level, axis="yaw", peak=-ROTATION_RADPS[level])
    if direction == "hold":
        return Profile(direction=direction, level=level, axis="none", peak=0.0)
    raise ValueError(f"unknown direction {direction!r}")
