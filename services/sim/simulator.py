"""The pure simulator: vehicle dynamics + world + judge, stepped by the caller (no I/O, no clock).

`Simulator.reset(scenario, seed)` then `step(forces_n, dt_s)` per control period; everything is
a function of (scenario, seed, command sequence), so the same inputs give a bit-identical
trajectory on any run. `step` runs compiled (services/sim/compiled.py: the same equations, to ~1e-12 m
of the numpy reference over an episode) where numba is there; `compiled=False` keeps the reference.

The optional autopilot stands in for what the vehicle's own flight controller does on a real
BlueROV2 (ArduSub's depth-hold and stabilise modes): it drives the vertical thrusters to hold the
start depth and level attitude, so a planar controller (the MPC) can own surge, sway and yaw.
Without it this vehicle sinks (W > B by ~1 N) and its 1 cm CG-CB arm cannot resist the pitch
moment of the horizontal thrusters, which sit 8.5 cm below the CG.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from services.sim import compiled as compiled_step
from services.sim.dynamics import NU, POS, QUAT, Dynamics, quat_to_euler, quat_to_rot
from services.sim.world import CollisionWorld, EpisodeJudge, GaussMarkovCurrent, Verdict
from shared.messages import NavState
from shared.scenario import Scenario
from shared.vehicle import VehicleParams

# Autopilot gains (heave mass ~32 kg, roll/pitch inertia ~0.4 kg m^2): about 1.4 rad/s in depth
# and 4 rad/s in attitude, well damped, slow against the 50 ms thruster lag.
KP_DEPTH_NPM, KD_DEPTH_NSPM = 60.0, 40.0
KP_ATT_NMPRAD, KD_ATT_NMSPRAD = 8.0, 2.0


@dataclasses.dataclass(frozen=True)
class SimState:
    """A snapshot after a step: NED position, Euler angles, body velocities and their derivatives."""

    step: int
    time_s: float
    position_m: tuple[float, float, float]
    euler_rad: tuple[float, float, float]
    velocity_body_mps: tuple[float, float, float]
    angular_velocity_body_radps: tuple[float, float, float]
    acceleration_body_mps2: tuple[float, float, float]
    angular_acceleration_body_radps2: tuple[float, float, float]
    thruster_forces_n: tuple[float, ...]
    current_ned_mps: tuple[float, float, float]
    collisions: int
    path_length_m: float

    def nav_state(self, stamp_ns: int) -> NavState:
        """The state as the vehicle's navigation reports it on `nav/state`."""
        return NavState(
            stamp_ns=stamp_ns,
            seq=self.step,
            position_ned_m=self.position_m,
            euler_rad=self.euler_rad,
            velocity_body_mps=self.velocity_body_mps,
            angular_velocity_body_radps=self.angular_velocity_body_radps,
            acceleration_body_mps2=self.acceleration_body_mps2,
            angular_acceleration_body_radps2=self.angular_acceleration_body_radps2,
            depth_m=self.position_m[2],
        )


class Simulator:
    """6-DOF vehicle in a scenario world. `step` integrates one control period with RK4 substeps."""

    def __init__(
        self,
        vehicle: VehicleParams,
        *,
        internal_dt_s: float = 0.005,
        radius_m: float = 0.3,
        half_height_m: float = 0.13,
        autopilot: bool = True,
        compiled: bool = True,
    ) -> None:
        if not 0 < internal_dt_s <= 0.01:
            raise ValueError(f"internal_dt_s must be in (0, 0.01] s, got {internal_dt_s}")
        self.vehicle = vehicle
        self.dyn = Dynamics(vehicle)
        self.internal_dt_s = internal_dt_s
        self.radius_m = radius_m
        self.half_height_m = half_height_m
        self.autopilot = autopilot
        dirs = np.array([t.direction for t in vehicle.thrusters])
        self.vertical = np.flatnonzero(np.abs(dirs[:, 2]) > 0.9)
        self._bv_pinv = np.linalg.pinv(self.dyn.B[2:5][:, self.vertical]) if len(self.vertical) else None
        self.scenario: Scenario | None = None
        # The kernel is loaded in the background and taken at the first reset or step (so every step of
        # an episode runs on the same path, whatever the timing).
        self._fast: compiled_step.CompiledStep | None = None
        self._fast_pending = compiled
        if compiled:
            compiled_step.load_in_background()

    # --- episode ---------------------------------------------------------------------------

    def reset(self, scenario: Scenario, seed: int | None = None) -> SimState:
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        st = scenario.start
        self.x = self.dyn.initial_state(st.position_m, st.yaw_rad)
        self.depth_ref_m = float(st.position_m[2])
        w = scenario.water
        self.current = GaussMarkovCurrent(
            w.current_mps, w.gauss_markov_sigma_mps, w.gauss_markov_tau_s, self.seed
        )
        self.world = CollisionWorld(scenario, self.radius_m, self.half_height_m)
        self.judge = EpisodeJudge(scenario)
        self.step_index = 0
        self.time_ns = 0
        self.time_s = 0.0
        self.path_length_m = 0.0
        self.last_command = np.zeros(self.dyn.n)
        self.last_hits: list[str] = []
        self._xdot = self.dyn.deriv(self.x, self.x[13:], self.current.value())
        self._resolve_fast()
        if self._fast is not None:
            self._fast.reset(self)
        return self.state()

    def _resolve_fast(self) -> None:
        if self._fast_pending:
            self._fast_pending = False
            kernel = compiled_step.load()
            self._fast = compiled_step.CompiledStep(kernel, self) if kernel is not None else None

    @property
    def compiled(self) -> bool:
        """Whether `step` runs the compiled kernel (else the numpy reference)."""
        self._resolve_fast()
        return self._fast is not None

    def state(self) -> SimState:
        # From Python floats (one tolist each): the same values as slicing the arrays, at a third of the cost.
        x = self.x.tolist()
        xd = self._xdot.tolist()
        cur = self.current.value().tolist()
        return SimState(
            step=self.step_index,
            time_s=self.time_s,
            position_m=(x[0], x[1], x[2]),
            euler_rad=quat_to_euler(x[3:7]),
            velocity_body_mps=(x[7], x[8], x[9]),
            angular_velocity_body_radps=(x[10], x[11], x[12]),
            acceleration_body_mps2=(xd[7], xd[8], xd[9]),
            angular_acceleration_body_radps2=(xd[10], xd[11], xd[12]),
            thruster_forces_n=tuple(x[13:]),
            current_ned_mps=(cur[0], cur[1], cur[2]),
            collisions=self.world.collisions,
            path_length_m=self.path_length_m,
        )

    @property
    def verdict(self) -> Verdict:
        return self.judge.verdict

    # --- stepping --------------------------------------------------------------------------

    def autopilot_forces(self, f_cmd: np.ndarray) -> np.ndarray:
        """Vertical-thruster forces that make the total heave force, roll and pitch moment what
        depth/attitude hold wants."""
        out = np.zeros(self.dyn.n)
        if self._bv_pinv is None:
            return out
        rot = quat_to_rot(self.x[QUAT])
        roll, pitch, _ = quat_to_euler(self.x[QUAT])
        nu = self.x[NU]
        z_dot = float(rot[2] @ nu[:3])
        fz_ned = (
            KP_DEPTH_NPM * (self.depth_ref_m - self.x[2]) - KD_DEPTH_NSPM * z_dot - (self.dyn.W - self.dyn.Bu)
        )
        want = np.array(
            [
                fz_ned / max(0.5, float(rot[2, 2])),
                -KP_ATT_NMPRAD * roll - KD_ATT_NMSPRAD * nu[3],
                -KP_ATT_NMPRAD * pitch - KD_ATT_NMSPRAD * nu[4],
            ]
        )
        have = (self.dyn.B @ f_cmd)[2:5]
        out[self.vertical] = self._bv_pinv @ (want - have)
        return out

    def step(self, forces_n: np.ndarray | tuple[float, ...], dt_s: float = 0.02) -> SimState:
        """Integrate dt_s with the commanded per-thruster forces (saturated, lagged) held."""
        if self.scenario is None:
            raise RuntimeError("reset() first")
        f_cmd = np.asarray(forces_n, dtype=float)
        if f_cmd.shape != (self.dyn.n,) or not np.all(np.isfinite(f_cmd)):
            raise ValueError(f"forces_n: expected {self.dyn.n} finite numbers")
        if not dt_s > 0:
            raise ValueError("dt_s must be > 0")
        n_sub = max(1, math.ceil(dt_s / self.internal_dt_s - 1e-9))
        if self._fast is not None:
            current = self.current.value()
            self.x = self.x.copy()  # never change an array a caller may hold
            moved = self._fast.step(self, f_cmd, current, dt_s, n_sub)
            self.last_command = self._fast.last_cmd.copy()
            self._xdot = self._fast.xdot
            return self._finish_step(dt_s, moved)
        self.last_command = self.dyn.saturate(f_cmd)
        if self.autopilot:
            f_cmd = f_cmd + self.autopilot_forces(self.dyn.saturate(f_cmd))
        f_cmd = self.dyn.saturate(f_cmd)
        current = self.current.value()
        h = dt_s / n_sub
        start = self.x[POS].copy()
        for _ in range(n_sub):
            self.x = self.dyn.rk4(self.x, f_cmd, current, h)
            self._collide()
        self._xdot = self.dyn.deriv(self.x, f_cmd, current)
        return self._finish_step(dt_s, float(np.linalg.norm(self.x[POS] - start)))

    def _finish_step(self, dt_s: float, moved_m: float) -> SimState:
        self.current.advance(dt_s)
        self.step_index += 1
        # Integer ns so sim time never drifts from step * period by float rounding.
        self.time_ns += round(dt_s * 1e9)
        self.time_s = self.time_ns / 1e9
        self.path_length_m += moved_m
        self.last_hits = self.world.take_events()
        self.judge.update(self.x[POS], self.world.collisions, self.last_hits, self.time_s)
        return self.state()

    def _collide(self) -> None:
        rot = quat_to_rot(self.x[QUAT])
        vel_ned = rot @ self.x[7:10]
        pos, vel, touched = self.world.resolve(self.x[POS], vel_ned)
        if touched:
            self.x[POS] = pos
            self.x[7:10] = rot.T @ vel

    def declare(self, mission_done: bool, answer: str) -> None:
        self.judge.declare(mission_done, answer)

    def fail(self, reason: str) -> Verdict:
        return self.judge.fail(reason)
