"""numba kernels of the renderer (services/camera/render.py): ray directions + environment, and the optics.

Each is the numpy code of `Renderer._environment` / `Renderer._linear` fused into one pass over the
pixels, in float32 as numpy computes it (NumPy 2 promotion: a Python float next to a float32 array is
cast to float32; where numpy goes float64, here too). The exponentials are the C library's expf, not
numpy's vectorised one, so values can differ in the last bit; tests/camera/test_render_compiled.py
states what that does to the 8-bit frames. Imported only when numba is installed.
"""

from __future__ import annotations

import math

import numba
import numpy as np

njit = numba.njit(cache=True, fastmath=False, nogil=True)
F = np.float32


@njit
def environment(rays, r, cam, tank, albedos, snell_cos, d, t_out, alb_out, shade_out, cos_out, emis_out):
    """rays (3, n); r (3, 3) float64; cam (3,) float64; tank: open, x_min, x_max, y_min, y_max, floor;
    albedos: floor (3), wall (3) float32. Writes d (3, n) and the frame buffers (flattened)."""
    n = rays.shape[1]
    r00, r01, r02 = F(r[0, 0]), F(r[0, 1]), F(r[0, 2])
    r10, r11, r12 = F(r[1, 0]), F(r[1, 1]), F(r[1, 2])
    r20, r21, r22 = F(r[2, 0]), F(r[2, 1]), F(r[2, 2])
    c0, c1, c2 = cam[0], cam[1], cam[2]
    open_water = tank[0] > 0
    floor_dist = F(tank[5] - c2)
    surf_dist = F(-c2)
    x_hi, x_lo = tank[2] - c0, c0 - tank[1]
    y_hi, y_lo = tank[4] - c1, c1 - tank[3]
    eps = F(1e-6)
    inf = F(np.inf)
    shade_wall = F(0.45 + 0.2 * 1.6 * 0.55)
    snell = F(snell_cos)
    tints = (F(0.92), F(0.97), F(1.0))
    for i in range(n):
        rx, ry, rz = rays[0, i], rays[1, i], rays[2, i]
        dx = r00 * rx + r01 * ry + r02 * rz
        dy = r10 * rx + r11 * ry + r12 * rz
        dz = r20 * rx + r21 * ry + r22 * rz
        d[0, i], d[1, i], d[2, i] = dx, dy, dz
        inv_z = F(1.0) / dz
        t_floor = floor_dist * inv_z if dz > eps else inf
        t_surf = surf_dist * inv_z if dz < -eps else inf
        on_floor = t_floor < t_surf
        t32 = t_floor if on_floor else t_surf
        on_wall = False
        on_xwall = False
        if open_water:
            hx = (F(c0) + t32 * dx) * F(2.0)
            hy = (F(c1) + t32 * dy) * F(2.0)
            u1, u2 = hx, hy
            f1 = abs(u1 - np.rint(u1))
            f2 = abs(u2 - np.rint(u2))
            grout = min(f1, f2) < F(0.05)
            t_fin = t32
        else:
            # numpy computes these in float64 (a Python-float array over a float32 one)
            adx, ady = float(abs(dx)), float(abs(dy))
            tx = (
                (x_hi if dx > 0 else x_lo) / adx
                if adx > 0
                else (
                    math.inf
                    if (x_hi if dx > 0 else x_lo) > 0
                    else (-math.inf if (x_hi if dx > 0 else x_lo) < 0 else math.nan)
                )
            )
            ty = (
                (y_hi if dy > 0 else y_lo) / ady
                if ady > 0
                else (
                    math.inf
                    if (y_hi if dy > 0 else y_lo) > 0
                    else (-math.inf if (y_hi if dy > 0 else y_lo) < 0 else math.nan)
                )
            )
            on_xwall = tx <= ty
            t_wall = tx if on_xwall else ty
            t64 = float(t32)
            on_wall = t_wall < t64
            if on_wall:
                t64 = t_wall
            hx = (c0 + t64 * float(dx)) * 2.0
            hy = (c1 + t64 * float(dy)) * 2.0
            hz = (c2 + t64 * float(dz)) * 2.0
            u1 = hy if (on_wall and on_xwall) else hx
            u2 = hz if on_wall else hy
            f1 = abs(u1 - np.rint(u1))
            f2 = abs(u2 - np.rint(u2))
            grout = min(f1, f2) < 0.05
            t_fin = F(t64)
        if on_wall:
            on_floor = False
        on_surf = (not on_floor) and (not on_wall) and np.isfinite(t_fin)
        scale = F(0.45) if grout else F(1.0)
        fl = F(1.0) if on_floor else F(0.0)
        t_out[i] = t_fin
        for k in range(3):
            wa = albedos[3 + k]
            alb_out[k, i] = (wa + fl * (albedos[k] - wa)) * scale
        shade_out[i] = F(1.0) if on_floor else shade_wall
        cos_out[i] = max(dz, F(0.0)) if on_floor else max(abs(dx), abs(dy)) * F(0.8)
        emis_out[i] = on_surf
        if on_surf:
            x = (-dz - snell) / F(0.08) + F(0.5)
            window = F(0.12) + F(0.9) * min(max(x, F(0.0)), F(1.0))
            for k in range(3):
                alb_out[k, i] = window * tints[k]


@njit
def optics_pre(
    t_in, dz_in, cos_view, beam, cam_z, c_veil, lamp_on, t, zhit, zveil, veil_dir, lamp_geom, t_s0
):
    """The per-pixel terms of the optics that do not depend on the channel (t_in: the frame's range)."""
    s0 = F(0.3)
    for i in range(t_in.shape[0]):
        ti = min(t_in[i], F(1e3))
        dz = dz_in[i]
        t[i] = ti
        zhit[i] = max(F(cam_z) + ti * dz, F(0.0))
        zveil[i] = max(F(cam_z) + min(ti, F(c_veil)) * dz * F(0.5), F(0.0))
        veil_dir[i] = (F(0.55) - F(0.35) * dz) * F(0.6)
        if lamp_on:
            tl = max(ti, F(0.2))
            lamp_geom[i] = beam[i] * cos_view[i] / (tl * tl)
            t_s0[i] = max(ti, s0) - s0


@njit
def optics_channel(
    alb,
    shade,
    emissive,
    beam,
    lamp_geom,
    veil_dir,
    att_c,
    att_g,
    e_hit,
    e_veil,
    e_lamp,
    e0,
    veil_scale,
    lamp_scale,
    lamp_on,
    fwd_on,
    out,
    fwd,
):
    """One channel's radiance, veil and forward-scatter source from numpy's exponentials (the same bits)."""
    e0f = F(e0)
    vs = F(veil_scale)
    ls = F(lamp_scale)
    for i in range(alb.shape[0]):
        a = alb[i]
        ac = att_c[i]
        radiance = a * e0f * e_hit[i] * shade[i]
        if lamp_on:
            radiance = radiance + a * lamp_geom[i] * att_g[i]
        if emissive[i]:
            radiance = a * e0f
        veil = vs * e_veil[i] * veil_dir[i] * (F(1.0) - ac)
        if lamp_on:
            veil = veil + ls * beam[i] * (F(1.0) - e_lamp[i])
        out[i] = radiance * ac + veil
        if fwd_on:
            fwd[i] = radiance * (att_g[i] - ac)


@njit
def forward_add(out, f1, f2, t, wscale):
    """out += f1 + clip(wscale * t, 0, 1) * (f2 - f1), for one channel."""
    ws = F(wscale)
    for i in range(out.shape[0]):
        w = min(max(ws * t[i], F(0.0)), F(1.0))
        out[i] = out[i] + (f1[i] + w * (f2[i] - f1[i]))


@njit
def sensor_out(img, noise, e_scale, read2, out_scale, noisy, lut, bgr):
    """Electrons, shot + read noise, gain, 12-bit ADC, gamma LUT, BGR interleaved (img: (3, n) vignetted)."""
    es, r2, os_ = F(e_scale), F(read2), F(out_scale)
    n = img.shape[1]
    for k in range(3):
        for i in range(n):
            if noisy:
                e = img[k, i] * es
                e = e + noise[k, i] * np.sqrt(e + r2)
                v = e * os_
            else:
                v = img[k, i] * os_
            q = min(max(v * F(4095.0), F(0.0)), F(4095.0))
            bgr[i, 2 - k] = lut[np.uint16(q)]
