"""A Ping360 through Blue Robotics' own library (`brping.Ping360`), over serial or UDP.

The one code path for a real head and for the emulator (services/ping360_emu): framing, checksums
and message layouts are brping's; nothing here knows which one answers. Blocking calls (brping
waits on the device), so the service calls them from its own loop, never from a bus callback.
"""

from __future__ import annotations

import contextlib
import io
import logging
from dataclasses import dataclass

from brping import Ping360, definitions

from shared.ping360 import PING360_MODE, Ping360Error, PingSettings, ScanPattern

log = logging.getLogger("uvla.sonar.device")


class DeviceError(Exception):
    """The device did not answer, refused a request (NACK) or could not be opened."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


@dataclass(frozen=True)
class DevicePing:
    """One device_data (or auto_device_data) as the device sent it."""

    angle_grad: int
    settings: PingSettings
    data: bytes


class Ping360Link:
    """Open, ping, auto-scan, close. `kind` "udp" (where = host, arg = port) or "serial" (device, baud)."""

    def __init__(self, kind: str, where: str, arg: int, reply_timeout_s: float = 4.0) -> None:
        self.kind = kind
        self.where = where
        self.arg = arg
        self.timeout_s = reply_timeout_s
        self.dev: Ping360 | None = None
        self.info: dict[str, int] = {}

    @property
    def name(self) -> str:
        return f"ping360:{self.kind}:{self.where}:{self.arg}"

    def open(self) -> None:
        dev = Ping360()
        # brping prints what it opens; the service logs it instead (JSON lines on stderr).
        with contextlib.redirect_stdout(io.StringIO()):
            try:
                if self.kind == "udp":
                    dev.connect_udp(self.where, self.arg)
                else:
                    dev.connect_serial(self.where, self.arg)
            except Exception as e:  # brping raises a bare Exception for a port that does not open
                raise DeviceError("open", str(e)[:300]) from None
            try:
                ok = dev.initialize()
            except OSError as e:
                self._close(dev)
                raise DeviceError("no_answer", f"{self.name}: {e}") from None
        if not ok:
            self._close(dev)
            raise DeviceError("no_answer", f"no protocol_version / device_data from {self.name}")
        self.dev = dev
        try:
            info = dev.get_device_information()
        except OSError:
            info = None
        self.info = dict(info) if info else {}
        log.info("sonar device open", extra={"device": self.name, "info": self.info})

    def _device(self) -> Ping360:
        if self.dev is None:
            raise DeviceError("closed", "the link is not open")
        return self.dev

    def _reply(self, ids: list[int]) -> DevicePing | None:
        dev = self._device()
        try:
            msg = dev.wait_message([*ids, definitions.COMMON_NACK], self.timeout_s)
        except OSError as e:  # a UDP peer that went away (ICMP port unreachable), a serial port unplugged
            raise DeviceError("io", str(e)[:300]) from None
        if msg is None:
            return None
        if msg.message_id == definitions.COMMON_NACK:
            raise DeviceError(
                "nack", f"{getattr(msg, 'nacked_id', '?')}: {str(getattr(msg, 'nack_message', ''))[:200]}"
            )
        try:
            settings = PingSettings(
                gain=msg.gain_setting,
                transmit_duration_us=msg.transmit_duration,
                sample_period_ticks=msg.sample_period,
                transmit_frequency_khz=msg.transmit_frequency,
                number_of_samples=msg.number_of_samples,
            )
        except Ping360Error as e:
            raise DeviceError("bad_reply", f"settings out of range: {e}") from None
        data = bytes(msg.data)
        if len(data) != msg.number_of_samples:
            raise DeviceError(
                "bad_reply", f"{len(data)} samples for number_of_samples {msg.number_of_samples}"
            )
        return DevicePing(angle_grad=int(msg.angle) % 400, settings=settings, data=data)

    def ping(self, angle_grad: int, s: PingSettings) -> DevicePing | None:
        """Move to `angle_grad`, transmit, wait for device_data (None on a timeout)."""
        try:
            self._device().control_transducer(
                PING360_MODE,
                s.gain,
                angle_grad,
                s.transmit_duration_us,
                s.sample_period_ticks,
                s.transmit_frequency_khz,
                s.number_of_samples,
                1,
                0,
            )
        except OSError as e:
            raise DeviceError("io", str(e)[:300]) from None
        return self._reply([definitions.PING360_DEVICE_DATA])

    def start_auto(self, pattern: ScanPattern, s: PingSettings, delay_ms: int = 0) -> None:
        """auto_transmit: the head scans start..stop by itself and streams auto_device_data."""
        try:
            self._device().control_auto_transmit(
                PING360_MODE,
                s.gain,
                s.transmit_duration_us,
                s.sample_period_ticks,
                s.transmit_frequency_khz,
                s.number_of_samples,
                pattern.start_grad,
                pattern.stop_grad,
                pattern.step_grad,
                delay_ms,
            )
        except OSError as e:
            raise DeviceError("io", str(e)[:300]) from None

    def next_auto(self) -> DevicePing | None:
        return self._reply([definitions.PING360_AUTO_DEVICE_DATA, definitions.PING360_DEVICE_DATA])

    def stop_auto(self) -> None:
        if self.dev is not None:
            with contextlib.suppress(OSError):  # the device is gone already: nothing left to stop
                self.dev.control_motor_off()

    def close(self) -> None:
        if self.dev is not None:
            self._close(self.dev)
            self.dev = None

    @staticmethod
    def _close(dev: Ping360) -> None:
        io_dev = getattr(dev, "iodev", None)
        if io_dev is not None:
            with contextlib.suppress(OSError):
                io_dev.close()
