"""An ArduSub autopilot in miniature for tests (no I/O): MAVLink messages in, MAVLink messages out.

`ArduSubEmulator` is fed decoded pymavlink messages with the time they arrived (`handle`) and
advanced on a clock the caller owns (`advance`); it answers with pymavlink message objects for the
caller to send. Behind it is the project's own 6-DOF simulator (services/sim), so a mission can run
through MAVLink with the same physics as the native simulator.

What it reproduces of ArduSub (see shared/ardusub.py for the sources):
- HEARTBEAT at 1 Hz as MAV_TYPE_SUBMARINE / MAV_AUTOPILOT_ARDUPILOTMEGA, mode in custom_mode,
  armed flag in base_mode, system_status CRITICAL while a failsafe is active; boots in MANUAL.
- COMMAND_LONG: arming / disarming, DO_SET_MODE and SET_MESSAGE_INTERVAL, each answered by a
  COMMAND_ACK; refusals (arming checks, a failsafe, a mode that needs a position source, an
  unknown mode or message) are FAILED / DENIED / UNSUPPORTED, with a STATUSTEXT saying why.
- MANUAL_CONTROL: x, y, r in [-1000, 1000], z in [0, 1000] with 500 neutral, scaled by the
  joystick gain. MANUAL: pass-through thrust on X, Y, Z, N. STABILIZE / ALT_HOLD: roll, pitch
  and depth held by the simulator's autopilot; x, y thrust; r a yaw-rate target tracked by a
  P rate loop (heading held 250 ms after r returns to 0); z a climb rate moving the held depth.
  (STABILIZE is emulated as ALT_HOLD for depth: the simplification is the emulator's, not ArduSub's.)
- Pilot-input failsafe: no MANUAL_CONTROL for `pilot_timeout_s` while armed -> neutral input
  (or disarm), "Lost manual control" once; input that comes back clears it.
- Telemetry at the requested intervals: ATTITUDE, LOCAL_POSITION_NED (with a position source),
  SCALED_PRESSURE2 (depth), VFR_HUD, SYS_STATUS (battery); STATUSTEXT on events.
Disarmed, the thrusters are off whatever the input.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from typing import Any, Literal

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from services.sim.simulator import Simulator
from shared import ardusub
from shared.scenario import Scenario
from shared.vehicle import VehicleParams

log = logging.getLogger("uvla.ardusub_emu.autopilot")

NS = 1_000_000_000
PilotFailsafe = Literal["neutral", "disarm"]

# Default stream intervals before anyone asks (ArduSub's SRn_* defaults are a few Hz).
DEFAULT_INTERVALS_S: dict[str, float] = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "ATTITUDE": 0.25,
    "LOCAL_POSITION_NED": 0.25,
    "VFR_HUD": 0.25,
    "SCALED_PRESSURE2": 0.25,
}
HEADING_HOLD_DELAY_S = 0.25  # ArduSub: 250 ms to slow down before the heading is held
HEADING_P = 2.0  # rad/s of yaw-rate target per rad of heading error while the heading is held
FAILSAFE_TEXTS: dict[str, str] = {
    "leak": "Leak Detected",
    "battery": "Battery Failsafe",
    "internal_pressure": "Internal pressure critical!",
    "ekf": "EKF Failsafe",
}


@dataclasses.dataclass(frozen=True, kw_only=True)
class AutopilotSettings:
    """What the emulated flight controller is configured with (ArduSub's parameters, by meaning)."""

    system_id: int = 1
    component_id: int = 1
    start_mode: str = "MANUAL"  # ArduSub boots in MANUAL (joystick.cpp init_joystick)
    refuse_arming: str = ""  # non-empty: every arming request fails with this PreArm reason
    failsafe: str = ""  # "", or one of FAILSAFE_TEXTS: reported from the start (and arming refused)
    position_source: bool = True  # LOCAL_POSITION_NED (a DVL / USBL on the real vehicle)
    pilot_timeout_s: float = ardusub.FS_PILOT_TIMEOUT_S  # FS_PILOT_TIMEOUT
    pilot_failsafe: PilotFailsafe = "neutral"  # FS_PILOT_INPUT: 1 neutral, 2 disarm
    joystick_gain: float = 1.0  # JS_GAIN_DEFAULT (ArduSub ships 0.5)
    acro_yaw_p: float = ardusub.ACRO_YAW_P
    yaw_rate_p: float = 1.0  # P rate loop: normalised yaw output per rad/s of rate error
    pilot_speed_mps: float = ardusub.PILOT_SPEED_MPS  # PILOT_SPEED_UP / _DN
    water_density_kgpm3: float = 1000.0
    surface_pressure_hpa: float = ardusub.SURFACE_PRESSURE_HPA
    battery_full_v: float = 16.8
    battery_empty_v: float = 13.2
    battery_capacity_wh: float = 266.0  # a BlueROV2 battery (18 Ah at 14.8 V)
    # A test fixture, not ArduSub: the vehicle waits at its start pose until armed (on a bench, or
    # trimmed neutral), so a mission starts where the native simulator starts it.
    hold_while_disarmed: bool = True

    def validate(self) -> None:
        if self.start_mode not in ardusub.MODES:
            raise ValueError(
                f"start_mode: {self.start_mode!r} is not an ArduSub mode ({', '.join(ardusub.MODES)})"
            )
        if self.failsafe and self.failsafe not in FAILSAFE_TEXTS:
            raise ValueError(f"failsafe: {self.failsafe!r} is not one of {sorted(FAILSAFE_TEXTS)}")
        if not 0.1 <= self.pilot_timeout_s <= 30.0:
            raise ValueError("pilot_timeout_s: must be in [0.1, 30] s (ArduSub: 0.1 to 3)")
        if not 0.1 <= self.joystick_gain <= 1.0:
            raise ValueError("joystick_gain: must be in [0.1, 1] (ArduSub clamps it there)")
        if not (self.yaw_rate_p > 0 and self.acro_yaw_p > 0 and self.pilot_speed_mps > 0):
            raise ValueError("yaw_rate_p, acro_yaw_p, pilot_speed_mps: must be > 0")
        if not 1 <= self.system_id <= 255 or not 0 <= self.component_id <= 255:
            raise ValueError("system_id in [1, 255], component_id in [0, 255]")


@dataclasses.dataclass
class PilotInput:
    """The last MANUAL_CONTROL, as ArduSub reads it (clipped to its ranges)."""

    x: int = 0
    y: int = 0
    z: int = ardusub.Z_NEUTRAL
    r: int = 0
    received_ns: int | None = None

    def neutral(self) -> bool:
        return self.x == 0 and self.y == 0 and self.z == ardusub.Z_NEUTRAL and self.r == 0


def _clip(v: int, lo: int, hi: int) -> int:
    return max(lo, min(hi, int(v)))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class ArduSubEmulator:
    """The emulated autopilot and vehicle. Times are ns on the caller's clock."""

    def __init__(
        self,
        settings: AutopilotSettings,
        vehicle: VehicleParams,
        scenario: Scenario,
        seed: int | None,
        *,
        period_s: float = 0.02,
        internal_dt_s: float = 0.005,
        now_ns: int = 0,
    ) -> None:
        settings.validate()
        self.s = settings
        self.sim = Simulator(vehicle, internal_dt_s=internal_dt_s, autopilot=True)
        self.state = self.sim.reset(scenario, seed)
        self.period_s = period_s
        self.period_ns = int(round(period_s * NS))
        self.limits = ardusub.axis_limits(vehicle).as_array()  # X, Y, Z, N
        b = vehicle.allocation_matrix()
        self._mix = np.linalg.pinv(b[list(ardusub.AXES)])  # the motor mixer: (X, Y, Z, N) -> forces
        self.mode = ardusub.MODES[settings.start_mode]
        self.armed = False
        self.pilot = PilotInput()
        self.pilot_failsafe = False
        self.failsafes: set[str] = {settings.failsafe} if settings.failsafe else set()
        self.boot_ns = now_ns
        self.next_step_ns = now_ns + self.period_ns
        self.intervals_ns = {k: int(v * NS) for k, v in DEFAULT_INTERVALS_S.items()}
        self.next_send_ns: dict[str, int] = {k: now_ns for k in self.intervals_ns}
        self.depth_target_m = self.sim.depth_ref_m
        self.heading_hold: float | None = None
        self.last_yaw_input_ns = now_ns
        self.energy_wh = 0.0
        self.applied = np.zeros(4)  # the normalised (X, Y, Z, N) thrust input used in the last step
        self.out: list[Any] = []
        self.clipped_inputs = 0
        self.ignored_inputs = 0
        self.steps = 0
        self.neutral_since_ns: int | None = now_ns  # since when the pilot input in use is neutral
        if self.failsafes:
            self._text(mavlink.MAV_SEVERITY_CRITICAL, FAILSAFE_TEXTS[settings.failsafe])

    # --- inputs -------------------------------------------------------------------------------

    def handle(self, msg: Any, now_ns: int) -> list[Any]:
        """One message from the ground station / companion; returns what to send back."""
        kind = msg.get_type()
        handler: Callable[[Any, int], None] | None = {
            "MANUAL_CONTROL": self._manual_control,
            "COMMAND_LONG": self._command_long,
            "SET_MODE": self._set_mode_msg,
        }.get(kind)
        if handler is not None:
            handler(msg, now_ns)
        return self.take_out()

    def _manual_control(self, m: Any, now_ns: int) -> None:
        if m.target not in (0, self.s.system_id):
            self.ignored_inputs += 1
            return
        x, y, r = (_clip(v, ardusub.XYR_MIN, ardusub.XYR_MAX) for v in (m.x, m.y, m.r))
        z = _clip(m.z, ardusub.Z_MIN, ardusub.Z_MAX)
        if (x, y, z, r) != (m.x, m.y, m.z, m.r):
            self.clipped_inputs += 1
        self.pilot = PilotInput(x, y, z, r, now_ns)
        if self.pilot_failsafe:
            self.pilot_failsafe = False
            self.failsafes.discard("pilot_input")
            self._text(mavlink.MAV_SEVERITY_INFO, "Manual control regained")

    def _ack(self, command: int, result: int) -> None:
        self.out.append(mavlink.MAVLink_command_ack_message(command, result, 0, 0, 0, 0))

    def _text(self, severity: int, text: str) -> None:
        self.out.append(mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    def _command_long(self, m: Any, now_ns: int) -> None:
        if m.target_system not in (0, self.s.system_id):
            return
        cmd = m.command
        if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self._ack(cmd, self._arm(m.param1 > 0.5))
        elif cmd == mavlink.MAV_CMD_DO_SET_MODE:
            if not int(m.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED)
            else:
                self._ack(cmd, self._set_mode(int(m.param2)))
        elif cmd == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(cmd, self._set_interval(int(m.param1), m.param2, now_ns))
        else:
            self._ack(cmd, mavlink.MAV_RESULT_UNSUPPORTED)

    def _set_mode_msg(self, m: Any, now_ns: int) -> None:
        if m.target_system == self.s.system_id and m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self._ack(mavlink.MAV_CMD_DO_SET_MODE, self._set_mode(int(m.custom_mode)))

    def _arm(self, arm: bool) -> int:
        if not arm:
            if self.armed:
                self.armed = False
                self._text(mavlink.MAV_SEVERITY_INFO, "Disarming motors")
            return mavlink.MAV_RESULT_ACCEPTED
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED
        reason = self.s.refuse_arming or (
            f"{sorted(self.failsafes)[0]} failsafe active" if self.failsafes else ""
        )
        if reason:
            self._text(mavlink.MAV_SEVERITY_CRITICAL, f"PreArm: {reason}")
            return mavlink.MAV_RESULT_FAILED
        self.armed = True
        self.depth_target_m = self.state.position_m[2]
        self.heading_hold = None
        self._text(mavlink.MAV_SEVERITY_INFO, "Arming motors")
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode(self, mode: int) -> int:
        name = ardusub.MODE_NAMES.get(mode)
        if name is None or name in ("MOTORDETECT", "SURFTRAK", "ACRO"):
            return mavlink.MAV_RESULT_FAILED
        if name in ardusub.POSITION_MODES and not self.s.position_source:
            self._text(mavlink.MAV_SEVERITY_WARNING, f"{name} requires position")
            return mavlink.MAV_RESULT_FAILED
        if mode != self.mode:
            self.mode = mode
            self.depth_target_m = self.state.position_m[2]
            self.heading_hold = None
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_interval(self, msg_id: int, interval_us: float, now_ns: int) -> int:
        name = ardusub.MESSAGE_NAMES.get(msg_id)
        if name is None or name == "STATUSTEXT":
            return mavlink.MAV_RESULT_DENIED
        if name == "LOCAL_POSITION_NED" and not self.s.position_source:
            return mavlink.MAV_RESULT_DENIED
        if interval_us == 0:
            self.intervals_ns[name] = int(DEFAULT_INTERVALS_S[name] * NS)
        elif interval_us < 0:
            self.intervals_ns.pop(name, None)  # -1: stop sending it
        else:
            self.intervals_ns[name] = max(int(interval_us * 1000), 1_000_000)  # at most 1 kHz
        self.next_send_ns[name] = now_ns
        return mavlink.MAV_RESULT_ACCEPTED

    # --- time ---------------------------------------------------------------------------------

    def advance(self, now_ns: int, max_steps: int = 5) -> list[Any]:
        """Integrate every period due by `now_ns` (at most `max_steps`: real time that was lost
        stays lost rather than bursting), then emit the telemetry that is due."""
        n = 0
        while now_ns >= self.next_step_ns and n < max_steps:
            self._step(self.next_step_ns)
            self.next_step_ns += self.period_ns
            n += 1
        if now_ns >= self.next_step_ns:
            self.next_step_ns = now_ns + self.period_ns
        self._telemetry(now_ns)
        return self.take_out()

    def time_to_next_ns(self, now_ns: int) -> int:
        due = [self.next_step_ns, *(self.next_send_ns[k] for k in self.intervals_ns)]
        return max(0, min(due) - now_ns)

    def _input_now(self, now_ns: int) -> PilotInput:
        p = self.pilot
        stale = p.received_ns is None or now_ns - p.received_ns > int(self.s.pilot_timeout_s * NS)
        if self.armed and stale and p.received_ns is not None and not self.pilot_failsafe:
            self.pilot_failsafe = True
            self.failsafes.add("pilot_input")
            self._text(mavlink.MAV_SEVERITY_CRITICAL, "Lost manual control")
            log.warning("pilot input failsafe", extra={"age_s": round((now_ns - p.received_ns) / NS, 3)})
            if self.s.pilot_failsafe == "disarm":
                self.armed = False
        return PilotInput() if stale else p

    def _step(self, t_ns: int) -> None:
        p = self._input_now(t_ns)
        g = self.s.joystick_gain
        u = np.array([p.x / 1000.0, p.y / 1000.0, (p.z - ardusub.Z_NEUTRAL) / 500.0, p.r / 1000.0]) * g
        name = ardusub.mode_name(self.mode)
        yaw_rate = self.state.angular_velocity_body_radps[2]
        if not self.armed:
            thrust = np.zeros(4)
            self.sim.autopilot = False
        elif name == "MANUAL":
            thrust = np.array([u[0], u[1], -u[2], u[3]])  # z up is -Z in FRD
            self.sim.autopilot = False
        else:
            self.sim.autopilot = True
            # Throttle is a climb rate: the held depth moves (up is shallower).
            self.depth_target_m -= u[2] * self.s.pilot_speed_mps * self.period_s
            self.depth_target_m = max(0.0, self.depth_target_m)
            self.sim.depth_ref_m = self.depth_target_m
            thrust = np.array([u[0], u[1], 0.0, self._yaw_output(u[3], yaw_rate, t_ns)])
        thrust = np.clip(thrust, -1.0, 1.0)
        self.applied = thrust
        if p.neutral():
            self.neutral_since_ns = self.neutral_since_ns or t_ns
        else:
            self.neutral_since_ns = None
        if not self.armed and self.s.hold_while_disarmed:
            return
        forces = self._mix @ (thrust * self.limits) if self.armed else np.zeros(self.sim.dyn.n)
        self.state = self.sim.step(forces, self.period_s)
        self.steps += 1
        power_w = float(np.sum(np.abs(self.sim.last_command) ** 1.5)) * 390.0 / 51.5**1.5
        self.energy_wh += power_w * self.period_s / 3600.0

    def _yaw_output(self, stick: float, yaw_rate: float, t_ns: int) -> float:
        """STABILIZE / ALT_HOLD yaw: stick -> rate target (heading hold at zero) -> P rate loop."""
        yaw = self.state.euler_rad[2]
        if stick != 0.0:
            target = stick * math.radians(ardusub.FULL_STICK_CD * self.s.acro_yaw_p / 100.0)
            self.last_yaw_input_ns = t_ns
            self.heading_hold = None
        elif t_ns - self.last_yaw_input_ns < int(HEADING_HOLD_DELAY_S * NS):
            target = 0.0
        else:
            if self.heading_hold is None:
                self.heading_hold = yaw
            target = HEADING_P * _wrap(self.heading_hold - yaw)
        return float(np.clip(self.s.yaw_rate_p * (target - yaw_rate), -1.0, 1.0))

    # --- outputs ------------------------------------------------------------------------------

    def take_out(self) -> list[Any]:
        out, self.out = self.out, []
        return out

    def time_boot_ms(self, now_ns: int) -> int:
        return max(0, (now_ns - self.boot_ns) // 1_000_000) & 0xFFFFFFFF

    def heartbeat(self) -> Any:
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if ardusub.mode_name(self.mode) != "MANUAL":
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if self.failsafes:
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_SUBMARINE, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode, status, 3
        )

    def _message(self, name: str, now_ns: int) -> Any | None:
        st = self.state
        t_ms = self.time_boot_ms(now_ns)
        if name == "HEARTBEAT":
            return self.heartbeat()
        if name == "ATTITUDE":
            (roll, pitch, yaw), (p, q, r) = st.euler_rad, st.angular_velocity_body_radps
            return mavlink.MAVLink_attitude_message(t_ms, roll, pitch, yaw, p, q, r)
        if name == "LOCAL_POSITION_NED":
            if not self.s.position_source:
                return None
            v_ned = self.velocity_ned()
            x, y, z = st.position_m
            return mavlink.MAVLink_local_position_ned_message(t_ms, x, y, z, *(float(v) for v in v_ned))
        if name == "SCALED_PRESSURE2":
            press = ardusub.pressure_at_depth_hpa(
                st.position_m[2], self.s.surface_pressure_hpa, self.s.water_density_kgpm3
            )
            return mavlink.MAVLink_scaled_pressure2_message(
                t_ms, press, press - self.s.surface_pressure_hpa, 1500, 0
            )
        if name == "VFR_HUD":
            v_ned = self.velocity_ned()
            heading = int(math.degrees(st.euler_rad[2])) % 360
            throttle = int(abs(self.applied[2]) * 100)
            return mavlink.MAVLink_vfr_hud_message(
                float(np.hypot(v_ned[0], v_ned[1])),
                float(np.hypot(v_ned[0], v_ned[1])),
                heading,
                throttle,
                -st.position_m[2],
                float(-v_ned[2]),
            )
        if name == "SYS_STATUS":
            v, pct = self.battery()
            sensors = mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            health = 0 if "ekf" in self.failsafes else sensors
            return mavlink.MAVLink_sys_status_message(
                sensors, sensors, health, 100, int(v * 1000), -1, int(pct), 0, 0, 0, 0, 0, 0, 0, 0, 0
            )
        return None

    def _telemetry(self, now_ns: int) -> None:
        for name, interval in self.intervals_ns.items():
            if now_ns < self.next_send_ns.get(name, 0):
                continue
            # The next one an interval after this one was due (a steady rate, not drifting).
            due = self.next_send_ns.get(name, now_ns)
            self.next_send_ns[name] = max(due + interval, now_ns - interval)
            msg = self._message(name, now_ns)
            if msg is not None:
                self.out.append(msg)
        if self.failsafes - {"pilot_input"} and now_ns >= self.next_send_ns.get("_failsafe_text", 0):
            self.next_send_ns["_failsafe_text"] = now_ns + NS  # ArduSub repeats its failsafe warnings
            name = sorted(self.failsafes - {"pilot_input"})[0]
            self._text(mavlink.MAV_SEVERITY_CRITICAL, FAILSAFE_TEXTS.get(name, f"{name} failsafe"))

    def velocity_ned(self) -> np.ndarray:
        roll, pitch, yaw = self.state.euler_rad
        return rotation_ned_from_body(roll, pitch, yaw) @ np.asarray(self.state.velocity_body_mps)

    def battery(self) -> tuple[float, float]:
        s = self.s
        left = max(0.0, 1.0 - self.energy_wh / s.battery_capacity_wh)
        return s.battery_empty_v + (s.battery_full_v - s.battery_empty_v) * left, 100.0 * left


def rotation_ned_from_body(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX Euler angles -> the body (FRD) to NED rotation."""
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
