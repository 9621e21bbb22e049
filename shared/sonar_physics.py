"""Simulated Ping360 echoes: what one ping at a head angle hears in a scenario's world. Pure numpy, no I/O.

Shared by the two services that stand in for a real sonar: the `sonar` service's simulated source
and the `ping360_emu` device emulator (the world is the scenario file, as for the camera; neither
service imports the other). `SonarScene(scenario).ping(pose, bearing, settings, seed=..., index=...)`
returns the `number_of_samples` 8-bit intensities a Ping360 would send for that ping; the same
arguments give the same bytes (speckle is seeded by the seed and the ping's index), so a lockstep
scan is reproducible whatever the scheduling.

The model, with the simplification each part makes:
- Beam: two-way pattern Gaussian in azimuth and elevation with -3 dB full widths `beam_h_deg`
  (2 deg) and `beam_v_deg` (25 deg), the product's figures; the axis is horizontal in the body
  frame (the head spins about body z). Sampled by `rays_h` x `rays_v` sub-rays within 1.5 widths.
- Objects (pillars, walls and so tunnel walls, boards, buoys) and the tank walls: each sub-ray
  stops at the first surface it meets (acoustic shadow). Wall end caps and pillar tops are left out.
- Floor and water surface: horizontal planes integrated exactly over the vertical beam for each
  azimuth sub-ray (range sample r sees the strip of the plane at slant range r), shadowed beyond
  the first full-height obstacle in that azimuth; the vehicle's roll and pitch are neglected there.
- Backscatter: Lambert's law mu cos^2(incidence) per surface kind; a patch of solid angle dOmega has
  area r^2 dOmega / cos(incidence), so after two-way spherical spreading (1/r^4) it returns
  mu cos(incidence) dOmega / r^2: extended surfaces fall as 1/r^2.
- Absorption, two-way: Ainslie & McColm (1998) at the ping's frequency for `temperature_c`,
  `salinity_ppt`, `ph` (fresh water at 15 C and 750 kHz: 0.16 dB/m; sea water more).
- Receiver: time-varied gain `tvg_db_per_decade` x log10(r) (20 undoes the 1/r^2 of extended
  surfaces, which is why Ping360 images look nearly flat in range), gain setting -6/0/+6 dB (our
  choice: the firmware's analog gain steps are not published), a pulse of the firmware's transmit
  duration (range resolution c tau / 2), log compression to 8 bits over `dynamic_range_db`.
- Speckle: fully developed (Rayleigh amplitude), correlated over one pulse length, seeded.
- Noise: a flat receiver noise floor after the gain, and volume backscatter of suspended particles
  in proportion to turbidity, weak at these ranges (sound is the sense murky water leaves intact).
- Ring-down: the transducer rings after the pulse: a return decaying over the first `ring_down_m`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from shared.config import ConfigError
from shared.ping360 import SPEED_OF_SOUND_MPS, PingSettings
from shared.scenario import Scenario, WorldObject

LN2 = math.log(2.0)
NO_HIT = 1e9  # range of a ray that meets nothing (finite: no inf * 0 in the geometry)
Vec3 = tuple[float, float, float]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SonarPhysics:
    """The simulation's parameters (not the device's settings: those come with each ping)."""

    beam_h_deg: float = 2.0
    beam_v_deg: float = 25.0
    rays_h: int = 5
    rays_v: int = 17
    temperature_c: float = 15.0
    salinity_ppt: float = 0.0  # a tank is fresh water; 35 for the sea
    ph: float = 8.0
    speed_of_sound_mps: float = SPEED_OF_SOUND_MPS
    tvg_db_per_decade: float = 20.0
    source_db: float = 66.0  # level of mu = 1 (0 dB), normal incidence, whole beam, 1 m, re the noise floor
    gain_step_db: float = 6.0  # per gain setting around normal (1)
    floor_db: float = -6.0  # level shown as 0 (the noise floor then reads about 25 of 255)
    dynamic_range_db: float = 60.0  # level shown as 255, above floor_db
    ring_down_m: float = 0.5
    ring_down_db: float = 50.0  # at the transducer, re the noise floor
    volume_db_per_ntu: float = -15.0  # volume backscatter at 1 NTU re the noise floor (+10 log10 NTU)
    speckle: bool = True
    # Lambert coefficients mu (dB) per surface kind: hard man-made surfaces, a sandy floor, a calm surface.
    mu_db: tuple[tuple[str, float], ...] = (
        ("pillar", -10.0),
        ("wall", -10.0),
        ("board", -12.0),
        ("tank", -10.0),
        ("buoy", 0.0),  # an air-filled float reflects almost all: its cross-section is the rigid sphere's
        ("floor", -22.0),
        ("surface", -30.0),
    )

    def __post_init__(self) -> None:
        if not (0.1 <= self.beam_h_deg <= 30 and 1 <= self.beam_v_deg <= 90):
            raise ConfigError("beam_h_deg in [0.1, 30], beam_v_deg in [1, 90]")
        if not (1 <= self.rays_h <= 64 and 1 <= self.rays_v <= 128):
            raise ConfigError("rays_h: 1..64, rays_v: 1..128")
        if not self.dynamic_range_db > 0 or not self.ring_down_m > 0:
            raise ConfigError("dynamic_range_db, ring_down_m: must be > 0")
        known = {"pillar", "wall", "board", "tank", "buoy", "floor", "surface"}
        if {k for k, _ in self.mu_db} != known:
            raise ConfigError(f"mu_db: one coefficient for each of {sorted(known)}")

    def mu(self, kind: str) -> float:
        return 10.0 ** (dict(self.mu_db)[kind] / 10.0)


def absorption_db_per_m(
    frequency_khz: float,
    temperature_c: float = 15.0,
    salinity_ppt: float = 0.0,
    ph: float = 8.0,
    depth_m: float = 0.0,
) -> float:
    """Sound absorption (Ainslie & McColm 1998): boric acid, magnesium sulphate and pure water."""
    f, t, s, z = frequency_khz, temperature_c, salinity_ppt, depth_m / 1000.0
    f1 = 0.78 * math.sqrt(s / 35.0) * math.exp(t / 26.0)
    f2 = 42.0 * math.exp(t / 17.0)
    boric = 0.106 * f1 * f * f / (f1 * f1 + f * f) * math.exp((ph - 8.0) / 0.56) if f1 > 0 else 0.0
    mgso4 = 0.52 * (1.0 + t / 43.0) * (s / 35.0) * f2 * f * f / (f2 * f2 + f * f) * math.exp(-z / 6.0)
    water = 0.00049 * f * f * math.exp(-(t / 27.0 + z / 17.0))
    return (boric + mgso4 + water) / 1000.0


def rotation_ned_from_body(euler_rad: Sequence[float]) -> np.ndarray:
    """ZYX Euler angles (roll, pitch, yaw) to the body-to-NED rotation matrix."""
    phi, theta, psi = (float(a) for a in euler_rad)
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


@dataclasses.dataclass(frozen=True)
class _Cylinder:
    cx: float
    cy: float
    r: float
    top: float
    bottom: float
    kind: str
    full: bool  # floor to surface: shadows the floor and the surface behind it


@dataclasses.dataclass(frozen=True)
class _Panel:
    """A vertical rectangle: from a to b horizontally, top..bottom in depth, `half` thick each side."""

    ax: float
    ay: float
    bx: float
    by: float
    half: float
    top: float
    bottom: float
    kind: str
    full: bool


@dataclasses.dataclass(frozen=True)
class _Sphere:
    cx: float
    cy: float
    cz: float
    r: float
    kind: str


class SonarScene:
    """A scenario's surfaces as the sonar hears them; `ping()` is one ping. Immutable after build."""

    def __init__(self, scenario: Scenario, physics: SonarPhysics | None = None) -> None:
        self.scenario = scenario
        self.physics = physics or SonarPhysics()
        p = self.physics
        self.floor_m = scenario.tank.floor_depth_m
        self.cylinders: list[_Cylinder] = []
        self.panels: list[_Panel] = []
        self.spheres: list[_Sphere] = []
        for o in scenario.objects:
            self._add(o)
        t = scenario.tank
        if not t.open_water:
            corners = [
                (t.x_min_m, t.y_min_m),
                (t.x_max_m, t.y_min_m),
                (t.x_max_m, t.y_max_m),
                (t.x_min_m, t.y_max_m),
            ]
            for (ax, ay), (bx, by) in zip(corners, corners[1:] + corners[:1], strict=True):
                self.panels.append(_Panel(ax, ay, bx, by, 0.0, 0.0, self.floor_m, "tank", True))
        # Sub-ray offsets (rad) within 1.5 beam widths and their two-way pattern weights x solid angle.
        bh, bv = math.radians(p.beam_h_deg), math.radians(p.beam_v_deg)
        self.az = _offsets(p.rays_h, 1.5 * bh)
        self.el = _offsets(p.rays_v, 1.5 * bv)
        self.d_az = 3.0 * bh / p.rays_h
        self.d_el = 3.0 * bv / p.rays_v
        self.w_az = _pattern(self.az, bh)
        self.w_el = _pattern(self.el, bv)
        self._beam_v = bv
        # Normalised so that a surface filling the whole beam at normal incidence, 1 m, mu = 1 is 0 dB.
        self._omega = float(np.sum(self.w_az) * self.d_az * np.sum(self.w_el * np.cos(self.el)) * self.d_el)

    def _add(self, o: WorldObject) -> None:
        floor = self.floor_m
        if o.kind == "pillar":
            top = floor - o.height_m if o.height_m > 0 else 0.0
            self.cylinders.append(
                _Cylinder(o.position_m[0], o.position_m[1], o.radius_m, top, floor, "pillar", top <= 0.0)
            )
        elif o.kind == "buoy":
            self.spheres.append(_Sphere(o.position_m[0], o.position_m[1], o.z_m, o.radius_m, "buoy"))
        elif o.kind == "wall":
            assert o.end_m is not None
            top = floor - o.height_m if o.height_m > 0 else 0.0
            self.panels.append(
                _Panel(*o.position_m, *o.end_m, o.thickness_m / 2, top, floor, "wall", top <= 0.0)
            )
        else:  # board: a panel across its facing direction (as the collision model has it)
            hx, hy = -math.sin(o.facing_rad), math.cos(o.facing_rad)
            px, py = o.position_m
            a = (px - hx * o.width_m / 2, py - hy * o.width_m / 2)
            b = (px + hx * o.width_m / 2, py + hy * o.width_m / 2)
            if o.height_m > 0:
                top, bottom = o.z_m - o.height_m / 2, o.z_m + o.height_m / 2
            else:
                top, bottom = 0.0, floor
            self.panels.append(
                _Panel(*a, *b, o.thickness_m / 2, top, bottom, "board", top <= 0.0 and bottom >= floor)
            )

    # --- geometry ------------------------------------------------------------------------------

    def _hits(self, o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """First hit of each ray (origin o, unit directions d (N, 3)): range, mu, cos(incidence), full-height."""
        n = d.shape[0]
        best = np.full(n, NO_HIT)
        mu = np.zeros(n)
        cos_inc = np.zeros(n)
        full = np.zeros(n, dtype=bool)
        p = self.physics

        def take(t: np.ndarray, c: np.ndarray, kind: str, is_full: bool) -> None:
            closer = t < best
            if np.any(closer):
                best[closer] = t[closer]
                mu[closer] = p.mu(kind)
                cos_inc[closer] = c[closer]
                full[closer] = is_full

        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        for c in self.cylinders:
            ox, oy = o[0] - c.cx, o[1] - c.cy
            a = dx * dx + dy * dy
            b = 2.0 * (dx * ox + dy * oy)
            cc = ox * ox + oy * oy - c.r * c.r
            disc = b * b - 4.0 * a * cc
            ok = (disc >= 0) & (a > 1e-12)
            t = np.where(ok, (-b - np.sqrt(np.maximum(disc, 0.0))) / np.maximum(2.0 * a, 1e-12), NO_HIT)
            z = o[2] + t * dz
            t = np.where((t > 1e-6) & (z >= c.top) & (z <= c.bottom), t, NO_HIT)
            hx, hy = (ox + t * dx) / c.r, (oy + t * dy) / c.r
            cos = np.abs(np.where(t < NO_HIT, -(hx * dx + hy * dy), 0.0))
            take(t, np.minimum(cos, 1.0), c.kind, c.full)
        for s in self.spheres:
            oc = o - np.array([s.cx, s.cy, s.cz])
            b = d @ oc
            cc = float(oc @ oc) - s.r * s.r
            disc = b * b - cc
            t = np.where(disc >= 0, -b - np.sqrt(np.maximum(disc, 0.0)), NO_HIT)
            t = np.where(t > 1e-6, t, NO_HIT)
            pt = oc[None, :] + t[:, None] * d
            cos = np.abs(np.where(t < NO_HIT, -np.sum(pt * d, axis=1) / s.r, 0.0))
            # A sphere only shadows here; its echo is added as a point target (`_point_targets`): too
            # small for the sub-rays to sample evenly.
            take(t, np.minimum(cos, 1.0), s.kind, False)
            mu[(best == t) & (t < NO_HIT)] = 0.0
        for w in self.panels:
            ex, ey = w.bx - w.ax, w.by - w.ay
            length = math.hypot(ex, ey)
            if length < 1e-9:
                continue
            ux, uy = ex / length, ey / length
            nx, ny = -uy, ux
            dn = dx * nx + dy * ny
            dist = (w.ax - o[0]) * nx + (w.ay - o[1]) * ny  # signed distance of the plane from the origin
            safe = np.where(np.abs(dn) > 1e-9, dn, 1.0)
            t = np.where(np.abs(dn) > 1e-9, dist / safe, NO_HIT)
            # The near face of a thick wall, not its mid-plane.
            t = t - w.half / np.maximum(np.abs(dn), 1e-3)
            s_along = (o[0] + t * dx - w.ax) * ux + (o[1] + t * dy - w.ay) * uy
            z = o[2] + t * dz
            inside = (
                (t > 1e-6)
                & (s_along >= -w.half)
                & (s_along <= length + w.half)
                & (z >= w.top)
                & (z <= w.bottom)
            )
            t = np.where(inside, t, NO_HIT)
            take(t, np.minimum(np.abs(dn), 1.0), w.kind, w.full)
        return best, mu, cos_inc, full

    # --- one ping ------------------------------------------------------------------------------

    def levels_db(
        self,
        position_ned_m: Sequence[float],
        euler_rad: Sequence[float],
        bearing_rad: float,
        settings: PingSettings,
        *,
        mount_frd_m: Vec3 = (0.0, 0.0, 0.0),
        turbidity_ntu: float | None = None,
    ) -> np.ndarray:
        """The expected echo level of each sample (dB re the noise floor), before speckle and noise."""
        return 10.0 * np.log10(
            np.maximum(
                self._intensity(position_ned_m, euler_rad, bearing_rad, settings, mount_frd_m, turbidity_ntu)[
                    0
                ],
                1e-12,
            )
        )

    def _intensity(
        self,
        position_ned_m: Sequence[float],
        euler_rad: Sequence[float],
        bearing_rad: float,
        settings: PingSettings,
        mount_frd_m: Vec3,
        turbidity_ntu: float | None,
    ) -> tuple[np.ndarray, int]:
        p = self.physics
        c = p.speed_of_sound_mps
        n = settings.number_of_samples
        bin_m = settings.bin_m(c)
        r = (np.arange(n) + 0.5) * bin_m
        rot = rotation_ned_from_body(euler_rad)
        origin = np.asarray(position_ned_m, dtype=float) + rot @ np.asarray(mount_frd_m, dtype=float)
        az = bearing_rad + self.az
        # Sub-rays: azimuth-major, elevation-minor; body FRD (elevation up is -z).
        ca, sa = np.cos(az)[:, None], np.sin(az)[:, None]
        ce, se = np.cos(self.el)[None, :], np.sin(self.el)[None, :]
        body = np.stack(
            [
                np.broadcast_to(ca * ce, (len(az), len(self.el))),
                np.broadcast_to(sa * ce, (len(az), len(self.el))),
                np.broadcast_to(-se, (len(az), len(self.el))),
            ],
            axis=-1,
        ).reshape(-1, 3)
        d = body @ rot.T
        t, mu, cos_inc, full = self._hits(origin, d)
        alpha = absorption_db_per_m(
            settings.transmit_frequency_khz, p.temperature_c, p.salinity_ppt, p.ph, max(0.0, float(origin[2]))
        )
        gain_db = p.source_db + (settings.gain - 1) * p.gain_step_db
        scale = 10.0 ** (gain_db / 10.0) / self._omega
        w = (
            (self.w_az[:, None] * self.w_el[None, :] * np.cos(self.el)[None, :]).reshape(-1)
            * self.d_az
            * self.d_el
        )
        acc = np.zeros(n + 1)
        hit = t < n * bin_m
        if np.any(hit):
            th = t[hit]
            level = mu[hit] * cos_inc[hit] * w[hit] / (th * th) * 10.0 ** (-2.0 * alpha * th / 10.0)
            level *= th ** (p.tvg_db_per_decade / 10.0) * scale
            _splat(acc, th / bin_m - 0.5, level)
        for s in self.spheres:
            # Rigid sphere, geometric: backscattering cross-section a^2 / 4, off-axis by the beam pattern.
            v = np.array([s.cx, s.cy, s.cz]) - origin
            dist = float(np.linalg.norm(v))
            rng = dist - s.r
            if not 0.0 < rng < n * bin_m:
                continue
            u = rot.T @ (v / dist)
            d_az = math.atan2(
                math.sin(math.atan2(u[1], u[0]) - bearing_rad), math.cos(math.atan2(u[1], u[0]) - bearing_rad)
            )
            d_el = math.asin(max(-1.0, min(1.0, -u[2])))
            pattern = math.exp(
                -4.0 * LN2 * ((d_az / math.radians(p.beam_h_deg)) ** 2 + (d_el / self._beam_v) ** 2)
            )
            sigma = p.mu(s.kind) * s.r * s.r / 4.0
            level = (
                sigma
                * pattern
                / rng**4
                * 10.0 ** (-2.0 * alpha * rng / 10.0)
                * rng ** (p.tvg_db_per_decade / 10.0)
            )
            _splat(acc, np.array([rng / bin_m - 0.5]), np.array([level * scale * self._omega]))
        # Floor and surface, per azimuth sub-ray, shadowed beyond the first full-height obstacle.
        t2 = t.reshape(len(az), len(self.el))
        f2 = full.reshape(len(az), len(self.el))
        centre = len(self.el) // 2
        block = np.where(f2[:, centre], t2[:, centre], NO_HIT)  # horizontal distance, near enough
        absorb = 10.0 ** (-2.0 * alpha * r / 10.0) * r ** (p.tvg_db_per_decade / 10.0) * scale
        for h, kind in ((self.floor_m - float(origin[2]), "floor"), (float(origin[2]), "surface")):
            if h <= 0.01:
                continue
            sin_b = np.where(r > h, h / np.maximum(r, 1e-9), 0.0)
            valid = r > h
            beta = np.arcsin(np.clip(sin_b, 0.0, 1.0))
            w_v = np.exp(-4.0 * LN2 * (beta / self._beam_v) ** 2)
            horiz = np.sqrt(np.maximum(r * r - h * h, 0.0))
            # Strip of the plane per range bin and azimuth sub-ray: mu sin^2(b) daz dr / r^3.
            base = p.mu(kind) * sin_b**2 * self.d_az * bin_m / np.maximum(r, 1e-9) ** 3 * w_v * absorb
            shadow = horiz[None, :] < block[:, None]
            plane = np.sum(self.w_az[:, None] * np.where(shadow, base[None, :], 0.0), axis=0)
            acc[:n] += np.where(valid, plane, 0.0)
        pulse_bins = settings.applied_transmit_us() * 1e-6 * c / 2.0 / bin_m
        kernel = np.ones(max(1, int(round(pulse_bins))))
        echo = np.convolve(acc[:n], kernel)[:n] * min(1.0, pulse_bins)
        ntu = (
            self.scenario.water.turbidity_ntu if turbidity_ntu is None or turbidity_ntu < 0 else turbidity_ntu
        )
        volume = 10.0 ** ((p.volume_db_per_ntu + 10.0 * math.log10(max(ntu, 1e-3))) / 10.0)
        ring = 10.0 ** ((p.ring_down_db * np.clip(1.0 - r / p.ring_down_m, 0.0, 1.0)) / 10.0) * (
            r < p.ring_down_m
        )
        return echo + volume + ring, len(kernel)

    def ping(
        self,
        position_ned_m: Sequence[float],
        euler_rad: Sequence[float],
        bearing_rad: float,
        settings: PingSettings,
        *,
        seed: int,
        index: int,
        mount_frd_m: Vec3 = (0.0, 0.0, 0.0),
        turbidity_ntu: float | None = None,
    ) -> np.ndarray:
        """The ping's `number_of_samples` intensities (uint8), as the device sends them in `data`.

        `bearing_rad`: the beam's direction in the body frame (0 ahead, + to starboard);
        `seed`, `index`: the speckle's seed and the ping's number (same pair, same noise)."""
        p = self.physics
        signal, corr = self._intensity(
            position_ned_m, euler_rad, bearing_rad, settings, mount_frd_m, turbidity_ntu
        )
        n = len(signal)
        total = signal + 1.0  # + the receiver noise floor (0 dB)
        if p.speckle:
            rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(index) & 0xFFFFFFFF])
            z = rng.standard_normal(n + corr) + 1j * rng.standard_normal(n + corr)
            k = np.ones(corr) / math.sqrt(2.0 * corr)
            s = np.abs(np.convolve(z, k, mode="valid")[:n]) ** 2
            total = total * s
        level = 10.0 * np.log10(np.maximum(total, 1e-12))
        out = (level - p.floor_db) * (255.0 / p.dynamic_range_db)
        return np.clip(np.round(out), 0, 255).astype(np.uint8)


def _offsets(count: int, half_width: float) -> np.ndarray:
    if count == 1:
        return np.zeros(1)
    step = 2.0 * half_width / count
    return -half_width + step * (np.arange(count) + 0.5)


def _pattern(offsets: np.ndarray, fwhm: float) -> np.ndarray:
    """Two-way beam pattern (intensity), -3 dB at +-fwhm/2."""
    return np.exp(-4.0 * LN2 * (offsets / fwhm) ** 2)


def _splat(acc: np.ndarray, pos: np.ndarray, value: np.ndarray) -> None:
    """Add `value` at fractional sample positions, shared linearly between the two neighbours."""
    pos = np.clip(pos, 0.0, len(acc) - 2.0)
    i = np.floor(pos).astype(int)
    f = pos - i
    np.add.at(acc, i, value * (1.0 - f))
    np.add.at(acc, i + 1, value * f)
