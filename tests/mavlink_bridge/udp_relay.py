"""A loopback UDP relay between a vehicle and its bridge that a test can cut (a tether cut)."""

from __future__ import annotations

import select
import socket
import threading


class UdpRelay:
    """Listens on `port_in` (the vehicle's udpout target), forwards to `dst_port` (the bridge's udpin)."""

    def __init__(self, listen_port: int, dst_port: int) -> None:
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.a.bind(("127.0.0.1", listen_port))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.b.bind(("127.0.0.1", 0))
        self.dst = ("127.0.0.1", dst_port)
        self.vehicle_addr: tuple[str, int] | None = None
        self.cut = threading.Event()
        self.stop = threading.Event()
        self.dropped = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            ready, _, _ = select.select([self.a, self.b], [], [], 0.05)
            for s in ready:
                data, addr = s.recvfrom(65536)
                if self.cut.is_set():
                    self.dropped += 1
                    continue
                if s is self.a:
                    self.vehicle_addr = addr
                    self.b.sendto(data, self.dst)
                elif self.vehicle_addr is not None:
                    self.a.sendto(data, self.vehicle_addr)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(1)
        self.a.close()
        self.b.close()
