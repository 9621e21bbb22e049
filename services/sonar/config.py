"""Sonar service configuration: the source (simulated or a real Ping360), the scan, the picture."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from shared.config import ConfigError, ServiceConfig
from shared.ping360 import (
    FREQUENCY_NOMINAL_KHZ,
    GAINS,
    NUM_STEPS_MAX,
    NUM_STEPS_MIN,
    SAMPLES_MAX,
    SAMPLES_MIN,
    SPEED_OF_SOUND_MPS,
    PingSettings,
    ScanPattern,
    SonarMount,
)
from shared.scenario import ScenarioError, load_scenario
from shared.sonar_physics import SonarPhysics

ScanMethod = Literal["transducer", "auto"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ScanConfig:
    """What to ping (`[sonar.scan]`): the sector relative to ahead, the step, the range and settings."""

    start_deg: float = -90.0  # sector start, body bearing (+ starboard); start = stop - 360 is a full turn
    stop_deg: float = 90.0
    step_grad: int = 2  # gradians between pings (0.9 deg each; the motor's num_steps)
    range_m: float = 10.0
    number_of_samples: int = SAMPLES_MAX  # fewer when the range needs a sample period under 80 ticks
    gain: int = 1  # 0 low, 1 normal, 2 high
    transmit_frequency_khz: int = FREQUENCY_NOMINAL_KHZ
    transmit_duration_us: int = 0  # 0: automatic, as ping-viewer
    speed_of_sound_mps: float = SPEED_OF_SOUND_MPS
    # A real device: "transducer" asks for each ping (transducer -> device_data); "auto" lets the head
    # scan by itself (auto_transmit -> auto_device_data, firmware that has it), stopped by motor_off.
    method: ScanMethod = "transducer"

    def __post_init__(self) -> None:
        if not NUM_STEPS_MIN <= self.step_grad <= NUM_STEPS_MAX:
            raise ConfigError(f"scan.step_grad: {self.step_grad} (1..10)")
        if not 0.5 <= self.range_m <= 50.0:
            raise ConfigError("scan.range_m: must be in [0.5, 50]")
        if not SAMPLES_MIN <= self.number_of_samples <= SAMPLES_MAX:
            raise ConfigError("scan.number_of_samples: 200..1200")
        if self.gain not in GAINS:
            raise ConfigError("scan.gain: 0, 1 or 2")
        if not -360.0 <= self.start_deg < self.stop_deg <= 360.0 or self.stop_deg - self.start_deg > 360.0:
            raise ConfigError("scan.start_deg < scan.stop_deg, at most 360 deg apart")
        if not 1300.0 <= self.speed_of_sound_mps <= 1700.0:
            raise ConfigError("scan.speed_of_sound_mps: 1300..1700")
        self.settings()  # the device's own limits (frequency, pulse)

    @property
    def full_turn(self) -> bool:
        return self.stop_deg - self.start_deg >= 360.0 - 0.45

    @property
    def half_sector_rad(self) -> float:
        """Half the picture's sector, centred ahead (the fan is drawn symmetric)."""
        if self.full_turn:
            return math.pi
        return math.radians(max(abs(self.start_deg), abs(self.stop_deg)))

    def settings(self) -> PingSettings:
        s = PingSettings.for_range(
            self.range_m,
            number_of_samples=self.number_of_samples,
            gain=self.gain,
            transmit_frequency_khz=self.transmit_frequency_khz,
            c_mps=self.speed_of_sound_mps,
        )
        if self.transmit_duration_us:
            s = dataclasses.replace(s, transmit_duration_us=self.transmit_duration_us)
            PingSettings(**dataclasses.asdict(s))  # validated
        return s

    def pattern(self, mount: SonarMount) -> ScanPattern:
        start = mount.angle_grad(self.start_deg if not mount.reversed else self.stop_deg)
        if self.full_turn:
            return ScanPattern(start_grad=start, stop_grad=start, step_grad=self.step_grad, mode="wrap")
        stop = mount.angle_grad(self.stop_deg if not mount.reversed else self.start_deg)
        return ScanPattern(start_grad=start, stop_grad=stop, step_grad=self.step_grad)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ImageConfig:
    """The published fan (`[sonar.image]`)."""

    width_px: int = 320
    every_pings: int = 8  # a new picture after this many pings
    max_age_s: float = 10.0  # clock seconds a bearing keeps its last ping in the picture
    jpeg_quality: int = 80

    def __post_init__(self) -> None:
        if not 64 <= self.width_px <= 1024 or self.width_px % 2:
            raise ConfigError("image.width_px: an even number in 64..1024")
        if self.every_pings < 1:
            raise ConfigError("image.every_pings: must be >= 1")
        if not self.max_age_s > 0:
            raise ConfigError("image.max_age_s: must be > 0")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError("image.jpeg_quality: 1..100")


@dataclasses.dataclass(frozen=True, kw_only=True)
class DeviceConfig:
    """Talking to a real (or emulated) Ping360 through brping (`[sonar.device]`)."""

    reply_timeout_s: float = 4.0  # the protocol's worst case for device_data
    reconnect_after: int = 5  # consecutive timeouts before the link is opened again
    reconnect_wait_s: float = 2.0

    def __post_init__(self) -> None:
        if not self.reply_timeout_s > 0 or not self.reconnect_wait_s >= 0 or self.reconnect_after < 1:
            raise ConfigError("device: reply_timeout_s > 0, reconnect_wait_s >= 0, reconnect_after >= 1")


def parse_source(source: str) -> tuple[str, str, int]:
    """("sim", "", 0) | ("udp", host, port) | ("serial", device, baud); ConfigError otherwise."""
    if source == "sim":
        return "sim", "", 0
    kind, _, rest = source.partition(":")
    if kind == "udp":
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ConfigError(f"source: expected udp:HOST:PORT, got {source!r}")
        return "udp", host, int(port)
    if kind == "serial":
        dev, _, baud = rest.partition(":")
        if not dev:
            raise ConfigError(f"source: expected serial:/dev/ttyUSB0[:115200], got {source!r}")
        if baud and not baud.isdigit():
            raise ConfigError(f"source: the baud rate must be a number, got {baud!r}")
        return "serial", dev, int(baud) if baud else 115200
    raise ConfigError(f"source: 'sim', 'udp:HOST:PORT' or 'serial:DEVICE[:BAUD]', got {source!r}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SonarConfig(ServiceConfig):
    # "sim": the simulated Ping360 (shared/sonar_physics.py) in the scenario's world, pinged on the
    # states of nav/state; "udp:HOST:PORT" / "serial:DEVICE[:BAUD]": a real Ping360 through brping
    # (the Ethernet version is commonly udp:192.168.2.2:12345; the emulator ping360_emu speaks the same).
    source: str = "sim"
    scenario: str = "case_study"  # sim: the world (the camera's and the simulator's file)
    seed: int = -1  # sim: the speckle's seed; -1: the scenario's
    turbidity_ntu: float = -1.0  # sim: -1: the scenario's water
    scan: ScanConfig = dataclasses.field(default_factory=ScanConfig)
    mount: SonarMount = dataclasses.field(default_factory=SonarMount)
    image: ImageConfig = dataclasses.field(default_factory=ImageConfig)
    device: DeviceConfig = dataclasses.field(default_factory=DeviceConfig)
    physics: SonarPhysics = dataclasses.field(default_factory=SonarPhysics)

    def __post_init__(self) -> None:
        kind, _, _ = parse_source(self.source)
        if kind == "sim":
            try:
                load_scenario(self.scenario)
            except ScenarioError as e:
                raise ConfigError(f"scenario: {e}") from None
        if self.turbidity_ntu != -1.0 and not 0.0 <= self.turbidity_ntu <= 1000.0:
            raise ConfigError("turbidity_ntu: -1 (scenario's) or in [0, 1000]")
        self.scan.pattern(self.mount)  # the sector in head angles
