"""ArduSub's side of MAVLink, defined once for the vehicle bridge and the ArduSub emulator.

Facts from ArduSub's source (ArduPilot/ardupilot, ArduSub/joystick.cpp, mode_althold.cpp,
failsafe.cpp) and the MAVLink ardupilotmega dialect; the numbers themselves come from pymavlink
where it defines them, so nothing here re-spells a MAVLink enum.

- MANUAL_CONTROL (id 69): x forward, y lateral, r yaw in [-1000, 1000]; z vertical in [0, 1000]
  with 500 neutral (a legacy difference from the MAVLink spec's [-1000, 1000]). ArduSub turns
  them into RC overrides scaled by its joystick gain (JS_GAIN_DEFAULT, 0.5 out of the box):
  x, y, r -> 1500 + 0.4 * gain * value; z -> 1500 + 0.8 * gain * (z - 500), i.e. a normalised
  input of value / 1000 * gain (z: (z - 500) / 500 * gain).
- In MANUAL the normalised x, y, z, r are thrust on those axes (motor mixer, no stabilisation).
  In STABILIZE and ALT_HOLD roll and pitch are stabilised; x and y stay thrust; r becomes a yaw
  *rate* target (stick * ACRO_YAW_P, heading held when it is zero); in ALT_HOLD z becomes a climb
  rate (PILOT_SPEED_UP/DN) and depth is held when it is neutral.
- Modes are HEARTBEAT.custom_mode (SUB_MODE_*); set with MAV_CMD_DO_SET_MODE
  (param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = mode); arm with
  MAV_CMD_COMPONENT_ARM_DISARM; every command is answered by COMMAND_ACK.
- Frames: MAVLink's local frame is NED (m), the body frame FRD; ATTITUDE rates are body rates.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from shared.vehicle import VehicleParams

# The pymavlink dialect every MAVLink user of the project speaks (MAVLink 2 framing).
DIALECT = "ardupilotmega"

MODES: dict[str, int] = {
    name[len("SUB_MODE_") :]: int(value)
    for name, value in vars(mavlink).items()
    if name.startswith("SUB_MODE_") and name != "SUB_MODE_ENUM_END"
}
MODE_NAMES: dict[int, str] = {v: k for k, v in MODES.items()}
# Modes that need a position estimate (DVL, USBL, visual odometry): ArduSub refuses them without one.
POSITION_MODES = frozenset({"AUTO", "GUIDED", "CIRCLE", "POSHOLD"})

XYR_MIN, XYR_MAX = -1000, 1000
Z_MIN, Z_MAX, Z_NEUTRAL = 0, 1000, 500

# ArduSub's defaults that the bridge must agree with (set them on the vehicle or in config).
JS_GAIN_DEFAULT = 0.5  # ArduSub's out-of-the-box joystick gain; the local stack runs at 1.0
ACRO_YAW_P = 3.375  # full yaw stick = 4500 cd * ACRO_YAW_P per second (ArduSub/config.h)
FULL_STICK_CD = 4500.0
FS_PILOT_TIMEOUT_S = 3.0  # ArduSub's default pilot-input failsafe timeout
PILOT_SPEED_MPS = 0.5  # PILOT_SPEED_UP / PILOT_SPEED_DN default, 50 cm/s

SURFACE_PRESSURE_HPA = 1013.25

MESSAGE_IDS: dict[str, int] = {
    "HEARTBEAT": mavlink.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": mavlink.MAVLINK_MSG_ID_SYS_STATUS,
    "ATTITUDE": mavlink.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "VFR_HUD": mavlink.MAVLINK_MSG_ID_VFR_HUD,
    "SCALED_PRESSURE2": mavlink.MAVLINK_MSG_ID_SCALED_PRESSURE2,
    "STATUSTEXT": mavlink.MAVLINK_MSG_ID_STATUSTEXT,
}
MESSAGE_NAMES: dict[int, str] = {v: k for k, v in MESSAGE_IDS.items()}

RESULT_NAMES: dict[int, str] = {
    int(v): k[len("MAV_RESULT_") :]
    for k, v in vars(mavlink).items()
    if k.startswith("MAV_RESULT_") and k != "MAV_RESULT_ENUM_END"
}
COMMAND_NAMES: dict[int, str] = {
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM: "MAV_CMD_COMPONENT_ARM_DISARM",
    mavlink.MAV_CMD_DO_SET_MODE: "MAV_CMD_DO_SET_MODE",
    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: "MAV_CMD_SET_MESSAGE_INTERVAL",
}

# Failsafes ArduSub announces in STATUSTEXT (failsafe.cpp), by a word of the text.
FAILSAFE_WORDS: dict[str, str] = {
    "leak": "leak",
    "battery": "battery",
    "pressure": "internal_pressure",
    "temperature": "internal_temperature",
    "ekf": "ekf",
    "lost manual control": "pilot_input",
    "gcs": "gcs",
    "crash": "crash",
    "terrain": "terrain",
}


def mode_name(custom_mode: int) -> str:
    return MODE_NAMES.get(custom_mode, f"UNKNOWN({custom_mode})")


def failsafe_of(text: str) -> str | None:
    """The failsafe a STATUSTEXT announces, if any ("Leak Detected" -> "leak")."""
    t = text.lower()
    if "failsafe" not in t and "leak" not in t and "lost manual control" not in t:
        return None
    if "cleared" in t or "resolved" in t:
        return None
    for word, name in FAILSAFE_WORDS.items():
        if word in t:
            return name
    return "other"


def depth_from_pressure_m(
    press_abs_hpa: float, surface_hpa: float, water_density_kgpm3: float, gravity_mps2: float = 9.80665
) -> float:
    """Depth below the surface (m, positive down) from an absolute pressure (hPa), hydrostatic."""
    return (press_abs_hpa - surface_hpa) * 100.0 / (water_density_kgpm3 * gravity_mps2)


def pressure_at_depth_hpa(
    depth_m: float, surface_hpa: float, water_density_kgpm3: float, gravity_mps2: float = 9.80665
) -> float:
    return surface_hpa + max(0.0, depth_m) * water_density_kgpm3 * gravity_mps2 / 100.0


@dataclasses.dataclass(frozen=True)
class AxisLimits:
    """Largest force (N) / torque (N m) the frame gives on each MANUAL_CONTROL axis, both ways.

    Axes in the body frame FRD: surge X (forward), sway Y (starboard), heave Z (down), yaw N.
    The same value both ways (the smaller of forward and reverse), so a full-scale input is
    always reachable: that is the scale of one unit of normalised input.
    """

    surge_n: float
    sway_n: float
    heave_n: float
    yaw_nm: float

    def as_array(self) -> np.ndarray:
        return np.array([self.surge_n, self.sway_n, self.heave_n, self.yaw_nm])


AXES = (0, 1, 2, 5)  # wrench rows of X, Y, Z, N


def axis_limits(vehicle: VehicleParams) -> AxisLimits:
    """From the allocation matrix and the thruster limits of the vehicle file."""
    b = vehicle.allocation_matrix()
    out = []
    for row in AXES:
        coef = b[row]
        # Each thruster pushes the axis as far as its own limit allows, in each direction.
        pos = float(np.sum(np.maximum(coef * vehicle.thrust_max_n, coef * vehicle.thrust_min_n)))
        neg = float(np.sum(np.minimum(coef * vehicle.thrust_max_n, coef * vehicle.thrust_min_n)))
        out.append(min(pos, -neg))
    if not all(math.isfinite(v) and v > 0 for v in out):
        raise ValueError(f"vehicle {vehicle.name}: an axis has no thrust ({out})")
    return AxisLimits(*out)
