"""Brain gateway: the shore side of the dual brain; answers plan requests with the cloud VLM.

Consumes `shore/{v}/uplink/plan_request` (what the vehicle sent over the link); produces
`shore/{v}/downlink/plan` (ordered sub-tasks with the chain-of-thought, cut to fit the link, or
ok=False with the refusal when the model declines or fails after its retries). A repeated
request_id is answered again from the cache, without a second model call. Operator missions go
out on `shore/{v}/downlink/mission` straight from the operator's tool; the gateway does not touch them.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Sequence
from typing import Any

from prometheus_client import Counter, Histogram

from services.brain_gateway import logic
from services.brain_gateway.logic import AnsweredCache, PlanLimits
from shared import keys, lockstep
from shared.bus import Bus
from shared.clock import Clock, perf_ns
from shared.config import ConfigError, ServiceConfig
from shared.lockstep import OptionalParticipant
from shared.messages import Plan, PlanRequest
from shared.runtime import run_service
from shared.sched import SchedulingConfig, raise_priority
from shared.vlm.brains import Planner
from shared.vlm.client import VlmClient, VlmError
from shared.vlm.config import VlmConfig
from shared.vlm.replies import BadReply
from shared.wire import encode

log = logging.getLogger("uvla.brain_gateway")

PLANS = Counter("uvla_brain_gateway_plans_total", "Plan requests answered, by outcome", ["outcome"])
PLAN_SECONDS = Histogram(
    "uvla_brain_gateway_plan_seconds",
    "Wall time from a plan request to its answer (model call included)",
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0),
)
PLAN_BYTES = Histogram(
    "uvla_brain_gateway_plan_bytes", "Encoded size of the plans sent", buckets=(256, 512, 1024, 2048, 4096, 8192)
)
TRIMMED = Counter("uvla_brain_gateway_plans_trimmed_total", "Plans cut down to fit the link")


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
    # A plan must come back within a surfacing window: ahead of background work (shared/sched.py).
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)

    def __post_init__(self) -> None:
        lim = self.limits
        if lim.max_sub_tasks < 1 or lim.max_instruction_chars < 16 or lim.max_done_when_chars < 0:
            raise ConfigError("limits: max_sub_tasks >= 1, max_instruction_chars >= 16, max_done_when_chars >= 0")
        if lim.max_reasoning_chars < 0 or lim.max_plan_bytes < 256:
            raise ConfigError("limits: max_reasoning_chars >= 0, max_plan_bytes >= 256")
        if self.cache_size < 1:
            raise ConfigError("cache_size: must be >= 1")
        if not self.poll_timeout_s > 0:
            raise ConfigError("poll_timeout_s: must be > 0")


class BrainGateway:
    """Plan requests in, plans out."""

    def __init__(self, config: BrainGatewayConfig, bus: Bus, clock: Clock, planner: Any = None) -> None:
        self.config = config
        self.bus = bus
        self.clock = clock
        self._client: VlmClient | None = None
        if planner is None:
            self._client = VlmClient(config.vlm)
            planner = Planner(self._client)
        self.planner = planner
        self.requests = bus.subscribe(keys.SHORE_PLAN_REQUEST)
        self.pub_plan = bus.publisher(keys.SHORE_PLAN)
        self.pub_hold = bus.publisher(keys.SIM_HOLD)
        self.cache = AnsweredCache(config.cache_size)
        self.last_plan_bytes = 0
        self.answered = 0

    def handle(self, req: PlanRequest) -> None:
        try:
            self._handle(req)
        finally:
            if self.config.participant:
                self.pub_hold.put(lockstep.release(self.config.participant, "planned", stamp_ns=self.clock.now_ns()))

    def _publish(self, plan: Plan) -> None:
        if self.config.link_participant:
            now = self.clock.now_ns()
            self.pub_hold.put(lockstep.hold(self.config.link_participant, "downlink message", stamp_ns=now))
        self.pub_plan.put(plan)

    def _handle(self, req: PlanRequest) -> None:
        t0 = perf_ns()
        cached = self.cache.get(req)
        if cached is not None:
            self._publish(dataclasses.replace(cached, stamp_ns=self.clock.now_ns()))
            PLANS.labels("repeat").inc()
            log.info("repeated plan request answered from cache", extra={"request_id": req.request_id})
            return
        model = self.config.vlm.model
        try:
            reply, chat = self.planner.plan(req.mission, req.snapshot, req.progress)
            plan = logic.plan_from_reply(
                req, reasoning=reply.reasoning, sub_tasks=tuple(reply.sub_tasks), refusal=reply.refusal,
                model=chat.model or model, stamp_ns=self.clock.now_ns(),
            )  # fmt: skip
            outcome = "ok" if plan.ok else "refused"
        except VlmError as e:
            plan = logic.failed_plan(req, f"cloud model unavailable: {e.summary}", model, self.clock.now_ns())
            outcome = f"error_{e.kind}"
        except BadReply as e:
            plan = logic.failed_plan(req, f"cloud model gave no valid plan ({e.kind})", model, self.clock.now_ns())
            outcome = f"bad_reply_{e.kind}"
        except Exception:  # a planner bug still gets the vehicle an answer; it falls back on its own
            log.exception("planner failed")
            plan = logic.failed_plan(req, "planner error", model, self.clock.now_ns())
            outcome = "error_internal"
        fitted = logic.fit_plan(plan, self.config.limits)
        if fitted != plan:
            TRIMMED.inc()
        size = len(encode(fitted))
        self._publish(fitted)
        self.last_plan_bytes = size
        self.answered += 1
        if not outcome.startswith("error"):
            self.cache.put(req, fitted)  # model failures are not cached: a re-request may get through
        elapsed_s = (perf_ns() - t0) / 1e9
        PLANS.labels(outcome).inc()
        PLAN_SECONDS.observe(elapsed_s)
        PLAN_BYTES.observe(size)
        log.info(
            "plan sent",
            extra={"request_id": req.request_id, "outcome": outcome, "sub_tasks": [s.instruction for s in fitted.sub_tasks],
                   "refusal": fitted.refusal[:200], "bytes": size, "elapsed_s": round(elapsed_s, 3)},
        )  # fmt: skip

    def poll(self, timeout_s: float = 0.0, stop: threading.Event | None = None) -> bool:
        """Answer the next plan request, if one is there (waiting up to timeout_s). True if one was."""
        req = self.requests.wait(timeout_s, stop) if timeout_s > 0 else self.requests.take()
        if req is None:
            return False
        self.handle(req)
        return True

    def run(self, stop: threading.Event) -> None:
        raise_priority(self.config.scheduling, "brain_gateway")
        while not stop.is_set():
            self.poll(self.config.poll_timeout_s, stop)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("brain_gateway", BrainGatewayConfig, BrainGateway, argv)
