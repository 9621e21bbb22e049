"""Cerebellum: the vehicle's executor brain, one model call per step, and the single-brain baseline.

Consumes `mission` / `downlink/mission` (a mission), `downlink/plan` (the cloud brain's plan),
`camera/enhanced` (or `camera/raw`), `nav/state`, `sim/clock` (the lockstep pause ack) and
`motion/status`. Produces `uplink/plan_request`, `sim/hold` (lockstep), `decision` (every step's
record), `motion/cmd` (one discrete command a step) and `uplink/telemetry`.

Step cycle: hold the sim clock (lockstep) -> wait for the pause ack -> pick the newest frame
rendered at or before the paused step -> ask the executor model -> release the clock -> let
`think_latency_s` of clock time pass -> publish the decision and the motion command -> wait for
the MPC to report it done (or a timeout) -> next step. `poll()` does one non-blocking pass over
that cycle (the model call is the only thing it waits for), so a test can drive it on a MemoryBus.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import threading
from collections import deque
from collections.abc import Sequence
from typing import Any, Literal

from prometheus_client import Counter, Gauge, Histogram

from services.cerebellum import logic
from services.cerebellum.logic import AnyFrame, FrameError, MissionRun, ModelDecision, Rules, StepContext
from shared import keys
from shared.bus import Bus
from shared.clock import Clock, perf_ns
from shared.config import ConfigError, ServiceConfig
from shared.messages import (
    BrainMode,
    ClockHold,
    Mission,
    MotionCmd,
    NavState,
    Plan,
    PlanRequest,
    Telemetry,
)
from shared.runtime import run_service
from shared.vlm.brains import Executor
from shared.vlm.client import VlmClient, VlmError
from shared.vlm.config import VlmConfig
from shared.vlm.replies import BadReply
from shared.wire import EncodeError

log = logging.getLogger("uvla.cerebellum")

DECISIONS = Counter("uvla_cerebellum_decisions_total", "Decisions published, by direction", ["decision"])
FALLBACKS = Counter("uvla_cerebellum_fallbacks_total", "Safe hold decisions that replaced the model's", ["reason"])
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
PLAN_REQUESTS = Counter("uvla_cerebellum_plan_requests_total", "Plan requests sent over the uplink", ["reason"])
PLANS = Counter("uvla_cerebellum_plans_total", "Plans received or given up on, by outcome", ["outcome"])
FRAMES_REJECTED = Counter("uvla_cerebellum_frames_rejected_total", "Camera frames that could not be used", ["reason"])
STALE_FRAMES = Counter("uvla_cerebellum_stale_frames_total", "Steps decided on an older frame than wanted")
PAUSE_TIMEOUTS = Counter("uvla_cerebellum_pause_ack_timeouts_total", "Lockstep holds the simulator did not ack in time")
MOTION_TIMEOUTS = Counter("uvla_cerebellum_motion_timeouts_total", "Motion commands not reported done in time")
MOTION_ABORTED = Counter("uvla_cerebellum_motion_aborted_total", "Motion commands rejected or faulted", ["phase"])
STEP_GAUGE = Gauge("uvla_cerebellum_step", "Steps taken in the current mission")
SUB_TASK_GAUGE = Gauge("uvla_cerebellum_sub_task_index", "Index of the sub-task being executed (-1: none)")


@dataclasses.dataclass(frozen=True, kw_only=True)
class CerebellumConfig(ServiceConfig):
    mode: BrainMode = "dbm"  # dbm: plan from the cloud brain + executor; sbm: the single-brain baseline
    vlm: VlmConfig = dataclasses.field(default_factory=VlmConfig)
    participant: str = "cerebellum"  # name in ClockHold
    # Lockstep with the link emulator gating the clock: hold the clock for it before each uplink
    # message, so it schedules the delivery at the exact sim step (see services/link_emu).
    link_participant: str = ""
    # Lockstep: charge the think time as a clock hold at (paused step + think_latency_s / step_s),
    # so the command goes out on an exact step; off: release, then wait think_latency_s of clock time.
    exact_latency: bool = False
    step_s: float = 0.02  # the simulator's step
    snapshot_wait_wall_s: float = 15.0  # lockstep, clock held at the start: wall time to wait for the first frame
    lockstep: bool = True  # hold the sim clock while the model thinks
    frame_topic: Literal["enhanced", "raw"] = "enhanced"
    frame_decimation_steps: int = 0  # the camera's decimation; > 0 makes the wanted frame exact (determinism)
    frame_max_age_steps: int = 25  # a frame older than this is stale (decimation 0) and, past the wait, not used
    frame_wait_s: float = 1.0  # wall: how long to wait for a fresh frame before using an older one
    frames_kept: int = 8
    pause_ack_timeout_s: float = 5.0  # wall: give up waiting for SimClock(paused) and think anyway
    think_latency_s: float = 0.5  # clock time charged for thinking before the command goes out
    motion_timeout_s: float = 3.0  # clock time: a command not done by then is given up (counted)
    history_len: int = 5
    max_steps: int = 200
    time_limit_s: float = 0.0  # clock time per mission; 0 = none
    max_consecutive_fallbacks: int = 5
    max_replans: int = 1
    sub_task_max_steps: int = 0  # a sub-task that takes this many steps triggers a re-plan; 0 = never
    plan_timeout_s: float = 60.0  # clock time without a plan (link down): run the mission as one sub-task
    plan_retry_s: float = 5.0  # first re-request interval; doubles up to plan_retry_max_s
    plan_retry_max_s: float = 20.0
    snapshot_wait_s: float = 2.0  # clock time to wait for a first frame before planning without a snapshot
    snapshot_width_px: int = 160
    snapshot_height_px: int = 120
    snapshot_quality: int = 40
    hold_refresh_s: float = 1.0  # while waiting for a plan, re-send hold this often (each lasts one motion)
    telemetry_period_s: float = 5.0
    idle_wait_s: float = 0.02  # wall: run-loop wait for bus activity between polls

    def __post_init__(self) -> None:
        positive = ("frame_wait_s", "pause_ack_timeout_s", "motion_timeout_s", "plan_timeout_s", "plan_retry_s",
                    "plan_retry_max_s", "hold_refresh_s", "telemetry_period_s", "idle_wait_s")  # fmt: skip
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be > 0")
        for name in ("think_latency_s", "time_limit_s", "snapshot_wait_s"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: must be >= 0")
        if self.max_steps < 1 or self.max_consecutive_fallbacks < 1 or self.history_len < 1 or self.frames_kept < 1:
            raise ConfigError("max_steps, max_consecutive_fallbacks, history_len, frames_kept: must be >= 1")
        if self.max_replans < 0 or self.sub_task_max_steps < 0 or self.frame_decimation_steps < 0:
            raise ConfigError("max_replans, sub_task_max_steps, frame_decimation_steps: must be >= 0")
        if not (16 <= self.snapshot_width_px <= 1280 and 16 <= self.snapshot_height_px <= 960):
            raise ConfigError("snapshot_width_px/height_px: 16..1280 x 16..960")
        if not 1 <= self.snapshot_quality <= 100:
            raise ConfigError("snapshot_quality: must be in 1..100")

    def rules(self) -> Rules:
        return Rules(
            mode=self.mode, max_steps=self.max_steps, max_consecutive_fallbacks=self.max_consecutive_fallbacks,
            history_len=self.history_len, max_replans=self.max_replans, sub_task_max_steps=self.sub_task_max_steps,
        )  # fmt: skip


class Phase(enum.Enum):
    IDLE = "idle"  # no mission
    PLAN_WAIT = "plan_wait"  # plan requested; holding station
    READY = "ready"  # the next step may start
    PAUSING = "pausing"  # ClockHold sent; waiting for the simulator's pause ack
    FRAME_WAIT = "frame_wait"  # clock held; waiting for the wanted frame
    LATENCY = "latency"  # decided; charging think_latency_s before sending the command
    EXECUTING = "executing"  # command sent; waiting for motion/status done
    DONE = "done"  # mission over; holding


def s_to_ns(s: float) -> int:
    return int(round(s * 1e9))


class Cerebellum:
    """Missions in, decisions and motion commands out; see the module docstring."""

    def __init__(self, config: CerebellumConfig, bus: Bus, clock: Clock, executor: Any = None) -> None:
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
        frame_topic: keys.Topic[AnyFrame] = (
            keys.CAMERA_ENHANCED if config.frame_topic == "enhanced" else keys.CAMERA_RAW  # type: ignore[assignment]
        )
        self.frames = bus.subscribe(frame_topic)
        self.navs = bus.subscribe(keys.NAV_STATE)
        self.sim_clock = bus.subscribe(keys.SIM_CLOCK)
        self.statuses = bus.subscribe(keys.MOTION_STATUS)
        self.pub_plan_request = bus.publisher(keys.UPLINK_PLAN_REQUEST)
        self.pub_hold = bus.publisher(keys.SIM_HOLD)
        self.pub_decision = bus.publisher(keys.DECISION)
        self.pub_motion = bus.publisher(keys.MOTION_CMD)
        self.pub_telemetry = bus.publisher(keys.UPLINK_TELEMETRY)

        self.phase = Phase.IDLE
        self.current: MissionRun | None = None
        self.recent_frames: deque[AnyFrame] = deque(maxlen=config.frames_kept)
        self.nav: NavState | None = None
        self.holding_clock = False
        self.mission_wall_ns = 0
        self.latency_target_step = -1
        self.cmd_id = 0
        self.request_id = 0
        self.pending_request: int | None = None  # request_id of the plan we wait for
        # Only answers to the current round of requests (the first one and its re-sends) are taken.
        self.accept_from_id = 1
        self.plan_attempts = 0
        self.plan_started_ns = 0
        self.next_plan_request_ns = 0
        self.plan_reason = "start"
        self.next_hold_ns = 0
        self.mission_started_ns = 0
        self.next_telemetry_ns = 0
        self.paused_step = -1
        self.wait_started_wall_ns = 0
        self.pending: logic.StepResult | None = None
        self.send_at_ns = 0
        self.motion_deadline_ns = 0
        self.step_wall_ns = 0
        self.last_model_s = 0.0
        self.last_step_s = 0.0
        self.decisions_sent = 0

    # -- helpers
    def _now(self) -> int:
        return self.clock.now_ns()

    def _next_cmd_id(self) -> int:
        self.cmd_id += 1
        return self.cmd_id

    def _hold_clock(self, hold: bool, reason: str) -> None:
        # A release is always sent: the clock may be held on our behalf by others (the simulator
        # starts held for us, the MPC holds when a motion ends), not only by our own hold.
        if not self.config.lockstep or (hold and self.holding_clock):
            return
        self.pub_hold.put(ClockHold(stamp_ns=self._now(), participant=self.config.participant, hold=hold, reason=reason))
        self.holding_clock = hold

    def _hand_to_link(self) -> None:
        if self.config.lockstep and self.config.link_participant:
            self.pub_hold.put(ClockHold(stamp_ns=self._now(), participant=self.config.link_participant, hold=True,
                                        reason="uplink message"))  # fmt: skip

    def _send_hold_motion(self) -> None:
        self.pub_motion.put(MotionCmd(stamp_ns=self._now(), cmd_id=self._next_cmd_id(), direction="hold", velocity="low"))

    # -- inputs
    def _take_inputs(self) -> None:
        for frame in self.frames.drain():
            # Frames arrive at camera rate: only a header check here; the decode is done on the one used.
            problem = logic.frame_header_problem(frame)
            if problem:
                self._reject_frame(problem, f"frame seq {frame.seq}")
                continue
            self.recent_frames.append(frame)
        nav = self.navs.take()
        if nav is not None:
            self.nav = nav
        for m in self.missions.drain() + self.downlink_missions.drain():
            self._start_mission(m)

    def _reject_frame(self, reason: str, detail: str) -> None:
        FRAMES_REJECTED.labels(reason).inc()
        self.bus.reject(self.frames.key, f"frame_{reason}", detail)

    def _start_mission(self, mission: Mission) -> None:
        if self.current is not None and not self.current.ended:
            self._end_run("failure", f"replaced by mission {mission.mission_id}")
        if not (self.config.link_participant and self.config.mode == "dbm"):
            self._hold_clock(False, "new mission")
        else:
            # The simulator started held for us: the first plan request (with the step-0 snapshot)
            # goes out before time runs. A release follows it, or the frame wait below gives up.
            self.holding_clock = True
            self.mission_wall_ns = perf_ns()
        self.current = MissionRun(mission, self.config.rules())
        self.accept_from_id = self.request_id + 1
        self.mission_started_ns = self._now()
        self.pending = None
        self.plan_attempts = 0
        log.info("mission", extra={"mission_id": mission.mission_id, "mode": self.config.mode, "text": mission.text[:300]})
        if self.config.mode == "sbm":
            self.phase = Phase.READY
        else:
            self._begin_plan_wait("start")

    def _begin_plan_wait(self, reason: str) -> None:
        self.phase = Phase.PLAN_WAIT
        self.plan_reason = reason
        self.plan_started_ns = self._now()
        self.plan_attempts = 0
        self.next_plan_request_ns = self.plan_started_ns
        self.next_hold_ns = self.plan_started_ns
        self.pending_request = None

    # -- plans
    def _send_plan_request(self, reason: str) -> None:
        assert self.current is not None
        self.request_id += 1
        if reason != "retry":
            self.accept_from_id = self.request_id
        frame = self.recent_frames[-1] if self.recent_frames else None
        snapshot, w, h = b"", 0, 0
        if frame is not None:
            try:
                snapshot = logic.make_snapshot(
                    frame, self.config.snapshot_width_px, self.config.snapshot_height_px, self.config.snapshot_quality
                )
                w, h = self.config.snapshot_width_px, self.config.snapshot_height_px
            except FrameError as e:
                FRAMES_REJECTED.labels(e.reason).inc()
        nav = self.nav
        req = PlanRequest(
            stamp_ns=self._now(),
            request_id=self.request_id,
            mission=self.current.mission.text,
            reason=reason,
            snapshot=snapshot,
            snapshot_width=w,
            snapshot_height=h,
            position_ned_m=nav.position_ned_m if nav else (0.0, 0.0, 0.0),
            yaw_rad=logic.yaw_of(nav) if nav else 0.0,
            progress=self.current.progress_text(),
        )
        self._hand_to_link()
        self.pub_plan_request.put(req)
        if self.plan_attempts == 0:
            self._hold_clock(False, "plan requested")  # the link emulator holds it now
        self.pending_request = self.request_id
        PLAN_REQUESTS.labels(reason).inc()
        log.info("plan requested", extra={"request_id": self.request_id, "reason": reason, "snapshot_bytes": len(snapshot)})

    def _take_plans(self) -> None:
        for plan in self.plans.drain():
            self._on_plan(plan)

    def _on_plan(self, plan: Plan) -> None:
        run = self.current
        if run is None or run.ended or self.config.mode == "sbm":
            PLANS.labels("unexpected").inc()
            return
        if not self.accept_from_id <= plan.request_id <= self.request_id:
            PLANS.labels("unexpected").inc()  # an answer to an earlier round or mission, or not ours
            return
        if self.pending_request is None and run.plan_source != "fallback":
            PLANS.labels("duplicate").inc()  # an answer to a re-sent request: the first one was taken
            return
        why = run.accept_plan(plan)
        if why == "refused":
            PLANS.labels("refused").inc()
            log.warning("plan refused", extra={"request_id": plan.request_id, "refusal": plan.refusal[:300]})
            if self.phase is Phase.PLAN_WAIT:
                self._plan_fallback("refused")
            self.pending_request = None
            return
        if why:
            PLANS.labels(why).inc()
            return
        PLANS.labels("accepted").inc()
        self.pending_request = None
        log.info(
            "plan",
            extra={"request_id": plan.request_id, "model": plan.model, "sub_tasks": [t.instruction for t in plan.sub_tasks]},
        )
        if self.phase is Phase.PLAN_WAIT:
            self.phase = Phase.READY

    def _plan_fallback(self, why: str) -> None:
        assert self.current is not None
        PLANS.labels(f"fallback_{why}").inc()
        log.warning("no plan: executing the mission as one sub-task", extra={"why": why})
        self.current.fallback_plan()
        self.pending_request = None
        self.phase = Phase.READY

    def _poll_plan_wait(self, now: int) -> None:
        assert self.current is not None
        if now >= self.next_hold_ns:
            self._send_hold_motion()  # hold station while the plan is on its way
            self.next_hold_ns = now + s_to_ns(self.config.hold_refresh_s)
        if now - self.plan_started_ns >= s_to_ns(self.config.plan_timeout_s):
            self._plan_fallback("timeout")
            return
        if (self.plan_attempts == 0 and self.holding_clock and not self.recent_frames
                and perf_ns() - self.mission_wall_ns > s_to_ns(self.config.snapshot_wait_wall_s)):  # fmt: skip
            self._hold_clock(False, "no frame for the snapshot")  # let time run; plan without waiting for ever
        if now >= self.next_plan_request_ns:
            # The first request waits a little for a frame: the cloud brain plans better from a snapshot.
            if self.plan_attempts == 0 and not self.recent_frames and now - self.plan_started_ns < s_to_ns(
                self.config.snapshot_wait_s
            ):
                return
            self._send_plan_request(self.plan_reason if self.plan_attempts == 0 else "retry")
            self.next_plan_request_ns = now + s_to_ns(
                logic.backoff_s(self.plan_attempts, self.config.plan_retry_s, self.config.plan_retry_max_s)
            )
            self.plan_attempts += 1

    # -- steps
    def _start_step(self, now: int) -> None:
        run = self.current
        assert run is not None
        if run.check_limits((now - self.mission_started_ns) / 1e9, self.config.time_limit_s):
            self._finish()
            return
        if run.plan_exhausted:
            self._begin_plan_wait("plan_exhausted")
            return
        self.step_wall_ns = perf_ns()
        if self.config.lockstep:
            self.sim_clock.drain()  # only an ack that comes after our hold counts
            self._hold_clock(True, "thinking")
            self.wait_started_wall_ns = perf_ns()
            self.phase = Phase.PAUSING
        else:
            self.paused_step = self.nav.seq if self.nav else -1
            self.wait_started_wall_ns = perf_ns()
            self.phase = Phase.FRAME_WAIT

    def _poll_pausing(self) -> None:
        ack = None
        for c in self.sim_clock.drain():  # read only here: a pause ack must not be consumed elsewhere
            if c.paused:
                ack = c
        if ack is None:
            if perf_ns() - self.wait_started_wall_ns < s_to_ns(self.config.pause_ack_timeout_s):
                return
            PAUSE_TIMEOUTS.inc()
            log.warning("no pause ack from the simulator; thinking anyway")
            self.paused_step = self.nav.seq if self.nav else -1
        else:
            self.paused_step = ack.step
        self.wait_started_wall_ns = perf_ns()
        self.phase = Phase.FRAME_WAIT

    def _poll_frame_wait(self, now: int) -> None:
        image = b""
        t0 = perf_ns()
        while True:
            frames = list(self.recent_frames)
            frame = logic.pick_frame(frames, self.paused_step) if self.paused_step >= 0 else (frames[-1] if frames else None)
            if frame is None:
                break
            try:
                image = logic.frame_to_jpeg(frame)
                break
            except FrameError as e:  # decide on the last good one instead
                self.recent_frames.remove(frame)
                self._reject_frame(e.reason, str(e))
        want = logic.wanted_frame_seq(
            self.paused_step, self.config.frame_decimation_steps, self.config.frame_max_age_steps
        )
        fresh = frame is not None and (self.paused_step < 0 or frame.state_seq < 0 or frame.state_seq >= want)
        # The state text must be the paused step's too (nav/state may trail the motion status).
        fresh = fresh and (self.nav is None or self.paused_step < 0 or self.nav.seq >= self.paused_step)
        waited = perf_ns() - self.wait_started_wall_ns >= s_to_ns(self.config.frame_wait_s)
        if not fresh and not waited:
            return
        if frame is not None and not fresh:
            STALE_FRAMES.inc()
            too_old = 0 <= frame.state_seq < self.paused_step - self.config.frame_max_age_steps
            if too_old:
                # Never act on an old view of the world (the camera or enhance is down): hold instead.
                log.warning("newest frame too old; holding", extra={"frame_step": frame.state_seq,
                                                                     "paused_step": self.paused_step})  # fmt: skip
                frame = None
        self._think(now, None if frame is None else (frame, image), prep_ns=perf_ns() - t0)

    def _think(self, now: int, frame: tuple[AnyFrame, bytes] | None, prep_ns: int = 0) -> None:
        run = self.current
        assert run is not None
        t0 = perf_ns() - prep_ns  # the step's cost includes checking and encoding its frame
        cmd_id = self._next_cmd_id()
        model_s = 0.0
        result: logic.StepResult
        if frame is None:
            result = run.on_failure("no_frame", StepContext(stamp_ns=now, cmd_id=cmd_id))
        else:
            result = self._ask_model(run, frame[0], frame[1], now, cmd_id)
            model_s = result.decision.latency_ms / 1000.0
        self.latency_target_step = -1
        latency_steps = round(self.config.think_latency_s / self.config.step_s)
        if self.config.lockstep and self.config.exact_latency and self.paused_step >= 0 and latency_steps > 0:
            # Charge the think time exactly: time runs for `latency_steps` steps and stops again,
            # then the command goes out (a release followed by a timed wait would land on any step).
            self.latency_target_step = self.paused_step + latency_steps
            self.wait_started_wall_ns = perf_ns()
            self.sim_clock.drain()
            self.pub_hold.put(ClockHold(stamp_ns=now, participant=self.config.participant, hold=True,
                                        at_step=self.latency_target_step, reason="think latency"))  # fmt: skip
        else:
            self._hold_clock(False, "decided")
        step_s = (perf_ns() - t0) / 1e9
        STEP_SECONDS.observe(step_s)
        OVERHEAD_SECONDS.observe(max(0.0, step_s - model_s))
        self.last_model_s, self.last_step_s = model_s, step_s
        self.pending = result
        self.send_at_ns = self._now() + s_to_ns(self.config.think_latency_s)
        self.phase = Phase.LATENCY
        if result.replan_reason == "sub_task_budget" and self.config.mode == "dbm":
            self._send_plan_request(result.replan_reason)  # keep executing the current plan meanwhile
        # plan_exhausted: nothing left to execute; the next step start waits for the plan (holding).

    def _ask_model(self, run: MissionRun, frame: AnyFrame, image: bytes, now: int, cmd_id: int) -> logic.StepResult:
        sub_task = run.current_sub_task()
        t0 = perf_ns()
        try:
            reply, chat = self.executor.decide(
                mission=run.mission.text,
                sub_task=sub_task,
                sub_task_index=run.sub_task_index,
                plan=run.plan,
                history=tuple(run.history),
                state_text=logic.state_text(self.nav),
                image_jpeg=image,
            )
        except (VlmError, BadReply) as e:
            latency_ms = (perf_ns() - t0) / 1e6
            MODEL_SECONDS.observe(latency_ms / 1000.0)
            kind = str(getattr(e, "kind", "") or type(e).__name__)
            reason = f"{'model' if isinstance(e, VlmError) else 'bad_reply'}_{kind}"
            log.warning("model failed; holding", extra={"reason": reason, "detail": str(e)[:300]})
            ctx = StepContext(stamp_ns=now, cmd_id=cmd_id, frame_seq=frame.seq, model=self.config.vlm.model,
                              latency_ms=latency_ms)  # fmt: skip
            return run.on_failure(reason, ctx)
        except Exception:  # a bug in the model path must not move (or stop) the vehicle: hold and count
            log.exception("executor failed")
            latency_ms = (perf_ns() - t0) / 1e6
            return run.on_failure(
                "executor_error", StepContext(stamp_ns=now, cmd_id=cmd_id, frame_seq=frame.seq, latency_ms=latency_ms)
            )
        latency_ms = float(chat.latency_s) * 1000.0
        MODEL_SECONDS.observe(chat.latency_s)
        md = ModelDecision(
            reasoning=str(reply.reasoning), decision=str(reply.decision), velocity=str(reply.velocity),
            sub_task_done=bool(reply.sub_task_done), mission_done=bool(reply.mission_done),
            answer=str(getattr(reply, "answer", "") or ""),
        )  # fmt: skip
        ctx = StepContext(stamp_ns=now, cmd_id=cmd_id, frame_seq=frame.seq, model=chat.model, latency_ms=latency_ms)
        return run.on_model(md, ctx)

    def _poll_latency(self, now: int) -> None:
        if self.pending is None:
            return
        if self.latency_target_step >= 0:
            if not any(c.paused and c.step >= self.latency_target_step for c in self.sim_clock.drain()):
                if perf_ns() - self.wait_started_wall_ns < s_to_ns(self.config.pause_ack_timeout_s):
                    return
                PAUSE_TIMEOUTS.inc()
                log.warning("no pause ack at the end of the think time; sending anyway")
            self.latency_target_step = -1
            self._send_decision(now)
            self._hold_clock(False, "think time charged")
            return
        if now < self.send_at_ns:
            return
        self._send_decision(now)

    def _send_decision(self, now: int) -> None:
        assert self.pending is not None
        result = self.pending
        self.pending = None
        stamp = self._now()
        decision = dataclasses.replace(result.decision, stamp_ns=stamp)
        try:
            self.pub_decision.put(decision)
        except EncodeError as e:  # the record is lost, the (validated) motion still goes out
            log.error("decision record not sent", extra={"reason": e.reason, "detail": e.detail[:200]})
        DECISIONS.labels(decision.decision).inc()
        if decision.fallback:
            FALLBACKS.labels(decision.fallback_reason.split(":", 1)[0][:64]).inc()
        self.decisions_sent += 1
        STEP_GAUGE.set(decision.step)
        SUB_TASK_GAUGE.set(decision.sub_task_index)
        self.statuses.drain()  # statuses of earlier commands are of no interest now
        self.pub_motion.put(dataclasses.replace(result.motion, stamp_ns=stamp))
        log.info(
            "decision",
            extra={"step": decision.step, "sub_task_index": decision.sub_task_index, "decision": decision.decision,
                   "velocity": decision.velocity, "fallback": decision.fallback, "reasoning": decision.reasoning[:200],
                   "latency_ms": round(decision.latency_ms, 1)},
        )  # fmt: skip
        self.motion_deadline_ns = now + s_to_ns(self.config.motion_timeout_s)
        self.phase = Phase.EXECUTING

    def _poll_executing(self, now: int) -> None:
        done = False
        for st in self.statuses.drain():
            if st.cmd_id != self.cmd_id:
                continue
            if st.phase in ("rejected", "fault"):
                MOTION_ABORTED.labels(st.phase).inc()
                log.warning("motion command aborted", extra={"cmd_id": st.cmd_id, "phase": st.phase, "reason": st.reason})
                done = True
            elif st.done:
                done = True
        if not done and now >= self.motion_deadline_ns:
            MOTION_TIMEOUTS.inc()
            log.warning("motion command not done in time", extra={"cmd_id": self.cmd_id})
            done = True
        if done:
            assert self.current is not None
            if self.current.ended:
                self._finish()
            else:
                self.phase = Phase.READY

    def _finish(self) -> None:
        run = self.current
        assert run is not None
        self._hold_clock(False, "mission over")
        self._send_hold_motion()
        self.phase = Phase.DONE
        MISSIONS.labels(run.status).inc()
        log.info(
            "mission ended",
            extra={"mission_id": run.mission.mission_id, "status": run.status, "reason": run.end_reason,
                   "steps": run.steps, "fallbacks": run.fallbacks, "answer": run.answer},
        )  # fmt: skip
        self._telemetry(self._now(), force=True)

    def _end_run(self, status: str, reason: str) -> None:
        run = self.current
        assert run is not None
        run.stop(reason)
        MISSIONS.labels(status).inc()
        log.info("mission ended", extra={"mission_id": run.mission.mission_id, "status": status, "reason": reason})

    def _telemetry(self, now: int, force: bool = False) -> None:
        if not force and now < self.next_telemetry_ns:
            return
        self.next_telemetry_ns = now + s_to_ns(self.config.telemetry_period_s)
        run = self.current
        nav = self.nav
        status = self.phase.value if run is None else f"{self.phase.value}/{run.status}"
        if run is not None and run.end_reason:
            status = f"{status}: {run.end_reason}"
        msg = Telemetry(
            stamp_ns=now,
            position_ned_m=nav.position_ned_m if nav else (0.0, 0.0, 0.0),
            yaw_rad=logic.yaw_of(nav) if nav else 0.0,
            step=run.steps if run else 0,
            sub_task_index=run.sub_task_index if run else 0,
            status=logic.clip(status, 256),
        )
        try:
            self._hand_to_link()
            self.pub_telemetry.put(msg)
        except EncodeError as e:  # telemetry is best effort; never a reason to stop
            log.warning("telemetry not sent", extra={"reason": e.reason, "detail": e.detail[:200]})

    # -- the loop
    def poll(self) -> Phase:
        """One non-blocking pass: take inputs, advance the step cycle. Returns the phase reached."""
        self._take_inputs()
        self._take_plans()
        now = self._now()
        if self.phase in (Phase.PLAN_WAIT, Phase.DONE, Phase.IDLE) and any(s.done for s in self.statuses.drain()):
            # The MPC holds the clock for us when a motion ends; we are not deciding now, so let it run.
            self._hold_clock(False, "not deciding")
        if self.current is not None:
            if self.phase is Phase.PLAN_WAIT:
                self._poll_plan_wait(now)
            if self.phase is Phase.READY:
                self._start_step(now)
            if self.phase is Phase.PAUSING:
                self._poll_pausing()
            if self.phase is Phase.FRAME_WAIT:
                self._poll_frame_wait(now)
            if self.phase is Phase.LATENCY:
                self._poll_latency(self._now())
            if self.phase is Phase.EXECUTING:
                self._poll_executing(self._now())
        self._telemetry(now)
        return self.phase

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            before = self.phase
            self.poll()
            if self.phase is before:
                self.bus.wait_activity(self.config.idle_wait_s)

    def close(self) -> None:
        try:
            self._hold_clock(False, "stopping")  # never leave the simulator held
        except Exception:
            log.exception("could not release the sim clock")
        if self._client is not None:
            self._client.close()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("cerebellum", CerebellumConfig, Cerebellum, argv)
