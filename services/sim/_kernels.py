"""numba kernels of services/sim/compiled.py (imported only there, and only when numba is installed).

Module-level functions, so numba's on-disk cache (`cache=True`, under NUMBA_CACHE_DIR) holds them
across processes: the first process compiles (seconds), every later one loads (a fraction of one).
"""

from __future__ import annotations

import math

import numba
import numpy as np

njit = numba.njit(cache=True, fastmath=False, nogil=True)
PILLAR, BUOY = 0.0, 1.0
TANK, FLOOR = 0, 1


@njit
def deriv(x, f_cmd, cur, prm, m_inv, b, out):
    # prm: m, gx, gy, gz, ib (9), added (6), dl (6), dq (6), W, Bu, bx, by, bz, tau
    qw, qx, qy, qz = x[3], x[4], x[5], x[6]
    u, v, w, p, q, r = x[7], x[8], x[9], x[10], x[11], x[12]
    r00, r01, r02 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)
    r10, r11, r12 = 2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)
    r20, r21, r22 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
    cx, cy, cz = cur[0], cur[1], cur[2]
    cb0 = r00 * cx + r10 * cy + r20 * cz
    cb1 = r01 * cx + r11 * cy + r21 * cz
    cb2 = r02 * cx + r12 * cy + r22 * cz
    ur, vr, wr = u - cb0, v - cb1, w - cb2
    m = prm[0]
    gx, gy, gz = prm[1], prm[2], prm[3]
    a0, a1, a2, a3, a4, a5 = prm[13], prm[14], prm[15], prm[16], prm[17], prm[18]
    wxv0, wxv1, wxv2 = q * wr - r * vr, r * ur - p * wr, p * vr - q * ur
    rw0, rw1, rw2 = gy * r - gz * q, gz * p - gx * r, gx * q - gy * p
    wxrgxw0, wxrgxw1, wxrgxw2 = q * rw2 - r * rw1, r * rw0 - p * rw2, p * rw1 - q * rw0
    ib0 = prm[4] * p + prm[5] * q + prm[6] * r
    ib1 = prm[7] * p + prm[8] * q + prm[9] * r
    ib2 = prm[10] * p + prm[11] * q + prm[12] * r
    rgx_wxv0, rgx_wxv1, rgx_wxv2 = gy * wxv2 - gz * wxv1, gz * wxv0 - gx * wxv2, gx * wxv1 - gy * wxv0
    wxibw0, wxibw1, wxibw2 = q * ib2 - r * ib1, r * ib0 - p * ib2, p * ib1 - q * ib0
    la0, la1, la2 = a0 * ur, a1 * vr, a2 * wr
    wxla0, wxla1, wxla2 = q * la2 - r * la1, r * la0 - p * la2, p * la1 - q * la0
    vxla0, vxla1, vxla2 = vr * la2 - wr * la1, wr * la0 - ur * la2, ur * la1 - vr * la0
    aw0, aw1, aw2 = a3 * p, a4 * q, a5 * r
    wxaw0, wxaw1, wxaw2 = q * aw2 - r * aw1, r * aw0 - p * aw2, p * aw1 - q * aw0
    W, Bu = prm[31], prm[32]
    net = W - Bu
    bx, by, bz = prm[33], prm[34], prm[35]
    fg0, fg1, fg2 = W * r20, W * r21, W * r22
    fb0, fb1, fb2 = -Bu * r20, -Bu * r21, -Bu * r22
    mg0, mg1, mg2 = gy * fg2 - gz * fg1, gz * fg0 - gx * fg2, gx * fg1 - gy * fg0
    mb0, mb1, mb2 = by * fb2 - bz * fb1, bz * fb0 - bx * fb2, bx * fb1 - by * fb0
    c0 = m * (wxv0 - wxrgxw0) + wxla0
    c1 = m * (wxv1 - wxrgxw1) + wxla1
    c2 = m * (wxv2 - wxrgxw2) + wxla2
    c3 = m * rgx_wxv0 + wxibw0 + vxla0 + wxaw0
    c4 = m * rgx_wxv1 + wxibw1 + vxla1 + wxaw1
    c5 = m * rgx_wxv2 + wxibw2 + vxla2 + wxaw2
    nth = x.shape[0] - 13
    t0 = t1 = t2 = t3 = t4 = t5 = 0.0
    for j in range(nth):
        fj = x[13 + j]
        t0 += b[0, j] * fj
        t1 += b[1, j] * fj
        t2 += b[2, j] * fj
        t3 += b[3, j] * fj
        t4 += b[4, j] * fj
        t5 += b[5, j] * fj
    h0 = t0 - c0 - (prm[19] + prm[25] * abs(ur)) * ur - -net * r20
    h1 = t1 - c1 - (prm[20] + prm[26] * abs(vr)) * vr - -net * r21
    h2 = t2 - c2 - (prm[21] + prm[27] * abs(wr)) * wr - -net * r22
    h3 = t3 - c3 - (prm[22] + prm[28] * abs(p)) * p - -(mg0 + mb0)
    h4 = t4 - c4 - (prm[23] + prm[29] * abs(q)) * q - -(mg1 + mb1)
    h5 = t5 - c5 - (prm[24] + prm[30] * abs(r)) * r - -(mg2 + mb2)
    for i in range(6):
        nrd_i = 0.0
        nrd_i += m_inv[i, 0] * h0
        nrd_i += m_inv[i, 1] * h1
        nrd_i += m_inv[i, 2] * h2
        nrd_i += m_inv[i, 3] * h3
        nrd_i += m_inv[i, 4] * h4
        nrd_i += m_inv[i, 5] * h5
        out[7 + i] = nrd_i
    out[0] = r00 * u + r01 * v + r02 * w
    out[1] = r10 * u + r11 * v + r12 * w
    out[2] = r20 * u + r21 * v + r22 * w
    out[3] = 0.5 * (-qx * p - qy * q - qz * r)
    out[4] = 0.5 * (qw * p + qy * r - qz * q)
    out[5] = 0.5 * (qw * q + qz * p - qx * r)
    out[6] = 0.5 * (qw * r + qx * q - qy * p)
    out[7] = out[7] - (q * cb2 - r * cb1)
    out[8] = out[8] - (r * cb0 - p * cb2)
    out[9] = out[9] - (p * cb1 - q * cb0)
    tau = prm[36]
    for j in range(nth):
        out[13 + j] = (f_cmd[j] - x[13 + j]) / tau if tau > 0 else 0.0


@njit
def sat(f, lo, hi, out):
    for i in range(f.shape[0]):
        out[i] = min(max(f[i], lo), hi)


@njit
def rk4(x, fs, cur, h, prm, m_inv, b, lo, hi, ws):
    """One RK4 substep on x in place; fs already saturated; ws: (6, n) work rows."""
    n = x.shape[0]
    tau = prm[36]
    x0, k1, k2, k3, k4, xt = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5]
    for i in range(n):
        x0[i] = x[i]
    if tau <= 0:
        for j in range(fs.shape[0]):
            x0[13 + j] = fs[j]
    deriv(x0, fs, cur, prm, m_inv, b, k1)
    for i in range(n):
        xt[i] = x0[i] + 0.5 * h * k1[i]
    deriv(xt, fs, cur, prm, m_inv, b, k2)
    for i in range(n):
        xt[i] = x0[i] + 0.5 * h * k2[i]
    deriv(xt, fs, cur, prm, m_inv, b, k3)
    for i in range(n):
        xt[i] = x0[i] + h * k3[i]
    deriv(xt, fs, cur, prm, m_inv, b, k4)
    h6 = h / 6.0
    for i in range(n):
        x[i] = x0[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    nq = math.sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5] + x[6] * x[6])
    for i in range(3, 7):
        x[i] /= nq
    if tau > 0:
        for j in range(fs.shape[0]):
            x[13 + j] = min(max(x[13 + j], lo), hi)


@njit
def hypot(a, b):
    return math.hypot(a, b)


@njit
def closest(x, y, ax, ay, bx, by):
    dx, dy = bx - ax, by - ay
    l2 = dx * dx + dy * dy
    t = 0.0 if l2 == 0 else max(0.0, min(1.0, ((x - ax) * dx + (y - ay) * dy) / l2))
    return ax + t * dx, ay + t * dy


@njit
def clearance(k, x, y, z, obs, tank, rad, hh):
    # tank: open (0/1), x_min, x_max, y_min, y_max, floor
    if k == TANK:
        if tank[0] > 0:
            return math.inf
        return min(x - tank[1], tank[2] - x, y - tank[3], tank[4] - y) - rad
    if k == FLOOR:
        return tank[5] - z - hh
    o = obs[k - 2]
    if o[0] == BUOY:
        dz = z - o[8]
        return math.sqrt((x - o[1]) ** 2 + (y - o[2]) ** 2 + dz**2) - o[9] - rad
    if not (z + hh > o[6] and z - hh < o[7]):
        return math.inf
    if o[0] == PILLAR:
        return hypot(x - o[1], y - o[2]) - o[5] - rad
    cx, cy = closest(x, y, o[1], o[2], o[3], o[4])
    return hypot(x - cx, y - cy) - o[5] - rad


@njit
def contacts(pos, obs, tank, rad, hh, ids, normals, depths):
    x, y, z = pos[0], pos[1], pos[2]
    n = 0
    if tank[0] == 0:
        for side in range(4):
            if side == 0:
                d, nx, ny = tank[1] + rad - x, 1.0, 0.0
            elif side == 1:
                d, nx, ny = x - (tank[2] - rad), -1.0, 0.0
            elif side == 2:
                d, nx, ny = tank[3] + rad - y, 0.0, 1.0
            else:
                d, nx, ny = y - (tank[4] - rad), 0.0, -1.0
            if d > 0:
                ids[n] = TANK
                normals[n, 0], normals[n, 1], normals[n, 2] = nx, ny, 0.0
                depths[n] = d
                n += 1
    fp = z + hh - tank[5]
    if fp > 0:
        ids[n] = FLOOR
        normals[n, 0], normals[n, 1], normals[n, 2] = 0.0, 0.0, -1.0
        depths[n] = fp
        n += 1
    for k in range(obs.shape[0]):
        o = obs[k]
        if o[0] == BUOY:
            d0, d1, d2 = x - o[1], y - o[2], z - o[8]
            nd = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            dist = nd - o[9] - rad
            if dist >= 0:
                continue
            s = nd if nd != 0 else 1.0
            ids[n] = k + 2
            normals[n, 0], normals[n, 1], normals[n, 2] = d0 / s, d1 / s, d2 / s
            depths[n] = -dist
            n += 1
            continue
        if not (z + hh > o[6] and z - hh < o[7]):
            continue
        if o[0] == PILLAR:
            cx, cy = o[1], o[2]
        else:
            cx, cy = closest(x, y, o[1], o[2], o[3], o[4])
        dx, dy = x - cx, y - cy
        r = hypot(dx, dy)
        dist = r - o[5] - rad
        if dist >= 0:
            continue
        ids[n] = k + 2
        if r < 1e-12:
            normals[n, 0], normals[n, 1], normals[n, 2] = 1.0, 0.0, 0.0
        else:
            normals[n, 0], normals[n, 1], normals[n, 2] = dx / r, dy / r, 0.0
        depths[n] = -dist
        n += 1
    return n


@njit
def collide(x, obs, tank, rad, hh, in_contact, hits, n_hits, ids, normals, depths, pv):
    # Simulator._collide + CollisionWorld.resolve on x in place; returns the hit count so far.
    qw, qx, qy, qz = x[3], x[4], x[5], x[6]
    r00, r01, r02 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)
    r10, r11, r12 = 2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)
    r20, r21, r22 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
    pos, vel = pv[0], pv[1]
    pos[0], pos[1], pos[2] = x[0], x[1], x[2]
    vel[0] = r00 * x[7] + r01 * x[8] + r02 * x[9]
    vel[1] = r10 * x[7] + r11 * x[8] + r12 * x[9]
    vel[2] = r20 * x[7] + r21 * x[8] + r22 * x[9]
    touched = False
    for _ in range(4):
        nc = contacts(pos, obs, tank, rad, hh, ids, normals, depths)
        if nc == 0:
            break
        touched = True
        for c in range(nc):
            for i in range(3):
                pos[i] = pos[i] + normals[c, i] * depths[c]
            vn = vel[0] * normals[c, 0] + vel[1] * normals[c, 1] + vel[2] * normals[c, 2]
            if vn < 0:
                for i in range(3):
                    vel[i] = vel[i] - vn * normals[c, i]
            k = ids[c]
            if not in_contact[k]:
                in_contact[k] = True
                if n_hits < hits.shape[0]:
                    hits[n_hits] = k
                n_hits += 1
    if pos[2] < 0.0:
        pos[2] = 0.0
        if vel[2] < 0:
            vel[2] = 0.0
        touched = True
    for k in range(in_contact.shape[0]):
        if in_contact[k] and clearance(k, pos[0], pos[1], pos[2], obs, tank, rad, hh) > 0.02:
            in_contact[k] = False
    if touched:
        x[0], x[1], x[2] = pos[0], pos[1], pos[2]
        x[7] = r00 * vel[0] + r10 * vel[1] + r20 * vel[2]
        x[8] = r01 * vel[0] + r11 * vel[1] + r21 * vel[2]
        x[9] = r02 * vel[0] + r12 * vel[1] + r22 * vel[2]
    return n_hits


@njit
def step(
    x,
    f_in,
    cur,
    dt,
    n_sub,
    prm,
    m_inv,
    b,
    lo,
    hi,
    ap,
    bv_pinv,
    vert,
    obs,
    tank,
    in_contact,
    hits,
    last_cmd,
    xdot,
):
    # ap: autopilot on (1/0), depth ref, kp_depth, kd_depth, kp_att, kd_att, hull radius, half height
    nth = f_in.shape[0]
    sat(f_in, lo, hi, last_cmd)
    f = f_in.copy()
    if ap[0] > 0 and vert.shape[0] > 0:
        qw, qx, qy, qz = x[3], x[4], x[5], x[6]
        r20, r21, r22 = 2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)
        roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx))))
        z_dot = r20 * x[7] + r21 * x[8] + r22 * x[9]
        fz = ap[2] * (ap[1] - x[2]) - ap[3] * z_dot - (prm[31] - prm[32])
        want0 = fz / max(0.5, r22)
        want1 = -ap[4] * roll - ap[5] * x[10]
        want2 = -ap[4] * pitch - ap[5] * x[11]
        have = np.zeros(3)
        for i in range(3):
            acc = 0.0
            for j in range(nth):
                acc += b[2 + i, j] * last_cmd[j]
            have[i] = acc
        d0, d1, d2 = want0 - have[0], want1 - have[1], want2 - have[2]
        for vi in range(vert.shape[0]):
            f[vert[vi]] = f[vert[vi]] + (bv_pinv[vi, 0] * d0 + bv_pinv[vi, 1] * d1 + bv_pinv[vi, 2] * d2)
    fs = np.empty(nth)
    sat(f, lo, hi, fs)
    h = dt / n_sub
    x0, x1, x2 = x[0], x[1], x[2]
    n_hits = 0
    ws = np.empty((6, x.shape[0]))
    m = obs.shape[0] + 5
    ids = np.empty(m, np.int64)
    normals = np.empty((m, 3))
    depths = np.empty(m)
    pv = np.empty((2, 3))
    for _ in range(n_sub):
        rk4(x, fs, cur, h, prm, m_inv, b, lo, hi, ws)
        n_hits = collide(x, obs, tank, ap[6], ap[7], in_contact, hits, n_hits, ids, normals, depths, pv)
    deriv(x, fs, cur, prm, m_inv, b, xdot)
    d0, d1, d2 = x[0] - x0, x[1] - x1, x[2] - x2
    return n_hits, math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
