"""MAVLink bridge: an ArduSub vehicle (real, or the emulator) in the simulator's place on the bus.

Consumes `thrusters/cmd` (ThrusterCmd; applied only if it answers the current NavState or the one
before), `mission` and `downlink/mission` (a mission starts the preflight: failsafes, mode,
arming per `arm`). Produces `nav/state` (NavState from ATTITUDE, LOCAL_POSITION_NED,
SCALED_PRESSURE2 / VFR_HUD, at the rates it requests with MAV_CMD_SET_MESSAGE_INTERVAL; see
nav.py for frames) and `vehicle/status` (VehicleStatus: mode, armed, battery, failsafes, link
age, what it sends). To the autopilot: MANUAL_CONTROL at `control_rate_hz` (and at once on each
new command), its own HEARTBEAT at 1 Hz, COMMAND_LONGs whose every refusal is logged as an error.

Safety: it never arms unless `arm = "on_mission"`; it refuses to start on a vehicle that is not
an ArduSub submarine or reports a failsafe (exit 2); it refuses a mission on a failsafe or in
the wrong mode (sets `mission_mode` only with `set_mode`); a refused arming is exit 2. Its input
older than `input_timeout_s` -> a neutral burst, then nothing, so ArduSub's pilot-input
failsafe acts. Real time only: MAVLink has no lockstep, so a mission through it runs on the wall
clock (sim-clock services follow the simulator in follow mode, or run on the wall clock).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections import deque
from collections.abc import Sequence
from typing import Literal

from prometheus_client import Counter, Gauge
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from services.mavlink_bridge.nav import NavEstimator, NavSettings
from services.mavlink_bridge.pilot import CommandGate, ManualControl, Mapper, MappingSettings, OutputPolicy
from services.mavlink_bridge.vehicle import (
    AckResult,
    ArmPolicy,
    Commands,
    Preflight,
    VehicleMonitor,
    message_interval_params,
)
from shared import ardusub, keys
from shared.bus import Bus
from shared.clock import Clock
from shared.config import ConfigError, ServiceConfig
from shared.mavlink_io import EndpointError, MavlinkLink, parse_endpoint
from shared.messages import Mission, NavState, ThrusterCmd, VehicleStatus
from shared.runtime import run_service
from shared.sched import SchedulingConfig, raise_priority
from shared.vehicle import VehicleError, load_vehicle
from shared.wire import EncodeError

log = logging.getLogger("uvla.mavlink_bridge")

NS = 1_000_000_000

SENT = Counter("uvla_mavlink_bridge_manual_control_total", "MANUAL_CONTROL messages sent", ["kind"])
CMDS = Counter("uvla_mavlink_bridge_thruster_commands_total", "Thruster commands by outcome", ["result"])
ACK_REFUSALS = Counter(
    "uvla_mavlink_bridge_command_refusals_total", "COMMAND_ACK refusals and timeouts", ["command"]
)
LINK_LOSSES = Counter(
    "uvla_mavlink_bridge_link_losses_total", "Times the autopilot went silent past link_timeout_s"
)
LINK_AGE = Gauge("uvla_mavlink_bridge_link_age_seconds", "Seconds since the last message from the autopilot")
ARMED = Gauge("uvla_mavlink_bridge_vehicle_armed", "1 while the vehicle reports armed")


class VehicleRefused(ConfigError):
    """The vehicle refused what the configuration asks of it (exit code 2, as a config error)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class MavlinkBridgeConfig(ServiceConfig):
    endpoint: str = "udpin:0.0.0.0:14550"  # BlueOS: listen where its MAVLink router sends (see README)
    system_id: int = 255  # ArduSub takes MANUAL_CONTROL only from SYSID_MYGCS (255 by default)
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    target_system: int = 0  # 0: the first autopilot heard
    vehicle: str = "bluerov2_heavy"  # allocation matrix and thruster limits
    arm: ArmPolicy = "never"
    mission_mode: str = "ALT_HOLD"  # depth and attitude held by ArduSub; the stack drives x, y, yaw
    set_mode: bool = True  # switch to mission_mode before a mission (else refuse a mission in another mode)
    attitude_hz: float = 50.0
    local_position_hz: float = 50.0
    pressure_hz: float = 10.0
    vfr_hud_hz: float = 4.0
    sys_status_hz: float = 2.0
    control_rate_hz: float = 50.0  # MANUAL_CONTROL, steady (plus one at once on each new command)
    input_timeout_s: float = 0.2  # thruster commands older than this: neutral burst, then silence
    neutral_burst: int = 3
    link_timeout_s: float = 1.0  # no message from the autopilot this long: link lost
    on_link_loss: Literal["hold", "abort"] = (
        "hold"  # hold: resume when it is back; abort after link_loss_abort_s
    )
    link_loss_abort_s: float = 10.0
    connect_timeout_s: float = 30.0  # no HEARTBEAT this long after start: exit 1
    command_timeout_s: float = 1.5
    command_retries: int = 2
    status_period_s: float = 0.5
    mapping: MappingSettings = dataclasses.field(default_factory=MappingSettings)
    nav: NavSettings = dataclasses.field(default_factory=NavSettings)
    # It closes the control loop (nav/state out, MANUAL_CONTROL out): as the simulator and the MPC do.
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)

    def __post_init__(self) -> None:
        try:
            parse_endpoint(self.endpoint)
            load_vehicle(self.vehicle)
        except (EndpointError, VehicleError) as e:
            raise ConfigError(str(e)) from None
        if self.mission_mode not in ardusub.MODES:
            raise ConfigError(
                f"mission_mode: {self.mission_mode!r} is not an ArduSub mode ({', '.join(ardusub.MODES)})"
            )
        if self.mission_mode not in ("MANUAL", "STABILIZE", "ALT_HOLD"):
            raise ConfigError(
                "mission_mode: MANUAL_CONTROL drives the vehicle only in MANUAL, STABILIZE or ALT_HOLD"
            )
        for name in (
            "attitude_hz",
            "local_position_hz",
            "pressure_hz",
            "vfr_hud_hz",
            "sys_status_hz",
            "control_rate_hz",
        ):
            if not 0.1 <= getattr(self, name) <= 400.0:
                raise ConfigError(f"{name}: must be in [0.1, 400] Hz")
        if not 0.02 <= self.input_timeout_s <= 1.0:
            raise ConfigError("input_timeout_s: must be in [0.02, 1] s")
        for name in (
            "link_timeout_s",
            "link_loss_abort_s",
            "connect_timeout_s",
            "command_timeout_s",
            "status_period_s",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be > 0")
        if not 0.1 <= self.mapping.joystick_gain <= 1.0:
            raise ConfigError("mapping.joystick_gain: must be in [0.1, 1] (ArduSub's JS_GAIN range)")
        if not (self.mapping.yaw_rate_p > 0 and self.mapping.acro_yaw_p > 0):
            raise ConfigError("mapping.yaw_rate_p, mapping.acro_yaw_p: must be > 0")
        if not 1 <= self.system_id <= 255 or self.neutral_burst < 0 or self.command_retries < 0:
            raise ConfigError("system_id in [1, 255]; neutral_burst, command_retries >= 0")


class MavlinkBridge:
    """thrusters/cmd -> MANUAL_CONTROL; autopilot telemetry -> nav/state + vehicle/status."""

    def __init__(
        self, config: MavlinkBridgeConfig, bus: Bus, clock: Clock, link: MavlinkLink | None = None
    ) -> None:
        self.config = config
        self.bus = bus
        self.clock = clock
        vehicle = load_vehicle(config.vehicle)
        self.gate = CommandGate(vehicle)
        self.mapper = Mapper(vehicle, config.mapping)
        self.policy = OutputPolicy(config.input_timeout_s, config.neutral_burst)
        self.monitor = VehicleMonitor(config.target_system)
        self.nav = NavEstimator(config.nav)
        self.cmds = Commands(config.command_timeout_s, config.command_retries)
        self.preflight = Preflight(config.mission_mode, config.set_mode, config.arm)
        self.wake = threading.Event()
        self._thr: deque[ThrusterCmd] = deque(maxlen=256)
        bus.on_message(keys.THRUSTERS_CMD, self._on_thrusters)  # the callback only hands the command over
        self.missions = bus.subscribe(keys.MISSION)
        self.downlink_missions = bus.subscribe(keys.DOWNLINK_MISSION)
        self.nav_pub = bus.publisher(keys.NAV_STATE)
        self.status_pub = bus.publisher(keys.VEHICLE_STATUS)
        self.link = link or MavlinkLink(config.endpoint, config.system_id, config.component_id, self.wake)
        self.link.wake = self.wake
        now = clock.now_ns()
        self.started_ns = now
        self.period_ns = int(NS / config.control_rate_hz)
        self.next_control_ns = now
        self.last_sent_ns = 0
        self.next_heartbeat_ns = now
        self.next_status_ns = now
        self.connected = False
        self._critical_since: int | None = None
        self.link_lost_since: int | None = None
        self.mission_aborted = False
        self.last_error = ""
        self.nav_seq = -1
        self.last_nav: NavState | None = None
        self.sent_manual = 0
        log.info(
            "bridge up",
            extra={"endpoint": config.endpoint, "arm": config.arm, "mission_mode": config.mission_mode},
        )

    # --- inputs -------------------------------------------------------------------------------

    def _on_thrusters(self, cmd: ThrusterCmd) -> None:
        self._thr.append(cmd)
        self.wake.set()

    def _error(self, text: str) -> None:
        self.last_error = text[:4096]
        log.error(text)

    def _on_result(self, r: AckResult) -> None:
        if not r.ok:
            ACK_REFUSALS.labels(ardusub.COMMAND_NAMES.get(r.command, str(r.command))).inc()
            self._error(r.error())
        self.preflight.on_result(r)

    def _handle_mavlink(self, now: int) -> None:
        while (item := self.link.take()) is not None:
            msg, arrived_ns = item
            if not self.monitor.accepts(msg):
                continue
            self.monitor.update(msg, now)
            kind = msg.get_type()
            if (kind == "HEARTBEAT" or self._critical_since is not None) and not self.connected:
                self._on_connect(now)
            elif kind == "COMMAND_ACK":
                r = self.cmds.on_ack(msg)
                if r is not None:
                    self._on_result(r)
            elif kind == "STATUSTEXT" and ardusub.failsafe_of(self.monitor.last_text):
                log.warning("vehicle failsafe", extra={"text": self.monitor.last_text})
            nav = self.nav.update(msg, arrived_ns)
            if nav is not None:
                self._publish_nav(nav)

    def _on_connect(self, now: int) -> None:
        m = self.monitor
        err = m.identity_error()
        if err:
            self._error(err)
            raise VehicleRefused(err)
        fs = m.failsafes()
        if fs == ["vehicle_critical"] and self._critical_since is None:
            # CRITICAL without its STATUSTEXT yet: give the text a moment, to say which failsafe.
            self._critical_since = now
            return
        if fs == ["vehicle_critical"] and now - (self._critical_since or now) < 1.5 * NS:
            return
        if fs:
            err = f"the vehicle reports a failsafe ({', '.join(fs)}; {m.last_text or 'no text yet'}): refusing to start"
            self._error(err)
            raise VehicleRefused(err)
        self.connected = True
        log.info("vehicle connected", extra={"system": m.target_system, "mode": m.mode, "armed": m.armed})
        self._request_rates(now)

    def _request_rates(self, now: int) -> None:
        c = self.config
        for name, hz in (
            ("ATTITUDE", c.attitude_hz),
            ("LOCAL_POSITION_NED", c.local_position_hz),
            ("SCALED_PRESSURE2", c.pressure_hz),
            ("VFR_HUD", c.vfr_hud_hz),
            ("SYS_STATUS", c.sys_status_hz),
        ):
            # One command id, one pending entry: the ACK says which one only by order, so wait for each.
            self.link.send(
                self.cmds.command(
                    self.monitor,
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    message_interval_params(name, hz),
                    f"{name} at {hz:g} Hz",
                    now,
                )
            )
            deadline = time.monotonic() + self.config.command_timeout_s
            while mavlink.MAV_CMD_SET_MESSAGE_INTERVAL in self.cmds.pending and time.monotonic() < deadline:
                self.wake.wait(0.02)
                self.wake.clear()
                self._drain_acks_only(now)
            if mavlink.MAV_CMD_SET_MESSAGE_INTERVAL in self.cmds.pending:
                del self.cmds.pending[mavlink.MAV_CMD_SET_MESSAGE_INTERVAL]
                self._error(
                    f"MAV_CMD_SET_MESSAGE_INTERVAL ({name} at {hz:g} Hz): no COMMAND_ACK from the vehicle"
                )

    def _drain_acks_only(self, now: int) -> None:
        keep = []
        while (item := self.link.take()) is not None:
            msg = item[0]
            if msg.get_type() == "COMMAND_ACK" and self.monitor.accepts(msg):
                r = self.cmds.on_ack(msg)
                if r is not None:
                    self._on_result(r)
            else:
                keep.append(item)
        self.link.inbox.extendleft(reversed(keep))

    def _take_thrusters(self, now: int) -> None:
        fresh = None
        while self._thr:
            cmd = self._thr.popleft()
            stale_before = self.gate.stale
            forces = self.gate.accept(cmd, self.nav_seq)
            if forces is None:
                CMDS.labels("stale" if self.gate.stale > stale_before else "refused").inc()
                continue
            CMDS.labels("accepted").inc()
            fresh = forces
        if fresh is not None:
            yaw_rate = self.last_nav.angular_velocity_body_radps[2] if self.last_nav else 0.0
            mc = self.mapper.to_manual_control(fresh, self.monitor.mode or self.config.mission_mode, yaw_rate)
            self.policy.on_command(mc, now)
            self._control(now, force=True)  # at once: the latency from thrusters/cmd to the wire

    def _take_missions(self, now: int) -> None:
        got: list[Mission] = self.missions.drain() + self.downlink_missions.drain()
        if not got:
            return
        log.info(
            "mission: preflight",
            extra={"mission_id": got[-1].mission_id, "mode": self.monitor.mode, "armed": self.monitor.armed},
        )
        self.gate.new_episode()
        self.preflight.start()
        self.mission_aborted = False

    # --- outputs ------------------------------------------------------------------------------

    def _publish_nav(self, nav: NavState) -> None:
        try:
            self.nav_pub.put(nav)
        except EncodeError as e:
            self.nav.rejected += 1
            log.warning("nav state does not encode", extra={"error": str(e)})
            return
        self.nav_seq = nav.seq
        self.last_nav = nav

    def _send_manual(self, mc: ManualControl, now: int) -> None:
        msg = mavlink.MAVLink_manual_control_message(
            self.monitor.target_system or 1, mc.x, mc.y, mc.z, mc.r, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )
        self.link.send(msg)
        self.sent_manual += 1
        self.last_sent_ns = now
        SENT.labels("neutral" if mc.is_neutral() else "active").inc()

    def _control(self, now: int, force: bool = False) -> None:
        if not force and now < self.next_control_ns:
            return
        if not force and now - self.last_sent_ns < self.period_ns // 2:
            self.next_control_ns = self.last_sent_ns + self.period_ns
            return  # a command went out just now; keep the rate steady, not doubled
        alive = self.preflight.state == "ready" and not self.mission_aborted and self.link_lost_since is None
        mc = self.policy.tick(now, alive)
        if mc is not None and self.connected:
            self._send_manual(mc, now)
        self.next_control_ns = now + self.period_ns

    def _link(self, now: int) -> None:
        age = self.monitor.link_age_s(now)
        LINK_AGE.set(max(age, 0.0))
        lost = self.connected and age > self.config.link_timeout_s
        if lost and self.link_lost_since is None:
            self.link_lost_since = now
            LINK_LOSSES.inc()
            self._error(
                f"MAVLink link lost: nothing from the autopilot for {age:.1f} s (the vehicle's own "
                f"failsafes act; on_link_loss = {self.config.on_link_loss})"
            )
        elif not lost and self.link_lost_since is not None:
            log.info("MAVLink link back", extra={"lost_s": round((now - self.link_lost_since) / NS, 2)})
            self.link_lost_since = None
            if not self.mission_aborted:
                self._request_rates(now)  # the autopilot may have rebooted
        if (
            self.link_lost_since is not None
            and self.config.on_link_loss == "abort"
            and not self.mission_aborted
            and now - self.link_lost_since > self.config.link_loss_abort_s * NS
        ):
            self.mission_aborted = True
            self._error(
                f"mission aborted: MAVLink link lost for more than {self.config.link_loss_abort_s:g} s"
            )
        if not self.connected and now - self.started_ns > self.config.connect_timeout_s * NS:
            raise ConnectionError(
                f"no HEARTBEAT from an autopilot at {self.config.endpoint} within "
                f"{self.config.connect_timeout_s:g} s"
            )

    def _heartbeat(self, now: int) -> None:
        if now < self.next_heartbeat_ns:
            return
        self.next_heartbeat_ns = now + NS
        self.link.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3
            )
        )

    def status(self, now: int) -> VehicleStatus:
        m = self.monitor
        return VehicleStatus(
            stamp_ns=now,
            autopilot="ardusub" if m.heartbeats else "",
            mode=m.mode,
            custom_mode=max(m.custom_mode, -1),
            armed=m.armed,
            link_ok=self.connected and self.link_lost_since is None,
            link_age_s=m.link_age_s(now),
            battery_voltage_v=min(m.voltage_v, 1000.0),
            battery_remaining_pct=m.remaining_pct,
            failsafes=tuple(f[:32] for f in m.failsafes())[:32],
            status_text=m.last_text[:256],
            position_source=m.position_seen,
            output=self.policy.state,
            stale_commands=self.gate.stale,
            clipped_commands=self.gate.clipped,
            error=self.last_error,
            mission_aborted=self.mission_aborted,
            ready_for_mission=self.preflight.state == "ready" and not self.mission_aborted,
        )

    def _status(self, now: int) -> None:
        if now < self.next_status_ns:
            return
        self.next_status_ns = now + int(self.config.status_period_s * NS)
        ARMED.set(1 if self.monitor.armed else 0)
        try:
            self.status_pub.put(self.status(now))
        except EncodeError as e:
            log.warning("vehicle status does not encode", extra={"error": str(e)})

    # --- loop -----------------------------------------------------------------------------------

    def poll(self) -> None:
        now = self.clock.now_ns()
        self._handle_mavlink(now)
        self._take_missions(now)
        self._take_thrusters(now)
        if self.connected:
            for msg in self.preflight.step(self.monitor, self.cmds, now):
                self.link.send(msg)
            resend, expired = self.cmds.poll(self.monitor, now)
            for msg in resend:
                self.link.send(msg)
            for r in expired:
                self._on_result(r)
            if self.preflight.arming_refused:
                raise VehicleRefused(self.preflight.error)
        self._control(now)
        self._heartbeat(now)
        self._link(now)
        self._status(now)

    def time_to_next_ns(self) -> int:
        now = self.clock.now_ns()
        return max(0, min(self.next_control_ns, self.next_heartbeat_ns, self.next_status_ns) - now)

    def run(self, stop: threading.Event) -> None:
        raise_priority(self.config.scheduling, "mavlink_bridge")
        while not stop.is_set():
            self.poll()
            wait = self.time_to_next_ns() / NS
            if wait > 0:
                self.wake.wait(min(wait, 0.05))
            self.wake.clear()

    def close(self) -> None:
        self.link.close()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("mavlink_bridge", MavlinkBridgeConfig, MavlinkBridge, argv)
