"""A MAVLink 2 connection by endpoint string, with a reader thread that only hands messages over.

Endpoints (config, never hard-coded): `udpin:0.0.0.0:14550` (listen, as a topside GCS does for
BlueOS), `udpout:HOST:PORT` (send to a listener), `tcp:HOST:PORT`, `tcpin:HOST:PORT`, or a serial
device `serial:/dev/ttyACM0:115200` (also `/dev/ttyACM0:115200`). pymavlink picks its wire version
from the MAVLINK20 environment variable when it loads a dialect, so it is set before the first
connection (MAVLink 2 framing; pymavlink itself sets it on the first MAVLink 2 packet it sees).
"""

from __future__ import annotations

import logging
import os
import threading
from collections import deque
from typing import Any

from shared.ardusub import DIALECT

log = logging.getLogger("uvla.mavlink")


class EndpointError(ValueError):
    """An endpoint string that names no MAVLink transport."""


def parse_endpoint(spec: str) -> tuple[str, str, int]:
    """-> (pymavlink device string, kind, baud). Raises EndpointError with the accepted forms."""
    s = spec.strip()
    for kind in ("udpin", "udpout", "tcpin", "tcp"):
        if s.startswith(kind + ":"):
            host, _, port = s[len(kind) + 1 :].rpartition(":")
            if not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise EndpointError(f"endpoint {spec!r}: expected {kind}:HOST:PORT")
            return s, kind, 0
    if s.startswith("serial:"):
        s = s[len("serial:") :]
    if s.startswith("/dev/"):
        dev, _, baud = s.rpartition(":")
        if not dev or not baud.isdigit():
            raise EndpointError(f"endpoint {spec!r}: expected serial:/dev/DEVICE:BAUD")
        return dev, "serial", int(baud)
    raise EndpointError(
        f"endpoint {spec!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
        "or serial:/dev/DEVICE:BAUD"
    )


class MavlinkLink:
    """One pymavlink connection: `send(msg)` from the service thread; a reader thread feeds `inbox`."""

    def __init__(
        self,
        endpoint: str,
        system_id: int,
        component_id: int,
        wake: threading.Event | None = None,
        depth: int = 4096,
    ) -> None:
        device, self.kind, baud = parse_endpoint(endpoint)
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil  # imported here: nothing happens at import time of this module

        try:
            if self.kind == "serial":
                self.conn = mavutil.mavlink_connection(
                    device, baud=baud, source_system=system_id, source_component=component_id, dialect=DIALECT
                )
            else:
                self.conn = mavutil.mavlink_connection(
                    device, source_system=system_id, source_component=component_id, dialect=DIALECT
                )
        except OSError as e:
            raise ConnectionError(f"cannot open MAVLink endpoint {endpoint!r}: {e}") from None
        self.endpoint = endpoint
        self.inbox: deque[tuple[Any, int]] = deque(maxlen=depth)
        self.wake = wake or threading.Event()
        self.received = 0
        self.bad = 0
        self.sent = 0
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._clock_ns = _monotonic_wall_ns
        self._thread = threading.Thread(target=self._read, daemon=True, name="mavlink-reader")
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ValueError) as e:  # a closed socket at shutdown, a serial hiccup
                if self._stop.is_set():
                    return
                log.warning("MAVLink read failed", extra={"endpoint": self.endpoint, "error": str(e)})
                self._stop.wait(0.1)
                continue
            if msg is None:
                continue
            if msg.get_type() == "BAD_DATA":
                self.bad += 1
                continue
            self.received += 1
            self.inbox.append((msg, self._clock_ns()))
            self.wake.set()

    def take(self) -> tuple[Any, int] | None:
        """The oldest (message, wall ns when it arrived), or None."""
        try:
            return self.inbox.popleft()
        except IndexError:
            return None

    def send(self, msg: Any) -> bool:
        """Put one message on the wire; False if there is no peer yet (udpin before its first packet)."""
        with self._send_lock:
            try:
                self.conn.mav.send(msg)
            except OSError as e:
                log.debug("MAVLink send failed", extra={"endpoint": self.endpoint, "error": str(e)})
                return False
        self.sent += 1
        return True

    @property
    def mav(self) -> Any:
        return self.conn.mav

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        try:
            self.conn.close()
        except OSError:
            pass


def _monotonic_wall_ns() -> int:
    import time

    return time.time_ns()
