"""The sonar fan: pings drawn into a picture, and the picture's geometry (which pixel is which range
and bearing). No I/O.

Two services agree on it: the `sonar` service draws the fan it publishes on `sonar/image`, and the
embedded executor (services/heuristic_vlm/sonar_view.py) reads contacts back out of the fan that the
cerebellum shows it as a second image, knowing the geometry from the one line the prompt carries
(`FanGeometry.describe()`, read back by `parse_description`) and the image's width.

The picture: seen from above, in the vehicle's body frame at the newest ping: forward up, starboard
right, the sonar head at the bottom centre (at the centre when the sector is wider than 180 deg).
Grey level is echo intensity (0..255 as the device sent it; the strongest sample within a pixel).
The overlay (range rings, sector edges, the vehicle) is dark blue, about 50 in grey, below any echo
worth the name, and is drawn only where the echo is weaker. Pings are kept by absolute bearing
(head bearing + vehicle yaw at the ping), so a turning vehicle turns the picture under it instead
of smearing it, and, when the pings carry the vehicle's position, each is drawn from where it was
taken: a vehicle closing in at 0.4 m/s moves a metre while a 180 deg sector is scanned, and an echo
heard ahead at the start of the scan is that much nearer at its end. A bearing not pinged for
`max_age_s` fades out.
"""

from __future__ import annotations

import dataclasses
import math
import re

import cv2
import numpy as np

OVERLAY_BGR = (150, 60, 0)  # grey ~52
OVERLAY_UNDER = 80  # the overlay shows only where the echo is weaker than this
TWO_PI = 2.0 * math.pi


def ring_step_m(range_m: float) -> float:
    """Range rings: about five over the range, at 1, 2 or 5 x 10^k metres."""
    raw = range_m / 5.0
    k = 10.0 ** math.floor(math.log10(raw))
    return next(m * k for m in (1.0, 2.0, 5.0, 10.0) if m * k >= raw * 0.999)


@dataclasses.dataclass(frozen=True, kw_only=True)
class FanGeometry:
    """Where things are in the picture. `width_px` is the picture's width; the height follows."""

    range_m: float
    half_sector_rad: float
    width_px: int = 320

    def __post_init__(self) -> None:
        if not 0.5 <= self.range_m <= 100.0:
            raise ValueError("range_m: must be in [0.5, 100]")
        if not 0.01 <= self.half_sector_rad <= math.pi + 1e-9:
            raise ValueError("half_sector_rad: must be in (0, pi]")
        if not 32 <= self.width_px <= 2048 or self.width_px % 2:
            raise ValueError("width_px: an even number in [32, 2048]")

    @property
    def m_per_px(self) -> float:
        return 2.0 * self.range_m / self.width_px

    @property
    def behind_m(self) -> float:
        """How far the picture reaches behind the head (0 for a sector up to 180 deg)."""
        return 0.0 if self.half_sector_rad <= math.pi / 2 + 1e-9 else self.range_m

    @property
    def height_px(self) -> int:
        return int(round(self.width_px * (self.range_m + self.behind_m) / (2.0 * self.range_m)))

    @property
    def origin_px(self) -> tuple[float, float]:
        """(u, v) of the sonar head, in pixel coordinates (pixel centres are integers)."""
        return self.width_px / 2.0 - 0.5, self.range_m / self.m_per_px - 0.5

    def polar_of(self, u: np.ndarray | float, v: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Range (m) and body bearing (rad, + starboard) of pixel centres."""
        u0, v0 = self.origin_px
        y = (np.asarray(u, dtype=float) - u0) * self.m_per_px
        x = (v0 - np.asarray(v, dtype=float)) * self.m_per_px
        return np.hypot(x, y), np.arctan2(y, x)

    def pixel_of(
        self, range_m: np.ndarray | float, bearing_rad: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (u, v) of a range and body bearing."""
        u0, v0 = self.origin_px
        r, b = np.asarray(range_m, dtype=float), np.asarray(bearing_rad, dtype=float)
        return u0 + r * np.sin(b) / self.m_per_px, v0 - r * np.cos(b) / self.m_per_px

    def describe(self) -> str:
        """The line a prompt carries so that a reader of the picture knows its scale."""
        where = "bottom centre" if self.behind_m == 0 else "centre"
        return (
            f"sonar fan: {self.range_m:.1f} m range, {math.degrees(2 * self.half_sector_rad):.0f} deg sector, "
            f"vehicle at the {where}, forward up, starboard right, rings every {ring_step_m(self.range_m):g} m"
        )


_DESCRIPTION = re.compile(r"sonar fan: (\d+(?:\.\d+)?) m range, (\d+(?:\.\d+)?) deg sector")


def parse_description(text: str, width_px: int) -> FanGeometry | None:
    """The geometry from a `describe()` line found anywhere in `text` and the picture's width."""
    m = _DESCRIPTION.search(text)
    if not m:
        return None
    try:
        return FanGeometry(
            range_m=float(m.group(1)),
            half_sector_rad=math.radians(float(m.group(2))) / 2.0,
            width_px=width_px,
        )
    except ValueError:
        return None


class FanAccumulator:
    """The scan so far: one row of range bins per bearing bin, kept by absolute bearing (NED yaw).

    `add()` a ping, `render()` the picture for a heading. Pure; the sonar service owns one."""

    def __init__(self, geometry: FanGeometry, *, bearing_bins: int = 800, max_age_s: float = 10.0) -> None:
        self.geometry = geometry
        self.n_b = bearing_bins
        self.n_r = int(math.ceil(geometry.range_m / geometry.m_per_px))
        self.max_age_ns = int(max_age_s * 1e9)
        self.polar = np.zeros((self.n_b, self.n_r), np.uint8)
        self.stamp_ns = np.full(self.n_b, -1, np.int64)
        self.origin_ne_m = np.full((self.n_b, 2), np.nan)  # where each bearing was pinged from (NaN: unknown)
        self._last_origin = np.zeros(2)
        self.pings = 0
        h, w = geometry.height_px, geometry.width_px
        vv, uu = np.mgrid[0:h, 0:w]
        r, b = geometry.polar_of(uu, vv)
        self._inside = (r <= geometry.range_m) & (np.abs(b) <= geometry.half_sector_rad + 1e-9)
        self._range32 = r.astype(np.float32)
        self._col = np.clip((r / geometry.m_per_px).astype(np.int64), 0, self.n_r - 1)
        self._bearing = b
        self._overlay = self._draw_overlay()

    def _row(self, bearing_world_rad: np.ndarray | float) -> np.ndarray:
        return (
            np.floor((np.asarray(bearing_world_rad) % TWO_PI) / TWO_PI * self.n_b).astype(np.int64)
        ) % self.n_b

    def add(
        self,
        bearing_world_rad: float,
        width_rad: float,
        intensities: np.ndarray,
        range_m: float,
        stamp_ns: int,
        origin_ne_m: tuple[float, float] | None = None,
    ) -> None:
        """One ping: its samples (0..range_m, uint8) over the bearings within width_rad of its own,
        taken from `origin_ne_m` (north, east) when the vehicle's position is known."""
        data = np.asarray(intensities, dtype=np.uint8)
        if data.size == 0 or not range_m > 0:
            return
        # Samples -> range bins, keeping each bin's strongest sample (a thin echo must not wash out).
        edges = np.floor(np.arange(self.n_r) * self.geometry.m_per_px / range_m * data.size).astype(np.int64)
        edges = np.clip(edges, 0, data.size - 1)
        row = np.maximum.reduceat(data, edges)
        beyond = np.arange(self.n_r) * self.geometry.m_per_px >= range_m
        row[beyond] = 0
        # Half a bin more on each side: neighbouring pings one step apart leave no empty bin between them.
        half = max(width_rad, TWO_PI / self.n_b) / 2.0 + TWO_PI / self.n_b / 2.0
        rows = np.unique(
            self._row(
                np.linspace(
                    bearing_world_rad - half,
                    bearing_world_rad + half,
                    max(2, int(math.ceil(2 * half / TWO_PI * self.n_b)) + 1),
                )
            )
        )
        self.polar[rows] = row
        self.stamp_ns[rows] = stamp_ns
        self.origin_ne_m[rows] = origin_ne_m if origin_ne_m is not None else (math.nan, math.nan)
        if origin_ne_m is not None:
            self._last_origin = np.array(origin_ne_m, dtype=float)
        self.pings += 1

    def render(
        self, yaw_rad: float, now_ns: int, position_ne_m: tuple[float, float] | None = None
    ) -> np.ndarray:
        """The picture (H, W, 3) uint8 BGR for the vehicle heading `yaw_rad` (NED) at `now_ns`, seen
        from `position_ne_m` when given (pings that know where they were taken are moved to it)."""
        fresh = (self.stamp_ns >= 0) & (now_ns - self.stamp_ns <= self.max_age_ns)
        polar = np.where(fresh[:, None], self.polar, 0).astype(np.uint8)
        world = self._bearing + yaw_rad
        rows = self._row(world)
        col = self._col
        if position_ne_m is not None and np.isfinite(self.origin_ne_m[:, 0]).any():
            # Each pixel's world point, seen from the place its bearing was pinged from; the bearing
            # from there picks the row (twice: the first guess is the bearing from here).
            # Relative to here (float32: centimetres are plenty, and it halves the cost).
            world32 = world.astype(np.float32)
            pn = self._range32 * np.cos(world32)
            pe = self._range32 * np.sin(world32)
            # A bearing pinged without a position is taken as pinged from where the last ping was.
            origins = np.where(np.isfinite(self.origin_ne_m), self.origin_ne_m, self._last_origin)
            origins = (origins - np.asarray(position_ne_m, dtype=float)).astype(np.float32)
            for _ in range(2):
                o = origins[rows]
                rows = self._row(np.arctan2(pe - o[..., 1], pn - o[..., 0]))
            o = origins[rows]
            r = np.hypot(pn - o[..., 0], pe - o[..., 1])
            col = (r / self.geometry.m_per_px).astype(np.int64)
            col = np.where(col < self.n_r, col, -1)
        picked = np.where(col >= 0, polar[rows, np.clip(col, 0, self.n_r - 1)], 0)
        grey = np.where(self._inside, picked, 0).astype(np.uint8)
        img = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
        show = self._overlay & (grey < OVERLAY_UNDER)
        img[show] = OVERLAY_BGR
        return img

    def _draw_overlay(self) -> np.ndarray:
        g = self.geometry
        h, w = g.height_px, g.width_px
        layer = np.zeros((h, w), np.uint8)
        u0, v0 = g.origin_px
        centre = (int(round(u0)), int(round(v0)))
        start = -90.0 - math.degrees(g.half_sector_rad)  # cv2 angles: clockwise from +u (right)
        end = -90.0 + math.degrees(g.half_sector_rad)
        step = ring_step_m(g.range_m)
        k = 1
        while k * step <= g.range_m + 1e-9:
            radius = int(round(k * step / g.m_per_px))
            cv2.ellipse(layer, centre, (radius, radius), 0.0, start, end, 255, 1)
            label_u, label_v = g.pixel_of(k * step, -min(g.half_sector_rad, math.pi / 2) + 0.12)
            cv2.putText(
                layer, f"{k * step:g}m", (int(label_u), int(label_v)), cv2.FONT_HERSHEY_PLAIN, 0.8, 255, 1
            )
            k += 1
        if g.half_sector_rad < math.pi - 1e-6:
            for side in (-1.0, 1.0):
                eu, ev = g.pixel_of(g.range_m, side * g.half_sector_rad)
                cv2.line(layer, centre, (int(round(float(eu))), int(round(float(ev)))), 255, 1)
        # The vehicle: a small triangle pointing forward.
        s = max(3, w // 80)
        tri = np.array(
            [[centre[0], centre[1] - 2 * s], [centre[0] - s, centre[1] + s], [centre[0] + s, centre[1] + s]]
        )
        cv2.fillConvexPoly(layer, tri.astype(np.int32), 255)
        return layer > 0
