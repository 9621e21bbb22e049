"""Sonar: a scanning sonar of the Ping360 class on the bus, simulated or a real device.

Consumes `nav/state` (the pose stamped on each ping; the simulated source pings on its states).
Produces `sonar/ping` (SonarPing, every ping, queued) and `sonar/image` (SonarImage, the fan as
the scan fills in, every `image.every_pings` pings, latest-only).

Sources (`source`): "sim" answers each NavState with the pings due by then from the scenario's
world (scan.py, shared/sonar_physics.py): reproducible in lockstep, where the simulator waits for
each ping (`wait_for_sonar`). "udp:HOST:PORT" / "serial:DEVICE[:BAUD]" drive a real Ping360 through
brping (device.py), one `transducer` request per ping or the head's own `auto_transmit` scan; the
emulator services/ping360_emu answers on the same path. A device that stops answering is counted
(`uvla_sonar_device_timeouts_total`), reopened after `device.reconnect_after` timeouts, and sends
nothing meanwhile: the collision guard treats a silent sonar as lost.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence

from prometheus_client import Counter, Histogram

from services.sonar.config import SonarConfig, parse_source
from services.sonar.device import DeviceError, DevicePing, Ping360Link
from services.sonar.scan import FanPublisher, Scan, SimulatedSonar
from shared import keys
from shared.bus import Bus
from shared.clock import Clock
from shared.messages import NavState, SonarImage, SonarPing
from shared.runtime import run_service
from shared.scenario import load_scenario
from shared.sonar_fan import FanGeometry
from shared.sonar_physics import SonarScene
from shared.wire import EncodeError

log = logging.getLogger("uvla.sonar")

PINGS = Counter("uvla_sonar_pings_total", "Pings published", ["source"])
IMAGES = Counter("uvla_sonar_images_total", "Fan images published")
TIMEOUTS = Counter("uvla_sonar_device_timeouts_total", "Pings the device did not answer in time")
DEVICE_ERRORS = Counter(
    "uvla_sonar_device_errors_total", "Device refusals, bad replies and failed opens", ["kind"]
)
DEVICE_ERROR_KINDS = ("open", "no_answer", "nack", "bad_reply", "io", "closed")
PING_SECONDS = Histogram(
    "uvla_sonar_ping_seconds",
    "Wall time to make one ping: the physics (simulated) or the round trip (device)",
    buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 4.0),
)


class SonarService:
    """Pings from the configured source onto the bus; `poll()` is one non-blocking pass (simulated)."""

    def __init__(self, config: SonarConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.bus = bus
        self.clock = clock
        sc = config.scan
        self.scan = Scan(sc.settings(), sc.pattern(config.mount), config.mount, sc.speed_of_sound_mps)
        self.kind, where, arg = parse_source(config.source)
        self.navs = bus.subscribe(keys.NAV_STATE)
        self.ping_pub = bus.publisher(keys.SONAR_PING)
        self.image_pub = bus.publisher(keys.SONAR_IMAGE)
        geometry = FanGeometry(
            range_m=sc.range_m, half_sector_rad=sc.half_sector_rad, width_px=config.image.width_px
        )
        im = config.image
        self.sim: SimulatedSonar | None = None
        self.link: Ping360Link | None = None
        if self.kind == "sim":
            scenario = load_scenario(config.scenario)
            seed = scenario.seed if config.seed < 0 else config.seed
            self.sim = SimulatedSonar(
                SonarScene(scenario, config.physics), self.scan, seed, config.turbidity_ntu
            )
            self.fan = FanPublisher(
                geometry, im.every_pings, im.max_age_s, im.jpeg_quality, self.scan.duration_ns
            )
        else:
            self.link = Ping360Link(self.kind, where, arg, config.device.reply_timeout_s)
            self.fan = FanPublisher(geometry, im.every_pings, im.max_age_s, im.jpeg_quality)
        self.nav: NavState | None = None
        self.pings = 0
        self.images = 0
        self.last_ping: SonarPing | None = None
        self.last_image: SonarImage | None = None
        self._seq = 0
        self._timeouts = 0
        self._auto = False
        for (
            kind
        ) in DEVICE_ERROR_KINDS:  # every series exists from the start (at 0): dashboards and alerts see them
            DEVICE_ERRORS.labels(kind)
        PINGS.labels(self.kind)
        log.info(
            "sonar ready",
            extra={
                "source": config.source,
                "range_m": sc.range_m,
                "step_grad": sc.step_grad,
                "sector_deg": [sc.start_deg, sc.stop_deg],
                "ping_s": self.scan.duration_ns / 1e9,
                "samples": self.scan.settings.number_of_samples,
            },
        )

    # --- publishing ------------------------------------------------------------------------------

    def _publish(self, ping: SonarPing, fresh: bool = True) -> None:
        try:
            self.ping_pub.put(ping)
        except EncodeError as e:  # only a broken pose gets here: that ping is lost, the scan goes on
            log.error("ping does not encode", extra={"reason": e.reason, "detail": e.detail[:200]})
            return
        self.last_ping = ping
        if not fresh:
            # A ping sent again for a re-sent state is already in the picture; the picture it made is
            # sent again too (a cerebellum that started after it still gets the fan of this step).
            if self.last_image is not None and self.last_image.ping_seq == ping.seq:
                self.image_pub.put(self.last_image)
            return
        self.pings += 1
        PINGS.labels(self.kind).inc()
        image = self.fan.add(ping)
        if image is not None:
            self.image_pub.put(image)
            self.last_image = image
            self.images += 1
            IMAGES.inc()

    # --- simulated source ------------------------------------------------------------------------

    def handle_state(self, nav: NavState) -> list[SonarPing]:
        """The pings due by this state, published (simulated source)."""
        assert self.sim is not None
        fresh = nav.seq != self.sim.last_seq
        t0 = time.perf_counter()
        batch = self.sim.on_state(nav)
        if batch and fresh:
            PING_SECONDS.observe((time.perf_counter() - t0) / len(batch))
        for p in batch:
            self._publish(p, fresh)
        return batch

    def poll(self) -> list[SonarPing]:
        """Non-blocking: the newest state's pings (simulated source)."""
        nav = self.navs.take()
        return [] if nav is None else self.handle_state(nav)

    # --- device source ---------------------------------------------------------------------------

    def _open(self, stop: threading.Event) -> bool:
        assert self.link is not None
        while not stop.is_set():
            try:
                self.link.open()
                if self.config.scan.method == "auto":
                    self.link.start_auto(self.scan.pattern, self.scan.settings)
                    self._auto = True
                self._timeouts = 0
                return True
            except DeviceError as e:
                DEVICE_ERRORS.labels(e.kind).inc()
                log.error("sonar device not available", extra={"device": self.link.name, "error": str(e)})
                self.link.close()
                stop.wait(max(self.config.device.reconnect_wait_s, 0.1))
        return False

    def device_step(self) -> SonarPing | None:
        """One ping from the device (blocking up to the reply timeout); None when it did not answer."""
        assert self.link is not None
        nav = self.navs.last()
        angle = self.scan.pattern.angle(self._seq)
        t0 = time.perf_counter()
        try:
            reply: DevicePing | None = (
                self.link.next_auto() if self._auto else self.link.ping(angle, self.scan.settings)
            )
        except DeviceError as e:
            DEVICE_ERRORS.labels(e.kind).inc()
            self._timeouts += (
                1  # a refusal or an I/O error counts towards reopening the link, as silence does
            )
            if self._timeouts == 1 or self._timeouts % 10 == 0:
                log.warning(
                    "sonar device error",
                    extra={"error": str(e), "angle_grad": angle, "errors": self._timeouts},
                )
            return None
        if reply is None:
            self._timeouts += 1
            TIMEOUTS.inc()
            if self._timeouts == 1 or self._timeouts % 10 == 0:
                log.warning(
                    "sonar device did not answer", extra={"angle_grad": angle, "timeouts": self._timeouts}
                )
            return None
        PING_SECONDS.observe(time.perf_counter() - t0)
        self._timeouts = 0
        ping = self.scan.message(
            seq=self._seq,
            angle_grad=reply.angle_grad,
            data=reply.data,
            stamp_ns=self.clock.now_ns(),
            nav=self.navs.last() or nav,
            settings=reply.settings,
            source=self.link.name,
        )
        self._seq += 1
        self._publish(ping)
        return ping

    # --- the process -----------------------------------------------------------------------------

    def run(self, stop: threading.Event) -> None:
        if self.sim is not None:
            while not stop.is_set():
                nav = self.navs.wait(0.5, stop)
                if nav is not None:
                    self.handle_state(nav)
            return
        assert self.link is not None
        if not self._open(stop):
            return
        while not stop.is_set():
            self.device_step()
            if self._timeouts >= self.config.device.reconnect_after:
                log.warning(
                    "reopening the sonar device", extra={"device": self.link.name, "timeouts": self._timeouts}
                )
                self.link.close()
                self._auto = False
                if not self._open(stop):
                    return

    def close(self) -> None:
        if self.link is not None:
            if self._auto:
                self.link.stop_auto()
            self.link.close()
        log.info("sonar stopped", extra={"pings": self.pings, "images": self.images})


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("sonar", SonarConfig, SonarService, argv)
