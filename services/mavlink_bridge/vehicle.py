"""What the bridge knows of the autopilot, and how it asks things of it (no I/O).

- `VehicleMonitor`: HEARTBEAT (type, autopilot, mode, armed, system status), SYS_STATUS
  (battery), STATUSTEXT (failsafes by name), and the link's age (any message counts).
- `Commands`: COMMAND_LONGs waiting for their COMMAND_ACK, with retries and a timeout; every
  refusal becomes a clear error text ("MAV_CMD_COMPONENT_ARM_DISARM refused: FAILED ...").
- `Preflight`: what a mission needs before the stack may drive: no failsafe, the mission mode
  (set it if configured, else refuse), armed (arm only with `arm = "on_mission"`).
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any, Literal

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from shared import ardusub

log = logging.getLogger("uvla.mavlink_bridge.vehicle")

NS = 1_000_000_000
ArmPolicy = Literal["never", "on_mission"]


class VehicleMonitor:
    def __init__(self, target_system: int = 0) -> None:
        self.target_system = target_system  # 0: the first autopilot heard
        self.target_component = 1
        self.heartbeats = 0
        self.mav_type = -1
        self.autopilot = -1
        self.custom_mode = -1
        self.armed = False
        self.system_status = -1
        self.named_failsafes: set[str] = set()
        self.voltage_v = -1.0
        self.remaining_pct = -1.0
        self.last_text = ""
        self.last_rx_ns: int | None = None
        self.position_seen = False

    def accepts(self, msg: Any) -> bool:
        """Is this message from the vehicle we follow? (the first autopilot heard, or the configured one)."""
        src = msg.get_srcSystem()
        if self.target_system == 0:
            if msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.target_system, self.target_component = src, msg.get_srcComponent()
                return True
            return False
        return bool(src == self.target_system)

    def update(self, msg: Any, now_ns: int) -> None:
        self.last_rx_ns = now_ns
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return  # another GCS on the same router
            self.heartbeats += 1
            self.mav_type, self.autopilot = msg.type, msg.autopilot
            self.custom_mode = msg.custom_mode
            self.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.system_status = msg.system_status
            if not self.critical():
                self.named_failsafes.clear()
        elif kind == "SYS_STATUS":
            self.voltage_v = msg.voltage_battery / 1000.0 if msg.voltage_battery not in (0, 65535) else -1.0
            self.remaining_pct = float(msg.battery_remaining) if 0 <= msg.battery_remaining <= 100 else -1.0
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            self.last_text = text.rstrip("\x00")[:256]
            fs = ardusub.failsafe_of(self.last_text)
            if fs is not None:
                self.named_failsafes.add(fs)
        elif kind == "LOCAL_POSITION_NED":
            self.position_seen = True

    def critical(self) -> bool:
        return self.system_status in (mavlink.MAV_STATE_CRITICAL, mavlink.MAV_STATE_EMERGENCY)

    def failsafes(self) -> list[str]:
        """Active failsafes: named by STATUSTEXT while the vehicle reports CRITICAL/EMERGENCY."""
        if not self.critical():
            return sorted(self.named_failsafes & {"pilot_input"}) if self.named_failsafes else []
        return sorted(self.named_failsafes) or ["vehicle_critical"]

    @property
    def mode(self) -> str:
        return "" if self.custom_mode < 0 else ardusub.mode_name(self.custom_mode)

    def link_age_s(self, now_ns: int) -> float:
        return -1.0 if self.last_rx_ns is None else max(0.0, (now_ns - self.last_rx_ns) / NS)

    def identity_error(self) -> str:
        """Why this is not a vehicle the bridge drives ('' if it is an ArduSub submarine)."""
        if self.mav_type != mavlink.MAV_TYPE_SUBMARINE:
            return f"the autopilot reports MAV_TYPE {self.mav_type}, not MAV_TYPE_SUBMARINE: not an ArduSub vehicle"
        if self.autopilot != mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return f"the autopilot is MAV_AUTOPILOT {self.autopilot}, not ArduPilot: ArduSub's modes would not apply"
        return ""


@dataclasses.dataclass
class Pending:
    command: int
    params: tuple[float, ...]
    sent_ns: int
    tries: int = 1


@dataclasses.dataclass(frozen=True)
class AckResult:
    command: int
    result: int  # MAV_RESULT, or -1 for no answer
    what: str

    @property
    def ok(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED

    def error(self) -> str:
        name = ardusub.COMMAND_NAMES.get(self.command, f"command {self.command}")
        if self.result < 0:
            return f"{name} ({self.what}): no COMMAND_ACK from the vehicle"
        return f"{name} ({self.what}) refused: {ardusub.RESULT_NAMES.get(self.result, self.result)}"


class Commands:
    """COMMAND_LONG bookkeeping; the caller sends what `command`/`poll` return."""

    def __init__(self, timeout_s: float = 1.5, retries: int = 2) -> None:
        self.timeout_ns = int(timeout_s * NS)
        self.retries = retries
        self.pending: dict[int, Pending] = {}
        self.what: dict[int, str] = {}
        self.results: list[AckResult] = []

    def command(
        self, monitor: VehicleMonitor, command: int, params: tuple[float, ...], what: str, now_ns: int
    ) -> Any:
        p = (tuple(params) + (0.0,) * 7)[:7]
        self.pending[command] = Pending(command, p, now_ns)
        self.what[command] = what
        return _command_long(monitor, command, p, 0)

    def on_ack(self, msg: Any) -> AckResult | None:
        if msg.command not in self.pending or msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            return None
        del self.pending[msg.command]
        r = AckResult(msg.command, msg.result, self.what.get(msg.command, ""))
        self.results.append(r)
        return r

    def poll(self, monitor: VehicleMonitor, now_ns: int) -> tuple[list[Any], list[AckResult]]:
        """Re-sends due and commands that ran out of tries (as results with result -1)."""
        resend, expired = [], []
        for cmd, p in list(self.pending.items()):
            if now_ns - p.sent_ns < self.timeout_ns:
                continue
            if p.tries > self.retries:
                del self.pending[cmd]
                r = AckResult(cmd, -1, self.what.get(cmd, ""))
                self.results.append(r)
                expired.append(r)
            else:
                p.tries += 1
                p.sent_ns = now_ns
                resend.append(_command_long(monitor, cmd, p.params, p.tries - 1))
        return resend, expired


def _command_long(monitor: VehicleMonitor, command: int, p: tuple[float, ...], confirmation: int) -> Any:
    return mavlink.MAVLink_command_long_message(
        monitor.target_system, monitor.target_component, command, confirmation, *p
    )


def message_interval_params(name: str, rate_hz: float) -> tuple[float, ...]:
    """MAV_CMD_SET_MESSAGE_INTERVAL: param1 message id, param2 interval in microseconds."""
    return (float(ardusub.MESSAGE_IDS[name]), 1e6 / rate_hz)


PreflightState = Literal["none", "idle", "set_mode", "arm", "ready", "failed"]


class Preflight:
    """Before a mission: no failsafe, the mission mode, armed per policy. `step` returns what to send."""

    def __init__(self, mission_mode: str, set_mode: bool, arm: ArmPolicy) -> None:
        self.mission_mode = mission_mode
        self.set_mode = set_mode
        self.arm = arm
        self.state: PreflightState = "none"  # no mission yet: nothing to check, nothing to drive
        self.error = ""
        self.arming_refused = False

    def start(self) -> None:
        self.state = "idle"
        self.error = ""
        self.arming_refused = False

    def _fail(self, error: str) -> list[Any]:
        self.state, self.error = "failed", error
        log.error("mission refused: " + error)
        return []

    def step(self, v: VehicleMonitor, cmds: Commands, now_ns: int) -> list[Any]:
        if self.state in ("none", "ready", "failed"):
            return []
        if v.heartbeats == 0:
            return self._fail("no HEARTBEAT from the vehicle: is the MAVLink endpoint right?")
        fs = [f for f in v.failsafes() if f != "pilot_input"]
        if fs:
            return self._fail(f"the vehicle reports a failsafe ({', '.join(fs)}): clear it before a mission")
        if self.state == "idle":
            if v.mode != self.mission_mode:
                if not self.set_mode:
                    return self._fail(
                        f"the vehicle is in {v.mode}, the mission needs {self.mission_mode}: "
                        "switch mode from the GCS (or set set_mode = true)"
                    )
                self.state = "set_mode"
                mode = ardusub.MODES[self.mission_mode]
                params = (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode))
                return [
                    cmds.command(v, mavlink.MAV_CMD_DO_SET_MODE, params, f"mode {self.mission_mode}", now_ns)
                ]
            self.state = "set_mode"
        if self.state == "set_mode":
            if mavlink.MAV_CMD_DO_SET_MODE in cmds.pending or v.mode != self.mission_mode:
                return []  # waiting for the ACK, then for the HEARTBEAT that shows the mode
            self.state = "arm"
            if not v.armed:
                if self.arm == "never":
                    return self._fail(
                        'the vehicle is disarmed and arm = "never": arm it from the GCS '
                        '(or set arm = "on_mission")'
                    )
                return [cmds.command(v, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,), "arm", now_ns)]
        if self.state == "arm":
            if mavlink.MAV_CMD_COMPONENT_ARM_DISARM in cmds.pending or not v.armed:
                return []
            self.state = "ready"
            log.info("vehicle ready for the mission", extra={"mode": v.mode, "armed": v.armed})
        return []

    def on_result(self, r: AckResult) -> None:
        """A COMMAND_ACK (or a timeout) for one of the preflight's commands."""
        if r.ok or self.state in ("none", "ready", "failed"):
            return
        if r.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            self.arming_refused = True
        if r.command in (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE):
            self._fail(r.error())
