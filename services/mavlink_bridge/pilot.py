"""From `thrusters/cmd` to MANUAL_CONTROL (no I/O): which command counts, and what goes on the wire.

- `CommandGate`: a ThrusterCmd counts only if it answers the current NavState or the one before
  (by `state_seq`; an older one is stale, counted); forces are clipped to the vehicle file's
  thruster limits (counted, logged once per episode); NaN or a wrong length is refused.
- `to_manual_control`: per-thruster forces -> body wrench tau = B f (FRD) -> ArduSub's inputs for
  the vehicle's current mode, each axis divided by the largest force / torque the frame gives on
  it (shared/ardusub.axis_limits) and by the joystick gain, rounded and clipped to ArduSub's
  ranges. MANUAL: x, y, z, r are thrust. STABILIZE / ALT_HOLD: the autopilot owns roll, pitch and
  depth (z stays neutral: it would be a climb rate), and r is a yaw-rate target, chosen so that
  ArduSub's rate loop (P gain `yaw_rate_p`) gives the commanded torque at the measured rate.
- `OutputPolicy`: what to send at each tick: the command while it is fresh; neutral input while
  the stack is alive but has nothing to say (armed, no mission) ... and, once the bridge's own
  input is older than `input_timeout_s`, a short burst of neutral (thrust to zero now) and then
  nothing at all, so ArduSub's pilot-input failsafe takes over, as with a dead GCS.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Literal

import numpy as np

from shared import ardusub
from shared.messages import ThrusterCmd
from shared.vehicle import VehicleParams

log = logging.getLogger("uvla.mavlink_bridge.pilot")

NS = 1_000_000_000
Output = Literal["off", "neutral", "active"]


@dataclasses.dataclass(frozen=True)
class ManualControl:
    """ArduSub's MANUAL_CONTROL values: x, y, r in [-1000, 1000], z in [0, 1000] (500 neutral)."""

    x: int = 0
    y: int = 0
    z: int = ardusub.Z_NEUTRAL
    r: int = 0

    def is_neutral(self) -> bool:
        return self == NEUTRAL


NEUTRAL = ManualControl()


class CommandGate:
    """Accepts or refuses thruster commands against the NavState sequence and the vehicle's limits."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.n = vehicle.n_thrusters
        self.f_min, self.f_max = vehicle.thrust_min_n, vehicle.thrust_max_n
        self.stale = 0
        self.refused = 0
        self.clipped = 0
        self._clip_logged = False

    def new_episode(self) -> None:
        """A new mission: the clip warning is logged again once."""
        self._clip_logged = False

    def accept(self, cmd: ThrusterCmd, nav_seq: int) -> np.ndarray | None:
        """The command's forces (N, clipped) if it answers NavState `nav_seq` or the one before."""
        if nav_seq < 0 or cmd.state_seq not in (nav_seq, nav_seq - 1):
            self.stale += 1
            return None
        f = np.asarray(cmd.forces_n, dtype=float)
        if f.shape != (self.n,) or not np.all(np.isfinite(f)):
            self.refused += 1
            log.warning(
                "thruster command refused",
                extra={"forces": len(cmd.forces_n), "thrusters": self.n, "source": cmd.source},
            )
            return None
        clipped = np.clip(f, self.f_min, self.f_max)
        if not np.array_equal(clipped, f):
            self.clipped += 1
            if not self._clip_logged:
                self._clip_logged = True
                log.warning(
                    "thruster command beyond the vehicle's limits: clipped (logged once per episode)",
                    extra={
                        "max_n": float(np.max(f)),
                        "min_n": float(np.min(f)),
                        "limits_n": [self.f_min, self.f_max],
                        "source": cmd.source,
                    },
                )
        return clipped


@dataclasses.dataclass(frozen=True, kw_only=True)
class MappingSettings:
    joystick_gain: float = 1.0  # ArduSub's JS_GAIN_DEFAULT on this vehicle (it scales every axis)
    acro_yaw_p: float = ardusub.ACRO_YAW_P  # ArduSub's ACRO_YAW_P: full yaw stick = 4500 cd/s * this
    yaw_rate_p: float = 1.0  # ArduSub's yaw rate loop: normalised yaw output per rad/s of rate error


class Mapper:
    """Per-thruster forces -> MANUAL_CONTROL for a mode, with the frame's per-axis limits."""

    def __init__(self, vehicle: VehicleParams, settings: MappingSettings) -> None:
        self.b = vehicle.allocation_matrix()
        self.limits = ardusub.axis_limits(vehicle)
        self.s = settings
        self.full_yaw_rate_radps = math.radians(ardusub.FULL_STICK_CD * settings.acro_yaw_p / 100.0)
        self.saturated = 0  # axes that asked for more than the range (clipped)

    def wrench(self, forces_n: np.ndarray) -> np.ndarray:
        """tau = B f in the body frame FRD: (X, Y, Z, K, M, N), N and N m."""
        return np.asarray(self.b @ forces_n)

    def to_manual_control(self, forces_n: np.ndarray, mode: str, yaw_rate_radps: float) -> ManualControl:
        tau = self.wrench(forces_n)
        g = self.s.joystick_gain
        lim = self.limits
        x = tau[0] / lim.surge_n / g
        y = tau[1] / lim.sway_n / g
        if mode == "MANUAL":
            z = -tau[2] / lim.heave_n / g  # FRD Z is down; ArduSub's z above 500 is up
            r = tau[5] / lim.yaw_nm / g
        else:
            z = 0.0  # the autopilot holds depth; a z off neutral would be a climb-rate request
            # ArduSub: yaw out = yaw_rate_p * (target - rate); the target that gives this torque.
            target = yaw_rate_radps + tau[5] / lim.yaw_nm / self.s.yaw_rate_p
            r = target / (self.full_yaw_rate_radps * g)
        vals = np.array([x, y, z, r])
        if np.any(np.abs(vals) > 1.0):
            self.saturated += 1
        vals = np.clip(vals, -1.0, 1.0)
        return ManualControl(
            x=int(round(vals[0] * 1000)),
            y=int(round(vals[1] * 1000)),
            z=int(round(ardusub.Z_NEUTRAL + vals[2] * 500)),
            r=int(round(vals[3] * 1000)),
        )


class OutputPolicy:
    """What the bridge sends each tick, from when its input (an accepted command) last arrived."""

    def __init__(self, input_timeout_s: float = 0.2, neutral_burst: int = 3) -> None:
        self.timeout_ns = int(input_timeout_s * NS)
        self.neutral_burst = neutral_burst
        self.last_input_ns: int | None = None
        self.command: ManualControl = NEUTRAL
        self._burst_left = 0
        self.state: Output = "off"
        self.stale_events = 0

    def on_command(self, mc: ManualControl, now_ns: int) -> None:
        self.command = mc
        self.last_input_ns = now_ns
        self._burst_left = self.neutral_burst

    def fresh(self, now_ns: int) -> bool:
        return self.last_input_ns is not None and now_ns - self.last_input_ns <= self.timeout_ns

    def tick(self, now_ns: int, alive: bool = True) -> ManualControl | None:
        """The MANUAL_CONTROL to send now, or None for silence.

        `alive`: the stack may command the vehicle now (armed for a mission, vehicle healthy);
        when it may not, a fresh input is replaced by neutral.
        """
        if self.fresh(now_ns):
            out = self.command if alive else NEUTRAL
            self.state = "active" if alive and not out.is_neutral() else "neutral"
            return out
        if self._burst_left > 0:
            # Input just went stale: thrust to zero at once rather than the vehicle holding the last
            # command until its own failsafe; then silence, so that failsafe acts.
            if self._burst_left == self.neutral_burst:
                self.stale_events += 1
                age = (now_ns - self.last_input_ns) / NS if self.last_input_ns is not None else None
                log.warning(
                    "thruster commands stale: neutral, then nothing (the vehicle's failsafe acts)",
                    extra={"age_s": age},
                )
            self._burst_left -= 1
            self.state = "neutral"
            return NEUTRAL
        self.state = "off"
        return None
