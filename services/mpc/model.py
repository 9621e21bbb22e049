"""The planar optimal-control problem, built once in CasADi from shared.vehicle's model; no I/O.

State x = [x, y, psi, u, v, r] in the command's start frame (position rotated by the start
heading, heading relative to it). Decision inputs are the horizontal thrusters' forces f_h with
their bounds from the vehicle file as simple bounds, plus one equality per stage that keeps f_h
in the row space of the planar allocation (n . f_h = 0, n the null vector): then f_h is exactly
what u = B+ tau* gives for the planar wrench tau* = B_h f_h, so the bounds the MPC respects are
the bounds the allocator meets (an active-set QP cycled on the equivalent 8 general rows on tau).
Dynamics are `shared.vehicle.planar_accel` with the quadratic drag as a parameter, so the online
estimate enters the model each step; RK4 at the control period. The simulator does not run these
lines: its 6-DOF model (services/sim/dynamics.py) reduces to them on the plane, and
tests/sim/test_planar_agreement.py shows this integrator predicts the simulator's step to 1e-5
with the thruster lag off (the lag, 50 ms on the T200, is what the MPC does not model).

Cost per stage (the paper's Eq. 3; the mode chooses the weights and the reference):
  sum_i q_i (x_i - ref_i)^2 + gamma |tau|^2 + delta |D_quad nu|nu||^2, terminal weight on the state.

Two back ends over the same problem: `sqp` (sqpmethod + qrqp with a Gauss-Newton Hessian,
warm-started, RTI-style when max_iter = 1) and `ipopt` (Opti + IPOPT, for the benchmark). The `sqp`
solver runs as CasADi-generated C where it is built (services/mpc/codegen.py: same numbers, ~3/4 of
the time), else as the plugin; `codegen=False` keeps the plugin.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any, Literal

import casadi as ca
import numpy as np

from services.mpc import codegen as codegen_mod
from shared.vehicle import VehicleParams, planar_accel

Sym = Any  # a CasADi SX or MX expression (its stubs cannot type the mix of the two)
NX, NU = 6, 3  # state; planar wrench (X, Y, N)
Backend = Literal["sqp", "ipopt"]
PLANAR_ROWS = [0, 1, 5]


def smooth_abs(x: ca.SX) -> ca.SX:
    return ca.sqrt(x * x + 1e-6)


@dataclasses.dataclass(frozen=True, kw_only=True)
class SolveResult:
    tau: np.ndarray  # (3,) first planar wrench of the plan
    ok: bool
    status: str
    solve_s: float  # wall time of the solver call
    cpu_s: float  # this thread's CPU time in it (what a contended machine does not inflate)
    plan_tau: np.ndarray  # (N, 3)


def horizontal_thrusters(vehicle: VehicleParams) -> list[int]:
    return [i for i, t in enumerate(vehicle.thrusters) if abs(t.direction[2]) < 1e-6]


class PlanarMpc:
    """Receding-horizon solver; `solve()` returns the first wrench of the plan and keeps a warm start."""

    def __init__(
        self,
        vehicle: VehicleParams,
        horizon_steps: int = 20,
        dt_s: float = 0.02,
        backend: Backend = "sqp",
        max_iter: int = 1,
        terminal_factor: float = 5.0,
        thrust_margin: float = 0.98,
        codegen: bool = True,
    ) -> None:
        if horizon_steps < 2:
            raise ValueError("horizon_steps must be >= 2")
        self.n = horizon_steps
        self.dt_s = dt_s
        self.backend = backend
        self.vehicle = vehicle
        self.mass = vehicle.planar_mass()
        self.lin, self.quad_nominal = vehicle.planar_damping()
        self.hidx = horizontal_thrusters(vehicle)
        self.nf = len(self.hidx)
        self.b_h = vehicle.allocation_matrix()[np.ix_(PLANAR_ROWS, self.hidx)]  # 3 x nf
        if np.linalg.matrix_rank(self.b_h) < 3:
            raise ValueError("the horizontal thrusters cannot produce every planar wrench")
        _, _, vt = np.linalg.svd(self.b_h)
        self.null = vt[3:]  # (nf - 3) x nf: directions of f_h that produce no planar wrench
        self.f_min = vehicle.thrust_min_n * thrust_margin
        self.f_max = vehicle.thrust_max_n * thrust_margin
        # parameters: ref (6 x N+1), q (6), gamma, delta, drag (3)
        self.np_ = NX * (self.n + 1) + NX + 2 + 3
        self._F = self._integrator()
        self._compiled: ca.Function | None = None
        if backend == "sqp":
            self._build_sqp(terminal_factor, max_iter)
            self.codegen_key = codegen_mod.problem_key(
                self.n,
                self.dt_s,
                max_iter,
                terminal_factor,
                self.f_min,
                self.f_max,
                self.mass,
                self.lin,
                self.b_h.tolist(),
            )
            if codegen:
                self._compiled = codegen_mod.compiled_solver(self._solver, self.codegen_key)
        else:
            self._build_ipopt(terminal_factor)
        self.reset()

    # -- model
    def _integrator(self) -> ca.Function:
        x = ca.SX.sym("x", NX)
        tau = ca.SX.sym("tau", NU)
        drag = ca.SX.sym("drag", 3)

        def f(s: ca.SX) -> ca.SX:
            psi, u, v, r = s[2], s[3], s[4], s[5]
            du, dv, dr = planar_accel(u, v, r, tau[0], tau[1], tau[2], self.mass, self.lin, drag, smooth_abs)
            return ca.vertcat(
                u * ca.cos(psi) - v * ca.sin(psi), u * ca.sin(psi) + v * ca.cos(psi), r, du, dv, dr
            )

        h = self.dt_s
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        return ca.Function("F", [x, tau, drag], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

    # Symbolic arguments are SX (the generated SQP) or MX (the Opti/IPOPT reference): typed Sym.
    def _stage_cost(self, xk: Sym, tk: Sym, refk: Sym, q: Sym, gamma: Sym, delta: Sym, drag: Sym) -> Sym:
        e = xk - refk
        nu = xk[3:6]
        d = drag * nu * smooth_abs(nu)
        return ca.dot(q * e, e) + gamma * ca.dot(tk, tk) + delta * ca.dot(d, d)

    def _split_p(self, p: Sym) -> tuple[Sym, Sym, Sym, Sym, Sym]:
        o = NX * (self.n + 1)
        ref = ca.reshape(p[:o], NX, self.n + 1)
        return ref, p[o : o + NX], p[o + NX], p[o + NX + 1], p[o + NX + 2 : o + NX + 5]

    def _build_sqp(self, terminal_factor: float, max_iter: int) -> None:
        n, nf = self.n, self.nf
        p = ca.SX.sym("p", self.np_)
        ref, q, gamma, delta, drag = self._split_p(p)
        bh, null = ca.DM(self.b_h), ca.DM(self.null)
        w, g = [], []
        J: Any = 0  # becomes an SX/MX expression
        xs = [ca.SX.sym("X0", NX)]
        w.append(xs[0])
        for k in range(n):
            fk = ca.SX.sym(f"U{k}", nf)
            xn = ca.SX.sym(f"X{k + 1}", NX)
            w += [fk, xn]
            tk = ca.mtimes(bh, fk)
            J += self._stage_cost(xs[k], tk, ref[:, k], q, gamma, delta, drag)
            g.append(xn - self._F(xs[k], tk, drag))
            g.append(ca.mtimes(null, fk))
            xs.append(xn)
        e = xs[n] - ref[:, n]
        J += terminal_factor * ca.dot(q * e, e)
        wv = ca.vertcat(*w)
        gv = ca.vertcat(*g)
        nlp = {"x": wv, "f": J, "g": gv, "p": p}
        lam_f = ca.SX.sym("lam_f")
        lam_g = ca.SX.sym("lam_g", gv.numel())
        # Gauss-Newton: the cost's Hessian only (the constraint curvature is dropped)
        h_full = ca.hessian(J, wv)[0]
        hess = lam_f * 0.5 * (h_full + h_full.T)  # sqpmethod 3.8 asserts a symmetric (full) sparsity
        hess_gn = ca.Function(
            "nlp_hess_l", [wv, p, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"]
        )
        quiet = {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}
        self._solver = ca.nlpsol(
            "mpc",
            "sqpmethod",
            nlp,
            dict[str, Any](
                {
                    "qpsol": "qrqp",
                    "qpsol_options": quiet,
                    "hess_lag": hess_gn,
                    "max_iter": max_iter,
                    # Real-time iteration takes the full step (a line search only costs an evaluation
                    # at the candidate, which RTI accepts anyway); iterating to convergence keeps it.
                    **({"max_iter_ls": 0} if max_iter == 1 else {}),
                    "print_header": False,
                    "print_iteration": False,
                    "print_status": False,
                    "print_time": False,
                    "error_on_fail": False,
                }
            ),
        )
        self._nw = wv.numel()
        self._ng = gv.numel()
        blk = np.concatenate([np.full(nf, self.f_min), np.full(NX, -np.inf)])
        self._lbx = np.concatenate([np.zeros(NX), np.tile(blk, n)])
        blk = np.concatenate([np.full(nf, self.f_max), np.full(NX, np.inf)])
        self._ubx = np.concatenate([np.zeros(NX), np.tile(blk, n)])

    def _build_ipopt(self, terminal_factor: float) -> None:
        n = self.n
        opti = ca.Opti()
        X = opti.variable(NX, n + 1)
        U = opti.variable(self.nf, n)
        P = opti.parameter(self.np_)
        x0 = opti.parameter(NX)
        ref, q, gamma, delta, drag = self._split_p(P)
        bh, null = ca.DM(self.b_h), ca.DM(self.null)
        J: Any = 0  # becomes an SX/MX expression
        opti.subject_to(X[:, 0] == x0)
        for k in range(n):
            tk = ca.mtimes(bh, U[:, k])
            J += self._stage_cost(X[:, k], tk, ref[:, k], q, gamma, delta, drag)
            opti.subject_to(X[:, k + 1] == self._F(X[:, k], tk, drag))
            opti.subject_to(ca.mtimes(null, U[:, k]) == 0)
            opti.subject_to(opti.bounded(self.f_min, U[:, k], self.f_max))
        e = X[:, n] - ref[:, n]
        J += terminal_factor * ca.dot(q * e, e)
        opti.minimize(J)
        opti.solver(
            "ipopt",
            {"print_time": False, "error_on_fail": False},
            {
                "print_level": 0,
                "sb": "yes",
                "warm_start_init_point": "yes",
                "mu_init": 1e-3,
                "warm_start_bound_push": 1e-6,
                "warm_start_mult_bound_push": 1e-6,
            },
        )
        self._opti, self._X, self._U, self._P, self._x0p = opti, X, U, P, x0

    # -- solving
    @property
    def compiled(self) -> bool:
        """Whether solves run the generated C (else the CasADi plugin)."""
        return self._compiled is not None

    def reset(self) -> None:
        """Forget the warm start (a new frame origin makes the previous plan meaningless)."""
        self._w: np.ndarray | None = None
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._plan_x: np.ndarray | None = None
        self._plan_u: np.ndarray | None = None

    def params(
        self, ref: np.ndarray, q: np.ndarray, gamma: float, delta: float, drag: np.ndarray
    ) -> np.ndarray:
        return np.concatenate([np.asarray(ref, float).reshape(-1), q, [gamma, delta], drag])

    def solve(
        self, x0: np.ndarray, ref: np.ndarray, q: np.ndarray, gamma: float, delta: float, drag: np.ndarray
    ) -> SolveResult:
        """One receding-horizon step. ref: (N+1, 6). Never raises on solver trouble: ok=False instead."""
        x0 = np.asarray(x0, float)
        p = self.params(ref, q, gamma, delta, drag)
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            if self.backend == "sqp":
                plan_f, ok, status = self._solve_sqp(x0, p)
            else:
                plan_f, ok, status = self._solve_ipopt(x0, p)
        except RuntimeError as e:  # CasADi raises RuntimeError for evaluation failures
            plan_f, ok, status = np.zeros((self.n, self.nf)), False, f"exception: {e}"[:200]
        dt, cpu = time.perf_counter() - t0, time.thread_time() - c0
        plan_tau = plan_f @ self.b_h.T
        if not np.all(np.isfinite(plan_tau)):
            ok, status = False, "non-finite solution"
            plan_tau = np.zeros_like(plan_tau)
        if not ok:
            self.reset()
        return SolveResult(
            tau=plan_tau[0].copy(), ok=ok, status=status, solve_s=dt, cpu_s=cpu, plan_tau=plan_tau
        )

    def _initial_guess(self, x0: np.ndarray) -> np.ndarray:
        step = NX + self.nf
        if self._w is None:
            return np.concatenate([x0, np.tile(np.concatenate([np.zeros(self.nf), x0]), self.n)])
        # shift by one stage: drop (X0, U0), repeat the last (U, X) block
        w = np.concatenate([self._w[step:], self._w[-step:]])
        w[:NX] = x0
        return w

    def _solve_sqp(self, x0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, bool, str]:
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[:NX] = ubx[:NX] = x0  # x0 fixed through its bounds
        kw: dict[str, Any] = {
            "x0": self._initial_guess(x0),
            "p": p,
            "lbx": lbx,
            "ubx": ubx,
            "lbg": 0.0,
            "ubg": 0.0,
        }
        if self._lam_g is not None and self._lam_x is not None:
            kw["lam_x0"], kw["lam_g0"] = self._lam_x, self._lam_g
        if self._compiled is not None:
            sol = self._compiled(**kw)
            w = np.asarray(sol["x"]).reshape(-1)
            # Generated code has no stats: an evaluation or QP failure raises (handled in solve()), and a
            # result that is not finite is a failure too. (Handing back the guess is no failure: an
            # optimal guess, at rest say, is returned as it is, as the plugin's "Solve_Succeeded".)
            ok = bool(np.all(np.isfinite(w)) and np.isfinite(float(sol["f"])))
            status = "generated" if ok else "non-finite result (generated solver)"
        else:
            sol = self._solver(**kw)
            stats = self._solver.stats()
            status = str(stats.get("return_status", ""))
            w = np.asarray(sol["x"]).reshape(-1)
            # With max_iter = 1 (RTI) "Maximum_Iterations_Exceeded" is the normal outcome.
            ok = bool(stats.get("success", False)) or status == "Maximum_Iterations_Exceeded"
        if ok and np.all(np.isfinite(w)):
            self._w = w
            self._lam_x = np.asarray(sol["lam_x"]).reshape(-1)
            self._lam_g = np.asarray(sol["lam_g"]).reshape(-1)
        step = NX + self.nf
        plan_f = np.stack([w[NX + k * step : NX + k * step + self.nf] for k in range(self.n)])
        return plan_f, ok, status

    def _solve_ipopt(self, x0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, bool, str]:
        opti = self._opti
        opti.set_value(self._P, p)
        opti.set_value(self._x0p, x0)
        if self._plan_x is not None and self._plan_u is not None:
            xs = np.concatenate([self._plan_x[:, 1:], self._plan_x[:, -1:]], axis=1)
            xs[:, 0] = x0
            opti.set_initial(self._X, xs)
            opti.set_initial(self._U, np.concatenate([self._plan_u[:, 1:], self._plan_u[:, -1:]], axis=1))
        else:
            opti.set_initial(self._X, np.tile(x0.reshape(-1, 1), (1, self.n + 1)))
            opti.set_initial(self._U, 0.0)
        sol = opti.solve()
        stats = sol.stats()
        status = str(stats.get("return_status", ""))
        ok = bool(stats.get("success", False))
        xv = np.asarray(sol.value(self._X)).reshape(NX, self.n + 1)
        uv = np.asarray(sol.value(self._U)).reshape(self.nf, self.n)
        if ok:
            self._plan_x, self._plan_u = xv, uv
        return uv.T.copy(), ok, status


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi
