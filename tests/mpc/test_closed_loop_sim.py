"""Closed loop against the project simulator: pure Simulator, both services on one MemoryBus, and
both services as processes over a Zenoh router in lockstep."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from services.mpc.controller import ControllerSettings, MotionController
from services.mpc.service import MpcConfig, MpcService
from services.sim.service import SimConfig, SimService
from shared import keys
from shared.bus import MemoryBus, ZenohBus
from shared.clock import WallClock
from shared.messages import MotionCmd, MotionStatus, NavState
from shared.motion import DIRECTIONS, VELOCITY_LEVELS, make_profile
from shared.vehicle import load_vehicle
from tests.mpc.plant import run_command
from tests.mpc.simplant import SimPlant
from tests.support import Router, bus_config, start_service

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
            run_command(ctrl, plant, MotionCmd(cmd_id=i, direction="forward" if i % 2 == 0 else "backward",
                                               velocity="medium"))["out"].tracking_error
            for i in range(5)
        ]  # fmt: skip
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
    sim = start_service("services.sim", router, prefix, tmp_path, args=[
        "--set", 'scenario="open_water_target"', "--set", 'mode="lockstep"', "--set", "resend_s=0.2"])  # fmt: skip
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
            time.sleep(0.2)
            last = nav.last()
            assert last is not None
            turned = (last.euler_rad[2] - first.euler_rad[2] + np.pi) % (2 * np.pi) - np.pi
            assert turned == pytest.approx(-0.975, abs=0.04)
            assert done.residual_yaw_rate_radps < 0.01
    finally:
        if mpc is not None:
            assert mpc.stop() == 0
        assert sim.stop() == 0
