"""The MPC service on an in-memory bus (deterministic) and as a real process over a Zenoh router."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import pytest

from services.mpc.controller import ControllerSettings
from services.mpc.service import MpcConfig, MpcService
from shared import keys
from shared.bus import MemoryBus, ZenohBus
from shared.clock import ManualClock
from shared.clock import SimClock as Clock
from shared.config import ConfigError, load
from shared.messages import MotionCmd, MotionStatus, NavState, SimClock, ThrusterCmd
from shared.vehicle import load_vehicle
from tests.mpc.plant import Plant
from tests.support import Router, bus_config, metric_value, start_service

VEHICLE = load_vehicle()


def make(**kw: object) -> tuple[MemoryBus, MpcService]:
    bus, svc, _ = make_timed(**kw)
    return bus, svc


def make_timed(**kw: object) -> tuple[MemoryBus, MpcService, ManualClock]:
    """The service with a manual wall clock for its watchdog (a loaded machine cannot trip it)."""
    bus = MemoryBus()
    wall = ManualClock()
    return bus, MpcService(MpcConfig(**kw), bus, Clock(), watchdog_clock=wall), wall  # type: ignore[arg-type]


def test_one_thruster_cmd_per_nav_state_and_done() -> None:
    bus, svc, wall = make_timed()
    plant = Plant(VEHICLE)
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=7, direction="forward", velocity="low"))
    statuses: list[MotionStatus] = []
    for _ in range(120):
        nav = plant.state()
        bus.publish(keys.NAV_STATE, nav)
        assert svc.poll() == 1
        cmds = bus.sent_on(keys.THRUSTERS_CMD)
        assert cmds[-1].state_seq == nav.seq and len(cmds) == nav.seq + 1
        statuses = bus.sent_on(keys.MOTION_STATUS)
        assert len(statuses) == nav.seq + 1
        plant.step(cmds[-1].forces_n)
        wall.advance_s(0.02)  # real time passes with the states: the watchdog never trips
    assert [c.state_seq for c in bus.sent_on(keys.THRUSTERS_CMD)] == list(range(120))
    phases = [s.phase for s in statuses]
    assert phases[0] == "accelerate" and "cruise" in phases and "decelerate" in phases
    done = [s for s in statuses if s.done]
    assert done and done[0].cmd_id == 7 and done[0].residual_speed_mps < 0.01
    assert {c.source for c in bus.sent_on(keys.THRUSTERS_CMD)} <= {"mpc", "brake"}
    assert plant.x[0] == pytest.approx(0.13, rel=0.06)


def test_idle_answers_zero_and_pid_source() -> None:
    bus, svc = make(control=ControllerSettings(controller="pid"))
    bus.publish(keys.NAV_STATE, Plant(VEHICLE).state())
    svc.poll()
    (status,) = bus.sent_on(keys.MOTION_STATUS)
    (cmd,) = bus.sent_on(keys.THRUSTERS_CMD)
    assert status.phase == "idle" and status.cmd_id == -1 and cmd.source == "pid"
    assert not any(cmd.forces_n) and len(cmd.forces_n) == 8


def test_bad_inputs_are_rejected_and_counted() -> None:
    bus, svc = make()
    plant = Plant(VEHICLE)
    bus.publish_raw(bus.key(keys.MOTION_CMD), b"\x93not a message")
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=3, direction="left", velocity="medium"))
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=3, direction="right", velocity="medium"))
    bus.publish_raw(bus.key(keys.NAV_STATE), b"garbage")
    nav = plant.state()
    bus.publish(keys.NAV_STATE, nav)
    svc.poll()
    bus.publish(keys.NAV_STATE, nav)  # the same seq again (a lockstep re-send): the same answer repeated
    svc.poll()
    first, again = bus.sent_on(keys.THRUSTERS_CMD)
    assert first == again and first.state_seq == nav.seq
    statuses = bus.sent_on(keys.MOTION_STATUS)
    rejected = [s for s in statuses if s.phase == "rejected"]
    assert [s.cmd_id for s in rejected] == [-1, 3]
    assert "undecodable" in rejected[0].reason and "already accepted" in rejected[1].reason
    assert len(bus.sent_on(keys.MOTION_STATUS)) == 3  # two rejections + one step
    assert svc.rejected == {"bad_command": 1, "duplicate_command": 1}
    assert svc.duplicates == 1  # a re-send is answered and counted, not a rejection
    assert bus.rejected >= 2  # the undecodable command and state, counted by the bus
    assert statuses[-1].cmd_id == 3 and statuses[-1].phase == "accelerate"  # the first cmd 3 runs (left)
    assert bus.sent_on(keys.THRUSTERS_CMD)[0].forces_n != (0.0,) * 8


def test_new_command_preempts() -> None:
    bus, svc = make()
    plant = Plant(VEHICLE)
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="forward", velocity="high"))
    for _ in range(15):
        bus.publish(keys.NAV_STATE, plant.state())
        svc.poll()
        plant.step(bus.sent_on(keys.THRUSTERS_CMD)[-1].forces_n)
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=2, direction="hold", velocity="low"))
    bus.publish(keys.NAV_STATE, plant.state())
    svc.poll()
    last = bus.sent_on(keys.MOTION_STATUS)[-1]
    assert last.cmd_id == 2 and last.phase == "holding"


def test_watchdog_zeroes_thrust_in_realtime_only() -> None:
    bus, svc, wall = make_timed(watchdog_s=0.05)
    plant = Plant(VEHICLE)
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="forward", velocity="medium"))
    bus.publish(keys.NAV_STATE, plant.state())
    svc.poll()
    wall.advance_s(0.04)
    svc.poll()
    assert not svc.faulted  # younger than watchdog_s
    wall.advance_s(0.04)
    svc.poll()
    last_cmd = bus.sent_on(keys.THRUSTERS_CMD)[-1]
    last_status = bus.sent_on(keys.MOTION_STATUS)[-1]
    assert last_cmd.source == "safety" and last_cmd.state_seq == -1 and not any(last_cmd.forces_n)
    assert last_status.phase == "fault" and last_status.cmd_id == 1 and "stale" in last_status.reason
    assert svc.faulted
    # the state returns: normal answers again (the aborted command is not resumed)
    plant.step((0.0,) * 8)
    bus.publish(keys.NAV_STATE, plant.state())
    svc.poll()
    assert not svc.faulted and bus.sent_on(keys.MOTION_STATUS)[-1].phase == "idle"

    # in lockstep a silent nav/state is a paused clock, not a fault
    bus2, svc2, wall2 = make_timed(watchdog_s=0.05)
    bus2.publish(keys.SIM_CLOCK, SimClock(step=0, mode="lockstep"))
    bus2.publish(keys.NAV_STATE, Plant(VEHICLE).state())
    svc2.poll()
    wall2.advance_s(10.0)
    svc2.poll()
    assert not svc2.faulted and len(bus2.sent_on(keys.THRUSTERS_CMD)) == 1


def test_watchdog_starts_when_a_realtime_clock_runs_again() -> None:
    """A real-time simulator waits for the mission at step 0 (clock paused, the state re-sent): no
    fault meanwhile, none at the release (the last new state is seconds old), one after it if silent."""
    bus, svc, wall = make_timed(watchdog_s=0.2)
    plant = Plant(VEHICLE)
    nav = plant.state()
    bus.publish(keys.SIM_CLOCK, SimClock(step=0, mode="realtime", paused=True))
    bus.publish(keys.NAV_STATE, nav)
    svc.poll()
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="hold", velocity="low"))
    for _ in range(4):  # 4 s held, the same state re-sent each second
        wall.advance_s(1.0)
        bus.publish(keys.NAV_STATE, nav)
        svc.poll()
    assert not svc.faulted
    bus.publish(keys.SIM_CLOCK, SimClock(step=1, mode="realtime"))  # released: time runs
    svc.poll()
    assert not svc.faulted
    wall.advance_s(0.1)
    bus.publish(keys.NAV_STATE, plant.state())
    svc.poll()
    assert not svc.faulted and bus.sent_on(keys.MOTION_STATUS)[-1].phase != "fault"
    wall.advance_s(0.3)  # now a silent source is stale
    svc.poll()
    assert svc.faulted


def test_config_errors() -> None:
    with pytest.raises(ConfigError, match="horizon_steps"):
        ControllerSettings(horizon_steps=1)
    with pytest.raises(ConfigError, match="drag_bounds"):
        ControllerSettings(drag_bounds=(2.0, 4.0))
    with pytest.raises(ConfigError, match=r"^control\.horizon_steps"):  # the nested key, named in full
        load(MpcConfig, "mpc", overrides=["control.horizon_steps=1"])
    with pytest.raises(ConfigError, match="unknown config key horizon_steps"):  # no longer a top-level key
        load(MpcConfig, "mpc", overrides=["horizon_steps=20"])
    with pytest.raises(ConfigError, match="hold_on_done"):
        load(MpcConfig, "mpc", overrides=['hold_on_done="cerebelum"'])
    with pytest.raises(ConfigError, match="vehicle"):
        MpcService(MpcConfig(vehicle="no_such_vehicle"), MemoryBus(), Clock())


def test_the_controller_settings_are_nested_not_copied() -> None:
    cfg = load(MpcConfig, "mpc", file=Path(__file__).parents[2] / "deploy" / "local" / "mpc.toml", env={})
    names = {f.name for f in dataclasses.fields(MpcConfig)}
    assert not names & {f.name for f in dataclasses.fields(ControllerSettings)}
    assert isinstance(cfg.control, ControllerSettings) and cfg.control.dt_s == 0.02
    bus = MemoryBus()
    svc = MpcService(cfg, bus, Clock())
    assert svc.ctrl.s is cfg.control


def test_a_backlog_of_states_is_answered_with_its_newest_only() -> None:
    """After a freeze the inbox holds many states: answering each would be answering the past."""
    bus, svc = make()
    plant = Plant(VEHICLE)
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="forward", velocity="high"))
    navs = []
    for _ in range(30):
        navs.append(plant.state())
        plant.step((0.0,) * 8)
    for nav in navs:
        bus.publish(keys.NAV_STATE, nav)
    assert svc.poll() == 1
    (cmd,) = bus.sent_on(keys.THRUSTERS_CMD)
    assert cmd.state_seq == navs[-1].seq == 29
    assert svc.skipped == 29 and svc.answered == 1
    assert len(bus.sent_on(keys.MOTION_STATUS)) == 1


def test_lockstep_resends_are_counted_not_logged(caplog: pytest.LogCaptureFixture) -> None:
    bus, svc = make()
    nav = Plant(VEHICLE).state()
    bus.publish(keys.SIM_CLOCK, SimClock(step=0, mode="lockstep", paused=True))
    for _ in range(5):  # an idle `uvla up`: the simulator re-sends the waiting state
        bus.publish(keys.NAV_STATE, nav)
        svc.poll()
    assert svc.duplicates == 4 and svc.skipped == 0
    assert len({c.state_seq for c in bus.sent_on(keys.THRUSTERS_CMD)}) == 1
    assert not [
        r
        for r in caplog.records
        if r.levelname != "DEBUG" and "duplicate" in r.getMessage() + str(r.__dict__)
    ]


def test_service_process_over_router(router: Router, prefix: str, tmp_path: Path) -> None:
    sp = start_service("services.mpc", router, prefix, tmp_path, args=["--set", "watchdog_s=5.0"])
    try:
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            thr = bus.subscribe(keys.THRUSTERS_CMD)
            status = bus.subscribe(keys.MOTION_STATUS)
            plant = Plant(VEHICLE)
            # Ready when both ways work: junk we send comes back as a rejected status (so the
            # subscriptions have propagated). Then the command twice: the rejection of the repeat
            # says the command was taken, before any state is sent.
            junk = 0
            deadline = time.monotonic() + 20
            while True:
                assert time.monotonic() < deadline, "the MPC did not answer within 20 s"
                bus.publish_raw(bus.key(keys.MOTION_CMD), b"\x01junk")
                junk += 1
                s = status.wait(0.2)
                if s is not None and s.phase == "rejected":
                    break
            cmd1 = MotionCmd(cmd_id=1, direction="right", velocity="medium")
            bus.publish(keys.MOTION_CMD, cmd1)
            bus.publish(keys.MOTION_CMD, cmd1)
            while True:
                s = status.wait(max(0.0, deadline - time.monotonic()))
                assert s is not None, "no rejection of the repeated command"
                if s.phase == "rejected" and s.cmd_id == 1:
                    break
            answers: list[ThrusterCmd] = []
            done: MotionStatus | None = None
            for _ in range(150):  # lockstep by hand: publish k, wait for the answer to k
                nav: NavState = plant.state()
                bus.publish(keys.NAV_STATE, nav)
                cmd = thr.wait(5.0)
                assert cmd is not None, "no ThrusterCmd within 5 s"
                assert cmd.state_seq == nav.seq
                answers.append(cmd)
                plant.step(cmd.forces_n)
                for s in status.drain():
                    if s.done and s.cmd_id == 1 and done is None:  # the first done (statuses may batch up)
                        done = s
                if done:
                    break
            assert done is not None and done.residual_yaw_rate_radps < 0.01
            assert plant.x[2] == pytest.approx(0.65, abs=0.03)
            assert len(answers) == len({a.state_seq for a in answers})
            text = sp.metrics()
            assert 1 <= metric_value(text, "uvla_mpc_rejected_inputs_total", reason="bad_command") <= junk
            assert metric_value(text, "uvla_mpc_rejected_inputs_total", reason="duplicate_command") == 1
            assert metric_value(text, "uvla_mpc_steps_total") == len(answers)
            assert metric_value(text, "uvla_mpc_solve_seconds_count") == len(answers)
    finally:
        assert sp.stop() == 0


def test_hold_on_done_rides_on_the_answer_of_the_done_step() -> None:
    bus, svc = make(hold_on_done="cerebellum")
    plant = Plant(VEHICLE)
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=3, direction="right", velocity="low"))
    done_seq = -1
    for _ in range(120):
        nav = plant.state()
        bus.publish(keys.NAV_STATE, nav)
        svc.poll()
        if done_seq < 0 and bus.sent_on(keys.MOTION_STATUS)[-1].done:
            done_seq = nav.seq
        plant.step(bus.sent_on(keys.THRUSTERS_CMD)[-1].forces_n)
    held = [c for c in bus.sent_on(keys.THRUSTERS_CMD) if c.hold_for]
    assert len(held) == 1 and held[0].hold_for == "cerebellum" and held[0].state_seq == done_seq >= 50
    assert bus.sent_on(keys.SIM_HOLD) == []
