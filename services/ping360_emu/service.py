"""Ping360 emulator: an emulated Ethernet Ping360 on a UDP port, for tests and demos without the head.

Not in the control loop: it speaks only the ping-protocol (brping's framing, device.py) on
`host`:`port` (loopback by default; a real Ethernet Ping360 listens on UDP 12345) and answers the
last host that wrote to it, as the device does. Its echoes are the simulated sonar's physics
(shared/sonar_physics.py) in the scenario's world, for the pose of the vehicle it is mounted on:
the newest `nav/state` (the start pose until one arrives). Real time on the wall clock, like a
device: a ping's reply leaves when the ping is over. It declares a liveliness token and serves
metrics like any service; the sonar service (`source = "udp:HOST:PORT"`) cannot tell it from a head.
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import select
import socket
import threading
from collections.abc import Sequence

from prometheus_client import Counter

from services.ping360_emu.device import EmulatedPing360, Outgoing, Pose
from shared import keys
from shared.bus import Bus
from shared.clock import Clock
from shared.config import ConfigError, ServiceConfig
from shared.ping360 import SPEED_OF_SOUND_MPS, SonarMount
from shared.runtime import run_service
from shared.scenario import ScenarioError, load_scenario
from shared.sonar_physics import SonarPhysics, SonarScene

log = logging.getLogger("uvla.ping360_emu")

RECEIVED = Counter("uvla_ping360_emu_messages_total", "ping-protocol messages received", ["message"])
SENT = Counter("uvla_ping360_emu_replies_total", "ping-protocol messages sent", ["message_id"])
BAD_FRAMES = Counter("uvla_ping360_emu_bad_frames_total", "Frames dropped for a bad checksum")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Ping360EmuConfig(ServiceConfig):
    host: str = "127.0.0.1"
    port: int = 12345  # the Ethernet Ping360's UDP port; 0: pick a free one and log it
    scenario: str = "case_study"
    seed: int = -1  # speckle; -1: the scenario's
    turbidity_ntu: float = -1.0
    device_id: int = 2
    speed_of_sound_mps: float = SPEED_OF_SOUND_MPS
    mount: SonarMount = dataclasses.field(default_factory=SonarMount)  # must match the sonar service's
    physics: SonarPhysics = dataclasses.field(default_factory=SonarPhysics)

    def __post_init__(self) -> None:
        try:
            load_scenario(self.scenario)
        except ScenarioError as e:
            raise ConfigError(f"scenario: {e}") from None
        if not 0 <= self.port < 65536:
            raise ConfigError("port: 0..65535")
        if not 1 <= self.device_id <= 254:
            raise ConfigError("device_id: 1..254")
        if self.clock != "wall":
            raise ConfigError("clock: the emulator is a device; it runs on the wall clock")


class Ping360EmuService:
    """Datagrams in -> EmulatedPing360 -> datagrams out when due; the pose from nav/state."""

    def __init__(self, config: Ping360EmuConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.clock = clock
        scenario = load_scenario(config.scenario)
        seed = scenario.seed if config.seed < 0 else config.seed
        self.device = EmulatedPing360(
            SonarScene(scenario, config.physics),
            config.mount,
            seed,
            device_id=config.device_id,
            speed_of_sound_mps=config.speed_of_sound_mps,
            turbidity_ntu=config.turbidity_ntu,
        )
        self.start = Pose(scenario.start.position_m, (0.0, 0.0, scenario.start.yaw_rad))
        self.navs = bus.subscribe(keys.NAV_STATE)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((config.host, config.port))
        self.sock.setblocking(False)
        self.port = int(self.sock.getsockname()[1])
        self.peer: tuple[str, int] | None = None
        self._out: list[tuple[int, int, Outgoing]] = []  # heap by due time
        self._n = 0
        log.info(
            "emulated Ping360 listening",
            extra={"host": config.host, "port": self.port, "scenario": scenario.name},
        )

    def pose(self) -> Pose:
        nav = self.navs.last()
        return self.start if nav is None else Pose(nav.position_ned_m, nav.euler_rad)

    def _queue(self, items: list[Outgoing]) -> None:
        for o in items:
            heapq.heappush(self._out, (o.due_ns, self._n, o))
            self._n += 1

    def poll(self) -> None:
        """Read what arrived, answer, send what is due; never blocks."""
        now = self.clock.now_ns()
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            self.peer = addr
            before = dict(self.device.received)
            bad = self.device.bad_frames
            self._queue(self.device.feed(data, now, self.pose()))
            for name, n in self.device.received.items():
                if n > before.get(name, 0):
                    RECEIVED.labels(name).inc(n - before.get(name, 0))
            if self.device.bad_frames > bad:
                BAD_FRAMES.inc(self.device.bad_frames - bad)
        self._queue(self.device.advance(now, self.pose()))
        while self._out and self._out[0][0] <= now:
            _, _, o = heapq.heappop(self._out)
            if self.peer is not None:
                try:
                    self.sock.sendto(o.data, self.peer)
                    SENT.labels(str(o.message_id)).inc()
                except OSError as e:  # the host went away: the next request names the new one
                    log.warning("reply not sent", extra={"error": str(e), "peer": self.peer})

    def _wait_s(self) -> float:
        now = self.clock.now_ns()
        times = [
            t for t in (self._out[0][0] if self._out else None, self.device.next_event_ns()) if t is not None
        ]
        return max(0.0, min(0.05, (min(times) - now) / 1e9)) if times else 0.05

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.poll()
            select.select([self.sock], [], [], self._wait_s())

    def close(self) -> None:
        self.sock.close()
        log.info(
            "emulated Ping360 stopped",
            extra={
                "pings": self.device.pings,
                "bad_frames": self.device.bad_frames,
                "nacks": self.device.nacks,
            },
        )


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("ping360_emu", Ping360EmuConfig, Ping360EmuService, argv)
