"""6-DOF Fossen rigid-body dynamics of the vehicle, thruster lag, and a fixed-step RK4 (numpy, no I/O).

M nu_r' + C(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau,   tau = B f
with M = M_RB + M_A, C = C_RB + C_A (Fossen 2021, eqs. 3.57 and 6.43), D = D_lin + D_quad |nu_r|,
nu_r = nu - [R^T v_c; 0] the velocity relative to the water. For a current that is constant in
NED (between control periods) and r_g = 0, M_RB nu' + C_RB(nu) nu = M_RB nu_r' + C_RB(nu_r) nu_r
(Fossen Property 8.1), so the whole model runs on nu_r and nu' = nu_r' - omega x v_c,body.

This is not `shared.vehicle.planar_accel` (the MPC's model) evaluated in numpy: it is the full
model from the same vehicle file, which reduces to `planar_accel` on the plane (level,
w = p = q = 0, CG at the origin); tests/sim/test_planar_agreement.py checks that, and how close
the MPC's prediction of a simulator step is.

Attitude is a unit quaternion (no gimbal lock when a collision or a bad command tumbles the
vehicle); Euler angles are derived for the output. Hydrodynamic coefficients are positive
magnitudes, as in the vehicle file.

State vector (float64): [x y z | qw qx qy qz | u v w p q r | f_1 .. f_n]  (NED m, body m/s, rad/s, N).
"""

from __future__ import annotations

import math

import numpy as np

from shared.vehicle import VehicleParams

POS, QUAT, NU = slice(0, 3), slice(3, 7), slice(7, 13)
N_RIGID = 13


def skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Body -> NED rotation of the unit quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_euler(q: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad, ZYX convention, yaw in (-pi, pi]."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


class Dynamics:
    """The vehicle's equations of motion. Built once per vehicle; `rk4` is the integrator."""

    def __init__(self, vp: VehicleParams) -> None:
        self.vp = vp
        self.n = vp.n_thrusters
        m = vp.mass_kg
        self.m = m
        self.r_g = np.asarray(vp.cog_m, dtype=float)
        self.r_b = np.asarray(vp.cob_m, dtype=float)
        i_g = np.diag(vp.inertia_kgm2)
        s_rg = skew(self.r_g)
        # Inertia about the body origin (parallel axis), M_RB as in Fossen eq. 3.44.
        self.i_b = i_g - m * s_rg @ s_rg
        m_rb = np.zeros((6, 6))
        m_rb[:3, :3] = m * np.eye(3)
        m_rb[:3, 3:] = -m * s_rg
        m_rb[3:, :3] = m * s_rg
        m_rb[3:, 3:] = self.i_b
        self.added = np.asarray(vp.added_mass, dtype=float)
        self.M = m_rb + np.diag(self.added)
        self.M_inv = np.linalg.inv(self.M)
        self.d_lin = np.asarray(vp.linear_damping, dtype=float)
        self.d_quad = np.asarray(vp.quadratic_damping, dtype=float)
        self.W = vp.weight_n
        self.Bu = vp.buoyancy_n
        self.B = vp.allocation_matrix()
        self.f_min = vp.thrust_min_n
        self.f_max = vp.thrust_max_n
        self.tau_thr_s = vp.thruster_time_constant_s
        # Plain-float copies for the fast derivative.
        self._rg = tuple(float(a) for a in self.r_g)
        self._rb = tuple(float(a) for a in self.r_b)
        self._ib_rows = tuple(tuple(float(a) for a in row) for row in self.i_b)
        self._added = tuple(float(a) for a in self.added)
        self._dl = tuple(float(a) for a in self.d_lin)
        self._dq = tuple(float(a) for a in self.d_quad)

    # --- state helpers ---------------------------------------------------------------------

    def initial_state(self, position_m: tuple[float, float, float], yaw_rad: float) -> np.ndarray:
        x = np.zeros(N_RIGID + self.n)
        x[POS] = position_m
        x[QUAT] = euler_to_quat(0.0, 0.0, yaw_rad)
        return x

    def saturate(self, f: np.ndarray) -> np.ndarray:
        # = np.clip(f, f_min, f_max), bit for bit (NaN stays NaN), at half of np.clip's call overhead.
        return np.minimum(np.maximum(f, self.f_min), self.f_max)

    # --- model terms -----------------------------------------------------------------------

    def coriolis(self, nu: np.ndarray) -> np.ndarray:
        """(C_RB(nu) + C_A(nu)) nu, linear-velocity-independent C_RB (Fossen 3.57), diagonal M_A (6.43)."""
        v, w = nu[:3], nu[3:]
        m = self.m
        c_rb_f = m * np.cross(w, v) - m * np.cross(w, np.cross(self.r_g, w))
        c_rb_m = m * np.cross(self.r_g, np.cross(w, v)) + np.cross(w, self.i_b @ w)
        a1 = self.added[:3] * v
        a2 = self.added[3:] * w
        c_a_f = np.cross(w, a1)
        c_a_m = np.cross(v, a1) + np.cross(w, a2)
        return np.concatenate([c_rb_f + c_a_f, c_rb_m + c_a_m])

    def restoring(self, rot: np.ndarray) -> np.ndarray:
        """g(eta): weight at CG, buoyancy at CB, expressed in the body frame (Fossen 4.6)."""
        down_b = rot[2, :]  # NED down axis in body coordinates (R^T e_z)
        f_g = self.W * down_b
        f_b = -self.Bu * down_b
        return -np.concatenate([f_g + f_b, np.cross(self.r_g, f_g) + np.cross(self.r_b, f_b)])

    def damping(self, nu: np.ndarray) -> np.ndarray:
        return (self.d_lin + self.d_quad * np.abs(nu)) * nu

    def deriv(self, x: np.ndarray, f_cmd: np.ndarray, current_ned_mps: np.ndarray) -> np.ndarray:
        """dx/dt; f_cmd is the (already saturated) per-thruster command the lag tracks.

        Written on Python floats: at 6 DOF, numpy's per-call overhead (np.cross, small matmuls)
        costs ~10x the arithmetic. `coriolis`/`restoring`/`damping` are the same terms in numpy.
        """
        _, _, _, qw, qx, qy, qz, u, v, w, p, q, r = x[:N_RIGID].tolist()
        # Body -> NED rotation (rows of R).
        r00, r01, r02 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)
        r10, r11, r12 = 2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)
        r20, r21, r22 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
        cx, cy, cz = current_ned_mps.tolist()
        cb0 = r00 * cx + r10 * cy + r20 * cz
        cb1 = r01 * cx + r11 * cy + r21 * cz
        cb2 = r02 * cx + r12 * cy + r22 * cz
        ur, vr, wr = u - cb0, v - cb1, w - cb2
        m = self.m
        gx, gy, gz = self._rg
        ibx, iby, ibz = self._ib_rows
        a0, a1, a2, a3, a4, a5 = self._added
        # C_RB(nu_r) nu_r (angular part of nu_r is omega). The cross products are written out
        # (a x b = (a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0)): a call per product cost a third of the time.
        wxv0, wxv1, wxv2 = q * wr - r * vr, r * ur - p * wr, p * vr - q * ur
        rw0, rw1, rw2 = gy * r - gz * q, gz * p - gx * r, gx * q - gy * p  # r_g x omega
        wxrgxw0, wxrgxw1, wxrgxw2 = q * rw2 - r * rw1, r * rw0 - p * rw2, p * rw1 - q * rw0
        ib0 = ibx[0] * p + ibx[1] * q + ibx[2] * r
        ib1 = iby[0] * p + iby[1] * q + iby[2] * r
        ib2 = ibz[0] * p + ibz[1] * q + ibz[2] * r
        rgx_wxv0, rgx_wxv1, rgx_wxv2 = gy * wxv2 - gz * wxv1, gz * wxv0 - gx * wxv2, gx * wxv1 - gy * wxv0
        wxibw0, wxibw1, wxibw2 = q * ib2 - r * ib1, r * ib0 - p * ib2, p * ib1 - q * ib0
        # C_A(nu_r) nu_r, diagonal M_A
        la0, la1, la2 = a0 * ur, a1 * vr, a2 * wr
        wxla0, wxla1, wxla2 = q * la2 - r * la1, r * la0 - p * la2, p * la1 - q * la0
        vxla0, vxla1, vxla2 = vr * la2 - wr * la1, wr * la0 - ur * la2, ur * la1 - vr * la0
        aw0, aw1, aw2 = a3 * p, a4 * q, a5 * r
        wxaw0, wxaw1, wxaw2 = q * aw2 - r * aw1, r * aw0 - p * aw2, p * aw1 - q * aw0
        # Restoring: weight at CG, buoyancy at CB, NED down axis in body = (r20, r21, r22).
        W, Bu = self.W, self.Bu
        net = W - Bu
        bx, by, bz = self._rb
        fg0, fg1, fg2 = W * r20, W * r21, W * r22
        fb0, fb1, fb2 = -Bu * r20, -Bu * r21, -Bu * r22
        mg = (gy * fg2 - gz * fg1, gz * fg0 - gx * fg2, gx * fg1 - gy * fg0)
        mb = (by * fb2 - bz * fb1, bz * fb0 - bx * fb2, bx * fb1 - by * fb0)
        dl0, dl1, dl2, dl3, dl4, dl5 = self._dl
        dq0, dq1, dq2, dq3, dq4, dq5 = self._dq
        c0 = m * (wxv0 - wxrgxw0) + wxla0
        c1 = m * (wxv1 - wxrgxw1) + wxla1
        c2 = m * (wxv2 - wxrgxw2) + wxla2
        c3 = m * rgx_wxv0 + wxibw0 + vxla0 + wxaw0
        c4 = m * rgx_wxv1 + wxibw1 + vxla1 + wxaw1
        c5 = m * rgx_wxv2 + wxibw2 + vxla2 + wxaw2
        t0, t1, t2, t3, t4, t5 = (self.B @ x[N_RIGID:]).tolist()
        # tau - C nu_r - D nu_r - g, component by component (unrolled: same operations, same order).
        rhs = np.array(
            [
                t0 - c0 - (dl0 + dq0 * abs(ur)) * ur - -net * r20,
                t1 - c1 - (dl1 + dq1 * abs(vr)) * vr - -net * r21,
                t2 - c2 - (dl2 + dq2 * abs(wr)) * wr - -net * r22,
                t3 - c3 - (dl3 + dq3 * abs(p)) * p - -(mg[0] + mb[0]),
                t4 - c4 - (dl4 + dq4 * abs(q)) * q - -(mg[1] + mb[1]),
                t5 - c5 - (dl5 + dq5 * abs(r)) * r - -(mg[2] + mb[2]),
            ]
        )
        nrd = (self.M_inv @ rhs).tolist()
        wxcb = (q * cb2 - r * cb1, r * cb0 - p * cb2, p * cb1 - q * cb0)
        dx = np.empty_like(x)
        dx[:N_RIGID] = (
            r00 * u + r01 * v + r02 * w,
            r10 * u + r11 * v + r12 * w,
            r20 * u + r21 * v + r22 * w,
            0.5 * (-qx * p - qy * q - qz * r),
            0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q + qz * p - qx * r),
            0.5 * (qw * r + qx * q - qy * p),
            nrd[0] - wxcb[0],
            nrd[1] - wxcb[1],
            nrd[2] - wxcb[2],
            nrd[3],
            nrd[4],
            nrd[5],
        )
        if self.tau_thr_s > 0:
            dx[N_RIGID:] = (f_cmd - x[N_RIGID:]) / self.tau_thr_s
        else:
            dx[N_RIGID:] = 0.0
        return dx

    def deriv_reference(self, x: np.ndarray, f_cmd: np.ndarray, current_ned_mps: np.ndarray) -> np.ndarray:
        """The same dx/dt written with the matrix terms (slow; the tests check `deriv` against it)."""
        q = x[QUAT]
        nu = x[NU]
        f = x[N_RIGID:]
        rot = quat_to_rot(q)
        vc_b = rot.T @ current_ned_mps
        nu_r = nu.copy()
        nu_r[:3] -= vc_b
        tau = self.B @ f
        nu_r_dot = self.M_inv @ (tau - self.coriolis(nu_r) - self.damping(nu_r) - self.restoring(rot))
        dx = np.empty_like(x)
        dx[POS] = rot @ nu[:3]
        w, qx, qy, qz = q
        p, qq, r = nu[3:]
        dx[QUAT] = 0.5 * np.array(
            [
                -qx * p - qy * qq - qz * r,
                w * p + qy * r - qz * qq,
                w * qq + qz * p - qx * r,
                w * r + qx * qq - qy * p,
            ]
        )
        dx[7:10] = nu_r_dot[:3] - np.cross(nu[3:], vc_b)
        dx[10:13] = nu_r_dot[3:]
        dx[N_RIGID:] = (f_cmd - f) / self.tau_thr_s if self.tau_thr_s > 0 else 0.0
        return dx

    def rk4(self, x: np.ndarray, f_cmd: np.ndarray, current_ned_mps: np.ndarray, h: float) -> np.ndarray:
        """One fixed RK4 step of h seconds (thruster command and current held), quaternion renormalised."""
        f_cmd = self.saturate(f_cmd)
        if self.tau_thr_s <= 0:
            x = x.copy()
            x[N_RIGID:] = f_cmd
        k1 = self.deriv(x, f_cmd, current_ned_mps)
        k2 = self.deriv(x + 0.5 * h * k1, f_cmd, current_ned_mps)
        k3 = self.deriv(x + 0.5 * h * k2, f_cmd, current_ned_mps)
        k4 = self.deriv(x + h * k3, f_cmd, current_ned_mps)
        out = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        quat = out[QUAT]
        quat /= math.sqrt(
            quat.dot(quat)
        )  # what np.linalg.norm computes for a 1-D array, without its overhead
        if self.tau_thr_s > 0:
            # The lag cannot overshoot its (saturated) target, so forces stay within the T200 limits.
            out[N_RIGID:] = self.saturate(out[N_RIGID:])
        return out

    def energy_j(self, x: np.ndarray) -> float:
        """Kinetic (with added mass) + potential energy of net weight and of the CG-CB righting arm.

        With zero thrust and no current this is non-increasing: C is skew and D dissipates.
        """
        nu = x[NU]
        kinetic = 0.5 * float(nu @ self.M @ nu)
        rot = quat_to_rot(x[QUAT])
        z = float(x[2])
        # Potential of weight at CG and buoyancy at CB in NED (z down): U = -W z_g,ned + B z_b,ned.
        z_g = z + float(rot[2] @ self.r_g)
        z_b = z + float(rot[2] @ self.r_b)
        return kinetic - self.W * z_g + self.Bu * z_b
