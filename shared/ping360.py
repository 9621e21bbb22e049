"""The Ping360 scanning sonar's facts, in one place: units, limits, derived ranges and ping timing.

What every party that talks about a Ping360 agrees on: the sonar service (which drives a real
device through `brping` or the simulated one), the device emulator (which answers like the
firmware) and the physics (which needs the range of each sample). Checked against Blue Robotics'
ping-protocol definitions as the `bluerobotics-ping` package ships them (`brping.definitions`:
field names, ids, units) and ping-viewer's Ping360 driver (firmware limits, the automatic transmit
duration, the motor speed). No I/O; numbers only.

- Head angle in gradians: 400 a turn (0..399), 0.9 deg a motor step; in auto-scan `num_steps`
  1..10 between pings.
- `sample_period` in 25 ns ticks (80..40000: 2..1000 us); sample i is at one-way range
  i * sample_period * 25 ns * c / 2.
- `number_of_samples` 200..1200; `transmit_duration` 1..1000 us on the wire, the firmware keeps it
  within [5, min(500, 64 * sample_period in us)] us; gain 0/1/2 (low/normal/high); frequency
  500..1000 kHz (750 nominal; 650..850 practical).
- A ping takes the motor's move (ping-viewer: 400 gradians in 2.4 s, 6 ms a gradian) plus the
  time the echo needs to come back from the end of the range (2R/c) plus the pulse itself.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from shared.config import ConfigError

GRAD_PER_TURN = 400
RAD_PER_GRAD = 2.0 * math.pi / GRAD_PER_TURN
SAMPLE_TICK_S = 25e-9
SAMPLES_MIN, SAMPLES_MAX = 200, 1200
SAMPLE_PERIOD_MIN_TICKS, SAMPLE_PERIOD_MAX_TICKS = 80, 40000
TRANSMIT_DURATION_WIRE_MAX_US = 1000  # what the protocol field allows
FIRMWARE_TRANSMIT_MIN_US, FIRMWARE_TRANSMIT_MAX_US = 5, 500  # what the firmware applies (ping-viewer)
FREQUENCY_MIN_KHZ, FREQUENCY_MAX_KHZ = 500, 1000
FREQUENCY_NOMINAL_KHZ = 750
GAINS = (0, 1, 2)  # low, normal, high
NUM_STEPS_MIN, NUM_STEPS_MAX = 1, 10
MOTOR_S_PER_GRAD = 2.4 / GRAD_PER_TURN  # ping-viewer's _angularSpeedGradPerMs = 400 / 2400
SPEED_OF_SOUND_MPS = 1500.0
REPLY_TIMEOUT_S = 4.0  # device_data may take this long (the protocol's worst case)
DEVICE_TYPE_PING360 = 2  # device_information.device_type
PING360_MODE = 1  # device_data.mode: "1 for Ping360"

# Message ids (brping.definitions; the emulator and the tests use brping's own constants, these
# are for logs and docs).
MSG_DEVICE_DATA = 2300
MSG_AUTO_DEVICE_DATA = 2301
MSG_TRANSDUCER = 2601
MSG_AUTO_TRANSMIT = 2602
MSG_MOTOR_OFF = 2903

ScanMode = Literal["sweep", "wrap"]


class Ping360Error(ConfigError):
    """A setting outside what the device accepts; the message names it (a configuration error when
    it comes from a config file)."""


def grad_to_rad(grad: float) -> float:
    return grad * RAD_PER_GRAD


def wrap_grad(grad: int) -> int:
    return grad % GRAD_PER_TURN


@dataclasses.dataclass(frozen=True, kw_only=True)
class PingSettings:
    """The settings of one ping as the `transducer` message carries them (wire units)."""

    # Defaults: ping-viewer's (a 2 m range); `for_range` gives settings for another range.
    gain: int = 1
    transmit_duration_us: int = 11
    sample_period_ticks: int = 88
    transmit_frequency_khz: int = FREQUENCY_NOMINAL_KHZ
    number_of_samples: int = SAMPLES_MAX

    def __post_init__(self) -> None:
        if self.gain not in GAINS:
            raise Ping360Error(f"gain: {self.gain} (0 low, 1 normal, 2 high)")
        if not 1 <= self.transmit_duration_us <= TRANSMIT_DURATION_WIRE_MAX_US:
            raise Ping360Error(f"transmit_duration_us: {self.transmit_duration_us} (1..1000)")
        if not SAMPLE_PERIOD_MIN_TICKS <= self.sample_period_ticks <= SAMPLE_PERIOD_MAX_TICKS:
            raise Ping360Error(f"sample_period_ticks: {self.sample_period_ticks} (80..40000)")
        if not FREQUENCY_MIN_KHZ <= self.transmit_frequency_khz <= FREQUENCY_MAX_KHZ:
            raise Ping360Error(f"transmit_frequency_khz: {self.transmit_frequency_khz} (500..1000)")
        if not SAMPLES_MIN <= self.number_of_samples <= SAMPLES_MAX:
            raise Ping360Error(f"number_of_samples: {self.number_of_samples} (200..1200)")

    @property
    def sample_period_s(self) -> float:
        return self.sample_period_ticks * SAMPLE_TICK_S

    def bin_m(self, c_mps: float = SPEED_OF_SOUND_MPS) -> float:
        """One-way range between two samples."""
        return self.sample_period_s * c_mps / 2.0

    def range_m(self, c_mps: float = SPEED_OF_SOUND_MPS) -> float:
        """One-way range of the last sample (as ping-viewer shows it)."""
        return self.bin_m(c_mps) * self.number_of_samples

    def applied_transmit_us(self) -> int:
        """The pulse the firmware really sends: the wire value within the firmware's limits."""
        return max(
            FIRMWARE_TRANSMIT_MIN_US,
            min(transmit_duration_max_us(self.sample_period_ticks), self.transmit_duration_us),
        )

    @classmethod
    def for_range(
        cls,
        range_m: float,
        *,
        number_of_samples: int = SAMPLES_MAX,
        gain: int = 1,
        transmit_frequency_khz: int = FREQUENCY_NOMINAL_KHZ,
        c_mps: float = SPEED_OF_SOUND_MPS,
    ) -> PingSettings:
        """Settings that cover `range_m` as ping-viewer chooses them: the most samples the sample
        period allows (fewer when the period would fall under 80 ticks), the automatic pulse."""
        if not 0.5 <= range_m <= 60.0:
            raise Ping360Error(f"range_m: {range_m} (0.5..60)")
        n = number_of_samples
        period = _period_ticks(range_m, n, c_mps)
        while period < SAMPLE_PERIOD_MIN_TICKS and n > SAMPLES_MIN:
            n -= 1
            period = _period_ticks(range_m, n, c_mps)
        period = max(SAMPLE_PERIOD_MIN_TICKS, min(SAMPLE_PERIOD_MAX_TICKS, period))
        return cls(
            gain=gain,
            transmit_duration_us=auto_transmit_duration_us(range_m, period, c_mps),
            sample_period_ticks=period,
            transmit_frequency_khz=transmit_frequency_khz,
            number_of_samples=n,
        )


def _period_ticks(range_m: float, n: int, c_mps: float) -> int:
    return int(round(2.0 * range_m / (n * c_mps * SAMPLE_TICK_S)))


def transmit_duration_max_us(sample_period_ticks: int) -> int:
    """ping-viewer: the firmware caps the pulse at 64 sample periods (and 500 us)."""
    return int(min(FIRMWARE_TRANSMIT_MAX_US, sample_period_ticks * SAMPLE_TICK_S * 64e6))


def auto_transmit_duration_us(
    range_m: float, sample_period_ticks: int, c_mps: float = SPEED_OF_SOUND_MPS
) -> int:
    """The automatic pulse of ping-viewer (and of the ROS drivers that copy it): 8000 R / c us, at
    least 2.5 sample periods, within the firmware's limits. It gives ping-viewer's default of 11 us
    at its default 2 m (an older ping-viewer used 4000 R / c and 1.25 periods)."""
    auto = round(8000.0 * range_m / c_mps)
    auto = max(int(2.5 * sample_period_ticks * SAMPLE_TICK_S * 1e6), auto)
    return max(FIRMWARE_TRANSMIT_MIN_US, min(transmit_duration_max_us(sample_period_ticks), auto))


def ping_duration_s(
    settings: PingSettings,
    step_grad: int,
    c_mps: float = SPEED_OF_SOUND_MPS,
    motor_s_per_grad: float = MOTOR_S_PER_GRAD,
) -> float:
    """How long one ping takes: the motor's move, the pulse, and listening out to the range (2R/c)."""
    listen_s = settings.number_of_samples * settings.sample_period_s
    return abs(step_grad) * motor_s_per_grad + settings.applied_transmit_us() * 1e-6 + listen_s


@dataclasses.dataclass(frozen=True, kw_only=True)
class ScanPattern:
    """Which head angle each ping of a scan uses: `start_grad` to `stop_grad` clockwise in steps of
    `step_grad`. sweep: back and forth over the sector (how a sector is scanned); wrap: round and
    round (a full circle, start = stop)."""

    start_grad: int = 300  # -90 deg from the head's zero
    stop_grad: int = 100  # +90 deg
    step_grad: int = 2
    mode: ScanMode = "sweep"

    def __post_init__(self) -> None:
        for name in ("start_grad", "stop_grad"):
            if not 0 <= getattr(self, name) < GRAD_PER_TURN:
                raise Ping360Error(f"{name}: must be in 0..399")
        if not NUM_STEPS_MIN <= self.step_grad <= NUM_STEPS_MAX:
            raise Ping360Error(f"step_grad: {self.step_grad} (1..10, as auto_transmit's num_steps)")
        if self.mode == "sweep" and self.span_grad < self.step_grad:
            raise Ping360Error("start_grad, stop_grad: the sector must span at least one step")

    @property
    def span_grad(self) -> int:
        """Clockwise extent of the sector (400 for a full circle)."""
        span = (self.stop_grad - self.start_grad) % GRAD_PER_TURN
        return GRAD_PER_TURN if span == 0 else span

    @property
    def positions(self) -> int:
        """Distinct head angles a sweep visits (both ends included)."""
        return self.span_grad // self.step_grad + 1

    def angle(self, n: int) -> int:
        """Head angle (gradians) of ping n of the scan (n >= 0)."""
        if self.mode == "wrap" or self.span_grad == GRAD_PER_TURN:
            return wrap_grad(self.start_grad + n * self.step_grad)
        last = self.positions - 1
        k = n % (2 * last) if last > 0 else 0
        k = k if k <= last else 2 * last - k
        return wrap_grad(self.start_grad + k * self.step_grad)

    def sweep_pings(self) -> int:
        """Pings in one pass over the sector (a full turn for wrap)."""
        if self.mode == "wrap" or self.span_grad == GRAD_PER_TURN:
            return math.ceil(GRAD_PER_TURN / self.step_grad)
        return self.positions - 1


@dataclasses.dataclass(frozen=True, kw_only=True)
class SonarMount:
    """Where the head sits on the vehicle and which head angle points where (config of the sonar
    service and of the device emulator, which must agree, as a real head and its driver do)."""

    position_frd_m: tuple[float, float, float] = (0.15, 0.0, -0.2)  # body FRD: on top, a little forward
    head_offset_grad: int = 0  # the head angle that points ahead (ping-viewer displays a real head with 200)
    reversed: bool = False  # head angles grow anticlockwise seen from above (head mounted upside down)

    def __post_init__(self) -> None:
        if not 0 <= self.head_offset_grad < GRAD_PER_TURN:
            raise Ping360Error("head_offset_grad: must be in 0..399")
        if len(self.position_frd_m) != 3:
            raise Ping360Error("position_frd_m: [x, y, z]")

    def bearing_rad(self, angle_grad: int) -> float:
        """Body bearing (0 ahead, + starboard, in (-pi, pi]) of a head angle."""
        b = grad_to_rad(angle_grad - self.head_offset_grad) * (-1.0 if self.reversed else 1.0)
        return math.atan2(math.sin(b), math.cos(b))

    def angle_grad(self, bearing_deg: float) -> int:
        """The head angle that points at a body bearing (degrees, + starboard)."""
        grad = round(bearing_deg * GRAD_PER_TURN / 360.0) * (-1 if self.reversed else 1)
        return wrap_grad(self.head_offset_grad + grad)
