"""Link emulator: the only path between the vehicle's key space and the shore's.

Consumes raw payloads on `uvla/{v}/uplink/**` (vehicle bus) and `uvla/shore/{v}/downlink/**`
(shore bus), routed by `shared.keys.LINK_ROUTES`; produces the same bytes, byte-exact, on the
mapped key of the other side once the active link profile lets them through; publishes
`link/state` (~2 Hz and on change). The shore side is its own Zenoh session, so the two sides may
be separate Zenoh networks. The surface profile is active only while the vehicle is surfaced
(scenario or configured windows, or depth on `nav/state`), the underwater profile otherwise.

A payload that does not decode as its route's message is dropped (counted as `undecodable`,
and in `uvla_messages_rejected_total`): garbage must not spend acoustic airtime.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Sequence
from typing import Literal

from prometheus_client import Counter, Gauge, Histogram

from services.link_emu.profiles import load_profile
from services.link_emu.shaper import DIRECTIONS, NS, Delivered, Direction, LinkProfile, LinkShaper
from services.link_emu.windows import DepthSurfacing, WindowSchedule
from shared import keys, lockstep
from shared.bus import Bus, RawInbox, ZenohBus
from shared.clock import Clock, perf_ns
from shared.config import BusConfig, ConfigError, ServiceConfig
from shared.keys import Delivery, Route
from shared.lockstep import OptionalParticipant, Participant
from shared.messages import LinkState
from shared.runtime import run_service
from shared.scenario import ScenarioError, load_scenario
from shared.wire import DecodeError, decode

log = logging.getLogger("uvla.link_emu")

BYTES = Counter("uvla_link_bytes_total", "Payload bytes by direction and outcome", ["direction", "outcome"])
MESSAGES = Counter("uvla_link_messages_total", "Messages by direction and outcome", ["direction", "outcome"])
DROPPED = Counter(
    "uvla_link_dropped_total", "Messages dropped by the link, by reason", ["direction", "reason"]
)
QUEUE_DEPTH = Gauge("uvla_link_queue_depth", "Messages waiting or being sent", ["direction"])
LATENCY = Histogram(
    "uvla_link_latency_seconds",
    "One-way latency of delivered messages (offer to delivery, service clock)",
    ["direction"],
    buckets=(0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.25, 0.5, 1, 2, 5, 10, 20, 60, 120, 300, 600, 1800),
)
RETRANSMITS = Counter("uvla_link_retransmits_total", "Fragments sent again by ARQ", ["direction"])
SURFACED = Gauge("uvla_link_surfaced", "1 while the surface profile is active")
PROFILE_INFO = Gauge("uvla_link_profile", "1 for the active link profile, 0 for the other", ["profile"])


@dataclasses.dataclass(frozen=True, kw_only=True)
class LinkEmuConfig(ServiceConfig):
    vehicle_bus: BusConfig | None = None  # None: the service's own `bus` is the vehicle side
    shore_bus: BusConfig | None = None  # None: a second session with the vehicle side's settings
    underwater_profile: str = "acoustic_psk_mid"  # preset name or path to a profile .toml; "none": no modem
    surface_profile: str = "surface_wifi"
    surfacing: Literal["scenario", "schedule", "depth", "always", "never"] = "scenario"
    scenario: str = "case_study"  # surfacing = "scenario": its surface_windows_s
    surface_windows_s: tuple[tuple[float, float], ...] = ()  # surfacing = "schedule": [start, end) s
    surface_depth_m: float = 0.3  # surfacing = "depth": surfaced above this depth
    surface_hysteresis_m: float = 0.1
    down_policy: Literal["queue", "drop"] = "queue"  # while a direction has no link
    max_queue_age_s: float = 0.0  # drop messages that waited longer (0: never)
    seed: int = 0
    state_rate_hz: float = 2.0
    state_min_interval_s: float = 0.1  # on-change publications are at most this often
    poll_period_s: float = 0.002
    ingress_depth: int = 65536  # raw samples buffered between the Zenoh callback and poll()
    # Lockstep gate (simulation): while anything is in flight, hold the sim clock at the step of
    # the next delivery, deliver there, and hand the clock to the receiver of a plan request
    # (`hand_over_up`) or a plan/mission (`hand_over_down`), so deliveries fall on the same step
    # in every run however the processes are scheduled. Senders hold the clock for `participant`.
    clock_gate: bool = False
    participant: Participant = "link_emu"
    hand_over_up: OptionalParticipant = ""
    hand_over_down: OptionalParticipant = ""
    step_s: float = 0.02  # the simulator's step, to turn a delivery time into a step

    def __post_init__(self) -> None:
        # Checked here, before the service connects: a bad file is exit code 2 at once.
        if self.surfacing == "scenario":
            try:
                load_scenario(self.scenario)
            except ScenarioError as e:
                raise ConfigError(f"scenario: {e}") from None
        if not self.state_rate_hz > 0:
            raise ConfigError("state_rate_hz: must be > 0")
        if not 0 < self.poll_period_s <= 1:
            raise ConfigError("poll_period_s: must be in (0, 1]")
        if self.ingress_depth < 1:
            raise ConfigError("ingress_depth: must be >= 1")
        if self.max_queue_age_s < 0:
            raise ConfigError("max_queue_age_s: must be >= 0")
        if self.surfacing == "schedule" and not self.surface_windows_s:
            raise ConfigError("surface_windows_s: surfacing = 'schedule' needs at least one window")


@dataclasses.dataclass(frozen=True)
class _Leg:
    route: Route
    direction: Direction
    dst_key: str
    latest: bool


class LinkEmu:
    """Vehicle uplink -> shore, shore downlink -> vehicle, shaped by the active link profile."""

    def __init__(self, config: LinkEmuConfig, bus: Bus, clock: Clock, shore_bus: Bus | None = None) -> None:
        self.config = config
        self.clock = clock
        # Everything that can fail on bad config happens before any extra session is opened.
        self.underwater: LinkProfile = load_profile(config.underwater_profile)
        self.surface: LinkProfile = load_profile(config.surface_profile)
        self.schedule: WindowSchedule | None = None
        self.depth: DepthSurfacing | None = None
        if config.surfacing == "scenario":
            try:
                self.schedule = WindowSchedule(load_scenario(config.scenario).surface_windows_s)
            except ScenarioError as e:
                raise ConfigError(f"scenario: {e}") from None
        elif config.surfacing == "schedule":
            self.schedule = WindowSchedule(config.surface_windows_s)
        elif config.surfacing == "depth":
            self.depth = DepthSurfacing(config.surface_depth_m, config.surface_hysteresis_m)
        self._owned: list[Bus] = []
        try:
            if config.vehicle_bus is None:
                self.vehicle = bus
            else:
                self.vehicle = ZenohBus.open(config.vehicle_bus)
                self._owned.append(self.vehicle)
            if shore_bus is not None:
                self.shore = shore_bus
            else:
                self.shore = ZenohBus.open(config.shore_bus or config.vehicle_bus or config.bus)
                self._owned.append(self.shore)
            self._wire()
        except BaseException:
            self.close()
            raise

    def _wire(self) -> None:
        v, s = self.vehicle, self.shore
        self.legs: dict[str, _Leg] = {}
        for r in keys.LINK_ROUTES:
            src_bus, dst_bus = (v, s) if r.direction == "up" else (s, v)
            direction: Direction = "up" if r.direction == "up" else "down"
            self.legs[src_bus.key(r.src)] = _Leg(
                r, direction, dst_bus.key(r.dst), r.src.delivery is Delivery.LATEST
            )
            dst_bus.publisher(r.dst)  # declared: queued routes then block rather than drop under a burst
        depth = self.config.ingress_depth
        self.uplink: RawInbox = v.subscribe_raw(v.key_of(keys.VEHICLE_UPLINK_WILDCARD), depth)
        self.downlink: RawInbox = s.subscribe_raw(s.key_of(keys.SHORE_DOWNLINK_WILDCARD), depth)
        self._inbox_dropped = {"up": 0, "down": 0}
        self.nav = v.subscribe(keys.NAV_STATE) if self.depth is not None else None
        self.state_pub = v.publisher(keys.LINK_STATE)
        self.shore_state_pub = s.publisher(keys.SHORE_LINK_STATE)  # the shore picks its plan's form by it
        self.hold_pub = v.publisher(keys.SIM_HOLD)
        self._gate: int | None = None  # the step our hold is set for (None: not holding)
        self._gate_dirty = False
        self.t0_ns = 0 if self.clock.is_sim() else self.clock.now_ns()
        now = self.clock.now_ns()
        # Window edges in clock ns: the link switches at the edge itself, not when a poll notices it.
        self._edges: list[tuple[int, bool]] = []
        if self.schedule is not None:
            edges = sorted({e for w in self.schedule.windows_s for e in w})
            self._edges = [(self.t0_ns + round(e * NS), self.schedule.surfaced(e)) for e in edges]
            self._edges = [e for e in self._edges if e[0] > now]
        self.surfaced = self._surfaced_now(now)
        self.shaper = LinkShaper(
            self._profile_for(self.surfaced),
            self.config.seed,
            now_ns=self.clock.now_ns(),
            down_policy=self.config.down_policy,
            max_age_s=self.config.max_queue_age_s,
        )
        self.delivered_total = 0
        self.dropped_total = 0
        self._last_state: tuple[object, ...] | None = None
        self._logged_drops: set[tuple[str, str]] = set()
        self._last_state_ns = 0
        self._show_profile()
        log.info("link up", extra={"profile": self.shaper.profile.name, "surfaced": self.surfaced})

    # -- surfacing
    def _show_profile(self) -> None:
        SURFACED.set(int(self.surfaced))
        for p in {self.surface.name, self.underwater.name}:
            PROFILE_INFO.labels(p).set(int(p == self.shaper.profile.name))

    def _profile_for(self, surfaced: bool) -> LinkProfile:
        return self.surface if surfaced else self.underwater

    def _t_s(self, now_ns: int) -> float:
        return (now_ns - self.t0_ns) / NS

    def _surfaced_now(self, now_ns: int) -> bool:
        mode = self.config.surfacing
        if mode == "always":
            return True
        if mode == "never":
            return False
        if self.schedule is not None:
            return self.schedule.surfaced(self._t_s(now_ns))
        assert self.depth is not None and self.nav is not None
        nav = self.nav.take()
        return self.depth.update(nav.depth_m) if nav is not None else self.depth.is_surfaced

    def next_window_s(self, now_ns: int) -> float | None:
        if self.surfaced:
            return 0.0
        return self.schedule.next_window_s(self._t_s(now_ns)) if self.schedule is not None else None

    # -- the work
    def _ingest(
        self, inbox: RawInbox, side: Direction, src_bus: Bus, now_ns: int, out: list[Delivered]
    ) -> int:
        n = 0
        while (item := inbox.take()) is not None:
            key, data = item
            n += 1
            # Everything that arrives is offered, so offered = delivered + dropped + still queued.
            BYTES.labels(side, "offered").inc(len(data))
            MESSAGES.labels(side, "offered").inc()
            leg = self.legs.get(key)
            if leg is None:
                self._count_drop(side, "no_route", len(data))
                src_bus.reject(key, "no_route", "no link route for this key")
                continue
            try:
                msg = decode(leg.route.src.msg, data)
            except DecodeError as e:
                self._count_drop(side, "undecodable", len(data))
                src_bus.reject(key, e.reason, e.detail)
                continue
            # In lockstep a message is offered at its own sim stamp (not at when this loop saw it),
            # so the same run gives the same link timings; never before what was already decided.
            t = min(max(msg.stamp_ns, self.shaper.now_ns), now_ns) if self.clock.is_sim() else now_ns
            out += self.shaper.advance(t)
            self.shaper.offer(
                leg.direction, leg.dst_key, data, t, priority=leg.route.priority, latest=leg.latest
            )
            self._gate_dirty = True  # the sender held the clock for us: always answer with our gate
        lost = inbox.dropped - self._inbox_dropped[side]
        if lost:
            self._inbox_dropped[side] = inbox.dropped
            DROPPED.labels(side, "ingress_overflow").inc(lost)
            MESSAGES.labels(side, "dropped").inc(lost)
            self.dropped_total += lost
        return n

    def _count_drop(self, direction: str, reason: str, size_b: int) -> None:
        DROPPED.labels(direction, reason).inc()
        MESSAGES.labels(direction, "dropped").inc()
        BYTES.labels(direction, "dropped").inc(size_b)
        self.dropped_total += 1

    def _switch(self, surfaced: bool, at_ns: int, out: list[Delivered]) -> None:
        if surfaced == self.surfaced:
            return
        out += self.shaper.advance(at_ns)
        self.surfaced = surfaced
        self.shaper.set_profile(self._profile_for(surfaced), at_ns)
        self._show_profile()
        log.info("link changed", extra={"profile": self.shaper.profile.name, "surfaced": surfaced})
        self._publish_state(at_ns)  # told before anything is delivered on the new link

    def poll(self) -> int:
        """Process what has arrived and deliver what is due; never blocks. Returns the work done."""
        now = self.clock.now_ns()
        out: list[Delivered] = []
        while self._edges and self._edges[0][0] <= now:
            edge_ns, surfaced = self._edges.pop(0)
            self._switch(surfaced, max(edge_ns, self.shaper.now_ns), out)
        if self.schedule is None:
            self._switch(self._surfaced_now(now), now, out)
        work = self._ingest(self.uplink, "up", self.vehicle, now, out)
        work += self._ingest(self.downlink, "down", self.shore, now, out)
        out += self.shaper.advance(now)
        gating = self.config.clock_gate and self.clock.is_sim()
        for d in out:
            receiver = self.config.hand_over_up if d.direction == "up" else self.config.hand_over_down
            if gating and receiver and not self._is_latest(d.key):
                self.hold_pub.put(lockstep.hold(receiver, "link delivery", stamp_ns=now))
            (self.shore if d.direction == "up" else self.vehicle).publish_raw(d.key, d.payload)
            BYTES.labels(d.direction, "delivered").inc(len(d.payload))
            MESSAGES.labels(d.direction, "delivered").inc()
            LATENCY.labels(d.direction).observe(max(0, now - d.offered_ns) / NS)
            if d.retransmits:
                RETRANSMITS.labels(d.direction).inc(d.retransmits)
        self.delivered_total += len(out)
        for drop in self.shaper.take_drops():
            self._count_drop(drop.direction, drop.reason, drop.size_b)
            first = (drop.direction, drop.reason) not in self._logged_drops
            self._logged_drops.add((drop.direction, drop.reason))
            log.log(
                logging.INFO if first else logging.DEBUG,
                "dropped",
                extra={"direction": drop.direction, "key": drop.key, "reason": drop.reason},
            )
        if gating:
            self._update_gate(now)
        for dname in DIRECTIONS:
            QUEUE_DEPTH.labels(dname).set(self.shaper.queue_depth(dname))
        self._publish_state(now)
        return work + len(out)

    def _is_latest(self, dst_key: str) -> bool:
        return any(leg.dst_key == dst_key and leg.latest for leg in self.legs.values())

    def _update_gate(self, now_ns: int) -> None:
        """Hold the clock at the step of the next delivery (or window edge); release when idle."""
        nxt = self.shaper.next_event_ns() if self.shaper.pending() else None
        if nxt is None and self.shaper.pending() and self._edges:
            nxt = self._edges[0][0]  # queued for a window: time runs to its edge
        step_ns = round(self.config.step_s * NS)
        want = None if nxt is None else max(0, -(-(nxt - self.t0_ns) // step_ns))
        if want == self._gate and not self._gate_dirty:
            return
        self._gate, self._gate_dirty = want, False
        log.debug(
            "clock gate",
            extra={"at_step": want, "pending": self.shaper.pending(), "now_ns": now_ns, "next_ns": nxt},
        )
        me = self.config.participant
        if want is None:
            self.hold_pub.put(lockstep.release(me, "next link event", stamp_ns=now_ns))
        else:
            self.hold_pub.put(lockstep.hold(me, "next link event", stamp_ns=now_ns, at_step=want))

    def link_state(self, now_ns: int) -> LinkState:
        p = self.shaper.profile
        return LinkState(
            stamp_ns=now_ns,
            profile=p.name,
            surfaced=self.surfaced,
            up_queue_depth=self.shaper.queue_depth("up"),
            down_queue_depth=self.shaper.queue_depth("down"),
            bytes_in_flight=self.shaper.bytes_in_flight(),
            next_window_s=self.next_window_s(now_ns),
            delivered_total=self.delivered_total,
            dropped_total=self.dropped_total,
            wide=p.wide,
            up=p.budget("up"),
            down=p.budget("down"),
        )

    def _publish_state(self, now_ns: int) -> None:
        # Cadence on wall time: in lockstep a paused simulator must not silence the link state.
        wall = perf_ns()
        sig = (
            self.shaper.profile.name,
            self.surfaced,
            self.shaper.queue_depth("up"),
            self.shaper.queue_depth("down"),
            self.delivered_total,
            self.dropped_total,
        )
        age_s = (wall - self._last_state_ns) / NS
        changed = self._last_state is None or sig[:2] != self._last_state[:2]
        if not (
            changed
            or age_s >= 1.0 / self.config.state_rate_hz
            or (sig != self._last_state and age_s >= self.config.state_min_interval_s)
        ):
            return
        self._last_state, self._last_state_ns = sig, wall
        state = self.link_state(now_ns)
        self.state_pub.put(state)
        self.shore_state_pub.put(state)

    def _wait_s(self) -> float:
        period = self.config.poll_period_s
        t = self.shaper.next_event_ns()
        if t is None or self.clock.is_sim():
            return period
        return max(0.0, min(period, (t - self.clock.now_ns()) / NS))

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.poll()
            if self.vehicle.activity.wait(self._wait_s()):
                self.vehicle.activity.clear()

    def close(self) -> None:
        for b in self._owned:
            b.close()
        self._owned.clear()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("link_emu", LinkEmuConfig, LinkEmu, argv)
