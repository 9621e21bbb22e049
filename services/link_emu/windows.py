"""Surfacing windows: when the vehicle is at the surface (so the surface link is usable).

Two sources, both pure: a schedule of [start, end) windows in seconds on the service's clock
(from the scenario or from config), or the vehicle's depth with a hysteresis band so a vehicle
bobbing at the threshold does not flap between links.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from shared.config import ConfigError


class WindowSchedule:
    """Surfaced while t is in one of the [start, end) windows (seconds)."""

    def __init__(self, windows_s: Sequence[tuple[float, float]]) -> None:
        ws = sorted((float(a), float(b)) for a, b in windows_s)
        for a, b in ws:
            if not (math.isfinite(a) and math.isfinite(b) and 0 <= a < b):
                raise ConfigError(
                    f"surface_windows_s: each window is [start, end) with 0 <= start < end, got {(a, b)}"
                )
        self.windows_s = tuple(ws)

    def surfaced(self, t_s: float) -> bool:
        return any(a <= t_s < b for a, b in self.windows_s)

    def next_window_s(self, t_s: float) -> float | None:
        """Seconds until the surface link opens: 0 inside a window, None if no window is left."""
        if self.surfaced(t_s):
            return 0.0
        later = [a for a, _ in self.windows_s if a > t_s]
        return min(later) - t_s if later else None


class DepthSurfacing:
    """Surfaced when depth < surface_depth_m; submerged again below surface_depth_m + hysteresis_m."""

    def __init__(self, surface_depth_m: float, hysteresis_m: float = 0.1) -> None:
        if not math.isfinite(surface_depth_m) or not (math.isfinite(hysteresis_m) and hysteresis_m >= 0):
            raise ConfigError("surface_depth_m and surface_hysteresis_m must be finite, hysteresis >= 0")
        self.surface_depth_m = surface_depth_m
        self.hysteresis_m = hysteresis_m
        self.is_surfaced = False
        self.seen = False

    def update(self, depth_m: float) -> bool:
        if not math.isfinite(depth_m):
            return self.is_surfaced  # a bad depth sample changes nothing
        self.seen = True
        if self.is_surfaced:
            self.is_surfaced = depth_m < self.surface_depth_m + self.hysteresis_m
        else:
            self.is_surfaced = depth_m < self.surface_depth_m
        return self.is_surfaced
