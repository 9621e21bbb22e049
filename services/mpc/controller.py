"""Motion controller logic (no I/O): command -> reference -> MPC or PID -> allocation -> forces.

Pieces, each usable on its own:
- `DragEstimator`: online quadratic-drag estimate per planar axis (the paper's
  D = (tau - M nu') / (nu|nu|), made usable: known linear damping and Coriolis/Munk terms removed,
  thruster lag accounted for, only samples with |nu| above a threshold, exponentially-weighted
  least squares instead of a raw ratio, bounded around the nominal value).
- `Allocator`: u = B+ tau with direction-preserving saturation (the whole wrench is scaled).
- `VerticalHold`: depth and roll/pitch PD(+I) loop; its (Z, K, M) enters the MPC's thrust bounds.
- `CascadePid`: the baseline (position/angle P outer loop, velocity PI inner loop).
- `MotionController`: one step per NavState; the command's phases and the MotionStatus figures.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Literal

import numpy as np

from services.mpc.model import NX, Backend, PlanarMpc, wrap_angle
from shared.config import ConfigError
from shared.messages import MotionCmd, MotionPhase, NavState
from shared.motion import Profile, make_profile
from shared.vehicle import VehicleParams

log = logging.getLogger("uvla.mpc.controller")

ControllerKind = Literal["mpc", "pid"]

# T200 at 16 V: 390 W at 51.5 N; electrical power grows about as |f|^1.5 (momentum theory).
POWER_COEFF_W_PER_N15 = 390.0 / 51.5**1.5

# Stage weights [x, y, psi, u, v, r] per mode (start frame); gamma on |tau|^2, delta on |drag|^2.
WEIGHTS: dict[str, np.ndarray] = {
    "surge": np.array([40.0, 40.0, 60.0, 300.0, 60.0, 20.0]),
    "yaw": np.array([40.0, 40.0, 300.0, 20.0, 20.0, 60.0]),
    "hold": np.array([200.0, 200.0, 200.0, 20.0, 20.0, 10.0]),
}
GAMMA = 2e-4
DELTA = 1e-4


@dataclasses.dataclass(frozen=True, kw_only=True)
class ControllerSettings:
    """The controller's settings; the MPC service's config nests them as `[mpc.control]`."""

    controller: ControllerKind = "mpc"  # "pid": the baseline
    dt_s: float = 0.02  # control period = the simulator's step (the stack check compares them)
    horizon_steps: int = 20  # 0.4 s look-ahead at 20 ms
    sqp_max_iter: int = 1  # 1: real-time iteration; more: iterate towards convergence
    solver: Backend = "sqp"  # "ipopt" (Opti + IPOPT) is the slower reference on the same problem
    drag_estimation: bool = True
    drag_min_speed_mps: float = 0.15
    drag_min_yaw_rate_radps: float = 0.3
    drag_forgetting: float = 0.99
    drag_bounds: tuple[float, float] = (0.25, 4.0)  # factors of the nominal coefficient
    brake_speed_mps: float = 0.01
    brake_yaw_rate_radps: float = 0.01
    brake_timeout_s: float = 5.0
    hold_duration_s: float = 1.0
    station_keep_idle: bool = True
    depth_hold_m: float | None = None  # None: hold the depth of the first state

    def __post_init__(self) -> None:
        checks = [
            ("dt_s", self.dt_s > 0),
            ("horizon_steps", self.horizon_steps >= 2),
            ("sqp_max_iter", self.sqp_max_iter >= 1),
            ("drag_min_speed_mps", self.drag_min_speed_mps > 0),
            ("drag_min_yaw_rate_radps", self.drag_min_yaw_rate_radps > 0),
            ("drag_forgetting", 0 < self.drag_forgetting <= 1),
            ("drag_bounds", 0 < self.drag_bounds[0] <= 1 <= self.drag_bounds[1]),
            ("brake_speed_mps", self.brake_speed_mps > 0),
            ("brake_yaw_rate_radps", self.brake_yaw_rate_radps > 0),
            ("brake_timeout_s", self.brake_timeout_s > 0),
            ("hold_duration_s", self.hold_duration_s > 0),
        ]
        for name, ok in checks:
            if not ok:
                raise ConfigError(f"{name}: invalid value {getattr(self, name)!r}")


# -- drag estimation ---------------------------------------------------------------------------


class DragEstimator:
    """Exponentially weighted least squares of residual force on nu|nu|, per axis (surge, sway, yaw)."""

    def __init__(
        self,
        vehicle: VehicleParams,
        min_rate: tuple[float, float, float] = (0.15, 0.15, 0.3),
        forgetting: float = 0.99,
        bounds: tuple[float, float] = (0.25, 4.0),
        prior_weight: float = 2e-3,
    ) -> None:
        self.mass = np.array(vehicle.planar_mass())
        lin, quad = vehicle.planar_damping()
        self.lin = np.array(lin)
        self.nominal = np.array(quad)
        self.min_rate = np.array(min_rate)
        self.forgetting = forgetting
        self.lo = self.nominal * bounds[0]
        self.hi = self.nominal * bounds[1]
        self._num = self.nominal * prior_weight
        self._den = np.full(3, prior_weight)
        self.estimate = self.nominal.copy()
        self.samples = np.zeros(3, dtype=int)

    def update(
        self, nu_prev: np.ndarray, nu_now: np.ndarray, tau_mean: np.ndarray, dt_s: float
    ) -> np.ndarray:
        """One interval: planar velocities (u, v, r) at both ends and the mean applied wrench (X, Y, N)."""
        if not (
            dt_s > 0
            and np.all(np.isfinite(nu_prev))
            and np.all(np.isfinite(nu_now))
            and np.all(np.isfinite(tau_mean))
        ):
            return self.estimate
        acc = (nu_now - nu_prev) / dt_s
        u, v, r = 0.5 * (nu_prev + nu_now)
        m11, m22, m33 = self.mass
        known = np.array([m22 * v * r, -m11 * u * r, -(m22 - m11) * u * v])
        nu = np.array([u, v, r])
        resid = tau_mean + known - self.mass * acc - self.lin * nu  # = D_quad * nu|nu|
        phi = nu * np.abs(nu)
        for i in range(3):
            if abs(nu[i]) < self.min_rate[i]:
                continue  # the ratio is noise-dominated at low speed
            self._num[i] = self.forgetting * self._num[i] + phi[i] * resid[i]
            self._den[i] = self.forgetting * self._den[i] + phi[i] * phi[i]
            self.samples[i] += 1
            self.estimate[i] = float(np.clip(self._num[i] / self._den[i], self.lo[i], self.hi[i]))
        return self.estimate


# -- allocation ----------------------------------------------------------------------------------


class Allocator:
    """u = B+ tau; when a thruster would exceed its bound the whole wrench is scaled (direction kept)."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.B = vehicle.allocation_matrix()
        self.pinv = np.linalg.pinv(self.B)
        self.f_min = vehicle.thrust_min_n
        self.f_max = vehicle.thrust_max_n

    def allocate(self, tau6: np.ndarray) -> tuple[np.ndarray, float]:
        """Forces (n,) and the scale applied (1.0 when feasible). Non-finite input -> zero forces."""
        tau6 = np.asarray(tau6, float)
        if not np.all(np.isfinite(tau6)):
            return np.zeros(self.B.shape[1]), 0.0
        f = self.pinv @ tau6
        scale = 1.0
        for fi in f:
            if fi > self.f_max:
                scale = min(scale, self.f_max / fi)
            elif fi < self.f_min:
                scale = min(scale, self.f_min / fi)
        return np.clip(f * scale, self.f_min, self.f_max), scale

    def wrench(self, f: np.ndarray) -> np.ndarray:
        return self.B @ np.asarray(f, float)


# -- vertical loop -------------------------------------------------------------------------------


class VerticalHold:
    """Depth PID and roll/pitch PD: (Z, K, M) in the body frame (NED: +Z pushes down)."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.kp_z, self.ki_z, self.kd_z = 150.0, 30.0, 90.0
        self.kp_rp, self.kd_rp = 15.0, 3.0
        self.z_ff = vehicle.buoyancy_n - vehicle.weight_n  # cancels the net weight
        self._iz = 0.0
        self._iz_max = 20.0

    def reset(self) -> None:
        self._iz = 0.0

    def step(self, depth_ref_m: float, nav: NavState, dt_s: float) -> np.ndarray:
        e = depth_ref_m - nav.depth_m
        self._iz = float(np.clip(self._iz + self.ki_z * e * dt_s, -self._iz_max, self._iz_max))
        w = nav.velocity_body_mps[2]
        roll, pitch, _ = nav.euler_rad
        p, q, _ = nav.angular_velocity_body_radps
        z = self.kp_z * e + self._iz - self.kd_z * w + self.z_ff
        k = -self.kp_rp * wrap_angle(roll) - self.kd_rp * p
        m = -self.kp_rp * wrap_angle(pitch) - self.kd_rp * q
        return np.array([z, k, m])


# -- PID baseline --------------------------------------------------------------------------------


class CascadePid:
    """Outer P on start-frame position/heading error -> desired body rates; inner PI on (u, v, r)."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.mass = np.array(vehicle.planar_mass())
        self.k_pos = np.array([2.0, 2.0, 3.0])  # 1/s: position and heading error -> rate
        self.k_vel = np.array([8.0, 8.0, 10.0])  # 1/s, times mass -> force
        self.k_int = np.array([4.0, 4.0, 5.0])
        self._i = np.zeros(3)
        self._i_max = np.array([40.0, 40.0, 10.0])

    def reset(self) -> None:
        self._i = np.zeros(3)

    def step(self, xs: np.ndarray, ref: np.ndarray, dt_s: float) -> np.ndarray:
        c, s = math.cos(xs[2]), math.sin(xs[2])
        ex, ey = ref[0] - xs[0], ref[1] - xs[1]
        e_body = np.array([c * ex + s * ey, -s * ex + c * ey, ref[2] - xs[2]])
        rate_des = ref[3:6] + self.k_pos * e_body
        e_rate = rate_des - xs[3:6]
        self._i = np.clip(self._i + self.k_int * self.mass * e_rate * dt_s, -self._i_max, self._i_max)
        return self.k_vel * self.mass * e_rate + self._i


# -- the controller ------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class StepOutput:
    forces_n: tuple[float, ...]
    source: str
    cmd_id: int
    phase: MotionPhase
    done: bool
    residual_speed_mps: float
    residual_yaw_rate_radps: float
    tracking_error: float
    energy_j: float
    reason: str = ""
    solve_s: float = 0.0
    solve_cpu_s: float = 0.0
    solver_ok: bool = True
    scale: float = 1.0
    ref_rate: float = 0.0  # the reference v or r this step (for plots and tests)
    ref_travel: float = 0.0


@dataclasses.dataclass
class _Segment:
    """What the controller is doing: one command (or station keeping) in its own start frame."""

    cmd_id: int
    profile: Profile
    t0_s: float
    origin: tuple[float, float, float]  # x, y, yaw at the start
    pending: bool = True  # starts at the next state
    braking_since_s: float | None = None
    done: bool = False
    reason: str = ""
    sq_err: float = 0.0
    n_err: int = 0
    energy_j: float = 0.0
    psi_s: float = 0.0
    last_yaw: float = 0.0
    station: bool = False  # station keeping after the command finished (origin = where it stopped)


class MotionController:
    """One `step(nav)` per NavState -> forces + status. `command()` pre-empts whatever runs."""

    def __init__(self, vehicle: VehicleParams, settings: ControllerSettings | None = None) -> None:
        self.vehicle = vehicle
        self.s = settings or ControllerSettings()
        self.kind: ControllerKind = self.s.controller
        self.allocator = Allocator(vehicle)
        self.vertical = VerticalHold(vehicle)
        self.pid = CascadePid(vehicle)
        self.drag = DragEstimator(
            vehicle,
            min_rate=(self.s.drag_min_speed_mps, self.s.drag_min_speed_mps, self.s.drag_min_yaw_rate_radps),
            forgetting=self.s.drag_forgetting,
            bounds=self.s.drag_bounds,
        )
        self.mpc = (
            PlanarMpc(vehicle, self.s.horizon_steps, self.s.dt_s, self.s.solver, self.s.sqp_max_iter)
            if self.kind == "mpc"
            else None
        )
        self.seg: _Segment | None = None
        self.depth_ref_m = self.s.depth_hold_m
        self.solver_failures = 0
        self.solves = 0
        self.saturations = 0
        self._prev_nav: NavState | None = None
        self._prev_t_s = 0.0
        self._tau_cmd = np.zeros(3)  # planar wrench commanded for the interval now running
        self._tau_act = np.zeros(3)  # thruster-lagged estimate of the wrench actually applied
        self._fallback_plan: np.ndarray | None = None
        self._fallback_idx = 0
        self._fail_streak = 0

    # -- commands
    def command(self, cmd: MotionCmd) -> None:
        """Accept a command; it starts on the next state (its t = 0 is that state's stamp)."""
        profile = make_profile(cmd.direction, cmd.velocity)
        self.seg = _Segment(cmd_id=cmd.cmd_id, profile=profile, t0_s=0.0, origin=(0.0, 0.0, 0.0))

    def abort(self, reason: str) -> None:
        """Drop the running command (watchdog): the next state starts idle from scratch."""
        self.seg = None
        self._prev_nav = None
        self.pid.reset()
        self.vertical.reset()
        if self.mpc is not None:
            self.mpc.reset()
        log.warning("command aborted", extra={"reason": reason})

    # -- helpers
    def _start_segment(self, seg: _Segment, nav: NavState, t_s: float) -> None:
        x, y, _ = nav.position_ned_m
        yaw = nav.euler_rad[2]
        seg.t0_s, seg.origin, seg.pending = t_s, (x, y, yaw), False
        seg.psi_s, seg.last_yaw = 0.0, yaw
        self.pid.reset()
        if self.mpc is not None:
            self.mpc.reset()
        self._fallback_plan = None

    def _start_frame_state(self, seg: _Segment, nav: NavState) -> np.ndarray:
        x0, y0, yaw0 = seg.origin
        dx, dy = nav.position_ned_m[0] - x0, nav.position_ned_m[1] - y0
        c, s = math.cos(yaw0), math.sin(yaw0)
        yaw = nav.euler_rad[2]
        seg.psi_s += wrap_angle(yaw - seg.last_yaw)  # unwrapped heading relative to the start
        seg.last_yaw = yaw
        u, v, _ = nav.velocity_body_mps
        r = nav.angular_velocity_body_radps[2]
        return np.array([c * dx + s * dy, -s * dx + c * dy, seg.psi_s, u, v, r])

    def _reference(self, prof: Profile, t_s: float, n: int) -> np.ndarray:
        ref = np.zeros((n + 1, NX))
        for j in range(n + 1):
            tj = t_s + j * self.s.dt_s
            if prof.axis == "surge":
                ref[j, 0], ref[j, 3] = prof.travel(tj), prof.rate(tj)
            elif prof.axis == "yaw":
                ref[j, 2], ref[j, 5] = prof.travel(tj), prof.rate(tj)
        return ref

    def _time(self, nav: NavState) -> float:
        t = nav.stamp_ns / 1e9
        if self._prev_nav is not None and t <= self._prev_t_s:
            t = self._prev_t_s + self.s.dt_s  # a source that does not stamp: count steps instead
        return t

    # -- the step
    def step(self, nav: NavState) -> StepOutput:
        t_s = self._time(nav)
        dt_s = self.s.dt_s if self._prev_nav is None else float(np.clip(t_s - self._prev_t_s, 1e-3, 0.2))
        if self.depth_ref_m is None:
            self.depth_ref_m = nav.depth_m
        nu_now = np.array(
            [nav.velocity_body_mps[0], nav.velocity_body_mps[1], nav.angular_velocity_body_radps[2]]
        )
        if self._prev_nav is not None:
            tc = self.vehicle.thruster_time_constant_s
            a = math.exp(-dt_s / tc) if tc > 0 else 0.0
            mean_frac = (tc / dt_s) * (1.0 - a) if tc > 0 else 0.0
            tau_mean = self._tau_cmd + (self._tau_act - self._tau_cmd) * mean_frac
            self._tau_act = self._tau_cmd + (self._tau_act - self._tau_cmd) * a
            if self.s.drag_estimation:
                p = self._prev_nav
                nu_prev = np.array(
                    [p.velocity_body_mps[0], p.velocity_body_mps[1], p.angular_velocity_body_radps[2]]
                )
                self.drag.update(nu_prev, nu_now, tau_mean, dt_s)
        self._prev_nav, self._prev_t_s = nav, t_s
        speed = math.hypot(nu_now[0], nu_now[1])
        yaw_rate = abs(nu_now[2])

        seg = self.seg
        if seg is None:
            self._tau_cmd = np.zeros(3)
            n = self.allocator.B.shape[1]
            return StepOutput(
                forces_n=(0.0,) * n,
                source=self.kind,
                cmd_id=-1,
                phase="idle",
                done=False,
                residual_speed_mps=speed,
                residual_yaw_rate_radps=yaw_rate,
                tracking_error=0.0,
                energy_j=0.0,
            )
        if seg.pending:
            self._start_segment(seg, nav, t_s)
        t = round(t_s - seg.t0_s, 9)  # stamps are ns: no float drift across phase boundaries
        prof = seg.profile
        xs = self._start_frame_state(seg, nav)

        # phase bookkeeping
        phase: MotionPhase
        if seg.done:
            phase = "idle"
        elif prof.axis == "none":
            phase = "holding"
            if t >= self.s.hold_duration_s - 1e-9:
                seg.done, phase = True, "idle"
        elif t < 1.0 - 1e-9:
            phase = prof.phase(t)
        else:
            phase = "braking"
            if seg.braking_since_s is None:
                seg.braking_since_s = t
            if speed < self.s.brake_speed_mps and yaw_rate < self.s.brake_yaw_rate_radps:
                seg.done, phase = True, "idle"
            elif t - seg.braking_since_s > self.s.brake_timeout_s:
                seg.done, phase, seg.reason = True, "idle", "braking timed out above the stop thresholds"
        done_now = seg.done

        # tracking error of this command (m/s for translation, rad for rotation, m for hold)
        if not done_now:
            if prof.axis == "surge":
                err = xs[3] - prof.rate(t)
            elif prof.axis == "yaw":
                err = xs[2] - prof.travel(t)
            else:
                err = math.hypot(xs[0], xs[1])
            seg.sq_err += err * err
            seg.n_err += 1
        rms = math.sqrt(seg.sq_err / seg.n_err) if seg.n_err else 0.0

        if done_now and not self.s.station_keep_idle:
            forces = np.zeros(self.allocator.B.shape[1])
            self._tau_cmd = np.zeros(3)
            return self._output(seg, forces, self.kind, phase, speed, yaw_rate, rms, 0.0, True, 1.0, prof, t)

        # station keeping after a finished motion holds where the vehicle stopped
        if done_now and prof.axis != "none" and not seg.station:
            hold = _Segment(
                cmd_id=seg.cmd_id,
                profile=make_profile("hold", "low"),
                t0_s=t_s,
                origin=(0.0, 0.0, 0.0),
                done=True,
                reason=seg.reason,
                sq_err=seg.sq_err,
                n_err=seg.n_err,
                energy_j=seg.energy_j,
                station=True,
            )
            self._start_segment(hold, nav, t_s)
            self.seg = seg = hold
            prof = seg.profile
            t = 0.0
            xs = self._start_frame_state(seg, nav)

        tau_v = self.vertical.step(self.depth_ref_m, nav, dt_s)
        mode = prof.axis if prof.axis != "none" else "hold"
        ref = self._reference(prof, t, self.s.horizon_steps)
        solve_s, solve_cpu_s, ok = 0.0, 0.0, True
        source: str = self.kind
        if self.mpc is not None:
            drag = self.drag.estimate if self.s.drag_estimation else self.drag.nominal
            res = self.mpc.solve(xs, ref, WEIGHTS[mode], GAMMA, DELTA, drag)
            self.solves += 1
            solve_s, solve_cpu_s, ok = res.solve_s, res.cpu_s, res.ok
            if ok:
                self._fail_streak = 0
                tau_h = res.tau
                self._fallback_plan, self._fallback_idx = res.plan_tau, 1
            else:
                self.solver_failures += 1
                self._fail_streak += 1
                if self._fail_streak == 1:  # once per streak: a failing solver would flood the log at 50 Hz
                    log.warning("solver failed; falling back", extra={"status": res.status})
                if self._fallback_plan is not None and self._fallback_idx < len(self._fallback_plan):
                    tau_h = self._fallback_plan[self._fallback_idx]
                    self._fallback_idx += 1
                else:
                    tau_h = self.pid.step(xs, ref[0], dt_s)
                    source = "pid"
        else:
            tau_h = self.pid.step(xs, ref[0], dt_s)
        if phase == "braking":
            source = "brake"
        tau6 = np.array([tau_h[0], tau_h[1], tau_v[0], tau_v[1], tau_v[2], tau_h[2]])
        forces, scale = self.allocator.allocate(tau6)
        if scale < 1.0:
            self.saturations += 1
        w = self.allocator.wrench(forces)
        self._tau_cmd = np.array([w[0], w[1], w[5]])
        seg.energy_j += float(np.sum(POWER_COEFF_W_PER_N15 * np.abs(forces) ** 1.5)) * dt_s
        out = self._output(seg, forces, source, phase, speed, yaw_rate, rms, solve_s, ok, scale, prof, t)
        return dataclasses.replace(out, solve_cpu_s=solve_cpu_s)

    def _output(
        self,
        seg: _Segment,
        forces: np.ndarray,
        source: str,
        phase: MotionPhase,
        speed: float,
        yaw_rate: float,
        rms: float,
        solve_s: float,
        ok: bool,
        scale: float,
        prof: Profile,
        t: float,
    ) -> StepOutput:
        return StepOutput(
            forces_n=tuple(float(f) for f in forces),
            source=source,
            cmd_id=seg.cmd_id,
            phase=phase,
            done=seg.done,
            residual_speed_mps=speed,
            residual_yaw_rate_radps=yaw_rate,
            tracking_error=rms,
            energy_j=seg.energy_j,
            reason=seg.reason,
            solve_s=solve_s,
            solver_ok=ok,
            scale=scale,
            ref_rate=prof.rate(t),
            ref_travel=prof.travel(t),
        )
