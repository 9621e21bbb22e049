"""Pure underwater camera renderer: scenario + pose -> BGR image (numpy/OpenCV, no I/O).

Geometry: a pinhole camera looking along the vehicle's body x axis (right = body y, down = body
z), one ray per pixel, intersected analytically (vectorised) with the scenario's objects, the tank
walls, the floor and the water surface. Objects are clipped to their screen-space bounding box so
a small far pillar costs a few hundred pixels, not the whole frame.

Optics (physics-control-vision-links.md section 3), per RGB channel, all in linear radiance:
- water: beam attenuation c = c_water(Jerlov) + NTU/0.85, particle scattering b = 0.85 c_p
  (Kirk: b/NTU ~ 1 m^-1), absorption a = c - b; diffuse attenuation (Kirk)
  K_d = sqrt(a^2 + 0.264 a b) / mu0 sets the ambient light at depth, E(d) = E(0) e^(-K_d d).
- object radiance J = rho * (E(d_hit) * ambient shading + lamp), Lambertian; the lamp sits at
  the camera with a cos^n beam and e^(-g r)/r^2 falloff.
- direct (unscattered) J e^(-c z) + forward-scattered J (e^(-g z) - e^(-c z)) blurred with a
  range-dependent Gaussian (Jaffe-McGlamery; g = a + (1 - f_fwd) b keeps the small-angle
  scattered light in the image) + backscatter B_inf (1 - e^(-c z)), B_inf = (b/c) E(d) + a
  lamp-lit veil near the camera.
- sensor: vignetting, auto exposure (exposure time, then gain: low light -> noise), motion blur from
  the body rates over the exposure when they are given,
  shot + read noise seeded by (seed, seq), gamma and 8-bit quantisation.

Public API (kept stable for the detector and enhance helpers):
    RenderParams, WaterOptics, water_optics(water, turbidity_ntu=-1.0),
    render_view(scenario, position_ned_m, euler_rad, params, seq=0, *, angular_velocity_body_radps=None)
        -> (H, W, 3) uint8 BGR,
    render_with_range(...) -> (image, range_m (H, W) float32, inf where nothing is hit),
    project_point(point_ned_m, position_ned_m, euler_rad, params) -> (u, v) pixel or None,
    Renderer(scenario, params).render(position_ned_m, euler_rad, seq) (reuse for speed).

Speed: the environment pass and the optics' element-wise arithmetic run compiled (numba, kernels in
`_kernels.py`, cached like the simulator's) where numba is installed; they do numpy's float32
arithmetic in numpy's order and use numpy's exponentials, so frames are pixel-identical to the
numpy path (`Renderer(..., compiled=False)`, or UVLA_RENDER_COMPILED=0; tests/camera/
test_render_compiled.py). A log line says which path runs.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from shared.scenario import Scenario, Water, WorldObject

Vec3 = tuple[float, float, float]

# Jerlov diffuse attenuation K_d at 650/525/450 nm (R, G, B), m^-1 (reference section 3.2).
JERLOV_K_RGB: dict[str, tuple[float, float, float]] = {
    "I": (0.356, 0.050, 0.018),
    "IA": (0.360, 0.055, 0.026),
    "IB": (0.365, 0.060, 0.036),
    "II": (0.384, 0.078, 0.071),
    "III": (0.418, 0.112, 0.138),
    "1C": (0.452, 0.146, 0.205),
    "3C": (0.460, 0.200, 0.390),
    "5C": (0.540, 0.310, 0.560),
    "7C": (0.630, 0.490, 0.890),
    "9C": (0.760, 0.780, 1.600),
}
NTU_TO_C = 1.0 / 0.85  # particle beam attenuation per NTU, m^-1 (reference table: c ~ NTU/0.85 + 0.05)
PARTICLE_ALBEDO = 0.85  # single-scattering albedo of mineral turbidity (b/c)
PARTICLE_ABSORB_RGB = np.array([0.8, 1.0, 1.3], np.float32)  # silt absorbs a little more in the blue
SNELL_COS = math.cos(math.asin(1.0 / 1.333))  # Snell's window half-angle, 48.6 deg
log = logging.getLogger("uvla.camera")
_kernels: Any = None
_kernels_tried = False


def compiled_kernels() -> Any:
    """services.camera._kernels (numba), or None: numba missing, a failed build, or UVLA_RENDER_COMPILED=0."""
    global _kernels, _kernels_tried
    if not _kernels_tried:
        _kernels_tried = True
        if os.environ.get("UVLA_RENDER_COMPILED", "1") == "0":
            log.info("renderer: numpy path", extra={"why": "UVLA_RENDER_COMPILED=0"})
        else:
            try:
                os.environ.setdefault("NUMBA_CACHE_DIR", str(Path.home() / ".cache" / "uvla" / "numba"))
                from services.camera import _kernels as k  # noqa: PLC0415 - optional

                _kernels = k
                log.info("renderer: compiled (numba) environment and optics")
            except Exception as e:  # the numpy path renders the same frames (to the last bit of an exp)
                log.warning("renderer: numpy path", extra={"why": f"{type(e).__name__}: {e}"[:300]})
    return _kernels


@dataclasses.dataclass(frozen=True, kw_only=True)
class RenderParams:
    """Camera, lighting and sensor settings. Defaults: a BlueROV2-like low-light camera."""

    width: int = 640
    height: int = 480
    fov_deg: float = 80.0  # horizontal field of view
    max_render_width: int = 320  # ray-cast at most this wide, then upscale (speed)
    turbidity_ntu: float = -1.0  # -1: the scenario's water
    seed: int = 0
    noise: bool = True
    vignetting: float = 0.35  # relative fall-off at the image corner
    forward_scatter: bool = True
    forward_fraction: float = 0.75  # share of particle scattering that stays in the image (small angles)
    lamp_power: float = 0.5  # irradiance at 1 m on axis, relative to surface daylight; 0 = off
    lamp_beam_exp: float = 3.0  # cos^n beam
    camera_offset_body_m: Vec3 = (0.2, 0.0, 0.0)
    target_mean: float = 0.18  # auto exposure aims the mean linear signal here
    min_gain: float = 0.02  # auto exposure: shortest exposure relative to the daylight setting
    max_exposure: float = 32.0  # auto exposure: longest exposure relative to the daylight setting
    max_gain: float = 16.0  # amplifier gain limit (24 dB) after the longest exposure
    full_well_e: float = 12000.0  # electrons at full scale, white surface in daylight (shot noise)
    read_noise_e: float = 3.0
    base_exposure_s: float = 0.004  # exposure time at unit gain; 0: no motion blur
    max_exposure_s: float = 1.0 / 30.0  # longest real exposure (a frame); more gain is electronic

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ValueError("width/height: must be in [16, 8192]")
        if not 10.0 <= self.fov_deg <= 170.0:
            raise ValueError("fov_deg: must be in [10, 170]")
        if self.max_render_width < 16:
            raise ValueError("max_render_width: must be >= 16")
        if self.turbidity_ntu != -1.0 and not 0.0 <= self.turbidity_ntu <= 1000.0:
            raise ValueError("turbidity_ntu: -1 (scenario's) or in [0, 1000]")
        if not (0 < self.min_gain <= 1.0 <= self.max_gain and self.max_exposure >= 1.0):
            raise ValueError("exposure: 0 < min_gain <= 1 <= max_gain, max_exposure >= 1")
        if not (self.full_well_e > 0 and self.read_noise_e >= 0):
            raise ValueError("sensor: full_well_e > 0, read_noise_e >= 0")

    @property
    def focal_px(self) -> float:
        return self.width / 2.0 / math.tan(math.radians(self.fov_deg) / 2.0)


@dataclasses.dataclass(frozen=True)
class WaterOptics:
    """Per-channel (R, G, B) inherent/apparent optical properties, m^-1."""

    c: np.ndarray  # beam attenuation
    b: np.ndarray  # scattering
    a: np.ndarray  # absorption
    kd: np.ndarray  # diffuse attenuation of downwelling light
    g: np.ndarray  # attenuation of the (direct + small-angle forward) image-forming light
    ntu: float


def water_optics(water: Water, turbidity_ntu: float = -1.0, forward_fraction: float = 0.75) -> WaterOptics:
    ntu = water.turbidity_ntu if turbidity_ntu < 0 else turbidity_ntu
    k_water = np.array(JERLOV_K_RGB.get(water.jerlov_type, JERLOV_K_RGB["II"]), np.float32)
    c_p = np.float32(ntu * NTU_TO_C)
    b_p = PARTICLE_ALBEDO * c_p * np.ones(3, np.float32)
    a_p = (1.0 - PARTICLE_ALBEDO) * c_p * PARTICLE_ABSORB_RGB
    b = b_p + 0.003  # pure-water scattering
    a = k_water + a_p  # K_d of clear water is a fair proxy for its absorption
    c = a + b
    kd = np.sqrt(a * a + 0.264 * a * b) / 0.85  # Kirk 1984, mu0 ~ 0.85
    kd = np.maximum(kd, k_water)
    g = a + (1.0 - forward_fraction) * b
    return WaterOptics(c=c, b=b, a=a, kd=kd.astype(np.float32), g=g, ntu=float(ntu))


def rotation_ned_from_body(euler_rad: Sequence[float]) -> np.ndarray:
    """ZYX (yaw, pitch, roll) rotation matrix, body -> NED."""
    phi, theta, psi = (float(v) for v in euler_rad)
    if not all(math.isfinite(v) for v in (phi, theta, psi)):
        raise ValueError(f"euler_rad must be finite, got {tuple(euler_rad)}")
    cf, sf, ct, st, cp, sp = (
        math.cos(phi),
        math.sin(phi),
        math.cos(theta),
        math.sin(theta),
        math.cos(psi),
        math.sin(psi),
    )
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def _srgb_to_linear(rgb: Sequence[int] | np.ndarray) -> np.ndarray:
    return (np.asarray(rgb, np.float32) / 255.0) ** 2.2


def _internal_size(params: RenderParams) -> tuple[int, int]:
    w = min(params.width, params.max_render_width)
    h = max(8, round(params.height * w / params.width))
    return w, h


def project_point(
    point_ned_m: Sequence[float],
    position_ned_m: Sequence[float],
    euler_rad: Sequence[float],
    params: RenderParams,
) -> tuple[float, float] | None:
    """Pixel (u, v) at output resolution (pixel centres at +0.5) of a NED point, None if behind."""
    R = rotation_ned_from_body(euler_rad)
    cam = np.asarray(position_ned_m, float) + R @ np.asarray(params.camera_offset_body_m, float)
    p = R.T @ (np.asarray(point_ned_m, float) - cam)
    if p[0] <= 1e-6:
        return None
    f = params.focal_px
    return params.width / 2.0 + f * p[1] / p[0], params.height / 2.0 + f * p[2] / p[0]


def _letter_texture(obj: WorldObject, size: int = 96) -> np.ndarray:
    """Board face: background colour with the letter drawn large, linear RGB float32."""
    aspect = (obj.height_m or obj.width_m) / obj.width_m
    tw, th = size, max(8, round(size * aspect))
    img = np.empty((th, tw, 3), np.uint8)
    img[:] = obj.color_rgb
    if obj.letter:
        scale = 0.028 * min(tw, th)
        thick = max(2, round(min(tw, th) / 12))
        (lw, lh), base = cv2.getTextSize(obj.letter, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
        org = ((tw - lw) // 2, (th + lh) // 2)
        cv2.putText(img, obj.letter, org, cv2.FONT_HERSHEY_SIMPLEX, scale, obj.letter_rgb, thick, cv2.LINE_AA)
    lin = _srgb_to_linear(img.reshape(-1, 3)).reshape(th, tw, 3)
    return np.ascontiguousarray(lin.transpose(2, 0, 1))  # planar (3, th, tw)


class _Frame:
    """Per-pixel hit buffers for one frame at internal resolution; colour planes are (3, h, w)."""

    def __init__(self, h: int, w: int) -> None:
        self.t = np.full((h, w), np.inf, np.float32)
        self.albedo = np.zeros((3, h, w), np.float32)
        self.shade = np.zeros((h, w), np.float32)  # ambient shading factor (normal vs downwelling light)
        self.cos_view = np.zeros((h, w), np.float32)  # cosine between the normal and the ray back (lamp)
        self.emissive = np.zeros((h, w), bool)  # the water surface: radiance, not a reflector


class Renderer:
    """Renders one scenario; caches ray directions, optics and textures between frames."""

    def __init__(
        self, scenario: Scenario, params: RenderParams | None = None, *, compiled: bool = True
    ) -> None:
        self.scenario = scenario
        self.params = params or RenderParams()
        p = self.params
        self._k = compiled_kernels() if compiled else None
        self.w, self.h = _internal_size(p)
        f = p.focal_px * self.w / p.width
        u = (np.arange(self.w, dtype=np.float32) + 0.5 - self.w / 2.0) / f
        v = (np.arange(self.h, dtype=np.float32) + 0.5 - self.h / 2.0) / f
        uu, vv = np.meshgrid(u, v)
        norm = np.sqrt(1.0 + uu * uu + vv * vv)
        # (3, h*w): rotating gives one contiguous array per NED component (fast element-wise maths).
        self.rays_cam = np.stack([1.0 / norm, uu / norm, vv / norm]).reshape(3, -1).astype(np.float32)
        self.cos_axis = (1.0 / norm).astype(np.float32)
        self.focal_int = f
        self.optics = water_optics(scenario.water, p.turbidity_ntu, p.forward_fraction)
        self.textures = {o.id: _letter_texture(o) for o in scenario.objects if o.kind == "board"}
        self.albedo = {o.id: _srgb_to_linear(o.color_rgb) for o in scenario.objects}
        self.floor_albedo = _srgb_to_linear(scenario.tank.floor_rgb)
        self.wall_albedo = np.clip(self.floor_albedo * 1.6, 0, 0.9).astype(np.float32)
        r = 1.0 - p.vignetting * ((uu * f) ** 2 + (vv * f) ** 2) / ((self.w / 2.0) ** 2 + (self.h / 2.0) ** 2)
        self.vignette = np.clip(r, 0.0, 1.0).astype(np.float32)[None]
        self._noise: np.ndarray | None = None
        # Sun/sky light direction (towards the light): mostly from above, a little from the south-west,
        # so vertical pillars get a shaded side and look round.
        sun = np.array([-0.35, -0.45, -0.82])
        self.sun = tuple(float(v) for v in sun / np.linalg.norm(sun))
        lut_x = np.linspace(0.0, 1.0, 4096, dtype=np.float32)
        self.gamma_lut = np.round(255.0 * lut_x ** (1.0 / 2.2)).astype(np.uint8)
        # Per pixel and constant: the lamp's beam (numpy's float32 power, as the numpy path has it).
        self.beam = (
            (p.lamp_power * self.cos_axis**p.lamp_beam_exp).astype(np.float32) if p.lamp_power > 0 else None
        )
        t = scenario.tank
        self._tank = np.array(
            [1.0 if t.open_water else 0.0, t.x_min_m, t.x_max_m, t.y_min_m, t.y_max_m, t.floor_depth_m]
        )
        self._albedos = np.concatenate([self.floor_albedo, self.wall_albedo]).astype(np.float32)
        op = self.optics
        chans = []
        for k in range(3):
            c, g, kd, b = (float(v[k]) for v in (op.c, op.g, op.kd, op.b))
            s0 = 0.3
            kk = 2.0 * g + 1.0 / s0
            chans.append(
                [
                    c,
                    g,
                    kd,
                    0.02 * b * math.exp(-2.0 * g * s0) / (s0 * s0) / kk,
                    (b / c) * float(scenario.water.surface_irradiance),
                    kk,
                ]
            )
        self._chans = np.array(chans)

    @property
    def compiled(self) -> bool:
        """Whether the environment and optics run compiled (else numpy)."""
        return self._k is not None

    # geometry -----------------------------------------------------------------------------------------

    def _bbox(self, corners: np.ndarray, cam: Vec3, R: np.ndarray) -> tuple[slice, slice] | None:
        """Screen rectangle (internal pixels) covering world points; None when off screen."""
        pc = (corners - np.asarray(cam)) @ R  # rows: camera-frame coordinates
        if np.all(pc[:, 0] <= 0.0):
            return None  # the whole (convex) bounding box is behind the camera
        if np.any(pc[:, 0] <= 0.05):
            return slice(0, self.h), slice(0, self.w)  # straddles the camera plane: no culling
        f = self.focal_int
        us = self.w / 2.0 + f * pc[:, 1] / pc[:, 0]
        vs = self.h / 2.0 + f * pc[:, 2] / pc[:, 0]
        c0, c1 = max(0, int(math.floor(us.min())) - 1), min(self.w, int(math.ceil(us.max())) + 1)
        r0, r1 = max(0, int(math.floor(vs.min())) - 1), min(self.h, int(math.ceil(vs.max())) + 1)
        if c0 >= c1 or r0 >= r1:
            return None
        return slice(r0, r1), slice(c0, c1)

    def _vertical_extent(self, obj: WorldObject) -> tuple[float, float]:
        floor = self.scenario.tank.floor_depth_m
        top = 0.0 if obj.height_m <= 0 else max(0.0, floor - obj.height_m)
        return top, floor

    def _commit(
        self,
        fr: _Frame,
        sl: tuple[slice, slice],
        t: np.ndarray,
        hit: np.ndarray,
        albedo: np.ndarray,
        shade: np.ndarray | float,
        cos_view: np.ndarray | float,
    ) -> None:
        tt = fr.t[sl]
        m = hit & (t < tt)
        if not m.any():
            return
        tt[m] = t[m]
        alb = fr.albedo[:, sl[0], sl[1]]
        alb[:, m] = albedo[:, m] if albedo.ndim == 3 else albedo[:, None]
        fr.shade[sl][m] = shade[m] if isinstance(shade, np.ndarray) else shade
        fr.cos_view[sl][m] = cos_view[m] if isinstance(cos_view, np.ndarray) else cos_view
        fr.emissive[sl][m] = False

    def _pillar(self, fr: _Frame, obj: WorldObject, cam: Vec3, R: np.ndarray, d: np.ndarray) -> None:
        px, py = obj.position_m
        r = obj.radius_m
        top, floor = self._vertical_extent(obj)
        corners = np.array(
            [[px + sx * r, py + sy * r, z] for sx in (-1, 1) for sy in (-1, 1) for z in (top, floor)]
        )
        sl = self._bbox(corners, cam, R)
        if sl is None:
            return
        dx, dy, dz = d[0][sl], d[1][sl], d[2][sl]
        ox, oy = cam[0] - px, cam[1] - py
        a = dx * dx + dy * dy + 1e-12
        b = ox * dx + oy * dy
        c0 = ox * ox + oy * oy - r * r
        disc = b * b - a * c0
        sq = np.sqrt(np.maximum(disc, 0.0))
        t = (-b - sq) / a
        z = cam[2] + t * dz
        hit = (disc > 0) & (t > 0) & (z >= top) & (z <= floor)
        nx = (ox + t * dx) / r
        ny = (oy + t * dy) / r
        shade = 0.45 + 0.55 * np.maximum(0.0, nx * self.sun[0] + ny * self.sun[1]) * 1.6
        cos_view = np.maximum(0.0, -(nx * dx + ny * dy))
        self._commit(fr, sl, t, hit, self.albedo[obj.id], shade, cos_view)
        if obj.height_m > 0 and top > 0:
            tc = (top - cam[2]) / np.where(np.abs(dz) > 1e-9, dz, 1e-9)
            hx, hy = ox + tc * dx, oy + tc * dy
            hitc = (tc > 0) & (hx * hx + hy * hy <= r * r)
            self._commit(fr, sl, tc, hitc, self.albedo[obj.id], 1.0, np.maximum(dz, 0.0))

    def _buoy(self, fr: _Frame, obj: WorldObject, cam: Vec3, R: np.ndarray, d: np.ndarray) -> None:
        cx, cy = obj.position_m
        ctr = np.array([cx, cy, obj.z_m])
        r = obj.radius_m
        corners = np.array(
            [ctr + r * np.array([sx, sy, sz]) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
        )
        sl = self._bbox(corners, cam, R)
        if sl is None:
            return
        dx, dy, dz = d[0][sl], d[1][sl], d[2][sl]
        oc = np.asarray(cam) - ctr
        ocx, ocy, ocz = (float(v) for v in oc)
        b = dx * ocx + dy * ocy + dz * ocz
        c0 = float(oc @ oc - r * r)
        disc = b * b - c0
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        hit = (disc > 0) & (t > 0)
        nx, ny, nz = (ocx + t * dx) / r, (ocy + t * dy) / r, (ocz + t * dz) / r
        shade = 0.45 + 0.55 * np.maximum(0.0, nx * self.sun[0] + ny * self.sun[1] + nz * self.sun[2]) * 1.6
        cos_view = np.maximum(0.0, -(nx * dx + ny * dy + nz * dz))
        self._commit(fr, sl, t, hit, self.albedo[obj.id], shade, cos_view)

    def _panel(
        self,
        fr: _Frame,
        cam: Vec3,
        R: np.ndarray,
        d: np.ndarray,
        centre: np.ndarray,
        normal: np.ndarray,
        half_w: float,
        z_range: tuple[float, float],
        albedo: np.ndarray,
        texture: np.ndarray | None,
    ) -> None:
        """A vertical rectangle: `centre` (x, y) on the floor plan, `normal` horizontal, depth z_range."""
        nx, ny = float(normal[0]), float(normal[1])
        hvec = (-ny, nx)
        cx, cy = float(centre[0]), float(centre[1])
        z0, z1 = z_range
        corners = np.array(
            [[cx + s * half_w * hvec[0], cy + s * half_w * hvec[1], z] for s in (-1, 1) for z in (z0, z1)]
        )
        sl = self._bbox(corners, cam, R)
        if sl is None:
            return
        dx, dy, dz = d[0][sl], d[1][sl], d[2][sl]
        denom = dx * nx + dy * ny
        safe = np.where(np.abs(denom) > 1e-9, denom, 1e-9)
        t = ((cx - cam[0]) * nx + (cy - cam[1]) * ny) / safe
        hxr = cam[0] + t * dx - cx
        hyr = cam[1] + t * dy - cy
        s = hxr * hvec[0] + hyr * hvec[1]
        z = cam[2] + t * dz
        hit = (t > 0) & (np.abs(s) <= half_w) & (z >= z0) & (z <= z1)
        cos_view = np.abs(denom)
        shade = 0.45 + 0.55 * abs(float(nx * self.sun[0] + ny * self.sun[1])) * 1.6
        if texture is None:
            self._commit(fr, sl, t, hit, albedo, shade, cos_view)
            return
        th, tw = texture.shape[1:]
        # Seen from the front (ray against the normal) the viewer's right is -hvec.
        col = np.clip(((0.5 - s / (2 * half_w)) * tw).astype(np.int32), 0, tw - 1)
        row = np.clip(((z - z0) / (z1 - z0) * th).astype(np.int32), 0, th - 1)
        tex = texture[:, row, col]
        alb = np.where((denom < 0)[None], tex, albedo[:, None, None])
        self._commit(fr, sl, t, hit, alb, shade, cos_view)

    def _board(self, fr: _Frame, obj: WorldObject, cam: Vec3, R: np.ndarray, d: np.ndarray) -> None:
        n = np.array([math.cos(obj.facing_rad), math.sin(obj.facing_rad), 0.0])
        hh = (obj.height_m or obj.width_m) / 2.0
        ctr = np.array(obj.position_m)
        self._panel(
            fr,
            cam,
            R,
            d,
            ctr,
            n,
            obj.width_m / 2,
            (obj.z_m - hh, obj.z_m + hh),
            self.albedo[obj.id],
            self.textures[obj.id],
        )

    def _wall(self, fr: _Frame, obj: WorldObject, cam: Vec3, R: np.ndarray, d: np.ndarray) -> None:
        assert obj.end_m is not None
        a, b = np.array(obj.position_m), np.array(obj.end_m)
        seg = b - a
        length = float(np.hypot(*seg))
        if length <= 0:
            return
        n = np.array([-seg[1], seg[0], 0.0]) / length
        self._panel(
            fr, cam, R, d, (a + b) / 2, n, length / 2, self._vertical_extent(obj), self.albedo[obj.id], None
        )

    def _environment(self, fr: _Frame, cam: Vec3, d: np.ndarray) -> None:
        """Tank walls, floor and surface: every ray ends on one of them (or at infinity in open water)."""
        tank = self.scenario.tank
        dx, dy, dz = d[0], d[1], d[2]
        inf = np.float32(np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = np.float32(1.0) / dz
            t_floor = np.where(dz > 1e-6, (tank.floor_depth_m - cam[2]) * inv_z, inf)
            t_surf = np.where(dz < -1e-6, -cam[2] * inv_z, inf)
            on_floor = t_floor < t_surf
            t = np.where(on_floor, t_floor, t_surf)
            if tank.open_water:
                on_wall = np.zeros(t.shape, bool)
                on_xwall = on_wall
            else:
                # Distance to the wall the ray heads for over the speed towards it (inf when parallel).
                tx = np.where(dx > 0, tank.x_max_m - cam[0], cam[0] - tank.x_min_m) / np.abs(dx)
                ty = np.where(dy > 0, tank.y_max_m - cam[1], cam[1] - tank.y_min_m) / np.abs(dy)
                on_xwall = tx <= ty  # a wall of constant x: its tiles run along y and z
                t_wall = np.where(on_xwall, tx, ty)
                on_wall = t_wall < t
                t = np.where(on_wall, t_wall, t)
        on_floor &= ~on_wall
        on_surf = ~on_floor & ~on_wall & np.isfinite(t)
        # Pool tiles: 0.5 m squares with dark grout, in the plane of whatever the ray hit.
        inv_tile = np.float32(2.0)
        hx = (cam[0] + t * dx) * inv_tile
        hy = (cam[1] + t * dy) * inv_tile
        hz = (cam[2] + t * dz) * inv_tile
        u1 = np.where(on_wall & on_xwall, hy, hx)
        u2 = np.where(on_wall, hz, hy)
        f1 = np.abs(u1 - np.rint(u1))  # distance to the nearest grout line, in tiles
        f2 = np.abs(u2 - np.rint(u2))
        scale = np.where(np.minimum(f1, f2) < 0.05, np.float32(0.45), np.float32(1.0))
        fr.t[...] = t
        fa, wa = self.floor_albedo, self.wall_albedo
        for k in range(3):
            fr.albedo[k] = (wa[k] + on_floor * (fa[k] - wa[k])) * scale
        fr.shade[...] = np.where(on_floor, np.float32(1.0), np.float32(0.45 + 0.2 * 1.6 * 0.55))
        fr.cos_view[...] = np.where(on_floor, np.maximum(dz, 0.0), np.maximum(np.abs(dx), np.abs(dy)) * 0.8)
        fr.emissive[...] = on_surf
        # Surface seen from below: bright inside Snell's window, dim (internal reflection) outside.
        if on_surf.any():
            window = 0.12 + 0.9 * np.clip((-dz - SNELL_COS) / 0.08 + 0.5, 0.0, 1.0)
            for k, tint in enumerate((0.92, 0.97, 1.0)):
                np.copyto(fr.albedo[k], window * tint, where=on_surf)

    # optics -------------------------------------------------------------------------------------------

    def _linear(
        self, position_ned_m: Sequence[float], euler_rad: Sequence[float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Planar linear RGB radiance (3, h, w) at internal resolution and the range map (h, w)."""
        p, op, sc = self.params, self.optics, self.scenario
        R = rotation_ned_from_body(euler_rad)
        cam_np = np.asarray(position_ned_m, float) + R @ np.asarray(p.camera_offset_body_m, float)
        if not np.all(np.isfinite(cam_np)):
            raise ValueError(f"camera pose must be finite, got position {tuple(position_ned_m)}")
        # Keep the camera in the water volume (a vehicle at the surface or touching a wall would
        # otherwise see the world from outside); Python floats: float64 numpy scalars would promote
        # every float32 array op to float64.
        tank = sc.tank
        eps = 1e-3
        cz = min(max(float(cam_np[2]), 0.0), tank.floor_depth_m - eps)
        if tank.open_water:
            cam = (float(cam_np[0]), float(cam_np[1]), cz)
        else:
            cam = (
                min(max(float(cam_np[0]), tank.x_min_m + eps), tank.x_max_m - eps),
                min(max(float(cam_np[1]), tank.y_min_m + eps), tank.y_max_m - eps),
                cz,
            )
        # NED ray directions, (3, h, w). Element-wise rather than a BLAS matmul: a 3x3 by 3xN product
        # goes multi-threaded in BLAS and contends for cores for no gain.
        fr = _Frame(self.h, self.w)
        d = np.empty((3, self.h, self.w), np.float32)
        if self._k is not None:
            n = self.h * self.w
            self._k.environment(
                self.rays_cam,
                R,
                np.array(cam),
                self._tank,
                self._albedos,
                SNELL_COS,
                d.reshape(3, n),
                fr.t.reshape(n),
                fr.albedo.reshape(3, n),
                fr.shade.reshape(n),
                fr.cos_view.reshape(n),
                fr.emissive.reshape(n),
            )
        else:
            rx, ry, rz = self.rays_cam
            for k in range(3):
                d[k] = (float(R[k, 0]) * rx + float(R[k, 1]) * ry + float(R[k, 2]) * rz).reshape(
                    self.h, self.w
                )
            self._environment(fr, cam, d)
        for obj in sc.objects:
            {"pillar": self._pillar, "buoy": self._buoy, "board": self._board, "wall": self._wall}[obj.kind](
                fr, obj, cam, R, d
            )
        out = np.empty((3, self.h, self.w), np.float32)
        fwd = np.empty((3, self.h, self.w), np.float32) if p.forward_scatter else None
        if self._k is not None:
            return self._optics_compiled(fr, d, cam, out, fwd), fr.t
        t = np.minimum(fr.t, np.float32(1e3))
        dz = d[2]
        e0 = float(sc.water.surface_irradiance)
        zhit = np.maximum(cam[2] + t * dz, 0.0)
        # The veil forms within ~1/c of the camera; look-up brightens it (downwelling light dominates).
        zveil = np.maximum(cam[2] + np.minimum(t, 1.0 / float(op.c[1])) * dz * 0.5, 0.0)
        veil_dir = (0.55 - 0.35 * dz) * 0.6
        lamp_on = p.lamp_power > 0
        if lamp_on:
            beam = p.lamp_power * self.cos_axis**p.lamp_beam_exp
            tl = np.maximum(t, 0.2)
            lamp_geom = beam * fr.cos_view / (tl * tl)
            s0 = 0.3  # lamp-camera baseline: the lamp-lit veil starts here
            t_s0 = np.maximum(t, s0) - s0
        for k in range(3):
            c, g, kd, b = (float(v[k]) for v in (op.c, op.g, op.kd, op.b))
            alb = fr.albedo[k]
            att_c = np.exp(-c * t)
            # Light scattered through small angles still illuminates and still forms a (blurred)
            # image: lamp paths and the forward-scatter term attenuate with g, not c.
            att_g = np.exp(-g * t)
            radiance = alb * e0 * np.exp(-kd * zhit) * fr.shade
            if lamp_on:
                radiance += alb * lamp_geom * att_g
            radiance = np.where(fr.emissive, alb * e0, radiance)
            # Backscatter veil B_inf (1 - e^(-c z)), B_inf = (b/c) E at the veil's depth.
            veil = (b / c) * e0 * np.exp(-kd * zveil) * veil_dir * (1.0 - att_c)
            if lamp_on:
                # Lamp-lit veil: integral over the ray of b e^(-2 g s) / s^2 from s0, the integrand
                # taken as exponential in s (exact for clear water at long range, and for turbid water).
                kk = 2.0 * g + 1.0 / s0
                scale = 0.02 * b * math.exp(-2.0 * g * s0) / (s0 * s0) / kk
                veil += scale * beam * (1.0 - np.exp(-kk * t_s0))
            out[k] = radiance * att_c + veil
            if fwd is not None:
                fwd[k] = radiance * (att_g - att_c)
        return self._forward_scatter(out, fwd, t), fr.t

    def _optics_compiled(
        self, fr: _Frame, d: np.ndarray, cam: Vec3, out: np.ndarray, fwd: np.ndarray | None
    ) -> np.ndarray:
        """The optics of `_linear` with its element-wise arithmetic fused (numba); numpy's exponentials."""
        k, p, op, n = self._k, self.params, self.optics, self.h * self.w
        assert k is not None  # only called once the kernels are loaded
        lamp_on = p.lamp_power > 0
        beam = (self.beam if self.beam is not None else self.cos_axis).reshape(n)
        t, zhit, zveil, veil_dir, lamp_geom, t_s0 = (np.empty(n, np.float32) for _ in range(6))
        k.optics_pre(
            fr.t.reshape(n),
            d[2].reshape(n),
            fr.cos_view.reshape(n),
            beam,
            cam[2],
            1.0 / float(op.c[1]),
            lamp_on,
            t,
            zhit,
            zveil,
            veil_dir,
            lamp_geom,
            t_s0,
        )
        alb, shade, emissive = fr.albedo.reshape(3, n), fr.shade.reshape(n), fr.emissive.reshape(n)
        o3 = out.reshape(3, n)
        f3 = (fwd if fwd is not None else out).reshape(3, n)
        for ch in range(3):
            c, g, kd, lamp_scale, veil_scale, kk = (float(v) for v in self._chans[ch])
            # The same numpy expressions as the numpy path: the same float32 exponentials, bit for bit.
            att_c, att_g = np.exp(-c * t), np.exp(-g * t)
            e_hit, e_veil = np.exp(-kd * zhit), np.exp(-kd * zveil)
            e_lamp = np.exp(-kk * t_s0) if lamp_on else t_s0
            k.optics_channel(
                alb[ch],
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
                float(self.scenario.water.surface_irradiance),
                veil_scale,
                lamp_scale,
                lamp_on,
                fwd is not None,
                o3[ch],
                f3[ch],
            )
        return self._forward_scatter(out, fwd, t.reshape(self.h, self.w))

    def _forward_scatter(self, out: np.ndarray, fwd: np.ndarray | None, t: np.ndarray) -> np.ndarray:
        op = self.optics
        if fwd is not None:
            # Forward scatter: a blur whose width grows with range (two widths blended by b z).
            wgt = np.clip(float(op.b[1]) / 6.0 * t, 0.0, 1.0) if self._k is None else t
            sig1, sig2 = 0.01 * self.focal_int, 0.05 * self.focal_int
            half = (max(1, self.w // 2), max(1, self.h // 2))
            for k in range(3):
                f1 = cv2.GaussianBlur(fwd[k], (0, 0), sig1)
                # The wide blur at half resolution: same result for a smooth kernel, a quarter of the work.
                small = cv2.GaussianBlur(
                    cv2.resize(fwd[k], half, interpolation=cv2.INTER_AREA), (0, 0), sig2 / 2
                )
                f2 = cv2.resize(small, (self.w, self.h), interpolation=cv2.INTER_LINEAR)
                if self._k is not None:
                    n = self.h * self.w
                    self._k.forward_add(
                        out[k].reshape(n), f1.reshape(n), f2.reshape(n), t.reshape(n), float(op.b[1]) / 6.0
                    )
                else:
                    out[k] += f1 + wgt * (f2 - f1)
        return out

    def render_linear(
        self, position_ned_m: Sequence[float], euler_rad: Sequence[float], seq: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Linear RGB radiance (h, w, 3) at internal resolution, before the sensor, and the range (h, w)."""
        planar, rng = self._linear(position_ned_m, euler_rad)
        return planar.transpose(1, 2, 0), rng

    def _noise_planes(self, seq: int) -> np.ndarray:
        """Unit Gaussian noise (3, h, w) for frame `seq`: a window into a pool drawn once from the seed.

        Drawing fresh normals costs more than the rest of the sensor model; a (seed, seq)-hashed
        offset into a 2-frame pool keeps frames deterministic and different.
        """
        n = 3 * self.h * self.w
        if self._noise is None:
            self._noise = np.random.default_rng(self.params.seed).standard_normal(2 * n, dtype=np.float32)
        x = (self.params.seed * 0x9E3779B97F4A7C15 + (seq + 1) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
        x ^= x >> 31
        off = (x * 0x94D049BB133111EB & 0xFFFFFFFFFFFFFFFF) % n
        return self._noise[off : off + n].reshape(3, self.h, self.w)

    def _sensor(self, planar: np.ndarray, seq: int, rates_radps: Sequence[float] | None = None) -> np.ndarray:
        p = self.params
        img = planar * self.vignette
        mean = float(img.mean())
        # Auto exposure: exposure time first (more photons, up to max_exposure x the daylight setting),
        # then amplifier gain (same photons, so low light turns into noise), down to min_gain when bright.
        total = p.target_mean / mean if mean > 0 else math.inf
        total = min(p.max_exposure * p.max_gain, max(p.min_gain, total))
        exposure = min(total, p.max_exposure)
        gain = total / exposure
        if rates_radps is not None and p.base_exposure_s > 0:
            img = self._motion_blur(img, rates_radps, min(p.base_exposure_s * exposure, p.max_exposure_s))
        if self._k is not None:  # the same arithmetic fused (numba), written straight into BGR
            n = self.h * self.w
            bgr: np.ndarray = np.empty((self.h, self.w, 3), np.uint8)
            noise = self._noise_planes(seq).reshape(3, n) if p.noise else img.reshape(3, n)
            scale = gain / p.full_well_e if p.noise else total
            self._k.sensor_out(
                np.ascontiguousarray(img).reshape(3, n),
                noise,
                p.full_well_e * exposure,
                p.read_noise_e**2,
                scale,
                p.noise,
                self.gamma_lut,
                bgr.reshape(n, 3),
            )
        elif p.noise:
            e = img * np.float32(p.full_well_e * exposure)  # electrons collected
            e += self._noise_planes(seq) * np.sqrt(e + np.float32(p.read_noise_e**2))  # shot + read noise
            img = e * np.float32(gain / p.full_well_e)
        else:
            img *= np.float32(total)
        if self._k is None:
            q = np.clip(img * 4095.0, 0, 4095).astype(np.uint16)  # 12-bit ADC, then gamma to 8 bit
            lut = self.gamma_lut
            bgr = cv2.merge([lut[q[2]], lut[q[1]], lut[q[0]]])
        if (self.w, self.h) != (p.width, p.height):
            bgr = cv2.resize(bgr, (p.width, p.height), interpolation=cv2.INTER_LINEAR)
        return bgr

    def _motion_blur(self, img: np.ndarray, rates_radps: Sequence[float], exposure_s: float) -> np.ndarray:
        """Box blur along the image motion of a rotating camera during the exposure.

        Yaw rate (body z) moves the image sideways, pitch rate (body y) up/down, by rate x exposure x f
        pixels; roll and translation are left out (small at ROV speeds over one exposure).
        """
        _, q, r = (float(v) for v in rates_radps)
        kx = int(round(abs(r) * exposure_s * self.focal_int))
        ky = int(round(abs(q) * exposure_s * self.focal_int))
        if kx < 2 and ky < 2:
            return img
        ksize = (max(1, min(kx, self.w // 4)), max(1, min(ky, self.h // 4)))
        out = np.empty_like(img)
        for k in range(3):
            out[k] = cv2.blur(img[k], ksize, borderType=cv2.BORDER_REPLICATE)
        return out

    def render(
        self,
        position_ned_m: Sequence[float],
        euler_rad: Sequence[float],
        seq: int = 0,
        *,
        angular_velocity_body_radps: Sequence[float] | None = None,
    ) -> np.ndarray:
        """BGR uint8 (height, width, 3); body rates (p, q, r), when given, add motion blur."""
        planar, _ = self._linear(position_ned_m, euler_rad)
        return self._sensor(planar, seq, angular_velocity_body_radps)

    def render_with_range(
        self,
        position_ned_m: Sequence[float],
        euler_rad: Sequence[float],
        seq: int = 0,
        *,
        angular_velocity_body_radps: Sequence[float] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        planar, rng = self._linear(position_ned_m, euler_rad)
        img = self._sensor(planar, seq, angular_velocity_body_radps)
        if rng.shape != img.shape[:2]:
            rng = cv2.resize(rng, (self.params.width, self.params.height), interpolation=cv2.INTER_NEAREST)
        return img, rng


@functools.lru_cache(maxsize=8)
def _renderer(scenario: Scenario, params: RenderParams) -> Renderer:
    return Renderer(scenario, params)


def render_view(
    scenario: Scenario,
    position_ned_m: Sequence[float],
    euler_rad: Sequence[float],
    params: RenderParams | None = None,
    seq: int = 0,
    *,
    angular_velocity_body_radps: Sequence[float] | None = None,
) -> np.ndarray:
    """The forward camera image (params.height, params.width, 3) uint8 BGR; deterministic in (params.seed, seq).

    Body rates (p, q, r) in rad/s, when given, blur the image along its motion over the exposure.
    """
    return _renderer(scenario, params or RenderParams()).render(
        position_ned_m, euler_rad, seq, angular_velocity_body_radps=angular_velocity_body_radps
    )


def render_with_range(
    scenario: Scenario,
    position_ned_m: Sequence[float],
    euler_rad: Sequence[float],
    params: RenderParams | None = None,
    seq: int = 0,
    *,
    angular_velocity_body_radps: Sequence[float] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The image and the ground-truth range map (m along each pixel's ray, inf where nothing is hit)."""
    return _renderer(scenario, params or RenderParams()).render_with_range(
        position_ned_m, euler_rad, seq, angular_velocity_body_radps=angular_velocity_body_radps
    )


def main() -> int:  # python -m services.camera.render: build the compiled kernels' cache (make setup)
    import sys  # noqa: PLC0415

    from shared.scenario import load_scenario  # noqa: PLC0415

    logging.basicConfig(stream=sys.stdout, level=logging.INFO, format="%(message)s")
    r = Renderer(load_scenario("case_study"), RenderParams(width=320, height=240))
    r.render((0.0, 0.0, 1.5), (0.0, 0.0, 0.0), 0, angular_velocity_body_radps=(0.0, 0.3, 0.3))
    print(f"renderer: {'compiled' if r.compiled else 'numpy'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
