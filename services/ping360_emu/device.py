"""The emulated Ping360's firmware side of the ping-protocol, free of sockets.

Messages in and out are brping's own `PingMessage`s (framing "BR", length, id, src/dst, payload,
16-bit checksum: packed and parsed by brping, never by hand). What it answers, as the firmware does:

- `general_request` for `protocol_version`, `device_information` (device_type 2: Ping360) or
  `device_data` (the current settings, no samples): at once.
- `transducer` (2601): new settings (kept within the firmware's limits, or NACKed when outside the
  protocol's ranges); with `transmit` = 1 the head moves to `angle` and pings; `device_data` (2300)
  with the samples comes back when the ping is over (motor move + pulse + 2R/c), without: at once.
- `auto_transmit` (2602): the head scans start..stop in `num_steps` by itself (back and forth over
  a sector, round and round when start = stop) and streams `auto_device_data` (2301) after each ping,
  `delay` ms apart, until `motor_off` (2903) or a `transducer` request.
- anything else: NACK naming the message. A frame with a bad checksum is dropped (counted).

The echo samples come from shared/sonar_physics.py for the pose the caller gives (the vehicle the
emulated head sits on). Pure: the caller owns time (`now_ns`) and the socket.
"""

from __future__ import annotations

import dataclasses

from brping import PingMessage, PingParser, definitions

from shared.ping360 import (
    FIRMWARE_TRANSMIT_MIN_US,
    GRAD_PER_TURN,
    PING360_MODE,
    Ping360Error,
    PingSettings,
    ScanPattern,
    SonarMount,
    ping_duration_s,
    transmit_duration_max_us,
)
from shared.sonar_physics import SonarScene

Vec3 = tuple[float, float, float]
PROTOCOL_VERSION = (1, 0, 0)
_TEXT_OR_VARIABLE = frozenset(
    {
        definitions.COMMON_NACK,
        definitions.COMMON_ASCII_TEXT,
        definitions.PING360_DEVICE_DATA,
        definitions.PING360_AUTO_DEVICE_DATA,
    }
)


class _Message(PingMessage):
    """brping's PingMessage, able to pack an empty variable field (device_data with no samples) and
    to make a NACK (brping starts its text field as the number 0, then takes its len()).

    brping leaves an empty field out of the struct format but still packs its value; "0s" packs
    the empty bytes as nothing, so the frame is exactly what brping parses back."""

    def update_payload_length(self) -> None:
        fields = self.payload_dict[self.message_id]["field_names"]
        if (
            fields
            and isinstance(getattr(self, fields[-1], None), int)
            and self.message_id in _TEXT_OR_VARIABLE
        ):
            setattr(self, fields[-1], bytearray())
        super().update_payload_length()

    def get_payload_format(self) -> str:
        fmt: str = super().get_payload_format()
        fields = self.payload_dict[self.message_id]["field_names"]
        if (
            fields
            and not fmt.endswith("s")
            and isinstance(getattr(self, fields[-1], None), (bytes, bytearray))
        ):
            return fmt + "0s"
        return fmt


@dataclasses.dataclass(frozen=True)
class Pose:
    position_ned_m: Vec3
    euler_rad: Vec3


@dataclasses.dataclass(frozen=True)
class Outgoing:
    """Bytes to send once the clock reaches `due_ns`."""

    due_ns: int
    data: bytes
    message_id: int


@dataclasses.dataclass
class _Auto:
    pattern: ScanPattern
    delay_ns: int
    index: int = 0
    next_ns: int = 0


class EmulatedPing360:
    """A Ping360 head and its firmware: feed it received bytes, take the replies that are due."""

    def __init__(
        self,
        scene: SonarScene,
        mount: SonarMount,
        seed: int,
        *,
        device_id: int = 2,
        firmware: tuple[int, int, int] = (3, 3, 0),
        speed_of_sound_mps: float = 1500.0,
        turbidity_ntu: float = -1.0,
    ) -> None:
        self.scene = scene
        self.mount = mount
        self.seed = seed
        self.device_id = device_id
        self.firmware = firmware
        self.c = speed_of_sound_mps
        self.turbidity_ntu = turbidity_ntu
        self.parser = PingParser()
        self.settings = PingSettings()
        self.angle = 0
        self.busy_until_ns = 0  # the head is moving or listening until then
        self.auto: _Auto | None = None
        self.pings = 0
        self.received: dict[str, int] = {}
        self.bad_frames = 0
        self.nacks = 0

    # --- bytes in -----------------------------------------------------------------------------

    def feed(self, data: bytes, now_ns: int, pose: Pose) -> list[Outgoing]:
        """Bytes from the host (a datagram, or whatever a serial read gave); the replies they cause."""
        out: list[Outgoing] = []
        for b in data:
            state = self.parser.parse_byte(b)
            if state == PingParser.NEW_MESSAGE:
                out += self.handle(self.parser.rx_msg, now_ns, pose)
            elif state == PingParser.ERROR:
                self.bad_frames += 1
        return out

    def handle(self, msg: PingMessage, now_ns: int, pose: Pose) -> list[Outgoing]:
        name = getattr(msg, "name", str(msg.message_id))
        self.received[name] = self.received.get(name, 0) + 1
        mid = msg.message_id
        if mid == definitions.COMMON_GENERAL_REQUEST:
            return self._on_request(int(msg.requested_id), now_ns)
        if mid == definitions.PING360_TRANSDUCER:
            return self._on_transducer(msg, now_ns, pose)
        if mid == definitions.PING360_AUTO_TRANSMIT:
            return self._on_auto(msg, now_ns)
        if mid == definitions.PING360_MOTOR_OFF:
            self.auto = None
            return []
        if mid == definitions.PING360_RESET:
            self.auto = None
            self.settings = PingSettings()
            self.angle = 0
            return []
        return [self._nack(mid, f"message {mid} is not handled by this device", now_ns)]

    # --- replies ------------------------------------------------------------------------------

    def _pack(self, msg: PingMessage, due_ns: int) -> Outgoing:
        msg.src_device_id = self.device_id
        msg.dst_device_id = 0
        return Outgoing(due_ns, bytes(msg.pack_msg_data()), msg.message_id)

    def _nack(self, nacked: int, text: str, now_ns: int) -> Outgoing:
        self.nacks += 1
        m = _Message(definitions.COMMON_NACK)
        m.nacked_id = nacked
        m.nack_message = text.encode("ascii", "replace")[:100]
        return self._pack(m, now_ns)

    def _device_data(self, data: bytes, due_ns: int, auto: _Auto | None = None) -> Outgoing:
        s = self.settings
        m = _Message(definitions.PING360_AUTO_DEVICE_DATA if auto else definitions.PING360_DEVICE_DATA)
        m.mode = PING360_MODE
        m.gain_setting = s.gain
        m.angle = self.angle
        m.transmit_duration = s.applied_transmit_us()
        m.sample_period = s.sample_period_ticks
        m.transmit_frequency = s.transmit_frequency_khz
        m.number_of_samples = s.number_of_samples
        if auto is not None:
            m.start_angle = auto.pattern.start_grad
            m.stop_angle = auto.pattern.stop_grad
            m.num_steps = auto.pattern.step_grad
            m.delay = auto.delay_ns // 1_000_000
        m.data = bytearray(data)
        m.data_length = len(data)
        return self._pack(m, due_ns)

    def _on_request(self, requested: int, now_ns: int) -> list[Outgoing]:
        if requested == definitions.COMMON_PROTOCOL_VERSION:
            m = _Message(definitions.COMMON_PROTOCOL_VERSION)
            m.version_major, m.version_minor, m.version_patch = PROTOCOL_VERSION
            return [self._pack(m, now_ns)]
        if requested == definitions.COMMON_DEVICE_INFORMATION:
            m = _Message(definitions.COMMON_DEVICE_INFORMATION)
            m.device_type = 2  # Ping360
            m.device_revision = 1
            m.firmware_version_major, m.firmware_version_minor, m.firmware_version_patch = self.firmware
            return [self._pack(m, now_ns)]
        if requested == definitions.PING360_DEVICE_DATA:
            return [self._device_data(b"", max(now_ns, self.busy_until_ns))]
        return [self._nack(definitions.COMMON_GENERAL_REQUEST, f"cannot send message {requested}", now_ns)]

    def _settings_from(self, msg: PingMessage) -> PingSettings:
        # The firmware keeps the pulse within its limits rather than refusing it.
        tx = max(
            FIRMWARE_TRANSMIT_MIN_US,
            min(int(msg.transmit_duration), transmit_duration_max_us(int(msg.sample_period))),
        )
        return PingSettings(
            gain=int(msg.gain_setting),
            transmit_duration_us=tx,
            sample_period_ticks=int(msg.sample_period),
            transmit_frequency_khz=int(msg.transmit_frequency),
            number_of_samples=int(msg.number_of_samples),
        )

    def _on_transducer(self, msg: PingMessage, now_ns: int, pose: Pose) -> list[Outgoing]:
        self.auto = None  # a host that asks for pings has taken the head back
        try:
            self.settings = self._settings_from(msg)
        except Ping360Error as e:
            return [self._nack(definitions.PING360_TRANSDUCER, str(e), now_ns)]
        angle = int(msg.angle)
        if not 0 <= angle < GRAD_PER_TURN:
            return [self._nack(definitions.PING360_TRANSDUCER, f"angle {angle} not in 0..399", now_ns)]
        if not int(msg.transmit):
            self.angle = angle
            return [self._device_data(b"", max(now_ns, self.busy_until_ns))]
        return [self._ping(angle, max(now_ns, self.busy_until_ns), pose)]

    def _ping(self, angle: int, start_ns: int, pose: Pose, auto: _Auto | None = None) -> Outgoing:
        move = abs(angle - self.angle) % GRAD_PER_TURN
        move = min(move, GRAD_PER_TURN - move)
        self.angle = angle
        duration_ns = int(round(ping_duration_s(self.settings, move, self.c) * 1e9))
        data = self.scene.ping(
            pose.position_ned_m,
            pose.euler_rad,
            self.mount.bearing_rad(angle),
            self.settings,
            seed=self.seed,
            index=self.pings,
            mount_frd_m=self.mount.position_frd_m,
            turbidity_ntu=self.turbidity_ntu,
        )
        self.pings += 1
        self.busy_until_ns = start_ns + duration_ns
        return self._device_data(data.tobytes(), self.busy_until_ns, auto)

    def _on_auto(self, msg: PingMessage, now_ns: int) -> list[Outgoing]:
        try:
            self.settings = self._settings_from(msg)
            pattern = ScanPattern(
                start_grad=int(msg.start_angle),
                stop_grad=int(msg.stop_angle),
                step_grad=int(msg.num_steps),
                mode="wrap" if int(msg.start_angle) == int(msg.stop_angle) else "sweep",
            )
        except Ping360Error as e:
            return [self._nack(definitions.PING360_AUTO_TRANSMIT, str(e), now_ns)]
        delay_ms = int(msg.delay)
        if not 0 <= delay_ms <= 100:
            return [
                self._nack(definitions.PING360_AUTO_TRANSMIT, f"delay {delay_ms} not in 0..100 ms", now_ns)
            ]
        self.auto = _Auto(pattern, delay_ms * 1_000_000, 0, max(now_ns, self.busy_until_ns))
        return []

    def advance(self, now_ns: int, pose: Pose) -> list[Outgoing]:
        """Auto-transmit: the pings whose turn has come by now (one at a time, each after the last)."""
        a = self.auto
        if a is None or now_ns < a.next_ns:
            return []
        out = self._ping(a.pattern.angle(a.index), a.next_ns, pose, a)
        a.index += 1
        a.next_ns = self.busy_until_ns + a.delay_ns
        return [out]

    def next_event_ns(self) -> int | None:
        return self.auto.next_ns if self.auto is not None else None
