"""Brain gateway: the shore side of the dual brain; answers plan requests with the cloud VLM.

Consumes `shore/{v}/uplink/plan_request` and its compact form `.../plan_request_compact` of every
vehicle (`shore/*/...`: one gateway serves a fleet), each vehicle's `shore/{v}/link/state` (the
link as the shore sees it) and `shore/{v}/downlink/mission` (operator missions: their texts, so a
compact request may name one by its digest). Produces, for the vehicle that asked and by its link:
over a wide one `shore/{v}/downlink/plan` (ordered sub-tasks with the chain-of-thought, cut to fit,
or ok=False with the refusal when the model declines or fails after its retries); over a narrow
one `.../downlink/plan_compact` (typed sub-tasks, a few acoustic frames). A plan the link cannot
deliver within `deadline_s` is not queued for minutes: a `too_large` answer goes instead, counted.
Every plan in full (prose, chain-of-thought) goes to `shore/{v}/brain/plan`, which never crosses:
the shore's record. A repeated request_id is answered again from that vehicle's cache, without a
second model call. Requests wait in per-vehicle queues served round robin
(services/brain_gateway/fair.py), `workers` planned at once, one per vehicle at a time; a request
turned away by a full queue is answered `failed` (the vehicle asks again) and counted in
`uvla_brain_gateway_rejected_total`. Operator missions go out on `shore/{v}/downlink/mission`
straight from the operator's tool; the gateway only reads their texts.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any, Literal

from prometheus_client import Counter, Gauge, Histogram

from services.brain_gateway import logic
from services.brain_gateway.fair import FairQueue, Turned
from services.brain_gateway.logic import AnsweredCache, MissionTexts, Outgoing, PlanLimits
from shared import keys, lockstep, metrics
from shared.bus import Bus
from shared.clock import Clock, perf_ns
from shared.config import ConfigError, ServiceConfig
from shared.lockstep import OptionalParticipant
from shared.messages import (
    LinkState,
    Plan,
    PlanCompact,
    PlanRequest,
    PlanRequestCompact,
    SubTaskSpec,
)
from shared.runtime import run_service
from shared.sched import SchedulingConfig, raise_priority
from shared.text import mission_text
from shared.vlm.brains import Planner
from shared.vlm.client import VlmClient, VlmError
from shared.vlm.config import VlmConfig
from shared.vlm.replies import BadReply
from shared.wire import DecodeError, decode

log = logging.getLogger("uvla.brain_gateway")

# Per vehicle (`uvla_vehicle`: the label name of shared/metrics.py; `vehicle` is a target label).
PLANS = Counter(
    "uvla_brain_gateway_plans_total",
    "Plan requests answered, by vehicle and outcome",
    ["uvla_vehicle", "outcome"],
)
PLAN_SECONDS = Histogram(
    "uvla_brain_gateway_plan_seconds",
    "Wall time from taking a plan request to its answer (model call included), by vehicle",
    ["uvla_vehicle"],
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0),
)
REJECTED = Counter(
    "uvla_brain_gateway_rejected_total",
    "Plan requests turned away by the queue bounds, answered failed (the vehicle asks again)",
    ["uvla_vehicle", "reason"],
)
QUEUED = Gauge("uvla_brain_gateway_queue_depth", "Plan requests waiting, by vehicle", ["uvla_vehicle"])
PLAN_BYTES = Histogram(
    "uvla_brain_gateway_plan_bytes",
    "Encoded size of the plans sent",
    buckets=(32, 64, 128, 256, 512, 1024, 2048, 4096, 8192),
)
TRIMMED = Counter("uvla_brain_gateway_plans_trimmed_total", "Plans cut down to fit the link")
FORMS = Counter("uvla_brain_gateway_plan_forms_total", "Plans sent, by the form they crossed in", ["form"])
NOT_SENT = Counter(
    "uvla_brain_gateway_plans_not_sent_total",
    "Plans not sent as made, by reason: too_large_for_link (no form within the deadline), no_compact_form "
    "(prose only over a narrow link), unknown_mission (a compact request for a mission not known here)",
    ["reason"],
)


@dataclasses.dataclass(frozen=True, kw_only=True)
class BrainGatewayConfig(ServiceConfig):
    # The cloud model: the embedded server by default; DashScope QVQ-Max e.g. with
    # base_url = "https://dashscope.aliyuncs.com/compatible-mode/v1", model = "qvq-max",
    # api_key_env = "DASHSCOPE_API_KEY", stream = "on".
    vlm: VlmConfig = dataclasses.field(default_factory=VlmConfig)
    limits: PlanLimits = dataclasses.field(default_factory=PlanLimits)
    cache_size: int = 64
    poll_timeout_s: float = 0.5
    # Simulation in lockstep only (the local stack): the link emulator holds the sim clock for us
    # (`participant`) while the cloud model plans; we hand it back to the link (`link_participant`)
    # with the plan, so planning time never becomes sim time.
    participant: OptionalParticipant = ""
    link_participant: OptionalParticipant = ""
    # A fleet: plans made at once (each for a different vehicle), and the queue bounds (fair.py).
    workers: int = 1
    max_queued_per_vehicle: int = 8
    max_queued: int = 64
    max_vehicles: int = 64  # vehicles with requests waiting at once (and per-vehicle caches kept)
    # The form of a plan by the vehicle's `link/state`: wide -> the full plan, narrow -> the compact one.
    # Whatever the link cannot deliver within deadline_s (its budget's estimate) is refused here.
    deadline_s: float = 30.0
    assume_link: Literal["wide", "narrow"] = "wide"  # until a link/state arrives (no link emulator in front)
    missions_kept: int = 64  # mission texts kept by digest, for compact requests
    # A plan must come back within a surfacing window: ahead of background work (shared/sched.py).
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)

    def __post_init__(self) -> None:
        if not 1 <= self.workers <= 64:
            raise ConfigError("workers: must be in [1, 64]")
        if self.max_queued_per_vehicle < 1 or self.max_queued < self.max_queued_per_vehicle:
            raise ConfigError(
                "max_queued_per_vehicle: must be >= 1, and max_queued >= max_queued_per_vehicle"
            )
        if self.max_vehicles < 1:
            raise ConfigError("max_vehicles: must be >= 1")
        lim = self.limits
        if lim.max_sub_tasks < 1 or lim.max_instruction_chars < 16 or lim.max_done_when_chars < 0:
            raise ConfigError(
                "limits: max_sub_tasks >= 1, max_instruction_chars >= 16, max_done_when_chars >= 0"
            )
        if lim.max_reasoning_chars < 0 or lim.max_plan_bytes < 256:
            raise ConfigError("limits: max_reasoning_chars >= 0, max_plan_bytes >= 256")
        if self.cache_size < 1:
            raise ConfigError("cache_size: must be >= 1")
        if not self.poll_timeout_s > 0:
            raise ConfigError("poll_timeout_s: must be > 0")
        if not self.deadline_s > 0:
            raise ConfigError("deadline_s: must be > 0")
        if self.missions_kept < 1:
            raise ConfigError("missions_kept: must be >= 1")


@dataclasses.dataclass(frozen=True)
class _Answered:
    plan: Plan  # cut to the limits (what a wide link gets)
    specs: tuple[SubTaskSpec, ...] | None  # the typed sub-tasks, if the planner gave them all


Request = PlanRequest | PlanRequestCompact


class BrainGateway:
    """Plan requests of every vehicle in, each vehicle's plans out to it alone."""

    def __init__(self, config: BrainGatewayConfig, bus: Bus, clock: Clock, planner: Any = None) -> None:
        self.config = config
        self.bus = bus
        self.clock = clock
        self._client: VlmClient | None = None
        if planner is None:
            self._client = VlmClient(config.vlm)
            planner = Planner(self._client)
        self.planner = planner
        prefix = bus.key_prefix
        self.intake = bus.subscribe_raw(keys.any_vehicle_key(keys.SHORE_PLAN_REQUEST, prefix))
        self.intake_compact = bus.subscribe_raw(keys.any_vehicle_key(keys.SHORE_PLAN_REQUEST_COMPACT, prefix))
        self.link_intake = bus.subscribe_raw(keys.any_vehicle_key(keys.SHORE_LINK_STATE, prefix))
        self.mission_intake = bus.subscribe_raw(keys.any_vehicle_key(keys.SHORE_MISSION, prefix))
        self.links: dict[str, LinkState] = {}  # each vehicle's newest link state
        self.missions = MissionTexts(config.missions_kept)
        self.last_sent: Outgoing | None = None
        self.queue: FairQueue[Request] = FairQueue(
            config.max_queued_per_vehicle, config.max_queued, config.max_vehicles
        )
        self._lock = threading.Lock()  # the queue, the caches and the counters, between workers
        self._caches: OrderedDict[str, AnsweredCache] = OrderedDict()
        self.last_plan_bytes = 0
        self.answered = 0
        self.rejected = 0

    # -- per vehicle
    def cache_for(self, vehicle: str) -> AnsweredCache:
        """The vehicle's answered plans: a plan is only ever repeated to the vehicle it was made for."""
        with self._lock:
            cache = self._caches.get(vehicle)
            if cache is None:
                cache = self._caches[vehicle] = AnsweredCache(self.config.cache_size)
                while len(self._caches) > self.config.max_vehicles:
                    self._caches.popitem(last=False)
            self._caches.move_to_end(vehicle)
            return cache

    def _hold_pub(self, vehicle: str) -> Any:
        return self.bus.publisher(keys.SIM_HOLD, vehicle=vehicle)

    def handle(self, req: Request, vehicle: str | None = None) -> None:
        vehicle = vehicle or self.bus.vehicle_id
        try:
            if isinstance(req, PlanRequestCompact):
                self._handle_compact(req, vehicle)
            else:
                with self._lock:
                    self.missions.remember(req.mission)
                self._handle(req, vehicle)
        finally:
            if self.config.participant:
                now = self.clock.now_ns()
                self._hold_pub(vehicle).put(
                    lockstep.release(self.config.participant, "planned", stamp_ns=now)
                )

    def _publish(self, msg: Plan | PlanCompact, vehicle: str) -> None:
        if self.config.link_participant:
            now = self.clock.now_ns()
            self._hold_pub(vehicle).put(
                lockstep.hold(self.config.link_participant, "downlink message", stamp_ns=now)
            )
        if isinstance(msg, Plan):
            self.bus.publisher(keys.SHORE_PLAN, vehicle=vehicle).put(msg)
        else:
            self.bus.publisher(keys.SHORE_PLAN_COMPACT, vehicle=vehicle).put(msg)

    def _send(self, answered: _Answered, vehicle: str) -> Outgoing:
        """Send the plan in the form the vehicle's link takes now (or the refusal), counted and logged."""
        plan = dataclasses.replace(answered.plan, stamp_ns=self.clock.now_ns())
        with self._lock:
            link = self.links.get(vehicle)
        out = logic.choose_form(
            plan,
            answered.specs,
            link,
            assume_wide=self.config.assume_link == "wide",
            deadline_s=self.config.deadline_s,
        )
        self._publish(out.message, vehicle)
        FORMS.labels(out.form).inc()
        PLAN_BYTES.observe(out.size_b)
        if out.reason in ("no_compact_form", "too_large_for_link"):
            NOT_SENT.labels("too_large_for_link" if out.refused_for_link else out.reason).inc()
            log.warning(
                "plan not sent as made",
                extra={
                    "request_id": plan.request_id,
                    "vehicle": vehicle,
                    "reason": out.reason,
                    "refused": out.refused_for_link,
                    "bytes": out.size_b,
                    "delivery_s": round(out.delivery_s, 1),
                },
            )
        with self._lock:
            self.last_plan_bytes = out.size_b
            self.last_sent = out
        return out

    def _handle_compact(self, creq: PlanRequestCompact, vehicle: str) -> None:
        with self._lock:
            req = logic.expand_request(creq, self.missions)
        if req is None:
            NOT_SENT.labels("unknown_mission").inc()
            PLANS.labels(vehicle, "unknown_mission").inc()
            log.info(
                "compact plan request for a mission not known here; asking for its text",
                extra={"request_id": creq.request_id, "vehicle": vehicle, "digest": creq.mission_digest},
            )
            self._publish(logic.unknown_mission(creq, self.clock.now_ns()), vehicle)
            return
        self._handle(req, vehicle)

    def _handle(self, req: PlanRequest, vehicle: str) -> None:
        t0 = perf_ns()
        cache = self.cache_for(vehicle)
        with self._lock:
            cached = cache.get(req)
        if cached is not None:
            self._send(cached, vehicle)
            PLANS.labels(vehicle, "repeat").inc()
            log.info(
                "repeated plan request answered from cache",
                extra={"request_id": req.request_id, "vehicle": vehicle},
            )
            return
        model = self.config.vlm.model
        specs: tuple[SubTaskSpec, ...] | None = None
        try:
            reply, chat = self.planner.plan(req.mission, req.snapshot, req.progress)
            plan = logic.plan_from_reply(
                req,
                reasoning=reply.reasoning,
                sub_tasks=tuple(reply.sub_tasks),
                refusal=reply.refusal,
                model=chat.model or model,
                stamp_ns=self.clock.now_ns(),
            )
            specs = getattr(reply, "typed", None)
            outcome = "ok" if plan.ok else "refused"
        except VlmError as e:
            plan = logic.failed_plan(req, f"cloud model unavailable: {e.summary}", model, self.clock.now_ns())
            outcome = f"error_{e.kind}"
        except BadReply as e:
            plan = logic.failed_plan(
                req, f"cloud model gave no valid plan ({e.kind})", model, self.clock.now_ns()
            )
            outcome = f"bad_reply_{e.kind}"
        except Exception:  # a planner bug still gets the vehicle an answer; it falls back on its own
            log.exception("planner failed")
            plan = logic.failed_plan(req, "planner error", model, self.clock.now_ns())
            outcome = "error_internal"
        fitted = logic.fit_plan(plan, self.config.limits)
        if fitted != plan:
            TRIMMED.inc()
        if specs is not None and len(fitted.sub_tasks) != len(specs):
            specs = specs[
                : len(fitted.sub_tasks)
            ]  # the limits dropped the last sub-tasks: so does the compact form
        self.bus.publisher(keys.SHORE_PLAN_RECORD, vehicle=vehicle).put(
            plan
        )  # the shore keeps the plan as made
        answered = _Answered(fitted, specs)
        out = self._send(answered, vehicle)
        with self._lock:
            self.answered += 1
            if not outcome.startswith("error"):
                cache.put(req, answered)  # model failures are not cached: a re-request may get through
        elapsed_s = (perf_ns() - t0) / 1e9
        PLANS.labels(vehicle, outcome).inc()
        PLAN_SECONDS.labels(vehicle).observe(elapsed_s)
        log.info(
            "plan sent",
            extra={
                "request_id": req.request_id,
                "vehicle": vehicle,
                "outcome": outcome,
                "sub_tasks": [s.instruction for s in fitted.sub_tasks],
                "refusal": fitted.refusal[:200],
                "form": out.form,
                "bytes": out.size_b,
                "delivery_s": round(out.delivery_s, 2),
                "elapsed_s": round(elapsed_s, 3),
            },
        )

    # -- the queue
    def _decode(self, topic: keys.Topic[Any], key: str, data: bytes) -> tuple[str, Any] | None:
        """(vehicle, message) of a sample on any vehicle's `topic`; a bad one is rejected (counted)."""
        vehicle = keys.vehicle_of(topic, key, self.bus.key_prefix)
        try:
            if vehicle is None:
                raise DecodeError("bad_key", f"not a {topic.template} key: {key}")
            msg = decode(topic.msg, data)
        except DecodeError as e:
            self.bus.reject(key, e.reason, e.detail)
            return None
        metrics.MESSAGES_RECEIVED.labels(key).inc()
        return vehicle, msg

    def _admit(self, first: tuple[str, bytes] | None = None) -> list[Turned]:
        """Move what arrived into the per-vehicle queues (under the lock); returns what was turned away.

        Link states and operator missions first: the form of a plan and the texts compact requests name."""
        for key, data in iter(self.link_intake.take, None):
            got = self._decode(keys.SHORE_LINK_STATE, key, data)
            if got is not None:
                self.links[got[0]] = got[1]
        for key, data in iter(self.mission_intake.take, None):
            got = self._decode(keys.SHORE_MISSION, key, data)
            if got is not None:
                self.missions.remember(mission_text(got[1].text))
        turned: list[Turned] = []
        pending: list[tuple[keys.Topic[Any], tuple[str, bytes]]] = (
            [(keys.SHORE_PLAN_REQUEST, first)] if first else []
        )
        pending += [(keys.SHORE_PLAN_REQUEST, x) for x in iter(self.intake.take, None)]
        pending += [(keys.SHORE_PLAN_REQUEST_COMPACT, x) for x in iter(self.intake_compact.take, None)]
        for topic, (key, data) in pending:
            got = self._decode(topic, key, data)
            if got is not None:
                vehicle, req = got
                turned += self.queue.offer(vehicle, req)
                QUEUED.labels(vehicle).set(self.queue.depth(vehicle))
        for t in turned:
            QUEUED.labels(t.vehicle).set(self.queue.depth(t.vehicle))
        return turned

    def _turn_away(self, turned: list[Turned]) -> None:
        """Answer each turned-away request `failed`, so the vehicle asks again rather than waits."""
        for t in turned:
            assert isinstance(t.item, PlanRequest | PlanRequestCompact)
            with self._lock:
                self.rejected += 1
            REJECTED.labels(t.vehicle, t.reason).inc()
            log.warning(
                "plan request turned away",
                extra={"vehicle": t.vehicle, "request_id": t.item.request_id, "reason": t.reason},
            )
            req = (
                t.item
                if isinstance(t.item, PlanRequest)
                else PlanRequest(request_id=t.item.request_id, mission="")
            )
            plan = logic.failed_plan(
                req, f"shore gateway busy ({t.reason}); ask again", self.config.vlm.model, self.clock.now_ns()
            )
            try:
                self._send(_Answered(plan, None), t.vehicle)
            finally:
                if self.config.participant:
                    now = self.clock.now_ns()
                    self._hold_pub(t.vehicle).put(
                        lockstep.release(self.config.participant, "turned away", stamp_ns=now)
                    )

    def _next(self, timeout_s: float, stop: threading.Event | None) -> tuple[str, Request] | None:
        end = perf_ns() + int(timeout_s * 1e9)
        arrived: tuple[str, bytes] | None = None
        while True:
            with self._lock:
                turned = self._admit(arrived)
                job = self.queue.take()
                if job is not None:
                    QUEUED.labels(job[0]).set(self.queue.depth(job[0]))
            self._turn_away(turned)
            if job is not None:
                return job
            left_s = (end - perf_ns()) / 1e9
            if left_s <= 0 or (stop is not None and stop.is_set()):
                return None
            # Short slices: a vehicle whose request in flight is answered by another worker may go next
            # (and compact requests, link states and missions, on their own inboxes, are taken within one).
            arrived = self.intake.wait(min(left_s, 0.05), stop)

    def poll(self, timeout_s: float = 0.0, stop: threading.Event | None = None) -> bool:
        """Answer the next plan request, if one may start (waiting up to timeout_s). True if one was."""
        job = self._next(timeout_s, stop)
        if job is None:
            return False
        vehicle, req = job
        try:
            self.handle(req, vehicle)
        finally:
            with self._lock:
                self.queue.done(vehicle)
        return True

    def run(self, stop: threading.Event) -> None:
        raise_priority(self.config.scheduling, "brain_gateway")
        workers = [
            threading.Thread(target=self._work, args=(stop,), daemon=True, name=f"plan-{i}")
            for i in range(1, self.config.workers)
        ]
        for w in workers:
            w.start()
        self._work(stop)
        for w in workers:
            w.join(timeout=self.config.vlm.timeout_s + 5)

    def _work(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.poll(self.config.poll_timeout_s, stop)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("brain_gateway", BrainGatewayConfig, BrainGateway, argv)
