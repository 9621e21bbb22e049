"""Closed loop against the project simulator: pure Simulator, both services on one MemoryBus, and
both services as processes over a Zenoh router in lockstep."""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from services.mpc.controller import ControllerSettings, MotionController
from services.mpc.service import MpcConfig, MpcService
from services.sim.service import SimConfig, SimService
from shared import keys
from shared.bus import Inbox, MemoryBus, ZenohBus
from shared.clock import WallClock
from shared.messages import MotionCmd, MotionStatus, NavState, ThrusterCmd
from shared.motion import DIRECTIONS, VELOCITY_LEVELS, make_profile
from shared.vehicle import load_vehicle
from tests.mpc.plant import run_command
from tests.mpc.simplant import SimPlant
from tests.support import Router, bus_config, metric_value, start_service

VEHICLE = load_vehicle()
MOTIONS = [(d, v) for d in DIRECTIONS if d != "hold" for v in VELOCITY_LEVELS]


@pytest.mark.parametrize(("direction", "level"), MOTIONS)
def test_simulator_each_command(direction: str, level: str) -> None:
    ctrl = MotionController(VEHICLE)
    plant = SimPlant(VEHICLE)
    tr = run_command(ctrl, plant, MotionCmd(cmd_id=1, direction=direction, velocity=level))  # type: ignore[arg-type]
    out = tr["out"]
    prof = make_profile(direction, level)  # type: ignore[arg-type]
    assert out.done and not out.reason
    assert out.residual_speed_mps < 0.01 and out.residual_yaw_rate_radps < 0.01
    assert plant.max_force <= VEHICLE.thrust_max_n and plant.min_force >= VEHICLE.thrust_min_n
    if prof.axis == "surge":
        assert tr["distance_m"] == pytest.approx(prof.total_travel, rel=0.07)
    else:
        assert tr["angle_rad"] == pytest.approx(prof.total_travel, abs=0.03)
    assert abs(tr["final"].depth_m - 1.5) < 0.02


@pytest.mark.parametrize("truth_factor", [2.0, 0.5])
def test_simulator_drag_estimate(truth_factor: float) -> None:
    rms = {}
    for estimate in (True, False):
        ctrl = MotionController(VEHICLE, ControllerSettings(drag_estimation=estimate))
        plant = SimPlant(VEHICLE, drag_scale=truth_factor)
        errs = [
            run_command(
                ctrl,
                plant,
                MotionCmd(cmd_id=i, direction="forward" if i % 2 == 0 else "backward", velocity="medium"),
            )["out"].tracking_error
            for i in range(5)
        ]
        rms[estimate] = float(np.mean(errs[1:]))
        if estimate:
            truth = plant.quad[0]
            assert abs(ctrl.drag.estimate[0] - truth) / truth < 0.15
    assert rms[True] < rms[False], rms


def test_services_composed_on_memory_bus() -> None:
    bus = MemoryBus()
    clock = WallClock()
    sim = SimService(SimConfig(scenario="open_water_target", mode="lockstep"), bus, clock)
    mpc = MpcService(MpcConfig(), bus, clock)
    bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=5, direction="forward", velocity="medium"))
    statuses = bus.subscribe(keys.MOTION_STATUS)
    done: MotionStatus | None = None
    for _ in range(200):
        sim.poll()
        mpc.poll()
        for s in statuses.drain():
            if s.done:
                done = s
        if done:
            break
    assert done is not None and done.cmd_id == 5
    navs = bus.sent_on(keys.NAV_STATE)
    cmds = bus.sent_on(keys.THRUSTERS_CMD)
    assert [c.state_seq for c in cmds] == [n.seq for n in navs][: len(cmds)]
    start, end = navs[0].position_ned_m, navs[-1].position_ned_m
    assert np.hypot(end[0] - start[0], end[1] - start[1]) == pytest.approx(0.325, rel=0.07)


def test_sim_and_mpc_processes_in_lockstep(router: Router, prefix: str, tmp_path: Path) -> None:
    sim = start_service(
        "services.sim",
        router,
        prefix,
        tmp_path,
        args=["--set", 'scenario="open_water_target"', "--set", 'mode="lockstep"', "--set", "resend_s=0.2"],
    )
    mpc = None
    try:
        mpc = start_service("services.mpc", router, prefix, tmp_path, args=["--set", 'clock="sim"'])
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            status = bus.subscribe(keys.MOTION_STATUS)
            nav = bus.subscribe(keys.NAV_STATE)
            first: NavState | None = nav.wait(10.0)
            assert first is not None
            bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="left", velocity="high"))
            done = None
            deadline = time.monotonic() + 30
            while done is None and time.monotonic() < deadline:
                s = status.wait(1.0)
                if s is not None and s.cmd_id == 1 and s.done:
                    done = s
            assert done is not None, "the command did not finish within 30 s"
            # The state 0.2 s of sim time after the done step (the vehicle keeps station meanwhile).
            last = wait_for(nav, lambda s: s.stamp_ns >= done.stamp_ns + 200_000_000, 10.0)
            assert last is not None
            turned = (last.euler_rad[2] - first.euler_rad[2] + np.pi) % (2 * np.pi) - np.pi
            assert turned == pytest.approx(-0.975, abs=0.04)
            assert done.residual_yaw_rate_radps < 0.01
    finally:
        if mpc is not None:
            assert mpc.stop() == 0
        assert sim.stop() == 0


def wait_for(inbox: Inbox[NavState], pred: Callable[[NavState], bool], timeout_s: float) -> NavState | None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        s = inbox.wait(0.05)
        if s is not None and pred(s):
            return s
    return None


def test_after_a_freeze_of_the_mpc_no_stale_command_is_applied(
    router: Router, prefix: str, tmp_path: Path
) -> None:
    """Real time, both as processes: SIGSTOP the MPC for 3 s of states, SIGCONT. Its backlog of
    answers to old states (issue 21: 167 of them, at full thrust) is dropped by the MPC or rejected
    by the simulator; the simulator applies none of them (its lag histogram, per applied step)."""
    args = ["--set", 'scenario="open_water_target"', "--set", 'mode="realtime"']
    sim = start_service("services.sim", router, prefix, tmp_path, args=args)
    mpc = None
    try:
        mpc = start_service("services.mpc", router, prefix, tmp_path, args=["--set", 'clock="sim"'])
        with ZenohBus.open(bus_config(router, prefix)) as bus:
            nav = bus.subscribe(keys.NAV_STATE)
            status = bus.subscribe(keys.MOTION_STATUS)
            thr: Inbox[ThrusterCmd] = bus.subscribe(keys.THRUSTERS_CMD)
            assert thr.wait(20.0) is not None, "the MPC does not answer"
            bus.publish(keys.MOTION_CMD, MotionCmd(cmd_id=1, direction="forward", velocity="high"))
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                st = status.wait(0.1)
                if st is not None and st.cmd_id == 1 and st.phase in ("accelerate", "cruise"):
                    break
            else:
                raise AssertionError("the motion command did not start")
            before = metric_value(sim.metrics(), "uvla_sim_applied_command_lag_steps_count")
            at = nav.wait(5.0)
            assert at is not None
            os.kill(mpc.proc.pid, signal.SIGSTOP)
            try:  # frozen for 150 states: 3 s of real time at 50 Hz
                assert wait_for(nav, lambda s: s.seq >= at.seq + 150, 30.0) is not None
            finally:
                os.kill(mpc.proc.pid, signal.SIGCONT)
            # Caught up: an answer to (nearly) the newest state, then 50 more states.
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                c, newest = thr.wait(0.1), nav.last()
                if c is not None and newest is not None and c.state_seq >= newest.seq - 1:
                    break
            else:
                raise AssertionError("the MPC did not catch up after SIGCONT")
            resumed = nav.last()
            assert (
                resumed is not None and wait_for(nav, lambda s: s.seq >= resumed.seq + 50, 20.0) is not None
            )
        text, mpc_text = sim.metrics(), mpc.metrics()
        applied = metric_value(text, "uvla_sim_applied_command_lag_steps_count")
        stale_applied = applied - metric_value(text, "uvla_sim_applied_command_lag_steps_bucket", le="1.0")
        assert stale_applied == 0
        assert applied > before  # it does apply the MPC's commands again after the freeze
        # The backlog was real: dropped unanswered by the MPC, or answered and rejected by the sim.
        skipped = metric_value(mpc_text, "uvla_mpc_states_skipped_total")
        rejected = metric_value(text, "uvla_sim_commands_rejected_total", reason="stale_state_seq")
        assert skipped + rejected > 0
    finally:
        if mpc is not None:
            assert mpc.stop() == 0
        assert sim.stop() == 0
