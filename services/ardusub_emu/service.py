"""ArduSub emulator service: an emulated BlueROV2 flight controller on a MAVLink endpoint.

Not a bus participant in the control loop: it speaks only MAVLink 2 (pymavlink) on `endpoint`,
by default `udpout:127.0.0.1:14550` (it sends to the bridge's udpin, as BlueOS's MAVLink router
sends to a topside GCS). It owns the vehicle's dynamics in real time (the project's simulator,
stepped every `period_s` on the wall clock) and answers like ArduSub: see autopilot.py. It still
declares a liveliness token and serves metrics, so `uvla up` and the tests see it like any service.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Sequence
from typing import Any

from prometheus_client import Counter, Gauge

from services.ardusub_emu.autopilot import ArduSubEmulator, AutopilotSettings
from shared import ardusub
from shared.bus import Bus
from shared.clock import Clock
from shared.config import ConfigError, ServiceConfig
from shared.mavlink_io import EndpointError, MavlinkLink, parse_endpoint
from shared.runtime import run_service
from shared.scenario import ScenarioError, load_scenario
from shared.sched import SchedulingConfig, raise_priority
from shared.vehicle import VehicleError, load_vehicle

log = logging.getLogger("uvla.ardusub_emu")

RECEIVED = Counter("uvla_ardusub_emu_messages_total", "MAVLink messages received", ["type"])
ACKS = Counter("uvla_ardusub_emu_command_acks_total", "COMMAND_ACKs sent", ["command", "result"])
PILOT_FAILSAFES = Counter(
    "uvla_ardusub_emu_pilot_failsafes_total", "Pilot-input failsafes (no MANUAL_CONTROL)"
)
ARMED = Gauge("uvla_ardusub_emu_armed", "1 while armed")
NEUTRAL = Gauge("uvla_ardusub_emu_input_neutral", "1 while the applied pilot input is neutral")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ArduSubEmuConfig(ServiceConfig):
    endpoint: str = "udpout:127.0.0.1:14550"
    scenario: str = "case_study"  # start pose, water and obstacles of the physics
    seed: int = -1  # -1: the scenario's seed (currents)
    vehicle: str = "bluerov2_heavy"
    period_s: float = 0.02  # physics step on the wall clock
    internal_dt_s: float = 0.005
    autopilot: AutopilotSettings = dataclasses.field(default_factory=AutopilotSettings)
    # The vehicle's physics on the wall clock, as the real-time simulator's (shared/sched.py).
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)

    def __post_init__(self) -> None:
        try:
            parse_endpoint(self.endpoint)
            load_scenario(self.scenario)
            load_vehicle(self.vehicle)
            self.autopilot.validate()
        except (EndpointError, ScenarioError, VehicleError, ValueError) as e:
            raise ConfigError(str(e)) from None
        if not 0.001 <= self.period_s <= 0.1:
            raise ConfigError("period_s: must be in [0.001, 0.1]")
        if self.clock != "wall":
            raise ConfigError("clock: the emulator is a vehicle; it runs on the wall clock")


class ArduSubEmuService:
    """MAVLink in -> ArduSubEmulator -> MAVLink out, physics stepped in real time."""

    def __init__(self, config: ArduSubEmuConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.clock = clock
        scenario = load_scenario(config.scenario)
        self.emu = ArduSubEmulator(
            config.autopilot,
            load_vehicle(config.vehicle),
            scenario,
            None if config.seed < 0 else config.seed,
            period_s=config.period_s,
            internal_dt_s=config.internal_dt_s,
            now_ns=clock.now_ns(),
        )
        self.wake = threading.Event()
        a = config.autopilot
        self.link = MavlinkLink(config.endpoint, a.system_id, a.component_id, self.wake)
        self._failsafe_seen = False
        self._neutral = True
        log.info(
            "emulated ArduSub up",
            extra={
                "endpoint": config.endpoint,
                "mode": a.start_mode,
                "scenario": scenario.name,
                "position_source": a.position_source,
            },
        )

    def _send(self, msgs: list[Any]) -> None:
        for m in msgs:
            if m.get_type() == "COMMAND_ACK":
                cmd = ardusub.COMMAND_NAMES.get(m.command, str(m.command))
                result = ardusub.RESULT_NAMES.get(m.result, str(m.result))
                ACKS.labels(cmd, result).inc()
                log.info("command ack", extra={"command": cmd, "result": result})
            elif m.get_type() == "STATUSTEXT":
                log.info("statustext", extra={"text": m.text})
            self.link.send(m)

    def poll(self) -> None:
        """Handle what arrived, step the physics that is due, send what is due; never blocks."""
        while (item := self.link.take()) is not None:
            msg, _ = item
            RECEIVED.labels(msg.get_type()).inc()
            self._send(self.emu.handle(msg, self.clock.now_ns()))
        now = self.clock.now_ns()
        self._send(self.emu.advance(now))
        self._observe(now)

    def _observe(self, now: int) -> None:
        e = self.emu
        ARMED.set(1 if e.armed else 0)
        neutral = e.neutral_since_ns is not None
        NEUTRAL.set(1 if neutral else 0)
        if neutral != self._neutral:
            self._neutral = neutral
            p = e.pilot
            age = None if p.received_ns is None else round((now - p.received_ns) / 1e9, 3)
            log.debug(
                "applied input " + ("neutral" if neutral else "active"),
                extra={"armed": e.armed, "pilot_failsafe": e.pilot_failsafe, "input_age_s": age},
            )
        if e.pilot_failsafe and not self._failsafe_seen:
            PILOT_FAILSAFES.inc()
            age = (now - e.pilot.received_ns) / 1e9 if e.pilot.received_ns is not None else None
            log.warning(
                "pilot input failsafe: input neutralised",
                extra={"input_age_s": age, "timeout_s": e.s.pilot_timeout_s},
            )
        self._failsafe_seen = e.pilot_failsafe

    def run(self, stop: threading.Event) -> None:
        raise_priority(self.config.scheduling, "ardusub_emu")
        while not stop.is_set():
            self.poll()
            wait_s = self.emu.time_to_next_ns(self.clock.now_ns()) / 1e9
            if wait_s > 0:
                self.wake.wait(min(wait_s, 0.05))
            self.wake.clear()

    def close(self) -> None:
        self.link.close()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("ardusub_emu", ArduSubEmuConfig, ArduSubEmuService, argv)
