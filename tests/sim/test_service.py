"""The sim service's step logic on an in-memory bus with a fake wall clock (deterministic)."""

from __future__ import annotations

import numpy as np
import pytest

from services.sim.dynamics import Dynamics
from services.sim.service import SimConfig, SimService
from shared import keys
from shared.bus import MemoryBus
from shared.clock import ManualClock as FakeClock
from shared.config import ConfigError
from shared.messages import CameraFrame, ClockHold, Decision, NavState, ThrusterCmd
from shared.vehicle import answers_current_state, load_vehicle

FWD = (20.0, 20.0, -20.0, -20.0, 0.0, 0.0, 0.0, 0.0)


class StandIn:
    """A stand-in controller: answers every new NavState with one ThrusterCmd (as the MPC does)."""

    def __init__(self, bus: MemoryBus, forces: tuple[float, ...] = FWD) -> None:
        self.states = bus.subscribe(keys.NAV_STATE)
        self.cmd = bus.publisher(keys.THRUSTERS_CMD)
        self.forces = forces
        self.answered = -1
        self.trajectory: list[NavState] = []

    def step(self) -> bool:
        s = self.states.take()
        if s is None or s.seq <= self.answered:
            return False
        self.answered = s.seq
        self.trajectory.append(s)
        self.cmd.put(ThrusterCmd(stamp_ns=s.stamp_ns, forces_n=self.forces, state_seq=s.seq, source="test"))
        return True


def make(mode: str = "lockstep", **kw: object) -> tuple[SimService, MemoryBus, FakeClock]:
    bus = MemoryBus()
    clock = FakeClock()
    cfg = SimConfig(mode=mode, **kw)  # type: ignore[arg-type]
    return SimService(cfg, bus, clock), bus, clock


def test_lockstep_advances_only_when_answered() -> None:
    sim, bus, clock = make()
    ctl = StandIn(bus)
    sim.poll()  # publishes state 0
    for _ in range(5):
        clock.advance_s(0.1)
        assert not sim.poll()
    assert sim.state.step == 0
    for k in range(1, 51):
        assert ctl.step()
        assert sim.poll()
        assert sim.state.step == k
        assert not sim.poll()  # one answer, one step
    clocks = bus.sent_on(keys.SIM_CLOCK)
    assert [c.step for c in clocks[-3:]] == [48, 49, 50]
    assert clocks[-1].stamp_ns == 50 * 20_000_000
    nav = bus.sent_on(keys.NAV_STATE)[-1]
    assert nav.seq == 50 and nav.stamp_ns == clocks[-1].stamp_ns
    assert nav.velocity_body_mps[0] > 0.1 and nav.acceleration_body_mps2[0] > 0


def test_lockstep_composition_is_bit_identical() -> None:
    def trajectory() -> list[bytes]:
        sim, bus, _ = make(scenario="pillars_current")
        ctl = StandIn(bus)
        sim.poll()
        for _ in range(200):
            ctl.step()
            sim.poll()
        return [d for k, d in bus.sent if k == bus.key(keys.NAV_STATE)]

    a, b = trajectory(), trajectory()
    assert len(a) == 201 and a == b


def test_clock_hold_pauses_until_every_participant_releases() -> None:
    sim, bus, clock = make()
    ctl = StandIn(bus)
    hold = bus.publisher(keys.SIM_HOLD)
    sim.poll()
    ctl.step()
    sim.poll()
    assert sim.state.step == 1
    hold.put(ClockHold(participant="cerebellum", hold=True, reason="thinking"))
    hold.put(ClockHold(participant="planner", hold=True))
    ctl.step()  # the answer for step 1 is in, but the clock is held
    for _ in range(3):
        clock.advance_s(2.0)
        assert not sim.poll()
    assert sim.stalls == 0  # holding is thinking, not a stall
    last_clock = bus.sent_on(keys.SIM_CLOCK)[-1]
    assert last_clock.paused and last_clock.step == 1
    hold.put(ClockHold(participant="cerebellum", hold=False))
    assert not sim.poll()
    assert bus.sent_on(keys.SIM_CLOCK)[-1].paused
    hold.put(ClockHold(participant="planner", hold=False))
    assert sim.poll()
    assert sim.state.step == 2
    clocks = bus.sent_on(keys.SIM_CLOCK)
    assert not clocks[-1].paused and clocks[-1].step == 2


def test_a_dead_thinker_cannot_hold_the_clock_for_ever() -> None:
    sim, bus, clock = make(hold_timeout_s=30.0)
    ctl = StandIn(bus)
    sim.poll()
    bus.publish(keys.SIM_HOLD, ClockHold(participant="crashed", hold=True))
    ctl.step()
    assert not sim.poll()  # the run loop wakes on arrival: the hold starts now
    clock.advance_s(29.0)
    assert not sim.poll()
    clock.advance_s(2.0)
    assert sim.poll() and sim.state.step == 1
    assert not bus.sent_on(keys.SIM_CLOCK)[-1].paused


def test_stall_is_counted_and_state_resent() -> None:
    sim, bus, clock = make(stall_timeout_s=5.0, resend_s=1.0, stall_fail_s=12.0)
    sim.poll()
    n0 = len(bus.sent_on(keys.NAV_STATE))
    for _ in range(60):
        clock.advance_s(0.1)
        sim.poll()
    assert sim.stalls == 1
    assert len(bus.sent_on(keys.NAV_STATE)) >= n0 + 5  # re-sent for a late controller
    assert all(s.seq == 0 for s in bus.sent_on(keys.NAV_STATE))
    for _ in range(70):
        clock.advance_s(0.1)
        sim.poll()
    assert sim.stalls == 2
    ep = bus.sent_on(keys.SIM_EPISODE)[-1]
    assert ep.status == "failure" and "stalled" in ep.reason


def test_lockstep_waits_for_the_camera_frame_on_decimated_steps() -> None:
    sim, bus, clock = make(wait_for_camera=True, camera_decimation=5)
    ctl = StandIn(bus)
    cam = bus.publisher(keys.CAMERA_RAW)
    sim.poll()
    ctl.step()
    assert not sim.poll()  # step 0 needs a frame
    cam.put(CameraFrame(seq=0, state_seq=0, width=1, height=1, encoding="mono8", data=b"\x00"))
    assert sim.poll()
    for k in range(1, 5):  # steps 1..4 need none
        ctl.step()
        assert sim.poll() and sim.state.step == k + 1
    ctl.step()
    assert not sim.poll() and sim.state.step == 5
    cam.put(CameraFrame(seq=1, state_seq=5, width=1, height=1, encoding="mono8", data=b"\x00"))
    assert sim.poll() and sim.state.step == 6


def realtime_cmd(k: int, forces: tuple[float, ...] = FWD) -> ThrusterCmd:
    return ThrusterCmd(forces_n=forces, state_seq=k, source="test")


def test_realtime_applies_answers_to_the_current_or_the_previous_state_only() -> None:
    sim, bus, clock = make("realtime")
    cmd = bus.publisher(keys.THRUSTERS_CMD)
    sim.poll()  # publishes state 0
    cmd.put(realtime_cmd(0))
    assert not sim.poll()  # the run loop wakes on arrival: no step before the period is up
    applied = []
    for _ in range(4):
        clock.advance_s(0.02)
        assert sim.poll()
        applied.append(float(np.abs(sim.applied_command).sum()))
    # From state 0 (answered: lag 0) and state 1 (lag 1) it is applied; from state 2 on it is stale.
    assert applied[0] > 0 and applied[1] > 0 and applied[2] == 0.0 and applied[3] == 0.0
    assert sim.stale_zeroings == 1
    # Real time steps on the wall clock only: no step before the period is up.
    clock.advance_s(0.005)
    assert not sim.poll()


def test_realtime_never_applies_a_backlog_of_answers_to_old_states() -> None:
    """What a frozen controller sends when it resumes: answers to states long gone. None is applied."""
    sim, bus, clock = make("realtime")
    cmd = bus.publisher(keys.THRUSTERS_CMD)
    sim.poll()
    for k in range(10):
        cmd.put(realtime_cmd(k))
        clock.advance_s(0.02)
        assert sim.poll()
    assert sim.state.step == 10 and np.abs(sim.applied_command).sum() > 0
    for _ in range(150):  # the controller is frozen: the simulator zeroes and goes on
        clock.advance_s(0.02)
        sim.poll()
    assert sim.state.step == 160 and sim.applied_command.sum() == 0.0
    rejected0 = sim.rejected
    for k in range(10, 159):  # the backlog arrives at once, at full thrust
        cmd.put(realtime_cmd(k, (51.5, 51.5, -40.2, -40.2, 0.0, 0.0, 0.0, 0.0)))
    clock.advance_s(0.02)
    assert sim.poll()
    assert sim.applied_command.sum() == 0.0  # the newest of them answers state 158: two steps behind
    assert sim.rejected - rejected0 == 149
    assert bus.rejected >= 149
    # The controller catches up: an answer to the current state is applied again.
    cmd.put(realtime_cmd(sim.state.step))
    clock.advance_s(0.02)
    assert sim.poll() and np.abs(sim.applied_command).sum() > 0


def test_realtime_watchdog_zeroes_a_command_older_than_the_timeout() -> None:
    sim, bus, clock = make("realtime", staleness_timeout_s=0.2)
    cmd = bus.publisher(keys.THRUSTERS_CMD)
    sim.poll()
    cmd.put(realtime_cmd(0))
    sim.poll()
    clock.advance_s(0.25)  # the simulator itself was delayed: the answer is for its state, but old
    assert sim.poll()
    assert sim.applied_command.sum() == 0.0 and sim.stale_zeroings == 1


def test_realtime_stop_and_commands_that_answer_no_state() -> None:
    sim, bus, clock = make("realtime")
    cmd = bus.publisher(keys.THRUSTERS_CMD)
    sim.poll()
    cmd.put(realtime_cmd(0))
    clock.advance_s(0.02)
    assert sim.poll() and np.abs(sim.applied_command).sum() > 0
    cmd.put(ThrusterCmd(forces_n=FWD, source="free-running"))  # non-zero, answers no state: rejected
    cmd.put(realtime_cmd(1))
    cmd.put(ThrusterCmd(forces_n=(0.0,) * 8, source="safety"))  # a stop: zero at once
    clock.advance_s(0.02)
    assert sim.poll() and sim.applied_command.sum() == 0.0
    assert sim.rejected == 1 and sim.stale_zeroings == 0


def test_realtime_holds_last_command_and_ignores_holds() -> None:
    sim, bus, clock = make("realtime")
    cmd = bus.publisher(keys.THRUSTERS_CMD)
    bus.publish(keys.SIM_HOLD, ClockHold(participant="x", hold=True))
    sim.poll()
    for i in range(10):
        cmd.put(realtime_cmd(sim.state.step, tuple(f * (1 + i % 2) for f in FWD)))
        clock.advance_s(0.02)
        assert sim.poll()
    assert sim.applied_command[0] == pytest.approx(2 * FWD[0])
    assert sim.state.step == 10


def test_commands_outside_the_vehicle_limits_are_clipped_counted_and_logged_once(
    caplog: pytest.LogCaptureFixture,
) -> None:
    sim, bus, clock = make("realtime")
    cmd = bus.publisher(keys.THRUSTERS_CMD)
    sim.poll()
    for k in range(3):
        cmd.put(realtime_cmd(k, (9999.0, 9999.0, -9999.0, -9999.0, 0.0, 0.0, 0.0, 0.0)))
        clock.advance_s(0.02)
        assert sim.poll()
    lim = sim.limits
    assert (lim.min_n, lim.max_n) == (-40.2, 51.5)  # the vehicle file's T200 limits, not the wire's 1e4 N
    assert list(sim.applied_command[:4]) == [lim.max_n, lim.max_n, lim.min_n, lim.min_n]
    assert sim.clipped == 3
    assert sum("outside the vehicle's limits" in r.getMessage() for r in caplog.records) == 1
    cmd.put(realtime_cmd(3, (51.5, 51.5, -40.2, -40.2, 0.0, 0.0, 0.0, 0.0)))  # at the limits: not clipped
    clock.advance_s(0.02)
    sim.poll()
    assert sim.clipped == 3


def test_the_vehicle_limits_and_the_actuation_rule_are_shared() -> None:
    """What a vehicle bridge uses to enforce the same as the simulator (shared/vehicle.py)."""
    vp = load_vehicle("bluerov2_heavy")
    lim = vp.thrust_limits
    f = np.array([9999.0, -9999.0, 51.5, -40.2, 0.0, 20.0, float("nan"), -41.0])
    out, n = lim.clip(f)
    assert n == 3  # 9999, -9999 and -41 were outside; NaN is not a force to count (and stays NaN)
    np.testing.assert_array_equal(out, Dynamics(vp).saturate(f))  # bit for bit what the simulator applies
    assert [answers_current_state(s, 10) for s in (8, 9, 10, 11, -1)] == [False, True, True, False, False]


def test_late_and_skipped_periods_are_counted() -> None:
    sim, bus, clock = make("realtime", late_tolerance_s=0.01)
    sim.poll()
    for _ in range(10):
        clock.advance_s(0.02)
        assert sim.poll()
    assert (sim.periods, sim.late_periods) == (10, 0)
    clock.advance_s(0.035)  # due 20 ms after the last step: 15 ms late
    assert sim.poll()
    assert (sim.periods, sim.late_periods) == (11, 1)
    clock.advance_s(0.105)  # 100 ms late: this step, and the 5 periods due until now are skipped
    assert sim.poll()
    assert (sim.periods, sim.late_periods) == (17, 7)
    assert sim.late_periods_pct == pytest.approx(100 * 7 / 17)
    clock.advance_s(0.02)  # back on time from the new schedule
    assert sim.poll() and (sim.periods, sim.late_periods) == (18, 7)


def test_bad_commands_are_rejected_and_counted() -> None:
    sim, bus, clock = make()
    ctl = StandIn(bus)
    cmd = bus.publisher(keys.THRUSTERS_CMD)
    sim.poll()
    cmd.put(ThrusterCmd(forces_n=(1.0, 2.0), state_seq=0, source="bad"))
    cmd.put(ThrusterCmd(forces_n=FWD, state_seq=7, source="future"))
    bus.publish_raw(bus.key(keys.THRUSTERS_CMD), b"\xc1garbage")
    assert not sim.poll()
    assert sim.rejected == 2
    assert bus.rejected >= 3  # wrong length and future seq here, undecodable bytes in the bus
    ctl.step()
    assert sim.poll() and sim.state.step == 1


def test_identify_success_from_the_decision() -> None:
    sim, bus, clock = make(scenario="board_letter")
    ctl = StandIn(bus, forces=(15.0, 15.0, -15.0, -15.0, 0, 0, 0, 0))
    sim.poll()
    for _ in range(3000):
        ctl.step()
        sim.poll()
        d = sim.sim.verdict.distance_to_goal_m
        if d is not None and d < 1.2:
            break
    assert bus.sent_on(keys.SIM_EPISODE)[-1].status == "running"
    bus.publish(keys.DECISION, Decision(step=1, mission_done=True, answer="K"))
    ctl.step()
    sim.poll()
    ep = bus.sent_on(keys.SIM_EPISODE)[-1]
    assert ep.status == "success" and ep.scenario == "board_letter"
    assert ep.distance_to_goal_m is not None and ep.distance_to_goal_m < 1.5
    assert ep.path_length_m > 2.0 and ep.elapsed_s > 1.0


def test_collision_published_as_episode_update() -> None:
    sim, bus, clock = make(scenario="case_study")
    ctl = StandIn(bus, forces=(51.5, 51.5, -40.2, -40.2, 0, 0, 0, 0))
    sim.poll()
    for _ in range(400):
        ctl.step()
        sim.poll()
    eps = bus.sent_on(keys.SIM_EPISODE)
    hit = [e for e in eps if e.collisions > 0]
    assert hit and hit[0].status == "failure" and "middle_pillar" in hit[0].reason


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"scenario": "no_such_place"}, "no_such_place"),
        ({"vehicle": "submarine9"}, "submarine9"),
        ({"clock": "sim"}, "clock"),
        ({"internal_dt_s": 0.05}, "internal_dt_s"),
        ({"camera_decimation": 0}, "camera_decimation"),
    ],
)
def test_bad_config_is_a_config_error(kw: dict[str, object], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        make(**kw)


def test_start_held_by_waits_for_the_thinker_at_step_zero() -> None:
    sim, bus, clock = make(start_held_by=("cerebellum",))
    ctl = StandIn(bus)
    sim.poll()
    for _ in range(5):
        ctl.step()
        clock.advance_s(0.1)
        sim.poll()
    assert sim.state.step == 0
    assert bus.sent_on(keys.SIM_CLOCK)[-1].paused
    bus.publish(keys.SIM_HOLD, ClockHold(participant="cerebellum", hold=False))
    for _ in range(3):
        ctl.step()
        sim.poll()
    assert sim.state.step >= 1


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_service_that_joins_while_the_clock_waits_gets_the_state_at_once(mode: str) -> None:
    """Not at the next resend_s: the MPC and the camera start after step 0 is published, and the
    mission's first frame needs the camera to have that state (a 1 s stall at every start)."""
    sim, bus, clock = make(mode, start_held_by=("cerebellum",), resend_s=1.0)
    sim.poll()  # step 0 published, before anyone listens
    clock.advance_s(0.1)
    sim.poll()
    late = bus.subscribe(keys.NAV_STATE)  # the camera subscribes ...
    clock.advance_s(0.1)
    sim.poll()
    assert late.take() is None  # ... and nothing tells the simulator yet
    bus.declare_token("camera")  # its health token: it is listening now
    clock.advance_s(0.02)
    sim.poll()  # 0.22 s after step 0: well inside resend_s
    got = late.take()
    assert got is not None and got.seq == 0
    assert bus.sent_on(keys.SIM_CLOCK)[-1].paused  # still held: the clock says so
    assert sim.state.step == 0


def test_realtime_start_waits_for_the_mission_then_ignores_holds() -> None:
    """Real time: sim time (surfacing windows, the time limit) starts with the mission, not the process."""
    sim, bus, clock = make("realtime", start_held_by=("cerebellum",), resend_s=1.0)
    ctl = StandIn(bus)
    sim.poll()
    for _ in range(150):  # 3 s of a slow stack start-up
        clock.advance_s(0.02)
        ctl.step()
        sim.poll()
    assert sim.state.step == 0 and sim.periods == 0
    clocks = bus.sent_on(keys.SIM_CLOCK)
    assert clocks[-1].paused and clocks[-1].mode == "realtime"
    assert 3 <= len(bus.sent_on(keys.NAV_STATE)) <= 5  # step 0, re-sent every resend_s for late starters
    bus.publish(keys.SIM_HOLD, ClockHold(participant="cerebellum", hold=False, reason="plan requested"))
    for _ in range(10):
        clock.advance_s(0.02)
        ctl.step()
        sim.poll()
    assert sim.state.step == 10 and sim.late_periods == 0  # the wait is not counted as late periods
    assert not bus.sent_on(keys.SIM_CLOCK)[-1].paused
    bus.publish(keys.SIM_HOLD, ClockHold(participant="cerebellum", hold=True, reason="thinking"))
    for _ in range(5):
        clock.advance_s(0.02)
        ctl.step()
        sim.poll()
    assert sim.state.step == 15  # once running, real time never stops for a hold


def test_a_hold_at_a_later_step_stops_exactly_there() -> None:
    sim, bus, clock = make()
    ctl = StandIn(bus)
    sim.poll()
    bus.publish(keys.SIM_HOLD, ClockHold(participant="link_emu", hold=True, at_step=7))
    for _ in range(20):
        ctl.step()
        sim.poll()
    assert sim.state.step == 7
    assert bus.sent_on(keys.SIM_CLOCK)[-1].paused and bus.sent_on(keys.SIM_CLOCK)[-1].step == 7
    # A later hold from the same participant replaces the current one: time runs on to step 9.
    bus.publish(keys.SIM_HOLD, ClockHold(participant="link_emu", hold=True, at_step=9))
    for _ in range(20):
        ctl.step()
        sim.poll()
    assert sim.state.step == 9
    bus.publish(keys.SIM_HOLD, ClockHold(participant="link_emu", hold=False))
    for _ in range(5):
        ctl.step()
        sim.poll()
    assert sim.state.step > 9


def test_a_hold_carried_by_the_answer_stops_the_clock_at_that_step() -> None:
    sim, bus, clock = make()
    sim.poll()
    for k in range(5):
        hold_for = "cerebellum" if k == 3 else ""
        bus.publish(
            keys.THRUSTERS_CMD, ThrusterCmd(forces_n=FWD, state_seq=k, source="test", hold_for=hold_for)
        )
        sim.poll()
    assert sim.state.step == 3 and bus.sent_on(keys.SIM_CLOCK)[-1].paused
    bus.publish(keys.SIM_HOLD, ClockHold(participant="cerebellum", hold=False))
    sim.poll()
    assert sim.state.step == 4


def test_a_hold_carried_by_an_answer_the_thinker_already_released_does_not_stop_the_clock() -> None:
    """The cerebellum releases on the motion's status, stamped at the motion's end; that release can
    reach the simulator before the MPC's answer carrying the hold (`uvla faults` model_garbage: time
    then stood still for ever). A hold-on-done for a step the thinker has released is not taken."""
    sim, bus, clock = make()
    sim.poll()
    for k in range(3):
        bus.publish(keys.THRUSTERS_CMD, ThrusterCmd(forces_n=FWD, state_seq=k, source="test"))
        sim.poll()
    t3 = bus.sent_on(keys.NAV_STATE)[-1].stamp_ns  # state 3, the one the hold-on-done answers
    assert bus.sent_on(keys.NAV_STATE)[-1].seq == 3
    bus.publish(
        keys.SIM_HOLD, ClockHold(stamp_ns=t3, participant="cerebellum", hold=False, reason="not deciding")
    )
    sim.poll()  # the release is taken first, while the simulator still waits for step 3's answer
    assert sim.state.step == 3
    bus.publish(
        keys.THRUSTERS_CMD,
        ThrusterCmd(stamp_ns=t3, forces_n=FWD, state_seq=3, source="test", hold_for="cerebellum"),
    )
    sim.poll()
    assert sim.state.step == 4 and not bus.sent_on(keys.SIM_CLOCK)[-1].paused
    # A later motion's hold (stamped after the release) still stops the clock.
    for k in range(4, 6):
        hold_for = "cerebellum" if k == 5 else ""
        stamp = bus.sent_on(keys.NAV_STATE)[-1].stamp_ns
        bus.publish(
            keys.THRUSTERS_CMD,
            ThrusterCmd(stamp_ns=stamp, forces_n=FWD, state_seq=k, source="test", hold_for=hold_for),
        )
        sim.poll()
    sim.poll()
    assert sim.state.step == 5 and bus.sent_on(keys.SIM_CLOCK)[-1].paused
