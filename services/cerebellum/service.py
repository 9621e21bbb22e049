"""Cerebellum: the vehicle's executor brain, one model call per step, and the single-brain baseline.

Consumes `mission` / `downlink/mission` (a mission), `downlink/plan` or `downlink/plan_compact`
(the cloud brain's plan, full or typed), `link/state` (which form the uplink takes),
`camera/enhanced` (or `camera/raw`), `nav/state`, `sim/clock` (the lockstep pause ack),
`motion/status` and, from a sonar, `sonar/ping` (the collision guard's returns) and `sonar/image`
(the executor's second image). Produces `uplink/plan_request` (or, over a narrow link,
`.../plan_request_compact`: one acoustic frame, no snapshot), `camera/request` (the frame a
lockstep step needs), `sim/hold` (lockstep), `decision` (every step's record), `motion/cmd` (one
discrete command a step, after the collision guard), `mission/status` (on every change of the
mission's state), `uplink/telemetry` (or `.../telemetry_compact`) and `uplink/sonar_summary` (8
bytes of nearest returns, with the telemetry).

This class only does I/O: it drains its inputs into the step machine (`logic.StepMachine`, the
whole step cycle), publishes the messages the machine returns, asks the executor model when the
machine says so and hands it the answer, counts and logs the machine's notes, and keeps the state
file that lets a restarted cerebellum go on with its mission. `poll()` is one non-blocking pass
(the model call is the only thing it waits for), so a test can drive it on a MemoryBus.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

from prometheus_client import Counter, Gauge, Histogram

from services.cerebellum import logic
from services.cerebellum.config import CerebellumConfig, Rules
from services.cerebellum.logic import (
    Action,
    Answer,
    AnyFrame,
    AskModel,
    Inputs,
    MissionRun,
    Output,
    Phase,
    StepMachine,
)
from services.cerebellum.state import StateError, load_state, save_state, state_path
from shared import keys, lockstep
from shared.bus import Bus, Publisher
from shared.clock import Clock, perf_ns
from shared.messages import MAX_TEXT, ClockHold, Decision
from shared.runtime import run_service
from shared.sched import raise_priority
from shared.text import clip
from shared.vlm.brains import Executor
from shared.vlm.client import VlmClient, VlmError
from shared.vlm.replies import BadReply
from shared.wire import EncodeError, Message

__all__ = ["Cerebellum", "CerebellumConfig", "Phase", "Rules", "main"]

log = logging.getLogger("uvla.cerebellum")

DECISIONS = Counter("uvla_cerebellum_decisions_total", "Decisions published, by direction", ["decision"])
FALLBACKS = Counter(
    "uvla_cerebellum_fallbacks_total", "Safe hold decisions that replaced the model's", ["reason"]
)
MODEL_SECONDS = Histogram(
    "uvla_cerebellum_model_seconds",
    "Wall time of one executor call (the client's retries and the parse retry included)",
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0),
)
STEP_SECONDS = Histogram(
    "uvla_cerebellum_step_seconds",
    "Wall time of one step's thinking (frame, prompt, model call, records), pause wait excluded",
    buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0),
)
OVERHEAD_SECONDS = Histogram(
    "uvla_cerebellum_step_overhead_seconds",
    "Step thinking time minus the model call: what the cerebellum itself costs",
    buckets=(0.0001, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.025, 0.05, 0.1),
)
MISSIONS = Counter("uvla_cerebellum_missions_total", "Missions ended, by outcome", ["outcome"])
PLAN_REQUESTS = Counter(
    "uvla_cerebellum_plan_requests_total", "Plan requests sent over the uplink", ["reason"]
)
PLANS = Counter("uvla_cerebellum_plans_total", "Plans received or given up on, by outcome", ["outcome"])
FRAMES_REJECTED = Counter(
    "uvla_cerebellum_frames_rejected_total", "Camera frames that could not be used", ["reason"]
)
STALE_FRAMES = Counter("uvla_cerebellum_stale_frames_total", "Steps decided on an older frame than wanted")
PAUSE_TIMEOUTS = Counter(
    "uvla_cerebellum_pause_ack_timeouts_total", "Lockstep holds the simulator did not ack in time"
)
MOTION_TIMEOUTS = Counter(
    "uvla_cerebellum_motion_timeouts_total", "Motion commands not reported done in time"
)
MOTION_ABORTED = Counter(
    "uvla_cerebellum_motion_aborted_total", "Motion commands rejected or faulted", ["phase"]
)
STATE_EVENTS = Counter(
    "uvla_cerebellum_state_events_total",
    "State file events: saved, resumed, not_ours, unreadable, save_failed, duplicate_mission",
    ["event"],
)
GUARD = Counter(
    "uvla_cerebellum_guard_interventions_total",
    "Motion commands the collision guard replaced by hold, by the direction refused",
    ["direction"],
)
NEAREST = Gauge(
    "uvla_cerebellum_sonar_nearest_ahead_m", "Nearest sonar return in the corridor ahead (m; -1: none)"
)
STEP_GAUGE = Gauge("uvla_cerebellum_step", "Steps taken in the current mission")
SUB_TASK_GAUGE = Gauge("uvla_cerebellum_sub_task_index", "Index of the sub-task being executed (-1: none)")

_LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING, "error": logging.ERROR}
_COUNTED: dict[str, Counter] = {
    "missions": MISSIONS,
    "plan_requests": PLAN_REQUESTS,
    "plans": PLANS,
    "frames_rejected": FRAMES_REJECTED,
    "stale_frames": STALE_FRAMES,
    "pause_timeouts": PAUSE_TIMEOUTS,
    "motion_timeouts": MOTION_TIMEOUTS,
    "motion_aborted": MOTION_ABORTED,
    "state_events": STATE_EVENTS,
    "guard": GUARD,
}


class Cerebellum:
    """Missions in, decisions and motion commands out; see the module docstring."""

    def __init__(
        self,
        config: CerebellumConfig,
        bus: Bus,
        clock: Clock,
        executor: Any = None,
        wall_ns: Callable[[], int] = perf_ns,
    ) -> None:
        self.config = config
        self.bus = bus
        self.clock = clock
        self._client: VlmClient | None = None
        if executor is None:
            self._client = VlmClient(config.vlm)
            executor = Executor(self._client, mode=config.mode)
        self.executor = executor
        self.missions = bus.subscribe(keys.MISSION)
        self.downlink_missions = bus.subscribe(keys.DOWNLINK_MISSION)
        self.plans = bus.subscribe(keys.DOWNLINK_PLAN)
        self.compact_plans = bus.subscribe(keys.DOWNLINK_PLAN_COMPACT)
        self.link_states = bus.subscribe(keys.LINK_STATE)
        frame_topic: keys.Topic[AnyFrame] = (
            keys.CAMERA_ENHANCED if config.frame_topic == "enhanced" else keys.CAMERA_RAW  # type: ignore[assignment]
        )
        self.frames = bus.subscribe(frame_topic)
        self.navs = bus.subscribe(keys.NAV_STATE)
        self.sim_clock = bus.subscribe(keys.SIM_CLOCK)
        self.statuses = bus.subscribe(keys.MOTION_STATUS)
        self.sonar_pings = bus.subscribe(keys.SONAR_PING)
        self.sonar_images = bus.subscribe(keys.SONAR_IMAGE)
        self.vehicle = bus.subscribe(keys.VEHICLE_STATUS) if config.wait_for_vehicle else None
        self.outputs: dict[Output, Publisher[Any]] = {
            "plan_request": bus.publisher(keys.UPLINK_PLAN_REQUEST),
            "plan_request_compact": bus.publisher(keys.UPLINK_PLAN_REQUEST_COMPACT),
            "hold": bus.publisher(keys.SIM_HOLD),
            "decision": bus.publisher(keys.DECISION),
            "motion": bus.publisher(keys.MOTION_CMD),
            "telemetry": bus.publisher(keys.UPLINK_TELEMETRY),
            "telemetry_compact": bus.publisher(keys.UPLINK_TELEMETRY_COMPACT),
            "status": bus.publisher(keys.MISSION_STATUS),
            "sonar_summary": bus.publisher(keys.UPLINK_SONAR_SUMMARY),
            "frame_request": bus.publisher(keys.CAMERA_REQUEST),
        }
        # A state file of another stack (vehicle id, key prefix) is never taken up.
        identity = f"{config.bus.vehicle_id}/{config.bus.key_prefix}"
        self.machine = StepMachine(config, clock, wall_ns, identity=identity)
        for direction in ("forward", "backward"):  # the only commands the guard refuses; at 0 from the start
            GUARD.labels(direction)
        self._state_path = state_path(config.state_dir) if config.state_dir else None
        self._save_failed = False
        if self._state_path is not None:
            self._load_state()

    # The step machine's state, as tests, the benchmark and the in-process episode read it.
    @property
    def phase(self) -> Phase:
        return self.machine.phase

    @property
    def current(self) -> MissionRun | None:
        return self.machine.current

    @property
    def holding_clock(self) -> bool:
        return self.machine.holding_clock

    @property
    def paused_step(self) -> int:
        return self.machine.paused_step

    @property
    def decisions_sent(self) -> int:
        return self.machine.decisions_sent

    @property
    def last_model_s(self) -> float:
        return self.machine.last_model_s

    @property
    def last_step_s(self) -> float:
        return self.machine.last_step_s

    # -- the loop
    def poll(self) -> Phase:
        """One non-blocking pass: take inputs, advance the step cycle. Returns the phase reached."""
        inputs = Inputs(
            frames=self.frames.drain(),
            nav=self.navs.take(),
            missions=self.missions.drain(),
            shore_missions=self.downlink_missions.drain(),
            plans=self.plans.drain(),
            compact_plans=self.compact_plans.drain(),
            link=self.link_states.take(),
            clock=self.sim_clock.drain(),
            statuses=self.statuses.drain(),
            sonar_pings=self.sonar_pings.drain(),
            sonar_images=self.sonar_images.drain(),
            vehicle=self.vehicle.take() if self.vehicle is not None else None,
        )
        ask = self._act(self.machine.poll(inputs))
        while ask is not None:
            ask = self._act(self.machine.answer(self._ask_model(ask)))
        return self.machine.phase

    def run(self, stop: threading.Event) -> None:
        raise_priority(self.config.scheduling, "cerebellum")
        while not stop.is_set():
            before = self.phase
            self.poll()
            if self.phase is before:
                self.bus.wait_activity(self.config.idle_wait_s)

    def close(self) -> None:
        try:
            self._send("hold", lockstep.release(self.config.participant, "stopping", self.clock.now_ns()))
        except Exception:  # never leave the simulator held; nothing else to do if even this fails
            log.exception("could not release the sim clock")
        if self._client is not None:
            self._client.close()

    # -- actions
    def _act(self, actions: Sequence[Action]) -> AskModel | None:
        ask: AskModel | None = None
        for a in actions:
            if isinstance(a, logic.Send):
                self._send(a.out, a.msg)
            elif isinstance(a, AskModel):
                ask = a
            elif isinstance(a, logic.Note):
                self._note(a)
            elif isinstance(a, logic.RejectFrame):
                FRAMES_REJECTED.labels(a.reason).inc()
                self.bus.reject(self.frames.key, f"frame_{a.reason}", a.detail)
            elif isinstance(a, logic.Save):
                self._save(a.state)
            elif isinstance(a, logic.StepTime):
                STEP_SECONDS.observe(a.step_s)
                OVERHEAD_SECONDS.observe(max(0.0, a.step_s - a.model_s))
            elif isinstance(a, logic.Overridden):
                overridden = getattr(self.executor, "overridden", None)
                if callable(overridden):  # the model's memory must say what really happened
                    overridden(a.decision, a.velocity, a.note)
        return ask

    def _send(self, out: Output, msg: Message) -> None:
        if isinstance(msg, Decision):
            self._count_decision(msg)
        if not self.config.lockstep and isinstance(msg, ClockHold) and msg.hold:
            return  # real time: nobody holds the simulator's clock; only its start hold is released
        try:
            self.outputs[out].put(msg)
        except EncodeError as e:  # a record or a report is lost; the cycle goes on (a motion is always valid)
            log.error("message not sent", extra={"output": out, "reason": e.reason, "detail": e.detail[:200]})

    def _count_decision(self, d: Decision) -> None:
        DECISIONS.labels(d.decision).inc()
        if self.machine.guard.pings:
            ahead = self.machine.guard.nearest_ahead_m(self.machine.nav, self.clock.now_ns())
            NEAREST.set(ahead if ahead != float("inf") else -1.0)
        if d.fallback:
            FALLBACKS.labels(d.fallback_reason.split(":", 1)[0][:64]).inc()
        STEP_GAUGE.set(d.step)
        SUB_TASK_GAUGE.set(d.sub_task_index)
        log.info(
            "decision",
            extra={
                "step": d.step,
                "sub_task_index": d.sub_task_index,
                "decision": d.decision,
                "velocity": d.velocity,
                "fallback": d.fallback,
                "reasoning": d.reasoning[:200],
                "latency_ms": round(d.latency_ms, 1),
            },
        )

    def _note(self, n: logic.Note) -> None:
        counter = _COUNTED.get(n.count)
        if counter is not None:
            (counter.labels(n.label) if n.label else counter).inc()
        log.log(_LEVELS[n.level], n.msg, extra=dict(n.fields))

    def _ask_model(self, q: AskModel) -> Answer:
        """The one blocking call of a pass; whatever goes wrong becomes a counted, safe answer (a hold)."""
        t0 = perf_ns()
        # The sonar fan goes as a second image only when there is one (an executor without it is asked as before).
        sonar = {"sonar_jpeg": q.sonar_jpeg, "sonar_note": q.sonar_note} if q.sonar_jpeg else {}
        try:
            reply, chat = self.executor.decide(
                mission=q.mission,
                sub_task=q.sub_task,
                sub_task_index=q.sub_task_index,
                plan=q.plan,
                history=q.history,
                state_text=q.state_text,
                image_jpeg=q.image_jpeg,
                **sonar,
            )
        except (VlmError, BadReply) as e:
            latency_ms = (perf_ns() - t0) / 1e6
            MODEL_SECONDS.observe(latency_ms / 1000.0)
            kind = str(getattr(e, "kind", "") or type(e).__name__)
            reason = f"{'model' if isinstance(e, VlmError) else 'bad_reply'}_{kind}"
            log.warning("model failed; holding", extra={"reason": reason, "detail": str(e)[:300]})
            # Only a model that could not be reached (or did not answer) is an outage; a bad reply was an answer.
            unreachable = e.summary if isinstance(e, VlmError) and e.kind != "bad_reply" else ""
            return Answer(
                failure=reason, unreachable=unreachable, model=self.config.vlm.model, latency_ms=latency_ms
            )
        except Exception:  # a bug in the model path must not move (or stop) the vehicle: hold and count
            log.exception("executor failed")
            return Answer(failure="executor_error", latency_ms=(perf_ns() - t0) / 1e6)
        MODEL_SECONDS.observe(chat.latency_s)
        return Answer(decision=reply, model=chat.model, latency_ms=float(chat.latency_s) * 1000.0)

    # -- the state file
    def _load_state(self) -> None:
        assert self._state_path is not None
        try:
            saved = load_state(self._state_path)
        except StateError as e:
            STATE_EVENTS.labels("unreadable").inc()
            log.error("state file not used", extra={"error": str(e)[:300]})
            return
        if saved is None:
            return
        if self.machine.resume(saved):
            STATE_EVENTS.labels("resumed").inc()
            restore = getattr(self.executor, "restore", None)
            if callable(restore) and saved.executor_memory:
                restore(saved.executor_memory)
            log.info(
                "resuming the saved mission",
                extra={
                    "mission_id": saved.mission.mission_id,
                    "step": saved.steps,
                    "sub_task_index": saved.sub_task_index,
                },
            )
        else:
            STATE_EVENTS.labels("not_ours").inc()
            log.info(
                "state file not resumed (another stack, mode, or an ended mission)",
                extra={"identity": saved.identity, "status": saved.status},
            )

    def _save(self, state: logic.SavedRun) -> None:
        if self._state_path is None:
            return
        memory = getattr(self.executor, "memory", "")
        if isinstance(memory, str) and memory:
            state = dataclasses.replace(state, executor_memory=clip(memory, 2 * MAX_TEXT))
        try:
            save_state(self._state_path, state)
            STATE_EVENTS.labels("saved").inc()
        except OSError as e:  # a full or read-only disk costs the memory of a restart, not the mission
            STATE_EVENTS.labels("save_failed").inc()
            level = logging.DEBUG if self._save_failed else logging.ERROR  # said once, counted every time
            self._save_failed = True
            log.log(level, "state not saved", extra={"path": str(self._state_path), "error": str(e)[:200]})


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("cerebellum", CerebellumConfig, Cerebellum, argv)
