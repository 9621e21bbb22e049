"""A small numpy plant for the MPC tests: shared.vehicle.planar_accel + heave, thruster lag, current.

Not the project simulator: surge/sway/yaw from the shared model (so the controller's model is
exact up to what is varied here: quadratic-drag scale, thruster lag, a constant water current),
heave as a 1-DOF mass-damper with net weight, roll and pitch held at zero.
"""

from __future__ import annotations

import math

import numpy as np

from shared.messages import NavState
from shared.vehicle import VehicleParams, planar_accel


class Plant:
    def __init__(
        self,
        vehicle: VehicleParams,
        dt_s: float = 0.02,
        substeps: int = 4,
        drag_scale: float = 1.0,
        current_ned_mps: tuple[float, float] = (0.0, 0.0),
        depth_m: float = 1.5,
        lag: bool = True,
    ) -> None:
        self.v = vehicle
        self.dt_s = dt_s
        self.substeps = substeps
        self.mass = vehicle.planar_mass()
        lin, quad = vehicle.planar_damping()
        self.lin = lin
        self.quad = tuple(q * drag_scale for q in quad)
        self.B = vehicle.allocation_matrix()
        self.tc = vehicle.thruster_time_constant_s if lag else 0.0
        self.current = np.array(current_ned_mps, float)
        self.x = np.zeros(3)  # x, y, yaw
        self.nu = np.zeros(3)  # u, v, r (over ground)
        self.z, self.w = depth_m, 0.0
        self.f = np.zeros(vehicle.n_thrusters)
        self.seq = 0
        self.acc = np.zeros(3)
        self.max_abs_force = 0.0
        self.heave_mass = vehicle.mass_kg + vehicle.added_mass[2]

    def state(self) -> NavState:
        return NavState(
            stamp_ns=self.seq * int(round(self.dt_s * 1e9)),
            seq=self.seq,
            position_ned_m=(float(self.x[0]), float(self.x[1]), float(self.z)),
            euler_rad=(0.0, 0.0, float((self.x[2] + math.pi) % (2 * math.pi) - math.pi)),
            velocity_body_mps=(float(self.nu[0]), float(self.nu[1]), float(self.w)),
            angular_velocity_body_radps=(0.0, 0.0, float(self.nu[2])),
            acceleration_body_mps2=(float(self.acc[0]), float(self.acc[1]), 0.0),
            angular_acceleration_body_radps2=(0.0, 0.0, float(self.acc[2])),
            depth_m=float(self.z),
        )

    def step(self, forces: tuple[float, ...] | np.ndarray) -> NavState:
        cmd = np.asarray(forces, float)
        assert cmd.shape == self.f.shape and np.all(np.isfinite(cmd))
        self.max_abs_force = max(self.max_abs_force, float(np.max(cmd)), float(-np.min(cmd) * 51.5 / 40.2))
        h = self.dt_s / self.substeps
        nu0 = self.nu.copy()
        for _ in range(self.substeps):
            self.f = cmd + (self.f - cmd) * (math.exp(-h / self.tc) if self.tc > 0 else 0.0)
            tau = self.B @ self.f
            yaw = self.x[2]
            c, s = math.cos(yaw), math.sin(yaw)
            cb = np.array(
                [c * self.current[0] + s * self.current[1], -s * self.current[0] + c * self.current[1]]
            )
            ur, vr = self.nu[0] - cb[0], self.nu[1] - cb[1]
            du, dv, dr = planar_accel(
                ur, vr, self.nu[2], tau[0], tau[1], tau[5], self.mass, self.lin, self.quad
            )
            self.nu = self.nu + h * np.array([du, dv, dr])
            self.x = self.x + h * np.array(
                [c * self.nu[0] - s * self.nu[1], s * self.nu[0] + c * self.nu[1], self.nu[2]]
            )
            net_down = self.v.weight_n - self.v.buoyancy_n
            dw = (
                tau[2]
                + net_down
                - (self.v.linear_damping[2] + self.v.quadratic_damping[2] * abs(self.w)) * self.w
            )
            self.w += h * dw / self.heave_mass
            self.z += h * self.w
        self.acc = (self.nu - nu0) / self.dt_s
        self.seq += 1
        return self.state()


def run_command(ctrl, plant: Plant, cmd, max_steps: int = 400) -> dict:  # type: ignore[no-untyped-def]
    """Drive `ctrl` (a MotionController) on `plant` through one command until done; returns a trace."""
    nav = plant.state()
    start = nav
    ctrl.command(cmd)
    trace: dict = {"t": [], "v": [], "r": [], "ref": [], "forces": [], "phase": [], "out": None}
    for _ in range(max_steps):
        out = ctrl.step(nav)
        trace["t"].append(nav.stamp_ns / 1e9)
        trace["v"].append(nav.velocity_body_mps[0])
        trace["r"].append(nav.angular_velocity_body_radps[2])
        trace["ref"].append(out.ref_rate)
        trace["forces"].append(out.forces_n)
        trace["phase"].append(out.phase)
        trace["out"] = out
        nav = plant.step(out.forces_n)
        if out.done:
            break
    c0, s0 = math.cos(start.euler_rad[2]), math.sin(start.euler_rad[2])
    dx = nav.position_ned_m[0] - start.position_ned_m[0]
    dy = nav.position_ned_m[1] - start.position_ned_m[1]
    trace["distance_m"] = c0 * dx + s0 * dy
    trace["lateral_m"] = -s0 * dx + c0 * dy
    trace["angle_rad"] = (nav.euler_rad[2] - start.euler_rad[2] + math.pi) % (2 * math.pi) - math.pi
    trace["offset_m"] = math.hypot(dx, dy)
    trace["final"] = nav
    return trace
