"""Brain gateway: the shore side of the dual brain; answers plan requests with the cloud VLM.

Consumes `shore/{v}/uplink/plan_request` and its compact form `.../plan_request_compact` (what the
vehicle sent over the link), `shore/{v}/link/state` (the link as the shore sees it) and
`shore/{v}/downlink/mission` (operator missions: their texts, so a compact request may name one
by its digest). Produces, by the link: over a wide one `shore/{v}/downlink/plan` (ordered
sub-tasks with the chain-of-thought, cut to fit, or ok=False with the refusal when the model
declines or fails after its retries); over a narrow one `.../downlink/plan_compact` (typed
sub-tasks, a few acoustic frames). A plan the link cannot deliver within `deadline_s` is not
queued for minutes: a `too_large` answer goes instead, counted. Every plan in full (prose,
chain-of-thought) goes to `shore/{v}/brain/plan`, which never crosses: the shore's record. A
repeated request_id is answered again from the cache, without a second model call.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from collections.abc import Sequence
from typing import Any, Literal

from prometheus_client import Counter, Histogram

from services.brain_gateway import logic
from services.brain_gateway.logic import AnsweredCache, MissionTexts, Outgoing, PlanLimits
from shared import keys, lockstep
from shared.bus import Bus
from shared.clock import Clock, perf_ns
from shared.config import ConfigError, ServiceConfig
from shared.lockstep import OptionalParticipant
from shared.messages import Plan, PlanCompact, PlanRequest, PlanRequestCompact, SubTaskSpec
from shared.runtime import run_service
from shared.text import mission_text
from shared.vlm.brains import Planner
from shared.vlm.client import VlmClient, VlmError
from shared.vlm.config import VlmConfig
from shared.vlm.replies import BadReply

log = logging.getLogger("uvla.brain_gateway")

PLANS = Counter("uvla_brain_gateway_plans_total", "Plan requests answered, by outcome", ["outcome"])
PLAN_SECONDS = Histogram(
    "uvla_brain_gateway_plan_seconds",
    "Wall time from a plan request to its answer (model call included)",
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0),
)
PLAN_BYTES = Histogram(
    "uvla_brain_gateway_plan_bytes", "Encoded size of the plans sent",
    buckets=(32, 64, 128, 256, 512, 1024, 2048, 4096, 8192),
)  # fmt: skip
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
    # The form of a plan by the shore's `link/state`: wide -> the full plan, narrow -> the compact one.
    # Whatever the link cannot deliver within deadline_s (its budget's estimate) is refused here.
    deadline_s: float = 30.0
    assume_link: Literal["wide", "narrow"] = "wide"  # until a link/state arrives (no link emulator in front)
    missions_kept: int = 64  # mission texts kept by digest, for compact requests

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
        if not self.deadline_s > 0:
            raise ConfigError("deadline_s: must be > 0")
        if self.missions_kept < 1:
            raise ConfigError("missions_kept: must be >= 1")


@dataclasses.dataclass(frozen=True)
class _Answered:
    plan: Plan  # cut to the limits (what a wide link gets)
    specs: tuple[SubTaskSpec, ...] | None  # the typed sub-tasks, if the planner gave them all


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
        self.compact_requests = bus.subscribe(keys.SHORE_PLAN_REQUEST_COMPACT)
        self.link_states = bus.subscribe(keys.SHORE_LINK_STATE)
        self.operator_missions = bus.subscribe(keys.SHORE_MISSION)
        self.pub_plan = bus.publisher(keys.SHORE_PLAN)
        self.pub_compact = bus.publisher(keys.SHORE_PLAN_COMPACT)
        self.pub_record = bus.publisher(keys.SHORE_PLAN_RECORD)
        self.pub_hold = bus.publisher(keys.SIM_HOLD)
        self.cache: AnsweredCache[_Answered] = AnsweredCache(config.cache_size)
        self.missions = MissionTexts(config.missions_kept)
        self.last_plan_bytes = 0
        self.last_sent: Outgoing | None = None
        self.answered = 0

    def handle(self, req: PlanRequest | PlanRequestCompact) -> None:
        try:
            if isinstance(req, PlanRequestCompact):
                self._handle_compact(req)
            else:
                self.missions.remember(req.mission)
                self._handle(req)
        finally:
            if self.config.participant:
                self.pub_hold.put(lockstep.release(self.config.participant, "planned", stamp_ns=self.clock.now_ns()))

    def _publish(self, msg: Plan | PlanCompact) -> None:
        if self.config.link_participant:
            now = self.clock.now_ns()
            self.pub_hold.put(lockstep.hold(self.config.link_participant, "downlink message", stamp_ns=now))
        (self.pub_plan if isinstance(msg, Plan) else self.pub_compact).put(msg)

    def _send(self, answered: _Answered) -> Outgoing:
        """Send the plan in the form the link takes now (or the refusal), counted and logged."""
        plan = dataclasses.replace(answered.plan, stamp_ns=self.clock.now_ns())
        out = logic.choose_form(plan, answered.specs, self.link_states.last(),
                                assume_wide=self.config.assume_link == "wide", deadline_s=self.config.deadline_s)  # fmt: skip
        self._publish(out.message)
        FORMS.labels(out.form).inc()
        PLAN_BYTES.observe(out.size_b)
        if out.reason in ("no_compact_form", "too_large_for_link"):
            NOT_SENT.labels("too_large_for_link" if out.refused_for_link else out.reason).inc()
            log.warning("plan not sent as made", extra={"request_id": plan.request_id, "reason": out.reason,
                                                        "refused": out.refused_for_link, "bytes": out.size_b,
                                                        "delivery_s": round(out.delivery_s, 1)})  # fmt: skip
        self.last_plan_bytes = out.size_b
        self.last_sent = out
        return out

    def _handle_compact(self, creq: PlanRequestCompact) -> None:
        self._take_operator_missions()
        req = logic.expand_request(creq, self.missions)
        if req is None:
            NOT_SENT.labels("unknown_mission").inc()
            PLANS.labels("unknown_mission").inc()
            log.info("compact plan request for a mission not known here; asking for its text",
                     extra={"request_id": creq.request_id, "digest": creq.mission_digest})  # fmt: skip
            self._publish(logic.unknown_mission(creq, self.clock.now_ns()))
            return
        self._handle(req)

    def _take_operator_missions(self) -> None:
        for m in self.operator_missions.drain():
            self.missions.remember(mission_text(m.text))

    def _handle(self, req: PlanRequest) -> None:
        t0 = perf_ns()
        cached = self.cache.get(req)
        if cached is not None:
            self._send(cached)
            PLANS.labels("repeat").inc()
            log.info("repeated plan request answered from cache", extra={"request_id": req.request_id})
            return
        model = self.config.vlm.model
        specs: tuple[SubTaskSpec, ...] | None = None
        try:
            reply, chat = self.planner.plan(req.mission, req.snapshot, req.progress)
            plan = logic.plan_from_reply(
                req, reasoning=reply.reasoning, sub_tasks=tuple(reply.sub_tasks), refusal=reply.refusal,
                model=chat.model or model, stamp_ns=self.clock.now_ns(),
            )  # fmt: skip
            specs = getattr(reply, "typed", None)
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
        if specs is not None and len(fitted.sub_tasks) != len(specs):
            specs = specs[: len(fitted.sub_tasks)]  # the limits dropped the last sub-tasks: so does the compact form
        self.pub_record.put(plan)  # the shore keeps the plan as made, whatever crosses
        answered = _Answered(fitted, specs)
        out = self._send(answered)
        self.answered += 1
        if not outcome.startswith("error"):
            self.cache.put(req, answered)  # model failures are not cached: a re-request may get through
        elapsed_s = (perf_ns() - t0) / 1e9
        PLANS.labels(outcome).inc()
        PLAN_SECONDS.observe(elapsed_s)
        log.info(
            "plan sent",
            extra={"request_id": req.request_id, "outcome": outcome, "sub_tasks": [s.instruction for s in fitted.sub_tasks],
                   "refusal": fitted.refusal[:200], "form": out.form, "bytes": out.size_b,
                   "delivery_s": round(out.delivery_s, 2), "elapsed_s": round(elapsed_s, 3)},
        )  # fmt: skip

    def poll(self, timeout_s: float = 0.0, stop: threading.Event | None = None) -> bool:
        """Answer the next plan request, if one is there (waiting up to timeout_s). True if one was."""
        end = time.monotonic() + timeout_s
        while True:
            self._take_operator_missions()
            req: PlanRequest | PlanRequestCompact | None = self.requests.take() or self.compact_requests.take()
            if req is not None:
                self.handle(req)
                return True
            left = end - time.monotonic()
            if left <= 0 or (stop is not None and stop.is_set()):
                return False
            self.bus.wait_activity(min(left, 0.05))

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.poll(self.config.poll_timeout_s, stop)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("brain_gateway", BrainGatewayConfig, BrainGateway, argv)
