"""Sim service: runs the pure `Simulator` on the bus, in real time or in lockstep.

Consumes `thrusters/cmd` (ThrusterCmd, one force per thruster), `sim/hold` (ClockHold),
`decision` (Decision: the executor's mission_done + answer, for `identify` missions), with
`wait_for_camera`, `camera/raw` (CameraFrame.state_seq) and, with `wait_for_sonar`, `sonar/ping`
(SonarPing.state_seq, next_ping_ns). Produces `sim/clock` (SimClock, every
step), `nav/state` (NavState, 50 Hz) and `sim/episode` (Episode, on change and every
`episode_period_s` of sim time).

Lockstep: publish NavState k, then advance only when a ThrusterCmd with state_seq == k is in,
no participant holds the clock, (with `wait_for_camera`, on steps k % camera_decimation == 0)
the frame of step k has arrived and (with `wait_for_sonar`) the simulated sonar's pings due by
step k's time have (each ping says when the next is due). While waiting, NavState k is re-sent every `resend_s`, and
at once when a service's health token appears (a controller or camera that started late gets it without
waiting for the next re-send), and a wait longer than `stall_timeout_s` is logged
and counted as a stall (the protocol: shared/lockstep.py).

Real time: `start_held_by` holds step 0 (state re-sent every `resend_s`, SimClock paused) until
the thinker releases it, so sim time, the scenario's surfacing windows and its time limit start
with the mission, not with the process (on a loaded machine the stack may take 20 s to start);
after that, holds are ignored. Step on the wall clock and apply a command only while it answers the current state
or the one before (`k - 1 <= state_seq <= k` when integrating from state k; the rule is
documented on ThrusterCmd) and is younger than `staleness_timeout_s`; otherwise the thrusters
are zeroed. So a controller that froze and then works through its backlog never drives the
vehicle with answers to old states: they are rejected (`reason=stale_state_seq`). Periods that
start more than `late_tolerance_s` after they were due, or are skipped, are counted as late.

Every command is checked against the vehicle's thrust limits (shared/vehicle.ThrustLimits; the
wire's +-1e4 N is only a sanity bound): forces outside them are clipped, counted
(`uvla_sim_commands_clipped_total`) and logged once per episode.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from collections.abc import Sequence
from typing import Literal

import numpy as np
from prometheus_client import Counter, Gauge, Histogram

from services.sim.follow import Follower
from services.sim.simulator import SimState, Simulator
from shared import keys
from shared.bus import Bus
from shared.clock import Clock
from shared.config import ConfigError, ServiceConfig
from shared.lockstep import Participant
from shared.messages import ClockHold, Episode, SimClock, ThrusterCmd
from shared.runtime import run_service
from shared.scenario import Scenario, ScenarioError, load_scenario
from shared.sched import SchedulingConfig, raise_priority
from shared.vehicle import VehicleError, answers_current_state, load_vehicle
from shared.wire import EncodeError

log = logging.getLogger("uvla.sim")

STEPS = Counter("uvla_sim_steps_total", "Control periods integrated")
STALLS = Counter("uvla_sim_stalls_total", "Lockstep waits longer than stall_timeout_s", ["waiting_for"])
COLLISIONS = Counter("uvla_sim_collisions_total", "Contacts with an obstacle", ["obstacle"])
CMD_REJECTED = Counter("uvla_sim_commands_rejected_total", "Thruster commands not applied", ["reason"])
STALE = Counter("uvla_sim_stale_commands_total", "Times the watchdog zeroed the thrusters (real time)")
CLIPPED = Counter(
    "uvla_sim_commands_clipped_total", "Commands with a force outside the vehicle's thrust limits"
)
PERIODS = Counter("uvla_sim_periods_total", "Real-time control periods due (stepped or skipped)")
LATE = Counter(
    "uvla_sim_late_periods_total", "Real-time periods stepped over late_tolerance_s late, or skipped"
)
APPLIED_LAG = Histogram(
    "uvla_sim_applied_command_lag_steps",
    "Real time: steps between the state a command answered and the state it was applied to",
    buckets=(0, 1, 2, 5, 10, 50, 250),
)
HOLDS = Counter("uvla_sim_holds_total", "Clock holds taken, per participant", ["participant"])
HOLD_TIMEOUTS = Counter("uvla_sim_hold_timeouts_total", "Holds dropped after hold_timeout_s", ["participant"])
PAUSED = Gauge("uvla_sim_paused", "1 while a participant holds the clock")
RTF = Gauge("uvla_sim_rtf", "Sim time / wall time over the last second")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SimConfig(ServiceConfig):
    scenario: str = "case_study"  # built-in name or path to a TOML file
    seed: int = -1  # -1: the scenario's seed
    mode: Literal["realtime", "lockstep", "follow"] = (
        "realtime"  # follow: the world follows a bridged vehicle (follow.py)
    )
    vehicle: str = "bluerov2_heavy"  # built-in name or path to a vehicle TOML file
    period_s: float = 0.02  # control period: one NavState per period
    internal_dt_s: float = 0.005  # RK4 step (substeps per period = period_s / internal_dt_s)
    autopilot: bool = True  # depth + attitude hold on the vertical thrusters (ArduSub-like)
    vehicle_radius_m: float = 0.3  # hull as a vertical cylinder, for collisions
    vehicle_half_height_m: float = 0.13
    staleness_timeout_s: float = 0.2  # real time: zero the thrusters after this without a command
    stall_timeout_s: float = 5.0  # lockstep: wall seconds of waiting reported as a stall
    stall_fail_s: float = 0.0  # lockstep: fail the episode after this long a stall (0: wait for ever)
    resend_s: float = 1.0  # lockstep: re-send the waiting NavState this often (wall s)
    hold_timeout_s: float = (
        300.0  # a hold older than this (wall s) is dropped: a dead thinker cannot freeze time
    )
    wait_for_camera: bool = False
    wait_for_sonar: bool = False  # lockstep: wait for the simulated sonar's pings (a sonar with a schedule)
    late_tolerance_s: float = 0.01  # real time: a period stepped later than this after it was due is late
    # Real time: raise the scheduling priority of this process (the loop's timing under load).
    scheduling: SchedulingConfig = dataclasses.field(default_factory=SchedulingConfig)
    # Start as if these participants held the clock, so sim time starts only when the thinker
    # releases it (the mission's first step is then at step 0 whatever the start-up timing). In
    # real time this is the only hold the simulator honours.
    start_held_by: tuple[Participant, ...] = ()
    camera_decimation: int = 5
    episode_period_s: float = 1.0  # sim seconds between periodic Episode updates

    def __post_init__(self) -> None:
        # Checked here, before the service connects: a bad file is exit code 2 at once.
        try:
            load_scenario(self.scenario)
            load_vehicle(self.vehicle)
        except (ScenarioError, VehicleError) as e:
            raise ConfigError(str(e)) from None
        if not self.period_s > 0:
            raise ConfigError("period_s: must be > 0")
        if not 0 < self.internal_dt_s <= min(0.01, self.period_s):
            raise ConfigError("internal_dt_s: must be in (0, min(0.01, period_s)]")
        for name in (
            "staleness_timeout_s",
            "stall_timeout_s",
            "resend_s",
            "hold_timeout_s",
            "episode_period_s",
        ):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be > 0")
        if not 0 < self.late_tolerance_s <= self.period_s:
            raise ConfigError("late_tolerance_s: must be in (0, period_s]")
        if self.stall_fail_s < 0:
            raise ConfigError("stall_fail_s: must be >= 0")
        if self.camera_decimation < 1:
            raise ConfigError("camera_decimation: must be >= 1")
        if self.vehicle_radius_m <= 0 or self.vehicle_half_height_m <= 0:
            raise ConfigError("vehicle_radius_m, vehicle_half_height_m: must be > 0")
        if self.clock != "wall":
            raise ConfigError("clock: the simulator is the source of sim time; it runs on the wall clock")


def _ns(s: float) -> int:
    return int(round(s * 1e9))


class SimService:
    """The simulator on the bus. `poll()` never blocks: it handles inputs and advances if allowed."""

    def __init__(self, config: SimConfig, bus: Bus, clock: Clock) -> None:
        self.config = config
        self.bus = bus
        self.clock = clock
        try:
            vehicle = load_vehicle(config.vehicle)
            scenario = load_scenario(config.scenario)
        except (ScenarioError, VehicleError) as e:
            raise ConfigError(str(e)) from None
        self.scenario: Scenario = scenario
        self.sim = Simulator(
            vehicle,
            internal_dt_s=config.internal_dt_s,
            radius_m=config.vehicle_radius_m,
            half_height_m=config.vehicle_half_height_m,
            autopilot=config.autopilot,
        )
        self.n = vehicle.n_thrusters
        self.limits = vehicle.thrust_limits
        self.state: SimState = self.sim.reset(scenario, None if config.seed < 0 else config.seed)
        self.lockstep = config.mode == "lockstep"
        self.period_ns = _ns(config.period_s)
        self.cmd_key = bus.key(keys.THRUSTERS_CMD)
        self.cmds = bus.subscribe(keys.THRUSTERS_CMD)
        self.holds = bus.subscribe(keys.SIM_HOLD)
        self.decisions = bus.subscribe(keys.DECISION)
        self.frames = bus.subscribe(keys.CAMERA_RAW) if config.wait_for_camera else None
        self.sonar = bus.subscribe(keys.SONAR_PING) if config.wait_for_sonar else None
        self.sonar_next_ns = 0  # clock time of the next ping the sonar said it takes (the first: at once)
        self.nav_pub = bus.publisher(keys.NAV_STATE)
        self.clock_pub = bus.publisher(keys.SIM_CLOCK)
        self.episode_pub = bus.publisher(keys.SIM_EPISODE)
        self.episode_every = max(1, round(config.episode_period_s / config.period_s))
        # A service that joins while the clock waits (the MPC and the camera start after step 0 is
        # published) gets the state at once rather than at the next resend_s: its health token
        # appears once its subscriptions are declared, so the re-sent state reaches them.
        self._joined = False
        bus.on_liveliness(keys.health_wildcard(bus.key_prefix), self._on_token)
        # Lockstep bookkeeping.
        self.cmd_for_k: np.ndarray | None = None
        self.frame_seq = -1
        self.held: dict[str, tuple[str, int]] = {}  # participant -> (reason, since wall ns)
        self.pending_holds: dict[str, tuple[int, str]] = {}  # participant -> (hold at this step, reason)
        # participant -> stamp of its newest release: a hold-on-done for a step at or before it is
        # already answered (the thinker saw the motion end and let time run before the hold got here).
        self.released_ns: dict[str, int] = {}
        self.paused_sent = False
        self.wait_since_ns = 0
        self.last_sent_ns = 0
        self.stalls_this_wait = 0
        # Real-time bookkeeping: the newest acceptable command (forces, state_seq, arrival wall ns).
        self.held_cmd: tuple[np.ndarray, int, int] | None = None
        self.zero = np.zeros(self.n)
        self.periods = 0
        self.late_periods = 0
        self.stale_zeroings = 0
        self._stale_logged_ns: int | None = None
        self.clipped = 0
        for name in config.start_held_by:
            self.held[name] = ("start", clock.now_ns())
        self.next_step_ns: int | None = None
        self.overruns = 0
        # Counters a test (or the log) can read without scraping metrics.
        self.stalls = 0
        self.rejected = 0
        self.started = False
        self._episode_key: tuple[str, int] | None = None
        self._rtf_mark: tuple[int, int] | None = None
        self.rtf = 0.0
        self.follower = Follower(self) if config.mode == "follow" else None
        log.info(
            "scenario loaded",
            extra={
                "scenario": scenario.name,
                "seed": self.sim.seed,
                "mode": config.mode,
                "vehicle": vehicle.name,
            },
        )

    # --- inputs ----------------------------------------------------------------------------

    def _on_token(self, key: str, alive: bool) -> None:  # on the receive thread: flag and wake only
        if alive:
            self._joined = True
            self.bus.activity.set()

    def _reject(self, reason: str, detail: str) -> None:
        self.rejected += 1
        CMD_REJECTED.labels(reason).inc()
        self.bus.reject(self.cmd_key, reason, detail)

    def _take_commands(self, now_ns: int) -> None:
        for cmd in self.cmds.drain():
            f = np.asarray(cmd.forces_n, dtype=float)
            if f.shape != (self.n,):
                self._reject(
                    "wrong_length", f"{len(cmd.forces_n)} forces for {self.n} thrusters from {cmd.source!r}"
                )
                continue
            if not np.all(np.isfinite(f)):
                self._reject("not_finite", f"from {cmd.source!r}")
                continue
            self._check_limits(f, cmd)
            if not self.lockstep:
                self._take_realtime(cmd, f, now_ns)
                continue
            k = self.state.step
            if cmd.state_seq == k:
                if self.cmd_for_k is None:
                    self.cmd_for_k = f
                    if cmd.hold_for and self.released_ns.get(cmd.hold_for, -1) >= cmd.stamp_ns:
                        # The thinker's release for this very step came first (its own path, the
                        # motion's status, overtook this answer): holding now would stop time for ever.
                        log.debug(
                            "hold-on-done already released", extra={"participant": cmd.hold_for, "step": k}
                        )
                    elif cmd.hold_for:
                        # Carried in the answer itself, so no other message can overtake it.
                        self.pending_holds[cmd.hold_for] = (k, f"{cmd.source}: motion done")
                else:
                    CMD_REJECTED.labels("duplicate").inc()
            elif cmd.state_seq > k:
                self._reject("future_state_seq", f"state_seq {cmd.state_seq} while at step {k}")
            else:
                # An answer to a re-sent or older state: harmless, but not this step's command.
                CMD_REJECTED.labels("late").inc()

    def _check_limits(self, f: np.ndarray, cmd: ThrusterCmd) -> None:
        # Counted here; the simulator's saturation does the clipping (bit for bit the same clip).
        _, outside = self.limits.clip(f)
        if not outside:
            return
        self.clipped += 1
        CLIPPED.inc()
        if self.clipped == 1:  # once per episode (one episode per process); the counter has the rest
            detail = {
                "source": cmd.source,
                "forces_n": [round(float(x), 2) for x in f],
                "thrusters": outside,
                "limits_n": [self.limits.min_n, self.limits.max_n],
                "step": self.state.step,
            }
            log.warning("thruster command outside the vehicle's limits; clipped", extra=detail)

    def _take_realtime(self, cmd: ThrusterCmd, f: np.ndarray, now_ns: int) -> None:
        """Hold the newest command that answers the current state or the one before."""
        k = self.state.step
        if cmd.state_seq < 0:
            if np.any(f):
                self._reject("no_state_seq", f"non-zero command answering no state from {cmd.source!r}")
            else:  # a stop answers no state: zero at once
                self.held_cmd = None
            return
        if cmd.state_seq > k:
            self._reject("future_state_seq", f"state_seq {cmd.state_seq} while at step {k}")
        elif not answers_current_state(cmd.state_seq, k):
            # An answer to an old state (a controller working through a backlog): never applied.
            self._reject(
                "stale_state_seq", f"state_seq {cmd.state_seq} while at step {k} from {cmd.source!r}"
            )
        elif self.held_cmd is not None and cmd.state_seq < self.held_cmd[1]:
            CMD_REJECTED.labels("superseded").inc()
        else:
            self.held_cmd = (f, cmd.state_seq, now_ns)

    def _take_holds(self, now_ns: int) -> None:
        for h in self.holds.drain():
            self._apply_hold(h, now_ns)
        for name, (_, since) in list(self.held.items()):
            if now_ns - since > _ns(self.config.hold_timeout_s):
                del self.held[name]
                HOLD_TIMEOUTS.labels(name).inc()
                log.warning("hold timed out; releasing", extra={"participant": name, "step": self.state.step})

    def _apply_hold(self, h: ClockHold, now_ns: int) -> None:
        if not self.lockstep:
            if h.hold:
                log.debug("clock hold ignored in real time", extra={"participant": h.participant})
            elif self.held.pop(h.participant, None) is not None:  # the start hold: time starts now
                log.info("clock released", extra={"participant": h.participant, "step": self.state.step})
            return
        self.pending_holds.pop(h.participant, None)
        if not h.hold:
            self.released_ns[h.participant] = max(self.released_ns.get(h.participant, -1), h.stamp_ns)
        if h.hold and h.at_step > self.state.step:
            # A hold for later (the link emulator's next delivery): time runs until that step.
            self.pending_holds[h.participant] = (h.at_step, h.reason)
            if self.held.pop(h.participant, None) is not None:
                log.debug("clock hold deferred", extra={"participant": h.participant, "at_step": h.at_step})
        elif h.hold:
            if h.participant not in self.held:
                HOLDS.labels(h.participant).inc()
                log.info(
                    "clock held",
                    extra={"participant": h.participant, "reason": h.reason, "step": self.state.step},
                )
            self.held[h.participant] = (h.reason, now_ns)
            self.paused_sent = False  # every hold request gets its own pause ack, even when already held
        elif self.held.pop(h.participant, None) is not None:
            log.info("clock released", extra={"participant": h.participant, "step": self.state.step})

    def _take_other(self) -> None:
        for d in self.decisions.drain():
            if d.mission_done:
                self.sim.declare(True, d.answer)
        if self.frames is not None:
            f = self.frames.take()
            if f is not None and f.state_seq > self.frame_seq:
                self.frame_seq = f.state_seq
        if self.sonar is not None:
            for p in self.sonar.drain():
                if p.next_ping_ns == 0 and self.sonar_next_ns < 2**62:
                    # A sonar without a schedule (a real device): nothing to wait for.
                    log.warning(
                        "sonar pings carry no schedule; not waiting for them", extra={"source": p.source}
                    )
                    self.sonar_next_ns = 2**62
                elif p.state_seq <= self.state.step:
                    self.sonar_next_ns = max(self.sonar_next_ns, p.next_ping_ns)

    # --- outputs ---------------------------------------------------------------------------

    def _publish_state(self, now_ns: int, paused: bool = False) -> None:
        st = self.state
        stamp = self.sim.time_ns
        try:
            self.clock_pub.put(
                SimClock(stamp_ns=stamp, step=st.step, mode=self.config.mode, paused=paused, rtf=self.rtf)
            )
            self.nav_pub.put(st.nav_state(stamp))
        except EncodeError as e:
            # Only a numerically broken state gets here; end the episode rather than publish garbage.
            log.error("state does not encode", extra={"error": str(e), "step": st.step})
            self.sim.fail(f"numerical failure at step {st.step}")
        self.last_sent_ns = now_ns

    def episode(self) -> Episode:
        v = self.sim.verdict
        return Episode(
            stamp_ns=self.sim.time_ns,
            scenario=self.scenario.name,
            status=v.status,
            reason=v.reason,
            collisions=self.sim.world.collisions,
            elapsed_s=self.sim.time_s,
            distance_to_goal_m=v.distance_to_goal_m,
            path_length_m=self.sim.path_length_m,
        )

    def _publish_episode(self, force: bool = False) -> None:
        v = self.sim.verdict
        key = (v.status, self.sim.world.collisions)
        if not force and key == self._episode_key and self.state.step % self.episode_every:
            return
        if key != self._episode_key and v.status != "running":
            log.info("episode ended", extra={"status": v.status, "reason": v.reason, "step": self.state.step})
        self._episode_key = key
        self.episode_pub.put(self.episode())

    def _publish_clock_only(self, paused: bool) -> None:
        self.clock_pub.put(
            SimClock(
                stamp_ns=self.sim.time_ns, step=self.state.step, mode=self.config.mode, paused=paused, rtf=0.0
            )
        )
        PAUSED.set(1 if paused else 0)

    # --- stepping --------------------------------------------------------------------------

    def _advance(self, forces: np.ndarray, now_ns: int) -> None:
        self.state = self.sim.step(forces, self.config.period_s)
        STEPS.inc()
        for hit in self.sim.last_hits:
            COLLISIONS.labels(hit).inc()
            log.warning(
                "collision",
                extra={"obstacle": hit, "step": self.state.step, "total": self.sim.world.collisions},
            )
        self._update_rtf(now_ns)
        self._publish_state(now_ns)
        self._publish_episode()

    def _update_rtf(self, now_ns: int) -> None:
        if self._rtf_mark is None:
            self._rtf_mark = (now_ns, self.sim.time_ns)
            return
        w0, s0 = self._rtf_mark
        if now_ns - w0 >= 1_000_000_000:
            self.rtf = (self.sim.time_ns - s0) / (now_ns - w0)
            RTF.set(self.rtf)
            self._rtf_mark = (now_ns, self.sim.time_ns)

    def _start(self, now_ns: int) -> None:
        self.started = True
        self.wait_since_ns = now_ns
        self.next_step_ns = now_ns + self.period_ns
        self._publish_state(now_ns)
        self._publish_episode(force=True)

    def poll(self) -> bool:
        """Handle what is in the inboxes; advance one period if allowed. True if it advanced."""
        now = self.clock.now_ns()
        self._take_commands(now)
        self._take_holds(now)
        self._take_other()
        if not self.started:
            self._start(now)
            return False
        return self._poll_lockstep(now) if self.lockstep else self._poll_realtime(now)

    def _poll_lockstep(self, now: int) -> bool:
        cfg = self.config
        if self._joined:
            self._joined = False
            self._publish_state(now, paused=bool(self.held))
        if self.held:
            if self.paused_sent and now - self.last_sent_ns >= _ns(cfg.resend_s):
                # Re-send the state too: a participant that started after it (the camera of the
                # first frame) still gets it while the clock is held.
                self._publish_state(now)
                self._publish_clock_only(paused=True)
            elif not self.paused_sent:
                self._publish_clock_only(paused=True)
                self.paused_sent = True
                self.last_sent_ns = now
            return False
        if self.paused_sent:
            self.paused_sent = False
            self._publish_clock_only(paused=False)
            # Time spent held is thinking, not a stall.
            self.wait_since_ns = now
            self.stalls_this_wait = 0
        k = self.state.step
        need_frame = cfg.wait_for_camera and k % cfg.camera_decimation == 0 and self.frame_seq < k
        need_ping = cfg.wait_for_sonar and self.sim.time_ns >= self.sonar_next_ns
        if self.cmd_for_k is None or need_frame or need_ping:
            waited = now - self.wait_since_ns
            if waited >= _ns(cfg.stall_timeout_s) * (self.stalls_this_wait + 1):
                what = (
                    "thruster_cmd"
                    if self.cmd_for_k is None
                    else "camera_frame"
                    if need_frame
                    else "sonar_ping"
                )
                self.stalls_this_wait += 1
                self.stalls += 1
                STALLS.labels(what).inc()
                log.warning(
                    "stall", extra={"step": k, "waiting_for": what, "waited_s": round(waited / 1e9, 2)}
                )
            if (
                cfg.stall_fail_s > 0
                and waited >= _ns(cfg.stall_fail_s)
                and self.sim.verdict.status == "running"
            ):
                self.sim.fail(f"lockstep stalled at step {k} for {waited / 1e9:.1f} s")
                self._publish_episode(force=True)
            if now - self.last_sent_ns >= _ns(cfg.resend_s):
                self._publish_state(now)
            return False
        # A hold for this step applies once the step is answered: whoever resumes from it acts
        # after the controller's answer, never racing it.
        due = [name for name, (at_step, _) in self.pending_holds.items() if self.state.step >= at_step]
        if due:
            for name in due:
                self.held[name] = (self.pending_holds.pop(name)[1], now)
            self.paused_sent = False
            return False
        forces, self.cmd_for_k = self.cmd_for_k, None
        self._advance(forces, now)
        self.wait_since_ns = now
        self.stalls_this_wait = 0
        return True

    def _poll_realtime(self, now: int) -> bool:
        assert self.next_step_ns is not None
        if self.held:  # the start hold: step 0 waits for the mission (nothing is late meanwhile)
            if not self.paused_sent or self._joined or now - self.last_sent_ns >= _ns(self.config.resend_s):
                self._joined = False
                # Re-sent (a camera or controller that started later still gets it), its clock
                # paused: the MPC's stale-state watchdog waits while time stands.
                self._publish_state(now, paused=True)
                PAUSED.set(1)
                self.paused_sent = True
            self.next_step_ns = now + self.period_ns
            return False
        if self.paused_sent:  # released: the next step's clock says so
            self.paused_sent = False
            PAUSED.set(0)
        if now < self.next_step_ns:
            return False
        late_ns = now - self.next_step_ns
        self._count_periods(1, late=late_ns > _ns(self.config.late_tolerance_s))
        self._advance(self._realtime_forces(now), now)
        self.next_step_ns += self.period_ns
        if now - self.next_step_ns > self.period_ns:
            # Skip missed periods rather than bursting to catch up (sim time then lags wall time).
            self.overruns += 1
            self._count_periods(late_ns // self.period_ns, late=True)
            self.next_step_ns = now + self.period_ns
        return True

    def _count_periods(self, n: int, late: bool) -> None:
        self.periods += n
        PERIODS.inc(n)
        if late:
            self.late_periods += n
            LATE.inc(n)

    def _realtime_forces(self, now: int) -> np.ndarray:
        """The held command if it answers state k or k - 1 and is fresh by wall time; else zero."""
        if self.held_cmd is None:
            return self.zero
        f, seq, arrived_ns = self.held_cmd
        lag, age_ns = self.state.step - seq, now - arrived_ns
        if answers_current_state(seq, self.state.step) and age_ns < _ns(self.config.staleness_timeout_s):
            APPLIED_LAG.observe(lag)
            return f
        self.held_cmd = None
        self.stale_zeroings += 1
        STALE.inc()
        # The first of a burst is logged (with its age: the fault table's time to zero thrust), then
        # at most one line a second; the counter has every one.
        if self._stale_logged_ns is None or now - self._stale_logged_ns >= 1_000_000_000:
            self._stale_logged_ns = now
            log.warning(
                "thruster command stale; zeroing",
                extra={"age_s": round(age_ns / 1e9, 3), "lag_steps": lag, "zeroings": self.stale_zeroings},
            )
        return self.zero

    @property
    def late_periods_pct(self) -> float:
        return 100.0 * self.late_periods / self.periods if self.periods else 0.0

    @property
    def applied_command(self) -> np.ndarray:
        """The per-thruster command (saturated, before the autopilot) used in the last step."""
        return self.sim.last_command

    def time_to_next_ns(self) -> int:
        if self.next_step_ns is None:
            return 0
        return max(0, self.next_step_ns - self.clock.now_ns())

    def run(self, stop: threading.Event) -> None:
        if not self.lockstep:  # lockstep is paced by its participants: it gains nothing from priority
            raise_priority(self.config.scheduling, "sim")
        if self.follower is not None:
            self.follower.run(stop)
            return
        while not stop.is_set():
            if self.poll():
                continue
            # Wake on any input (so command arrival times are exact) or at the next period.
            wait_ns = 50_000_000 if self.lockstep else min(self.time_to_next_ns(), 50_000_000)
            if wait_ns > 0:
                self.bus.wait_activity(wait_ns / 1e9)

    def close(self) -> None:
        if not self.lockstep and self.periods:
            summary = {
                "periods": self.periods,
                "late": self.late_periods,
                "late_pct": round(self.late_periods_pct, 3),
                "stale_zeroings": self.stale_zeroings,
                "clipped_commands": self.clipped,
            }
            log.info("control periods", extra=summary)
        try:
            self._publish_episode(force=True)
        except Exception:
            log.exception("final episode update failed")


def main(argv: Sequence[str] | None = None) -> int:
    return run_service("sim", SimConfig, SimService, argv)
