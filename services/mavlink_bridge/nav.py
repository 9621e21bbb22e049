"""Autopilot telemetry -> NavState (no I/O). Frames are said at every step.

Inputs (pymavlink messages, or anything with the same fields):
- ATTITUDE: roll, pitch, yaw (rad, NED <- body FRD, ZYX Euler), rollspeed/pitchspeed/yawspeed
  (rad/s, body FRD: p, q, r).
- LOCAL_POSITION_NED: x, y, z (m, local NED from the EKF origin), vx, vy, vz (m/s, NED). Only
  with a position source (DVL, USBL, visual odometry); without one the position is (0, 0, depth)
  and the velocity zero, and the VehicleStatus says `position_source = false`.
- SCALED_PRESSURE2 (the external depth sensor on a BlueROV2): press_abs (hPa) -> depth (m, down)
  with the hydrostatic law; else VFR_HUD.alt (m, up: depth = -alt); else LOCAL_POSITION_NED.z.
Outputs: NavState with position NED, Euler angles, body velocity u, v, w = R^T v_ned (FRD), body
rates, and accelerations by differencing consecutive samples on the autopilot's own clock
(time_boot_ms), which the MPC's drag estimator needs; `seq` counts the states published.
A state is produced on each primary sample (LOCAL_POSITION_NED with a position source, else
ATTITUDE), from the newest of the others.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from shared import ardusub
from shared.messages import NavState

Vec3 = tuple[float, float, float]


def rotation_ned_from_body(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _t3(a: np.ndarray | tuple[float, ...]) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))


def _finite(*vals: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals)


@dataclasses.dataclass(frozen=True, kw_only=True)
class NavSettings:
    water_density_kgpm3: float = 1000.0
    surface_pressure_hpa: float = ardusub.SURFACE_PRESSURE_HPA
    accel_limit_mps2: float = 50.0  # a differenced acceleration beyond this is a glitch: reported as 0
    max_sample_gap_s: float = 0.5  # a gap longer than this restarts the differencing


class NavEstimator:
    """Keeps the newest of each telemetry message; `update` returns a NavState on a primary sample."""

    def __init__(self, settings: NavSettings, position_source: bool = True) -> None:
        self.s = settings
        self.position_source = position_source
        self.attitude: Any = None
        self.local: Any = None
        self.depth_m: float | None = None
        self.depth_from = ""
        self.seq = -1
        self.rejected = 0
        self._prev: tuple[float, np.ndarray, np.ndarray] | None = None  # (t_s, nu_lin, nu_ang)
        self._acc = (np.zeros(3), np.zeros(3))

    def update(self, msg: Any, stamp_ns: int) -> NavState | None:
        """Feed one telemetry message (stamped on the bridge's clock); a NavState when one is due."""
        kind = msg.get_type()
        if kind == "ATTITUDE":
            if not _finite(msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed):
                self.rejected += 1
                return None
            self.attitude = msg
            return None if self.position_source else self._state(stamp_ns, msg.time_boot_ms)
        if kind == "LOCAL_POSITION_NED":
            if not _finite(msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
                self.rejected += 1
                return None
            self.local = msg
            self.position_source = True
            return self._state(stamp_ns, msg.time_boot_ms)
        if kind == "SCALED_PRESSURE2":
            if _finite(msg.press_abs) and msg.press_abs > 0:
                self.depth_m = ardusub.depth_from_pressure_m(
                    msg.press_abs, self.s.surface_pressure_hpa, self.s.water_density_kgpm3
                )
                self.depth_from = "SCALED_PRESSURE2"
            return None
        if kind == "VFR_HUD" and self.depth_from != "SCALED_PRESSURE2" and _finite(msg.alt):
            self.depth_m = -float(msg.alt)
            self.depth_from = "VFR_HUD"
        return None

    def _state(self, stamp_ns: int, time_boot_ms: int) -> NavState | None:
        att = self.attitude
        if att is None:
            return None
        euler = (float(att.roll), float(att.pitch), float(att.yaw))
        rates = np.array([att.rollspeed, att.pitchspeed, att.yawspeed], dtype=float)  # body FRD
        if self.local is not None:
            pos = np.array([self.local.x, self.local.y, self.local.z], dtype=float)  # NED
            v_ned = np.array([self.local.vx, self.local.vy, self.local.vz], dtype=float)
        else:
            pos = np.array([0.0, 0.0, self.depth_m or 0.0])
            v_ned = np.zeros(3)
        nu = rotation_ned_from_body(*euler).T @ v_ned  # NED -> body FRD
        depth = self.depth_m if self.depth_m is not None else float(pos[2])
        t_s = time_boot_ms / 1000.0
        if self._prev is not None and 0 < t_s - self._prev[0] <= self.s.max_sample_gap_s:
            dt = t_s - self._prev[0]
            acc, ang = (nu - self._prev[1]) / dt, (rates - self._prev[2]) / dt
            lim = self.s.accel_limit_mps2
            self._acc = (np.where(np.abs(acc) <= lim, acc, 0.0), np.where(np.abs(ang) <= lim, ang, 0.0))
        elif self._prev is None or t_s != self._prev[0]:
            self._acc = (np.zeros(3), np.zeros(3))
        self._prev = (t_s, nu, rates)
        self.seq += 1
        return NavState(
            stamp_ns=stamp_ns,
            seq=self.seq,
            position_ned_m=_t3(pos),
            euler_rad=euler,
            velocity_body_mps=_t3(nu),
            angular_velocity_body_radps=_t3(rates),
            acceleration_body_mps2=_t3(self._acc[0]),
            angular_acceleration_body_radps2=_t3(self._acc[1]),
            depth_m=float(depth),
        )
