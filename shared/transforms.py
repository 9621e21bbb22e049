"""The coordinate frames that the outward-looking adapters (Foxglove, ROS 2, bags) agree on.

The project's own messages are NED (x north, y east, z down) with FRD body axes (u forward, v
starboard, w down). Foxglove's 3D panel and ROS tools expect a z-up world and FLU bodies (ROS
REP 103), so every adapter converts here, once, and names its frames from here:

    world (ENU: x east, y north, z up)
      {v}/base_link (FLU: x forward, y left, z up; the vehicle, from nav/state)
        {v}/camera    (optical: z forward, x right, y down; images carry this frame_id)
        {v}/sonar     (FLU at the sonar head; only when a sonar is mounted)

Frame ids never change during a mission (no frame numbers in them). Quaternions are (x, y, z, w).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

from shared.config import ConfigError

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w

WORLD_FRAME = "world"
IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)
_H = math.sqrt(0.5)
# The NED frame as seen from ENU: x_ned = y_enu, y_ned = x_enu, z_ned = -z_enu.
Q_ENU_NED: Quat = (_H, _H, 0.0, 0.0)
# An FLU body as seen from its FRD twin: half a turn about x.
Q_FRD_FLU: Quat = (1.0, 0.0, 0.0, 0.0)
# A camera's optical frame as seen from an FLU body looking along its x axis (REP 103's *_optical).
Q_FLU_OPTICAL: Quat = (-0.5, 0.5, -0.5, 0.5)


def base_frame(vehicle: str) -> str:
    return f"{vehicle}/base_link"


def camera_frame(vehicle: str) -> str:
    return f"{vehicle}/camera"


def sonar_frame(vehicle: str) -> str:
    return f"{vehicle}/sonar"


@dataclasses.dataclass(frozen=True, kw_only=True)
class Transform:
    """The pose of `child` in `parent`: a point p in child is R p + t in parent."""

    parent: str
    child: str
    translation: Vec3
    rotation: Quat


@dataclasses.dataclass(frozen=True, kw_only=True)
class Mount:
    """A sensor fixed on the vehicle. `position_frd_m` is in the body frame of the vehicle file (FRD)."""

    frame: str
    position_frd_m: Vec3
    optical: bool = False  # a camera: its frame follows the optical convention

    def transform(self, vehicle: str) -> Transform:
        return Transform(
            parent=base_frame(vehicle),
            child=self.frame,
            translation=frd_to_flu(self.position_frd_m),
            rotation=Q_FLU_OPTICAL if self.optical else IDENTITY,
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class SensorMounts:
    """Where the sensors sit on the vehicle (body FRD, m): nested in every adapter's config."""

    camera_position_m: Vec3 = (0.2, 0.0, 0.0)  # as the camera renders it
    sonar_position_m: tuple[float, ...] = ()  # the sonar head; () = no sonar mounted (no frame)

    def __post_init__(self) -> None:
        if len(self.sonar_position_m) not in (0, 3):
            raise ConfigError("sonar_position_m: [] or [x, y, z]")

    def mounts(self, vehicle: str) -> tuple[Mount, ...]:
        sonar = self.sonar_position_m
        return sensor_mounts(
            vehicle, self.camera_position_m, (sonar[0], sonar[1], sonar[2]) if sonar else None
        )


def sensor_mounts(vehicle: str, camera_frd_m: Vec3, sonar_frd_m: Vec3 | None = None) -> tuple[Mount, ...]:
    """The vehicle's sensors: the forward camera and, once one is mounted, the sonar head."""
    mounts = [Mount(frame=camera_frame(vehicle), position_frd_m=camera_frd_m, optical=True)]
    if sonar_frd_m is not None:
        mounts.append(Mount(frame=sonar_frame(vehicle), position_frd_m=sonar_frd_m))
    return tuple(mounts)


def ned_to_enu(v: Sequence[float]) -> Vec3:
    return (float(v[1]), float(v[0]), -float(v[2]))


def frd_to_flu(v: Sequence[float]) -> Vec3:
    """A body vector (or an axial vector such as a torque or a rate) from FRD to FLU axes."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def quat_mul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_from_euler(roll: float, pitch: float, yaw: float) -> Quat:
    """ZYX (yaw, then pitch, then roll) Euler angles, as the simulator's, to a quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def yaw_quat(yaw: float) -> Quat:
    """A rotation about z (in whatever frame the caller works in)."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def body_pose(position_ned_m: Sequence[float], euler_rad: Sequence[float]) -> tuple[Vec3, Quat]:
    """The vehicle's pose in `world` (ENU) with FLU body axes, from a NED position and FRD Euler angles."""
    q_ned_frd = quat_from_euler(float(euler_rad[0]), float(euler_rad[1]), float(euler_rad[2]))
    return ned_to_enu(position_ned_m), quat_mul(quat_mul(Q_ENU_NED, q_ned_frd), Q_FRD_FLU)


def ned_yaw_to_enu(yaw_ned_rad: float) -> float:
    """A heading measured from north, clockwise (NED yaw), as an angle from east, counter-clockwise."""
    return math.pi / 2 - yaw_ned_rad
