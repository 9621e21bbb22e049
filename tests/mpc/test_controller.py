"""Controller logic in closed loop with the numpy plant: tracking, braking, bounds, allocation, drag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.mpc.controller import Allocator, ControllerSettings, DragEstimator, MotionController
from services.mpc.model import PlanarMpc
from shared.messages import MotionCmd
from shared.motion import DIRECTIONS, VELOCITY_LEVELS, make_profile
from shared.vehicle import VehicleParams, load_vehicle
from tests.mpc.plant import Plant, run_command

VEHICLE = load_vehicle("bluerov2_heavy")
MOTIONS = [(d, v) for d in DIRECTIONS if d != "hold" for v in VELOCITY_LEVELS]


@pytest.fixture(scope="module")
def vehicle() -> VehicleParams:
    return VEHICLE


def settle(ctrl: MotionController, plant: Plant, steps: int = 5) -> None:
    for _ in range(steps):
        plant.step(ctrl.step(plant.state()).forces_n)


@pytest.mark.parametrize("kind", ["mpc", "pid"])
@pytest.mark.parametrize(("direction", "level"), MOTIONS)
def test_each_command_ends_near_the_profile_and_stops(
    vehicle: VehicleParams, kind: str, direction: str, level: str
) -> None:
    ctrl = MotionController(vehicle, ControllerSettings(controller=kind))  # type: ignore[arg-type]
    plant = Plant(vehicle)
    settle(ctrl, plant)
    tr = run_command(ctrl, plant, MotionCmd(cmd_id=1, direction=direction, velocity=level))  # type: ignore[arg-type]
    out = tr["out"]
    prof = make_profile(direction, level)  # type: ignore[arg-type]
    assert out.done and out.reason == "", out.reason
    # the motion phases take exactly 50 steps (1 s), braking follows
    assert tr["phase"][:50].count("braking") == 0
    assert len(tr["phase"]) >= 51
    # residual below the paper's thresholds when the command reports done
    assert out.residual_speed_mps < 0.01 and out.residual_yaw_rate_radps < 0.01
    # bounds: never violated, not by the planner, not by allocation
    f = np.array(tr["forces"])
    assert f.max() <= vehicle.thrust_max_n + 1e-9 and f.min() >= vehicle.thrust_min_n - 1e-9
    tol_translation = 0.06 if kind == "mpc" else 0.20  # fraction of the profile's distance
    if prof.axis == "surge":
        assert tr["distance_m"] == pytest.approx(prof.total_travel, rel=tol_translation)
        assert abs(tr["lateral_m"]) < 0.01 and abs(tr["angle_rad"]) < 0.01
    else:
        assert tr["angle_rad"] == pytest.approx(prof.total_travel, abs=0.03 if kind == "mpc" else 0.08)
        assert tr["offset_m"] < 0.01


def test_mpc_tracks_better_than_pid(vehicle: VehicleParams) -> None:
    rms = {}
    for kind in ("mpc", "pid"):
        ctrl = MotionController(vehicle, ControllerSettings(controller=kind))  # type: ignore[arg-type]
        plant = Plant(vehicle)
        rms[kind] = run_command(ctrl, plant, MotionCmd(cmd_id=1, direction="forward", velocity="medium"))[
            "out"
        ].tracking_error
    assert rms["mpc"] < 0.5 * rms["pid"], rms


def test_high_command_is_bounded_and_as_close_as_bounds_allow(vehicle: VehicleParams) -> None:
    ctrl = MotionController(vehicle)
    plant = Plant(vehicle)
    tr = run_command(ctrl, plant, MotionCmd(cmd_id=1, direction="forward", velocity="high"))
    f = np.array(tr["forces"])
    assert f.max() <= vehicle.thrust_max_n and f.min() >= vehicle.thrust_min_n
    # the 0.2 s ramp to 0.8 m/s needs more than the thrusters give: they run at their bound meanwhile
    assert f[:10].max() > 0.9 * vehicle.thrust_max_n or f[:10].min() < 0.9 * vehicle.thrust_min_n
    assert max(tr["v"]) > 0.7


def test_hold_keeps_station_against_a_current(vehicle: VehicleParams) -> None:
    ctrl = MotionController(vehicle)
    plant = Plant(vehicle, current_ned_mps=(0.1, -0.05))
    tr = run_command(ctrl, plant, MotionCmd(cmd_id=1, direction="hold", velocity="low"))
    assert tr["out"].done and tr["phase"][0] == "holding"
    for _ in range(200):  # keeps holding after done
        plant.step(ctrl.step(plant.state()).forces_n)
    nav = plant.state()
    drift = math.hypot(nav.position_ned_m[0], nav.position_ned_m[1])
    assert drift < 0.02, drift
    assert abs(nav.euler_rad[2]) < 0.01
    # without control the current would have carried it 0.1 m/s * 5 s away
    free = Plant(vehicle, current_ned_mps=(0.1, -0.05))
    for _ in range(250):
        free.step(np.zeros(8))
    assert math.hypot(free.x[0], free.x[1]) > 0.2


def test_depth_is_held(vehicle: VehicleParams) -> None:
    ctrl = MotionController(vehicle)
    plant = Plant(vehicle, depth_m=2.0)
    for i, (d, v) in enumerate(MOTIONS[:4]):
        run_command(ctrl, plant, MotionCmd(cmd_id=i, direction=d, velocity=v))  # type: ignore[arg-type]
    assert abs(plant.z - 2.0) < 0.02


def test_preemption_starts_the_new_command_at_once(vehicle: VehicleParams) -> None:
    ctrl = MotionController(vehicle)
    plant = Plant(vehicle)
    ctrl.command(MotionCmd(cmd_id=1, direction="forward", velocity="medium"))
    for _ in range(20):
        out = ctrl.step(plant.state())
        plant.step(out.forces_n)
    assert out.cmd_id == 1 and out.phase == "cruise"
    ctrl.command(MotionCmd(cmd_id=2, direction="right", velocity="low"))
    out = ctrl.step(plant.state())
    assert out.cmd_id == 2 and out.phase == "accelerate"


# -- allocation ---------------------------------------------------------------------------------


def test_allocation_round_trip_when_feasible(vehicle: VehicleParams) -> None:
    alloc = Allocator(vehicle)
    rng = np.random.default_rng(1)
    for _ in range(200):
        tau = rng.uniform(-1, 1, 6) * np.array([40, 40, 40, 3, 3, 10])
        f, scale = alloc.allocate(tau)
        if scale == 1.0:
            np.testing.assert_allclose(alloc.wrench(f), tau, atol=1e-9)


def test_saturation_keeps_the_wrench_direction(vehicle: VehicleParams) -> None:
    alloc = Allocator(vehicle)
    rng = np.random.default_rng(2)
    n_saturated = 0
    for _ in range(200):
        tau = rng.uniform(-1, 1, 6) * np.array([400, 400, 300, 20, 20, 80])
        f, scale = alloc.allocate(tau)
        assert f.max() <= vehicle.thrust_max_n + 1e-9 and f.min() >= vehicle.thrust_min_n - 1e-9
        if scale < 1.0:
            n_saturated += 1
            w = alloc.wrench(f)
            cos = w @ tau / (np.linalg.norm(w) * np.linalg.norm(tau))
            assert cos == pytest.approx(1.0, abs=1e-9)
            np.testing.assert_allclose(w, scale * tau, atol=1e-9)
            assert any(np.isclose(f, vehicle.thrust_max_n)) or any(np.isclose(f, vehicle.thrust_min_n))
    assert n_saturated > 100


def test_allocation_of_non_finite_wrench_is_zero(vehicle: VehicleParams) -> None:
    f, scale = Allocator(vehicle).allocate(np.array([np.nan, 0, 0, 0, 0, 0]))
    assert not f.any() and scale == 0.0


# -- drag estimation ------------------------------------------------------------------------------


@pytest.mark.parametrize("truth_factor", [2.0, 0.5])
def test_drag_estimate_converges_and_helps(vehicle: VehicleParams, truth_factor: float) -> None:
    result = {}
    for estimate in (True, False):
        ctrl = MotionController(vehicle, ControllerSettings(drag_estimation=estimate))
        plant = Plant(vehicle, drag_scale=truth_factor)
        errors = []
        for i in range(6):
            tr = run_command(
                ctrl,
                plant,
                MotionCmd(cmd_id=i, direction="forward" if i % 2 == 0 else "backward", velocity="medium"),
            )
            errors.append(tr["out"].tracking_error)
        result[estimate] = (ctrl.drag.estimate[0], float(np.mean(errors[2:])))
    truth = plant.quad[0]
    est, rms_on = result[True]
    assert abs(est - truth) / truth < 0.15, (est, truth)
    assert rms_on < result[False][1], result


def test_drag_estimator_ignores_low_speed_and_stays_bounded(vehicle: VehicleParams) -> None:
    est = DragEstimator(vehicle, bounds=(0.5, 2.0))
    nominal = est.nominal.copy()
    # slow motion with a wildly wrong force: below the speed threshold, nothing changes
    est.update(np.array([0.05, 0, 0]), np.array([0.05, 0, 0]), np.array([500.0, 0, 0]), 0.02)
    np.testing.assert_array_equal(est.estimate, nominal)
    # fast motion with an absurd force: bounded at 2x nominal
    for _ in range(50):
        est.update(np.array([0.5, 0, 0]), np.array([0.5, 0, 0]), np.array([5000.0, 0, 0]), 0.02)
    assert est.estimate[0] == pytest.approx(2.0 * nominal[0])
    est.update(np.array([np.nan, 0, 0]), np.array([0.5, 0, 0]), np.array([1.0, 0, 0]), 0.02)
    assert np.all(np.isfinite(est.estimate))


# -- solver failure --------------------------------------------------------------------------------


class FailingMpc(PlanarMpc):
    """The real problem, but every solve raises as CasADi does on an evaluation error."""

    def _solve_sqp(self, x0, p):  # type: ignore[no-untyped-def]
        raise RuntimeError("Error in Function::call for 'mpc'")


def test_solver_failure_falls_back_and_is_counted(vehicle: VehicleParams) -> None:
    ctrl = MotionController(vehicle)
    plant = Plant(vehicle)
    ctrl.command(MotionCmd(cmd_id=1, direction="forward", velocity="medium"))
    for _ in range(5):
        plant.step(ctrl.step(plant.state()).forces_n)
    ctrl.mpc = FailingMpc(vehicle)
    sources = []
    for _ in range(45):
        out = ctrl.step(plant.state())
        assert all(math.isfinite(f) for f in out.forces_n)
        sources.append(out.source)
        plant.step(out.forces_n)
    assert ctrl.solver_failures == 45
    # the first failures replay the last good plan (source mpc), then the PID takes over
    assert sources[0] == "mpc" and sources[-1] == "pid"
    assert plant.x[0] > 0.25  # the profile's 0.325 m still mostly covered under the fallback
