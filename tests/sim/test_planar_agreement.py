"""The simulator's 6-DOF dynamics and the MPC's planar model agree on the plane (stated tolerances).

What is shared is the vehicle file and `shared.vehicle.planar_accel` (the MPC's CasADi model is
built from it); the simulator integrates its own 6-DOF Fossen model (services/sim/dynamics.py).
These tests show what that sharing is worth:

1. On the plane (level, w = p = q = 0, neutral, CG at the origin) the 6-DOF derivative of
   (u, v, r) *is* `planar_accel`, to 1e-9 relative, and the plane is invariant (w' = p' = q' = 0).
2. With the thruster lag off, the MPC's own integrator (`PlanarMpc._F`: RK4 at the 20 ms control
   period, smooth |.|) predicts the simulator's next state (RK4 at 5 ms, depth/attitude autopilot
   on, the real, slightly heavy vehicle) to <= 1e-6 m and rad, <= 1e-5 m/s and rad/s, one step
   and over the MPC's whole 20-step horizon.
3. With the vehicle's 50 ms thruster lag (which the MPC does not model) the one-step gap grows to
   centimetres per second on a fast-changing wrench, and given the lagged wrench the simulator
   really applied it shrinks back below 1e-3: the lag is the difference, nothing else.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from services.mpc.model import PLANAR_ROWS, PlanarMpc
from services.sim.dynamics import N_RIGID, Dynamics
from services.sim.simulator import SimState, Simulator
from shared.vehicle import VehicleParams, load_vehicle, planar_accel
from tests.sim.test_dynamics import OPEN

VP = load_vehicle("bluerov2_heavy")
NO_LAG = dataclasses.replace(VP, thruster_time_constant_s=0.0)
STEPS = 400  # 8 s
HORIZON = 20


def planar(st: SimState) -> np.ndarray:
    """[x, y, psi, u, v, r]: the MPC's state (start frame = NED at yaw 0 from the origin)."""
    (x, y, _), (_, _, psi) = st.position_m, st.euler_rad
    (u, v, _), (_, _, r) = st.velocity_body_mps, st.angular_velocity_body_radps
    return np.array([x, y, psi, u, v, r])


def wrench(k: int) -> np.ndarray:
    """A planar wrench (X N, Y N, N N m) that keeps changing: surge, sway and yaw together."""
    t = k * 0.02
    return np.array([40 * math.sin(0.7 * t) + 10, 15 * math.cos(0.5 * t), 3 * math.sin(1.3 * t)])


def forces(vp: VehicleParams, tau3: np.ndarray) -> np.ndarray:
    tau6 = np.zeros(6)
    tau6[PLANAR_ROWS] = tau3
    return np.linalg.pinv(vp.allocation_matrix()) @ tau6


def wrap(e: np.ndarray) -> np.ndarray:
    e = e.copy()
    e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
    return e


def test_on_the_plane_the_6dof_derivative_is_planar_accel() -> None:
    vp = dataclasses.replace(VP, volume_m3=VP.mass_kg / VP.water_density_kgpm3)  # neutral: no sinking
    assert vp.cog_m == (0.0, 0.0, 0.0)
    dyn = Dynamics(vp)
    lin, quad = vp.planar_damping()
    rng = np.random.default_rng(7)
    for _ in range(50):
        u, v, r = rng.uniform(-1.0, 1.0), rng.uniform(-0.6, 0.6), rng.uniform(-1.5, 1.5)
        tau3 = rng.uniform([-60, -40, -8], [60, 40, 8])
        x = dyn.initial_state((0.0, 0.0, 2.0), rng.uniform(-math.pi, math.pi))
        x[7:13] = (u, v, 0.0, 0.0, 0.0, r)
        x[N_RIGID:] = forces(vp, tau3)  # the thrusters already at their command (the lag state)
        dx = dyn.deriv(x, x[N_RIGID:], np.zeros(3))
        want = planar_accel(u, v, r, *tau3, vp.planar_mass(), lin, quad)
        np.testing.assert_allclose(dx[[7, 8, 12]], want, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(dx[[9, 10, 11]], 0.0, atol=1e-9)  # w', p', q': the plane is invariant


def test_the_mpc_model_predicts_the_simulator_on_the_plane() -> None:
    sim = Simulator(NO_LAG, autopilot=True)
    sim.reset(OPEN)
    mpc = PlanarMpc(NO_LAG)
    drag = np.array(NO_LAG.planar_damping()[1])
    xs, taus, one_step = [planar(sim.state())], [], []
    for k in range(STEPS):
        tau = wrench(k)
        st = sim.step(forces(NO_LAG, tau))
        pred = np.asarray(mpc._F(xs[-1], tau, drag)).ravel()
        xs.append(planar(st))
        taus.append(tau)
        one_step.append(np.abs(wrap(pred - xs[-1])))
    err = np.max(one_step, axis=0)
    assert np.all(err[:3] <= 1e-6), err  # x, y (m), psi (rad)
    assert np.all(err[3:] <= 1e-5), err  # u, v (m/s), r (rad/s)
    assert abs(sim.state().euler_rad[0]) < 1e-6 and abs(sim.state().euler_rad[1]) < 1e-6  # it stayed level
    for s0 in range(0, STEPS - HORIZON, HORIZON):  # open loop over the MPC's horizon
        x = xs[s0]
        for j in range(HORIZON):
            x = np.asarray(mpc._F(x, taus[s0 + j], drag)).ravel()
        assert np.all(np.abs(wrap(x - xs[s0 + HORIZON])) <= 1e-5), (s0, x - xs[s0 + HORIZON])


def test_with_thruster_lag_the_gap_is_the_lag() -> None:
    sim = Simulator(VP, autopilot=True)
    sim.reset(OPEN)
    mpc = PlanarMpc(VP)
    drag = np.array(VP.planar_damping()[1])
    b_planar = VP.allocation_matrix()[PLANAR_ROWS]
    commanded, applied = [], []
    st = sim.state()
    for k in range(STEPS):
        tau = wrench(k)
        x0, tau_before = planar(st), b_planar @ np.array(st.thruster_forces_n)
        st = sim.step(forces(VP, tau))
        x1, tau_after = planar(st), b_planar @ np.array(st.thruster_forces_n)
        commanded.append(np.abs(wrap(np.asarray(mpc._F(x0, tau, drag)).ravel() - x1)))
        lagged = 0.5 * (tau_before + tau_after)  # what the lagging thrusters delivered over the step
        applied.append(np.abs(wrap(np.asarray(mpc._F(x0, lagged, drag)).ravel() - x1)))
    gap_commanded, gap_applied = np.max(commanded, axis=0), np.max(applied, axis=0)
    assert np.max(gap_commanded[3:]) > 1e-3  # the MPC's model knows no lag ...
    assert np.max(gap_commanded[3:]) == pytest.approx(0.012, abs=0.006)  # ... ~1 cm/s a step on this wrench
    assert np.all(gap_applied[3:] <= 1e-3), gap_applied  # ... and the lag is all that differs
    assert np.all(gap_applied[:3] <= 1e-4), gap_applied
