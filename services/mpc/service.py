"""MPC service: answers the newest `nav/state` with one `thrusters/cmd` and one `motion/status`.

Consumes `nav/state` (every sample, through a queued inbox), `motion/cmd` (queued; a new command
pre-empts the running one) and `sim/clock` (latest, only to know whether the source is lockstep,
where a silent `nav/state` is a paused clock, not a fault). Produces `thrusters/cmd` (state_seq =
the NavState's seq; source mpc/pid/brake, safety when the watchdog zeroes them) and
`motion/status` every step. Time is the NavState stamp.

Before solving, states older than the newest received are dropped (counted in
`uvla_mpc_states_skipped_total`): a controller that fell behind (a freeze, a loaded machine)
answers the present, never its backlog. In lockstep there is only ever one unanswered state (the
simulator waits for its answer), so nothing is skipped there; a re-sent state that was already
answered gets the same answer again and is counted (`uvla_mpc_duplicate_states_total`), not logged.
The stale-state watchdog (real time only) measures wall time on an injected clock.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Sequence

from prometheus_client import Counter, Gauge, Histogram

from services.mpc.controller import ControllerSettings, MotionController, StepOutput
from shared import keys
from shared.bus import Bus
from shared.clock import Clock, MonotonicClock
from shared.config import ConfigError, ServiceConfig
from shared.keys import Delivery
from shared.lockstep import OptionalParticipant
from shared.messages import MotionCmd, MotionPhase, MotionStatus, NavState, ThrusterCmd
from shared.runtime import run_service
from shared.sched import SchedulingConfig, raise_priority
from shared.vehicle import VehicleError, load_vehicle
from shared.wire import DecodeError, EncodeError, decode

log = logging.getLogger("uvla.mpc")

STEPS = Counter("uvla_mpc_steps_total", "NavStates answered with a ThrusterCmd", ["source"])
SOLVE_SECONDS = Histogram(
    "uvla_mpc_solve_seconds",
    "Wall time of one MPC solve",
    buckets=(0.0002, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1),
)
SOLVER_FAILURES = Counter("uvla_mpc_solver_failures_total", "MPC solves that failed (fallback used)")
SATURATED = Counter(
    "uvla_mpc_saturated_steps_total", "Steps whose wrench was scaled to fit the thrust bounds"
)
COMMANDS = Counter("uvla_mpc_commands_total", "Motion commands by outcome", ["result"])
REJECTED = Counter("uvla_mpc_rejected_inputs_total", "Inputs the MPC refused", ["reason"])
WATCHDOG = Counter("uvla_mpc_watchdog_trips_total", "Times nav/state went stale and thrust was zeroed")
SKIPPED = Counter("uvla_mpc_states_skipped_total", "States dropped unanswered because a newer one was queued")
DUPLICATES = Counter("uvla_mpc_duplicate_states_total", "Re-sent states (already answered) answered again")
DRAG = Gauge("uvla_mpc_drag_estimate", "Estimated quadratic drag coefficient", ["axis"])
TRACKING = Gauge("uvla_mpc_tracking_error", "Tracking error of the running command (m/s, rad, or m for hold)")
EFFORT = Gauge("uvla_mpc_thrust_effort_ratio", "Largest thruster force of the step over its bound (0..1)")


@dataclasses.dataclass(frozen=True, kw_only=True)
class MpcConfig(ServiceConfig):
    vehicle: str = "bluerov2_heavy"
    control: ControllerSettings = dataclasses.field(default_factory=ControllerSettings)
    watchdog_s: float = 0.2  # realtime only: zero thrust when nav/state is older than this (wall)
    nav_queue_depth: int = 256
    poll_s: float = 0.005
    # Real time: raise the scheduling priority of this process (decided at the first state: a
    # lockstep source paces the loop itself and gains nothing from it).
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)
    # Lockstep: when a command is done, hold the sim clock on behalf of this participant (the
    # thinker, which releases it after deciding). Carried in that step's answer (ThrusterCmd.hold_for),
    # so the sim stops exactly at the step the motion ended, whatever the bus timing.
    hold_on_done: OptionalParticipant = ""

    def __post_init__(self) -> None:
        checks = [
            ("watchdog_s", self.watchdog_s > 0),
            ("nav_queue_depth", self.nav_queue_depth >= 1),
            ("poll_s", self.poll_s > 0),
        ]
        for name, ok in checks:
            if not ok:
                raise ConfigError(f"{name}: invalid value {getattr(self, name)!r}")


class MpcService:
    """NavState in -> ThrusterCmd + MotionStatus out, one of each per state; MotionCmd pre-empts."""

    def __init__(
        self, config: MpcConfig, bus: Bus, clock: Clock, *, watchdog_clock: Clock | None = None
    ) -> None:
        self.config = config
        self.bus = bus
        self.clock = clock
        # Wall time for the stale-state watchdog, whatever `clock` is (the local stack runs on sim time).
        self.watchdog_clock: Clock = watchdog_clock or MonotonicClock()
        try:
            vehicle = load_vehicle(config.vehicle)
        except VehicleError as e:
            raise ConfigError(f"vehicle: {e}") from None
        self.ctrl = MotionController(vehicle, config.control)
        self.n_thrusters = vehicle.n_thrusters
        self._thrust_bound_n = max(vehicle.thrust_max_n, -vehicle.thrust_min_n)
        # Every sample (not the topic's latest-only): the newest is answered, the others counted.
        self._navs = bus.subscribe(keys.NAV_STATE, config.nav_queue_depth, delivery=Delivery.QUEUED)
        self.skipped = 0
        self.duplicates = 0
        self._priority_decided = False
        self._cmds = bus.subscribe_raw(bus.key(keys.MOTION_CMD))
        self._cmd_key = bus.key(keys.MOTION_CMD)
        self._sim_clock = bus.subscribe(keys.SIM_CLOCK, wake=False)  # its mode is read with each state
        self._thr = bus.publisher(keys.THRUSTERS_CMD)
        self._status = bus.publisher(keys.MOTION_STATUS)
        self._held_for = -1
        self.last_seq = -1
        self.last_cmd_id: int | None = None
        self.answered = 0
        self.rejected: dict[str, int] = {}
        self.faulted = False
        self._last_nav_wall_ns: int | None = None
        self._was_paused = False
        self._last_safety_wall_ns = 0
        self._failures_seen = 0
        self._saturations_seen = 0
        self._fault_cmd_id = -1
        self._last_answer: ThrusterCmd | None = None

    # -- inputs
    def _reject(self, reason: str, detail: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
        REJECTED.labels(reason).inc()
        log.warning("input rejected", extra={"reason": reason, "detail": detail[:300]})

    def _publish_status(self, stamp_ns: int, **fields: object) -> None:
        self._status.put(MotionStatus(stamp_ns=stamp_ns, **fields))  # type: ignore[arg-type]

    def _take_commands(self) -> None:
        while (item := self._cmds.take()) is not None:
            key, data = item
            now = max(self.clock.now_ns(), 0)
            try:
                cmd = decode(MotionCmd, data)
            except DecodeError as e:
                self.bus.reject(key, e.reason, e.detail)
                self._reject("bad_command", e.reason)
                COMMANDS.labels("rejected").inc()
                self._publish_status(
                    now, cmd_id=-1, phase="rejected", reason=f"undecodable motion command: {e}"[:4096]
                )
                continue
            if cmd.cmd_id == self.last_cmd_id:
                self._reject("duplicate_command", f"cmd_id {cmd.cmd_id}")
                COMMANDS.labels("rejected").inc()
                self._publish_status(
                    now,
                    cmd_id=cmd.cmd_id,
                    phase="rejected",
                    reason=f"cmd_id {cmd.cmd_id} is the command already accepted",
                )
                continue
            self.last_cmd_id = cmd.cmd_id
            self.ctrl.command(cmd)
            COMMANDS.labels("accepted").inc()
            log.info(
                "command", extra={"cmd_id": cmd.cmd_id, "direction": cmd.direction, "velocity": cmd.velocity}
            )

    # -- one state
    def _handle_nav(self, nav: NavState) -> None:
        if nav.seq == self.last_seq:
            # A lockstep simulator re-sends a state whose answer it did not get (every resend_s while
            # idle): repeat that answer, never a second, different command for the same seq. Counted,
            # not logged: an idle stack would log it every resend.
            self.duplicates += 1
            DUPLICATES.inc()
            if self._last_answer is not None and self._last_answer.state_seq == nav.seq:
                self._thr.put(self._last_answer)
            return
        if nav.seq < self.last_seq:
            self._reject("state_seq_reset", f"seq {nav.seq} after {self.last_seq}")
            self.ctrl.abort("nav/state sequence went back (source restarted)")
        self.last_seq = nav.seq
        self._last_nav_wall_ns = self.watchdog_clock.now_ns()
        if self.faulted:
            self.faulted = False
            log.info("nav/state resumed", extra={"seq": nav.seq})
        try:
            out = self.ctrl.step(nav)
        except Exception:  # the controller must never take the service (and the vehicle) down
            log.exception("controller step failed; zero thrust for this step")
            self._reject("controller_error", f"seq {nav.seq}")
            self._answer(nav, (0.0,) * self.n_thrusters, "safety")
            self._publish_status(nav.stamp_ns, cmd_id=-1, phase="fault", reason="controller error")
            return
        self._account(out)
        hold_for = ""
        if self.config.hold_on_done and out.done and out.cmd_id >= 0 and out.cmd_id != self._held_for:
            self._held_for = out.cmd_id
            hold_for = self.config.hold_on_done
        self._answer(nav, out.forces_n, out.source, hold_for)
        self._publish_step_status(nav.stamp_ns, out)

    def _answer(self, nav: NavState, forces: tuple[float, ...], source: str, hold_for: str = "") -> None:
        msg = ThrusterCmd(
            stamp_ns=nav.stamp_ns, forces_n=forces, state_seq=nav.seq, source=source, hold_for=hold_for
        )
        try:
            self._thr.put(msg)
        except EncodeError as e:  # NaN or out of range: never on the wire; zero instead, still one answer
            self._reject("bad_output", e.reason)
            source = "safety"
            msg = ThrusterCmd(
                stamp_ns=nav.stamp_ns,
                forces_n=(0.0,) * self.n_thrusters,
                state_seq=nav.seq,
                source=source,
                hold_for=hold_for,
            )
            self._thr.put(msg)
        self._last_answer = msg
        self.answered += 1
        STEPS.labels(source).inc()

    def _publish_step_status(self, stamp_ns: int, out: StepOutput) -> None:
        TRACKING.set(out.tracking_error)
        EFFORT.set(max((abs(f) for f in out.forces_n), default=0.0) / self._thrust_bound_n)
        try:
            self._publish_status(
                stamp_ns,
                cmd_id=out.cmd_id,
                phase=out.phase,
                done=out.done,
                residual_speed_mps=out.residual_speed_mps,
                residual_yaw_rate_radps=out.residual_yaw_rate_radps,
                tracking_error=out.tracking_error,
                energy_j=out.energy_j,
                reason=out.reason,
            )
        except EncodeError as e:
            self._reject("bad_status", e.reason)

    def _account(self, out: StepOutput) -> None:
        if out.solve_s > 0:
            SOLVE_SECONDS.observe(out.solve_s)
        if self.ctrl.solver_failures > self._failures_seen:
            SOLVER_FAILURES.inc(self.ctrl.solver_failures - self._failures_seen)
            self._failures_seen = self.ctrl.solver_failures
        if self.ctrl.saturations > self._saturations_seen:
            SATURATED.inc(self.ctrl.saturations - self._saturations_seen)
            self._saturations_seen = self.ctrl.saturations
        for axis, value in zip(("surge", "sway", "yaw"), self.ctrl.drag.estimate, strict=True):
            DRAG.labels(axis).set(float(value))

    # -- watchdog
    def _source_is_lockstep(self) -> bool:
        clk = self._sim_clock.last()
        return clk is not None and (clk.mode == "lockstep" or clk.paused)

    def _check_watchdog(self) -> None:
        if self._last_nav_wall_ns is None or self._source_is_lockstep():
            self._was_paused = True
            return
        now_ns = self.watchdog_clock.now_ns()
        if self._was_paused:
            # Time runs again (a real-time simulator released at the mission's start): states are due
            # from now on, not counted from the last one before the pause (re-sends do not count).
            self._was_paused = False
            self._last_nav_wall_ns = now_ns
            return
        age = (now_ns - self._last_nav_wall_ns) / 1e9
        if age <= self.config.watchdog_s:
            return
        if not self.faulted:
            self.faulted = True
            WATCHDOG.inc()
            cmd_id = self.ctrl.seg.cmd_id if self.ctrl.seg is not None else -1
            self.ctrl.abort("nav/state stale")
            self._fault_cmd_id = cmd_id
            log.error("nav/state stale: thrust zeroed", extra={"age_s": round(age, 3)})
        elif (now_ns - self._last_safety_wall_ns) / 1e9 < self.config.watchdog_s:
            return  # repeat the zero command at the watchdog period, not every poll
        self._last_safety_wall_ns = now_ns
        stamp = max(self.clock.now_ns(), 0)
        self._thr.put(
            ThrusterCmd(stamp_ns=stamp, forces_n=(0.0,) * self.n_thrusters, state_seq=-1, source="safety")
        )
        phase: MotionPhase = "fault"
        self._publish_status(
            stamp,
            cmd_id=self._fault_cmd_id,
            phase=phase,
            reason=f"nav/state stale for {age:.2f} s: thrusters zeroed",
        )

    # -- loop
    def poll(self) -> int:
        """Process what is in the inboxes now (never blocks); returns the number of states answered (0 or 1)."""
        self._take_commands()
        navs = self._navs.drain()
        n = 0
        if navs:
            newest = navs[-1]
            # Older states are not worth an answer: the simulator applies only answers to its current
            # state or the one before. (In lockstep only re-sends of the newest can be queued.)
            skipped = len({s.seq for s in navs[:-1]} - {newest.seq, self.last_seq})
            if skipped:
                self.skipped += skipped
                SKIPPED.inc(skipped)
            # Commands are taken after the state is drained: a command that reached us before this
            # state is then certainly applied to it (the receive thread delivers in arrival order).
            self._take_commands()
            self._handle_nav(newest)
            n = 1
        self._check_watchdog()
        return n

    def _decide_priority(self) -> None:
        """At the first state: raise the scheduling priority unless the source is lockstep."""
        if self._priority_decided or self.last_seq < 0:
            return
        self._priority_decided = True
        clk = self._sim_clock.last()
        # By mode, not by `paused`: a real-time simulator waiting for the mission at step 0 is paused too.
        if clk is None or clk.mode != "lockstep":
            raise_priority(self.config.scheduling, "mpc")

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            self.bus.wait_activity(self.config.poll_s)
            self.poll()
            self._decide_priority()


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("mpc", MpcConfig, MpcService, argv)
