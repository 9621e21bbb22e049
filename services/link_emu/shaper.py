"""The link model: a pure, deterministic discrete-event shaper for vehicle <-> shore messages.

No I/O and no clock of its own: the caller offers messages at a time (`offer`), then asks what
has been delivered up to a time (`advance`). Times are integer nanoseconds on whatever clock the
caller uses (sim time in lockstep, so the same inputs and seed give the same deliveries).

Model, per fragment of a message (fragments of at most the profile's MTU):
- airtime = preamble_s + 8 * (payload + header_b) / rate_bps; the channel is busy for it;
- arrival = end of airtime + one-way delay (range / sound speed + fixed propagation_s);
- loss per fragment attempt: Bernoulli or a two-state Gilbert-Elliott chain per direction;
  with ARQ (retransmit_max > 0) every fragment waits 2 * one-way for its acknowledgement and a
  lost one is sent again, up to retransmit_max times; without ARQ the sender never knows, and a
  message with any lost fragment is dropped ("lost") once its last fragment has been sent;
- a message is delivered whole when its last fragment arrives, plus a jitter uniform in
  [0, jitter_s] drawn once per message (slot alignment, network queueing), never before an
  earlier message of the same direction (modems and SBD deliver in order);
- half-duplex: one channel for both directions; switching direction waits until the other
  side's last fragment has arrived, plus turnaround_s;
- per direction a bounded queue (messages and bytes) with a drop policy; the next fragment sent
  is the head of the most urgent message (lower priority value first, then oldest), so a plan
  overtakes telemetry at the next fragment boundary.
"""

from __future__ import annotations

import dataclasses
import heapq
import math
import random
from collections import deque
from collections.abc import Iterator
from typing import Literal

from shared.config import ConfigError
from shared.messages import LinkBudget

Direction = Literal["up", "down"]
DIRECTIONS: tuple[Direction, Direction] = ("up", "down")
DropPolicy = Literal["drop_new", "drop_oldest", "drop_lowest_priority"]
DownPolicy = Literal["queue", "drop"]

NS = 1_000_000_000


def _prob(name: str, v: float) -> None:
    if not 0.0 <= v <= 1.0:
        raise ConfigError(f"{name}: a probability in [0, 1], got {v}")


def _nonneg(name: str, v: float) -> None:
    if not (math.isfinite(v) and v >= 0):
        raise ConfigError(f"{name}: must be >= 0, got {v}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class LossModel:
    """Per-fragment loss. Gilbert-Elliott: a good/bad chain stepped once per fragment sent."""

    kind: Literal["none", "bernoulli", "gilbert_elliott"] = "none"
    p: float = 0.0  # bernoulli: loss probability of one fragment
    p_good_to_bad: float = 0.0  # GE: transition probabilities per fragment
    p_bad_to_good: float = 1.0
    loss_good: float = 0.0  # GE: loss probability in each state
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        for f in ("p", "p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"):
            _prob(f"loss.{f}", getattr(self, f))
        if self.kind == "gilbert_elliott" and self.p_good_to_bad + self.p_bad_to_good <= 0:
            raise ConfigError("loss: p_good_to_bad + p_bad_to_good must be > 0")

    def mean_loss(self) -> float:
        """Long-run fraction of fragments lost."""
        if self.kind == "bernoulli":
            return self.p
        if self.kind == "gilbert_elliott":
            pi_bad = self.p_good_to_bad / (self.p_good_to_bad + self.p_bad_to_good)
            return (1 - pi_bad) * self.loss_good + pi_bad * self.loss_bad
        return 0.0

    def mean_bad_run(self) -> float:
        """GE: mean number of consecutive fragments in the bad state (1 / p_bad_to_good)."""
        return 1.0 / self.p_bad_to_good if self.kind == "gilbert_elliott" and self.p_bad_to_good > 0 else 0.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class LinkProfile:
    """One link's physics. A rate of 0 means no link in that direction (profile `none`)."""

    name: str
    description: str = ""
    up_rate_bps: float = 0.0
    down_rate_bps: float = 0.0
    range_m: float = 0.0
    sound_speed_mps: float = 0.0  # > 0 for acoustic links: one-way delay gets range / speed
    propagation_s: float = 0.0  # fixed one-way delay (radio, satellite network)
    preamble_s: float = 0.0  # airtime overhead per fragment (acquisition, probe, SBD session)
    header_b: int = 0  # bytes on air per fragment beyond the payload
    jitter_s: float = 0.0  # extra delay per message, uniform in [0, jitter_s]
    up_mtu_b: int = 0  # payload bytes per fragment; 0: no fragmentation
    down_mtu_b: int = 0
    half_duplex: bool = False
    turnaround_s: float = 0.0  # half-duplex guard time when the direction changes
    loss: LossModel = dataclasses.field(default_factory=LossModel)
    retransmit_max: int = 0  # ARQ retries per fragment; 0: no ARQ
    queue_limit_n: int = 64  # per direction, messages waiting or being sent
    queue_limit_b: int = 1 << 20  # per direction, bytes waiting or being sent
    drop_policy: DropPolicy = "drop_lowest_priority"
    # A wide link carries the full forms (a plan's prose and chain-of-thought, the snapshot); over a
    # narrow one each side sends the compact forms (shared/messages.py, packed).
    wide: bool = False

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigError("profile: name must not be empty")
        for f in (
            "up_rate_bps",
            "down_rate_bps",
            "range_m",
            "sound_speed_mps",
            "propagation_s",
            "preamble_s",
            "jitter_s",
            "turnaround_s",
        ):
            _nonneg(f"profile {self.name}: {f}", getattr(self, f))
        for f in ("header_b", "up_mtu_b", "down_mtu_b", "retransmit_max"):
            _nonneg(f"profile {self.name}: {f}", getattr(self, f))
        if self.queue_limit_n < 1 or self.queue_limit_b < 1:
            raise ConfigError(f"profile {self.name}: queue_limit_n and queue_limit_b must be >= 1")
        if self.range_m > 0 and self.sound_speed_mps == 0 and self.propagation_s == 0:
            raise ConfigError(
                f"profile {self.name}: range_m needs sound_speed_mps (acoustic) or propagation_s"
            )

    # -- derived figures (the analytic model the tests and the bench compare against)
    def rate_bps(self, d: Direction) -> float:
        return self.up_rate_bps if d == "up" else self.down_rate_bps

    def mtu_b(self, d: Direction) -> int:
        return self.up_mtu_b if d == "up" else self.down_mtu_b

    def is_up(self, d: Direction) -> bool:
        return self.rate_bps(d) > 0

    def one_way_s(self) -> float:
        acoustic = self.range_m / self.sound_speed_mps if self.sound_speed_mps > 0 else 0.0
        return self.propagation_s + acoustic

    def fragments(self, d: Direction, size_b: int) -> list[int]:
        """Payload sizes of the fragments of a message of size_b bytes."""
        mtu = self.mtu_b(d)
        if mtu <= 0 or size_b <= mtu:
            return [size_b]
        n, rest = divmod(size_b, mtu)
        return [mtu] * n + ([rest] if rest else [])

    def airtime_ns(self, d: Direction, payload_b: int) -> int:
        """Channel time of one fragment: serialisation 8B/R plus the preamble."""
        return round(self.preamble_s * NS) + round(8 * (payload_b + self.header_b) * NS / self.rate_bps(d))

    def arq_wait_ns(self) -> int:
        return 2 * round(self.one_way_s() * NS) if self.retransmit_max > 0 else 0

    def expected_latency_s(self, d: Direction, size_b: int) -> tuple[float, float, float]:
        """(min, mean, max) one-way latency of a lone message on an idle link with no loss."""
        if not self.is_up(d):
            return math.inf, math.inf, math.inf
        frags = self.fragments(d, size_b)
        busy = sum(self.airtime_ns(d, f) for f in frags) + (len(frags) - 1) * self.arq_wait_ns()
        base = (busy + round(self.one_way_s() * NS)) / NS
        return base, base + self.jitter_s / 2, base + self.jitter_s

    def budget(self, d: Direction) -> LinkBudget:
        """This direction's figures for a sender sizing a message (`LinkBudget.delivery_s`)."""
        return LinkBudget(
            rate_bps=self.rate_bps(d),
            mtu_b=self.mtu_b(d),
            header_b=self.header_b,
            preamble_s=self.preamble_s,
            arq_wait_s=self.arq_wait_ns() / NS,
            one_way_s=self.one_way_s(),
            jitter_s=self.jitter_s,
            frame_loss=self.loss.mean_loss(),
            retransmit_max=self.retransmit_max,
        )


@dataclasses.dataclass(frozen=True)
class Delivered:
    direction: Direction
    key: str
    payload: bytes
    priority: int
    offered_ns: int
    delivered_ns: int
    fragments: int
    retransmits: int

    @property
    def latency_s(self) -> float:
        return (self.delivered_ns - self.offered_ns) / NS


@dataclasses.dataclass(frozen=True)
class Dropped:
    direction: Direction
    key: str
    size_b: int
    reason: str  # queue_full, too_large, link_down, superseded, expired, lost
    at_ns: int


@dataclasses.dataclass(frozen=True)
class Transmission:
    """One fragment attempt on the channel (kept for half-duplex and ordering checks)."""

    direction: Direction
    msg_id: int
    start_ns: int
    end_ns: int
    arrival_ns: int
    lost: bool


@dataclasses.dataclass(eq=False)
class _Msg:
    msg_id: int
    direction: Direction
    key: str
    payload: bytes
    priority: int
    offered_ns: int
    latest: bool
    sent_b: int = 0
    attempts: int = 0  # attempts of the current fragment
    fragments: int = 0
    retransmits: int = 0
    lost: bool = False
    ready_ns: int = 0  # arrival of the last fragment so far

    queued: bool = False

    @property
    def started(self) -> bool:
        return self.sent_b > 0 or self.attempts > 0

    @property
    def size_b(self) -> int:
        return len(self.payload)


class _Queue:
    """One direction's messages waiting or being sent: a FIFO per priority, with running totals.

    Offers are taken in time order, so each FIFO is ordered by offer time and only its head can be
    on air; picking the next fragment looks at the heads only (O(priorities), not O(queue)).
    """

    def __init__(self) -> None:
        self.fifos: dict[int, deque[_Msg]] = {}
        self.n = 0
        self.b = 0

    def append(self, m: _Msg) -> None:
        self.fifos.setdefault(m.priority, deque()).append(m)
        m.queued = True
        self.n += 1
        self.b += m.size_b

    def remove(self, m: _Msg) -> None:
        fifo = self.fifos[m.priority]
        if fifo[0] is m:
            fifo.popleft()
        else:
            fifo.remove(m)
        if not fifo:
            del self.fifos[m.priority]
        m.queued = False
        self.n -= 1
        self.b -= m.size_b

    def heads(self) -> list[_Msg]:
        return [f[0] for f in self.fifos.values()]

    def __iter__(self) -> Iterator[_Msg]:
        for prio in sorted(self.fifos):
            yield from list(self.fifos[prio])

    def __len__(self) -> int:
        return self.n


class LinkShaper:
    """Shapes both directions of one link by a (switchable) profile. Deterministic given a seed."""

    def __init__(
        self,
        profile: LinkProfile,
        seed: int = 0,
        *,
        now_ns: int = 0,
        down_policy: DownPolicy = "queue",
        max_age_s: float = 0.0,
        record_transmissions: bool = False,
    ) -> None:
        self.profile = profile
        self.down_policy = down_policy
        self.max_age_ns = round(max_age_s * NS)
        self.now_ns = now_ns
        self._rng_loss = {d: random.Random(f"{seed}/loss/{d}") for d in DIRECTIONS}
        self._rng_jitter = random.Random(f"{seed}/jitter")
        self._ge_bad = {d: False for d in DIRECTIONS}
        self._queue: dict[Direction, _Queue] = {d: _Queue() for d in DIRECTIONS}
        self._flight: list[tuple[int, int, _Msg]] = []  # heap of (deliver_ns, msg_id, msg): sent, not lost
        self._flight_b = 0
        self._last_offer_ns = now_ns
        self._free_ns = {d: now_ns for d in DIRECTIONS}  # channel busy until (airtime, ARQ wait)
        self._clear_ns = {d: now_ns for d in DIRECTIONS}  # last fragment of that direction arrived
        self._last_dir: Direction | None = None
        self._last_deliver_ns = {d: now_ns for d in DIRECTIONS}
        self._next_id = 0
        self.drops: list[Dropped] = []
        self.record_transmissions = record_transmissions
        self.transmissions: list[Transmission] = []
        self.fragments_sent = {d: 0 for d in DIRECTIONS}
        self.fragments_lost = {d: 0 for d in DIRECTIONS}

    # -- inputs
    def set_profile(self, profile: LinkProfile, now_ns: int) -> None:
        """Switch links at now_ns (call advance(now_ns) first). Fragments already on air finish."""
        self.advance(now_ns)
        if profile == self.profile:
            return
        self.profile = profile
        self._ge_bad = {d: False for d in DIRECTIONS}
        if self.down_policy == "drop":
            for d in DIRECTIONS:
                if not profile.is_up(d):
                    for msg in [m for m in self._queue[d] if not m.started]:
                        self._drop(msg, "link_down", now_ns)

    def offer(
        self,
        direction: Direction,
        key: str,
        payload: bytes,
        now_ns: int,
        *,
        priority: int = 1,
        latest: bool = False,
    ) -> str | None:
        """Queue a message; None if accepted, else the drop reason (also recorded in `drops`).

        `latest`: a newer message on the same key replaces one that has not started sending.
        """
        now_ns = max(now_ns, self.now_ns, self._last_offer_ns)  # offers are taken in time order
        self._last_offer_ns = now_ns
        p = self.profile
        msg = _Msg(self._next_id, direction, key, bytes(payload), priority, now_ns, latest)
        self._next_id += 1
        if not p.is_up(direction) and self.down_policy == "drop":
            return self._drop(msg, "link_down", now_ns)
        if msg.size_b > p.queue_limit_b:
            return self._drop(msg, "too_large", now_ns)
        q = self._queue[direction]
        if latest and priority in q.fifos:
            for old in [m for m in q.fifos[priority] if m.key == key and not m.started]:
                self._drop(old, "superseded", now_ns)
        while q.n + 1 > p.queue_limit_n or q.b + msg.size_b > p.queue_limit_b:
            victim = self._victim(q, msg)
            if victim is None:
                return self._drop(msg, "queue_full", now_ns)
            self._drop(victim, "queue_full", now_ns)
        q.append(msg)
        return None

    def _victim(self, q: _Queue, new: _Msg) -> _Msg | None:
        waiting = [m for m in q if not m.started]  # a message on air is never evicted
        policy = self.profile.drop_policy
        if policy == "drop_new" or not waiting:
            return None
        if policy == "drop_oldest":
            return min(waiting, key=lambda m: (m.offered_ns, m.msg_id))
        worst = max(waiting, key=lambda m: (m.priority, m.offered_ns, m.msg_id))
        return worst if worst.priority > new.priority else None

    def _drop(self, msg: _Msg, reason: str, at_ns: int) -> str:
        if msg.queued:
            self._queue[msg.direction].remove(msg)
        self.drops.append(Dropped(msg.direction, msg.key, msg.size_b, reason, at_ns))
        return reason

    def take_drops(self) -> list[Dropped]:
        out, self.drops = self.drops, []
        return out

    # -- the event loop
    def _channels(self) -> list[tuple[Direction, ...]]:
        return [DIRECTIONS] if self.profile.half_duplex else [("up",), ("down",)]

    def _candidate(self, dirs: tuple[Direction, ...]) -> tuple[int, _Msg] | None:
        """The next fragment start on a channel serving `dirs`: (start_ns, message)."""
        p = self.profile
        waiting = [m for d in dirs if p.is_up(d) for m in self._queue[d].heads()]
        if not waiting:
            return None
        free = max(self._free_ns[d] for d in dirs)
        # Never before the time the model has already been run to (a link that just came up).
        ready = max(free, min(m.offered_ns for m in waiting), self.now_ns)
        # Most urgent among what has arrived by the time the channel is free.
        msg = min(
            (m for m in waiting if m.offered_ns <= ready), key=lambda m: (m.priority, m.offered_ns, m.msg_id)
        )
        start = ready
        if p.half_duplex and self._last_dir is not None and msg.direction != self._last_dir:
            start = max(start, self._clear_ns[self._last_dir] + round(p.turnaround_s * NS))
        return start, msg

    def _expire(self, upto_ns: int) -> None:
        if self.max_age_ns <= 0:
            return
        for d in DIRECTIONS:
            for fifo in list(self._queue[d].fifos.values()):
                for m in list(fifo):
                    if m.offered_ns + self.max_age_ns > upto_ns:
                        break  # the rest of this FIFO is younger
                    if not m.started:
                        self._drop(m, "expired", m.offered_ns + self.max_age_ns)

    def _lose(self, d: Direction) -> bool:
        loss = self.profile.loss
        rng = self._rng_loss[d]
        if loss.kind == "bernoulli":
            return rng.random() < loss.p
        if loss.kind == "gilbert_elliott":
            bad = self._ge_bad[d]
            lost = rng.random() < (loss.loss_bad if bad else loss.loss_good)
            flip = rng.random() < (loss.p_bad_to_good if bad else loss.p_good_to_bad)
            self._ge_bad[d] = bad != flip
            return lost
        return False

    def _send_fragment(self, start_ns: int, msg: _Msg) -> None:
        p = self.profile
        d = msg.direction
        size = p.fragments(d, msg.size_b - msg.sent_b)[0] if msg.size_b > msg.sent_b else 0
        end = start_ns + p.airtime_ns(d, size)
        arrival = end + round(p.one_way_s() * NS)
        lost = self._lose(d)
        self.fragments_sent[d] += 1
        self.fragments_lost[d] += lost
        if self.record_transmissions:
            self.transmissions.append(Transmission(d, msg.msg_id, start_ns, end, arrival, lost))
        msg.attempts += 1
        self._free_ns[d] = end + p.arq_wait_ns()
        if p.half_duplex:
            for other in DIRECTIONS:
                self._free_ns[other] = self._free_ns[d]
        self._clear_ns[d] = max(self._clear_ns[d], arrival)
        self._last_dir = d
        if lost and p.retransmit_max > 0:
            if msg.attempts <= p.retransmit_max:
                msg.retransmits += 1
                return  # the same fragment again once the acknowledgement has timed out
            self._drop(msg, "lost", end + p.arq_wait_ns())
            return
        msg.lost |= lost
        msg.sent_b += size
        msg.attempts = 0
        msg.fragments += 1
        msg.ready_ns = max(msg.ready_ns, arrival)
        if msg.sent_b >= msg.size_b:
            self._queue[d].remove(msg)
            if msg.lost:
                self.drops.append(Dropped(d, msg.key, msg.size_b, "lost", arrival))
                return
            jitter = round(self._rng_jitter.uniform(0.0, p.jitter_s) * NS) if p.jitter_s > 0 else 0
            deliver = max(msg.ready_ns + jitter, self._last_deliver_ns[d])
            self._last_deliver_ns[d] = deliver
            heapq.heappush(self._flight, (deliver, msg.msg_id, msg))
            self._flight_b += msg.size_b

    def advance(self, now_ns: int) -> list[Delivered]:
        """Run the model up to now_ns; the messages delivered by then, in delivery order."""
        now_ns = max(now_ns, self.now_ns)
        while True:
            best: tuple[int, _Msg] | None = None
            for dirs in self._channels():
                c = self._candidate(dirs)
                if c is not None and c[0] <= now_ns and (best is None or c[0] < best[0]):
                    best = c
            if best is None:
                break
            self._expire(best[0])
            if best[1].queued:
                self._send_fragment(*best)
        self._expire(now_ns)
        self.now_ns = now_ns
        out = []
        while self._flight and self._flight[0][0] <= now_ns:
            t, _, m = heapq.heappop(self._flight)
            self._flight_b -= m.size_b
            out.append(
                Delivered(
                    m.direction, m.key, m.payload, m.priority, m.offered_ns, t, m.fragments, m.retransmits
                )
            )
        return out

    def next_event_ns(self) -> int | None:
        """The earliest time at which advance() would do something (None: nothing pending)."""
        times: list[int] = [self._flight[0][0]] if self._flight else []
        for dirs in self._channels():
            c = self._candidate(dirs)
            if c is not None:
                times.append(c[0])
        if self.max_age_ns > 0:
            for d in DIRECTIONS:
                for fifo in self._queue[d].fifos.values():
                    first = next((m for m in fifo if not m.started), None)  # at most the head is on air
                    if first is not None:
                        times.append(first.offered_ns + self.max_age_ns)
        return max(min(times), self.now_ns) if times else None

    def run_until_idle(self, limit_ns: int | None = None) -> list[Delivered]:
        """Advance event by event until nothing is pending (or limit_ns): for virtual-clock use."""
        out: list[Delivered] = []
        while (t := self.next_event_ns()) is not None and (limit_ns is None or t <= limit_ns):
            got = self.advance(t)
            out += got
            if not got and t == self.now_ns and self.next_event_ns() == t:
                break  # nothing can progress at this instant (e.g. link down in that direction)
        return out

    # -- state
    def queue_depth(self, d: Direction) -> int:
        return self._queue[d].n

    def bytes_in_flight(self) -> int:
        """Bytes on air or propagating: sent fragments of unfinished messages and undelivered messages."""
        return sum(m.sent_b for d in DIRECTIONS for m in self._queue[d].heads()) + self._flight_b

    def pending(self) -> int:
        return sum(len(q) for q in self._queue.values()) + len(self._flight)
