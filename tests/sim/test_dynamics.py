"""Physics of the 6-DOF model against analytic values of the BlueROV2 Heavy parameter set."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from services.sim.dynamics import N_RIGID, Dynamics, euler_to_quat, quat_to_euler
from services.sim.simulator import Simulator
from shared.scenario import Scenario, Start, Tank, Water
from shared.vehicle import load_vehicle

VP = load_vehicle("bluerov2_heavy")
B = VP.allocation_matrix()
B_PINV = np.linalg.pinv(B)
OPEN = Scenario(
    name="open",
    tank=Tank(x_min_m=-100, x_max_m=100, y_min_m=-100, y_max_m=100, floor_depth_m=50.0, open_water=True),
    start=Start(position_m=(0.0, 0.0, 10.0), yaw_rad=0.0),
)


def wrench_forces(x: float = 0.0, y: float = 0.0, n: float = 0.0) -> np.ndarray:
    """Per-thruster forces giving exactly the wrench (X, Y, 0, 0, 0, N)."""
    return B_PINV @ np.array([x, y, 0.0, 0.0, 0.0, n])


def neutral_vehicle():
    """The vehicle with B = W (exactly neutral) so pure-plane tests are free of sinking."""
    return dataclasses.replace(VP, volume_m3=VP.mass_kg / VP.water_density_kgpm3)


def test_fast_derivative_matches_matrix_form() -> None:
    dyn = Dynamics(dataclasses.replace(VP, cog_m=(0.01, -0.02, 0.03)))
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = rng.normal(size=N_RIGID + dyn.n)
        x[3:7] = euler_to_quat(*rng.uniform(-1, 1, 3))
        f = rng.uniform(-40, 50, dyn.n)
        cur = rng.normal(0, 0.3, 3)
        np.testing.assert_allclose(
            dyn.deriv(x, f, cur), dyn.deriv_reference(x, f, cur), rtol=1e-10, atol=1e-10
        )


def test_euler_quaternion_round_trip() -> None:
    for rpy in [(0.1, -0.2, 0.3), (0.0, 0.0, -3.0), (-0.5, 0.4, 2.5)]:
        np.testing.assert_allclose(quat_to_euler(euler_to_quat(*rpy)), rpy, atol=1e-12)


def test_settles_upright_from_a_roll_and_pitch() -> None:
    """Restoring moment (CB 1 cm above CG) rights the vehicle with no thrust at all."""
    sim = Simulator(VP, autopilot=False)
    sim.reset(OPEN)
    sim.x[3:7] = euler_to_quat(0.4, -0.3, 0.0)
    for _ in range(1500):  # 30 s
        st = sim.step(np.zeros(8))
    roll, pitch, _ = st.euler_rad
    assert abs(roll) < 0.02 and abs(pitch) < 0.02
    # Slightly heavy (W - B = 0.97 N): it sinks at the terminal speed of heave drag.
    w_ss = (-33.0 + math.sqrt(33.0**2 + 4 * 190.0 * (VP.weight_n - VP.buoyancy_n))) / (2 * 190.0)
    assert st.velocity_body_mps[2] == pytest.approx(w_ss, rel=0.02)


def test_steady_surge_speed_matches_analytic() -> None:
    """D_l u + D_q u^2 = X at steady state (X = 60 N -> 0.606 m/s)."""
    sim = Simulator(neutral_vehicle(), autopilot=False)
    sim.reset(OPEN)
    f = wrench_forces(x=60.0)
    for _ in range(1000):
        st = sim.step(f)
    u_ss = (-13.7 + math.sqrt(13.7**2 + 4 * 141.0 * 60.0)) / (2 * 141.0)
    assert st.velocity_body_mps[0] == pytest.approx(u_ss, rel=1e-3)
    assert abs(st.velocity_body_mps[1]) < 1e-3
    assert st.position_m[0] > 5.0  # forward thrust moves it north (+x at yaw 0)


def test_free_surge_decay_matches_analytic() -> None:
    """m11 u' = -(a + b|u|) u  ->  u(t) = a u0 e^{-a t/m11} / (a + b u0 (1 - e^{-a t/m11}))."""
    vp = neutral_vehicle()
    sim = Simulator(vp, autopilot=False)
    sim.reset(OPEN)
    u0 = 0.8
    sim.x[7] = u0
    m11 = vp.mass_kg + vp.added_mass[0]
    a, b = vp.linear_damping[0], vp.quadratic_damping[0]
    for k in range(1, 251):
        st = sim.step(np.zeros(8))
        t = k * 0.02
        e = math.exp(-a * t / m11)
        assert st.velocity_body_mps[0] == pytest.approx(
            a * u0 * e / (a + b * u0 * (1 - e)), rel=1e-6, abs=1e-9
        )


def test_yaw_right_with_positive_moment() -> None:
    sim = Simulator(neutral_vehicle(), autopilot=False)
    sim.reset(OPEN)
    f = wrench_forces(n=5.0)
    for _ in range(250):
        st = sim.step(f)
    assert st.angular_velocity_body_radps[2] > 0.5
    # Steady yaw rate of N_r|r| r^2 = N (N_r = 0): sqrt(5 / 1.5).
    assert st.angular_velocity_body_radps[2] == pytest.approx(math.sqrt(5.0 / 1.5), rel=1e-2)
    assert st.euler_rad[2] != 0.0


def test_thrust_saturation_and_lag() -> None:
    sim = Simulator(VP, autopilot=False)
    sim.reset(OPEN)
    st = sim.step(np.full(8, 500.0))
    # First-order lag: after one 20 ms period at tau 50 ms, 1 - e^{-0.4} of the (saturated) target.
    assert st.thruster_forces_n[0] == pytest.approx(51.5 * (1 - math.exp(-0.02 / 0.05)), rel=1e-3)
    for _ in range(100):
        st = sim.step(np.full(8, 500.0))
        assert max(st.thruster_forces_n) <= VP.thrust_max_n + 1e-12
    assert st.thruster_forces_n[0] == pytest.approx(VP.thrust_max_n, rel=1e-6)
    for _ in range(100):
        st = sim.step(np.full(8, -500.0))
        assert min(st.thruster_forces_n) >= VP.thrust_min_n - 1e-12
    assert st.thruster_forces_n[0] == pytest.approx(VP.thrust_min_n, rel=1e-6)


def test_energy_never_grows_without_input() -> None:
    dyn = Dynamics(VP)
    sim = Simulator(VP, autopilot=False)
    sim.reset(OPEN)
    sim.x[7:13] = [0.6, -0.3, 0.2, 0.8, -0.5, 1.2]
    sim.x[3:7] = euler_to_quat(0.3, 0.2, 0.0)
    e = dyn.energy_j(sim.x)
    for _ in range(1000):
        sim.step(np.zeros(8))
        e_new = dyn.energy_j(sim.x)
        assert e_new <= e + 1e-9
        e = e_new
    assert np.linalg.norm(sim.x[10:13]) < 0.05  # rotations died out


def test_current_drifts_a_passive_vehicle_with_the_water() -> None:
    scen = dataclasses.replace(OPEN, water=Water(current_mps=(0.0, 0.2, 0.0)))
    sim = Simulator(neutral_vehicle(), autopilot=False)
    sim.reset(scen)
    for _ in range(2000):
        st = sim.step(np.zeros(8))
    # After 40 s the vehicle moves with the water: velocity over ground -> the current.
    assert st.velocity_body_mps[1] == pytest.approx(0.2, abs=0.01)
    assert st.position_m[1] > 4.0


def test_autopilot_holds_depth_and_level_under_full_surge() -> None:
    sim = Simulator(VP, autopilot=True)
    sim.reset(OPEN)
    f = np.array([51.5, 51.5, -40.2, -40.2, 0, 0, 0, 0])
    for _ in range(1500):
        st = sim.step(f)
    assert abs(st.position_m[2] - 10.0) < 0.05
    assert abs(st.euler_rad[0]) < 0.05 and abs(st.euler_rad[1]) < 0.05
    assert st.velocity_body_mps[0] > 0.8
