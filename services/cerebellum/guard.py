"""The collision guard: a motion command that would bring the hull within `clearance_m` of a sonar
return is replaced by hold. Independent of any model; pure (pings, a pose and a clock in, a verdict out).

What it knows: each ping's nearest return (the first `min_samples` samples in a row at or above
`threshold`, beyond the transducer's ring-down `blank_m`), placed in the world with the pose the
ping carries, kept `max_age_s`. The world is still, so a return heard from one place stays where it
is when the vehicle moves or turns: the check puts the remembered returns in the body frame of now.

The check, per command: `forward`/`backward` sweep the hull (a vertical cylinder of `hull_radius_m`)
along the body x axis over the cycle's nominal travel (shared/motion.py) plus `overshoot_m` for
braking; the command is refused when the closest return along that path would be nearer the hull
than `clearance_m` and nearer than it is now (moving away from a wall one is already close to is
allowed). Turns in place and hold never move the hull's cylinder, so they always pass. What the
sonar does not cover (behind a forward sector) is not known, and not refused.

A sonar that has been heard and then goes silent for `sonar_timeout_s` is lost: translations are
refused (reason "sonar lost") until pings come back. `enabled`: "auto" guards once pings arrive;
"on" also refuses translations before any ping (a vehicle that must not move blind); "off".

The geofence (`fence_ned_m`, the operating area as north/east bounds, e.g. a tank's walls or a
survey box): a `forward`/`backward` whose end (nominal travel plus `overshoot_m`) would put the hull
within `fence_clearance_m` of the fence, and nearer than it is now, is refused the same way. It needs
only the navigation state, so it holds with the sonar off or absent (`enabled` is the sonar's switch);
an empty `fence_ned_m` is no fence.

It also makes the 8-byte sonar summary for shore (SonarSummary): the nearest return per 45-degree
sector of the body, in decimetres.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from typing import Literal

import numpy as np

from shared.config import ConfigError
from shared.messages import SONAR_SECTORS, NavState, SonarPing
from shared.motion import Direction, VelocityLevel, nominal_travel_m

Toggle = Literal["auto", "on", "off"]
NO_RETURN = 255  # summary: pinged, nothing within range
NOT_SCANNED = 0  # summary: no recent ping in that sector


@dataclasses.dataclass(frozen=True, kw_only=True)
class GuardConfig:
    """`[cerebellum.guard]`."""

    enabled: Toggle = "auto"
    # Hull surface to a return along the motion. Well under the goal radii (0.6-0.8 m from the centre,
    # 0.3-0.5 m from the hull): the guard keeps the vehicle off things, not from reaching its goal.
    clearance_m: float = 0.2
    hull_radius_m: float = 0.3  # the vehicle as a vertical cylinder (the simulator's collision hull)
    overshoot_m: float = 0.05  # beyond the nominal travel of a cycle (the MPC brakes actively)
    threshold: int = 110  # sample intensity (0..255) that counts as an echo
    min_samples: int = 3  # in a row: speckle and noise spikes are shorter
    blank_m: float = 0.6  # ignore echoes closer to the head than this (the transducer's ring-down)
    max_age_s: float = 10.0  # clock seconds a return is remembered
    sonar_timeout_s: float = 3.0  # clock seconds without a ping after which the sonar counts as lost
    max_points: int = 6000
    # The operating area (geofence): [north_min, north_max, east_min, east_max], NED; [] for none.
    fence_ned_m: tuple[float, ...] = ()
    fence_clearance_m: float = 0.3  # hull surface to the fence at the end of a cycle's motion

    def __post_init__(self) -> None:
        f = self.fence_ned_m
        if f and (len(f) != 4 or not all(math.isfinite(v) for v in f) or not (f[0] < f[1] and f[2] < f[3])):
            raise ConfigError(
                "fence_ned_m: [north_min, north_max, east_min, east_max] with min < max, or [] for none"
            )
        if not self.fence_clearance_m >= 0:
            raise ConfigError("fence_clearance_m: must be >= 0")
        for name in ("clearance_m", "hull_radius_m", "max_age_s", "sonar_timeout_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be > 0")
        if self.overshoot_m < 0 or self.blank_m < 0:
            raise ConfigError("overshoot_m, blank_m: must be >= 0")
        if not 1 <= self.threshold <= 255 or self.min_samples < 1 or self.max_points < 10:
            raise ConfigError("threshold: 1..255, min_samples >= 1, max_points >= 10")


@dataclasses.dataclass(frozen=True)
class Verdict:
    allowed: bool
    reason: str = ""  # why it was refused ('' when allowed)
    clearance_m: float = math.inf  # the closest the hull would come to a known return on this motion


def first_return_m(ping: SonarPing, threshold: int, min_samples: int, blank_m: float) -> float | None:
    """Range of the ping's nearest echo beyond `blank_m`, None when it heard nothing."""
    data = np.frombuffer(ping.data, dtype=np.uint8)
    if data.size == 0 or not ping.range_m > 0:
        return None
    bin_m = ping.range_m / data.size
    start = min(data.size, int(math.ceil(blank_m / bin_m)))
    loud = data[start:] >= threshold
    if loud.size < min_samples:
        return None
    runs = np.convolve(loud.astype(np.int16), np.ones(min_samples, np.int16), mode="valid") >= min_samples
    if not runs.any():
        return None
    return (start + int(np.argmax(runs)) + 0.5) * bin_m


def _yaw(nav: NavState) -> float:
    return float(nav.euler_rad[2])


class CollisionGuard:
    """Remembers the sonar's returns; judges motion commands against them."""

    def __init__(self, config: GuardConfig) -> None:
        self.config = config
        # Per ping: stamp, world bearing of the beam, and its return in the world (NaN: none).
        self._beams: deque[tuple[int, float, float, float]] = deque(maxlen=config.max_points)
        self.last_ping_ns: int | None = None
        self.pings = 0
        self.interventions = 0

    @property
    def active(self) -> bool:
        return self.config.enabled == "on" or (self.config.enabled == "auto" and self.pings > 0)

    def add(self, ping: SonarPing) -> None:
        if self.config.enabled == "off" or not ping.pose_valid:
            return
        c = self.config
        r = first_return_m(ping, c.threshold, c.min_samples, c.blank_m)
        yaw = ping.yaw_rad
        world_bearing = yaw + ping.bearing_rad
        x, y = float("nan"), float("nan")
        if r is not None:
            hx, hy = ping.head_frd_m[0], ping.head_frd_m[1]
            cy, sy = math.cos(yaw), math.sin(yaw)
            x = ping.position_ned_m[0] + cy * hx - sy * hy + r * math.cos(world_bearing)
            y = ping.position_ned_m[1] + sy * hx + cy * hy + r * math.sin(world_bearing)
        self._beams.append((ping.stamp_ns, world_bearing, x, y))
        self.pings += 1
        self.last_ping_ns = (
            ping.stamp_ns if self.last_ping_ns is None else max(self.last_ping_ns, ping.stamp_ns)
        )

    def _recent(self, now_ns: int) -> list[tuple[int, float, float, float]]:
        oldest = now_ns - int(self.config.max_age_s * 1e9)
        while self._beams and self._beams[0][0] < oldest:
            self._beams.popleft()
        return list(self._beams)

    def returns_body(self, nav: NavState, now_ns: int) -> np.ndarray:
        """The remembered returns in today's body frame, (N, 2): forward, starboard (m)."""
        pts = np.array([(x, y) for _, _, x, y in self._recent(now_ns) if x == x], dtype=float).reshape(-1, 2)
        if pts.size == 0:
            return pts
        yaw = _yaw(nav)
        d = pts - np.array(nav.position_ned_m[:2])
        c, s = math.cos(yaw), math.sin(yaw)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    def lost(self, now_ns: int) -> bool:
        if self.last_ping_ns is None:
            return self.config.enabled == "on"
        return now_ns - self.last_ping_ns > self.config.sonar_timeout_s * 1e9

    def check(
        self, direction: Direction, velocity: VelocityLevel, nav: NavState | None, now_ns: int
    ) -> Verdict:
        """Would this command bring the hull within the clearance of a return or the fence? (allowed / refused, why)."""
        if direction not in ("forward", "backward"):
            return Verdict(True)
        if self.config.fence_ned_m:
            fenced = self.check_fence(direction, velocity, nav)
            if not fenced.allowed:
                return fenced
        if not self.active:
            return Verdict(True)
        if self.lost(now_ns):
            age = (
                "never heard"
                if self.last_ping_ns is None
                else f"silent for {(now_ns - self.last_ping_ns) / 1e9:.1f} s"
            )
            return self._refuse(f"{direction} {velocity} refused: sonar lost ({age})")
        if nav is None:
            return self._refuse(
                f"{direction} {velocity} refused: no navigation state to place the sonar returns"
            )
        pts = self.returns_body(nav, now_ns)
        if pts.size == 0:
            return Verdict(True)
        c = self.config
        travel = (nominal_travel_m(velocity) + c.overshoot_m) * (1.0 if direction == "forward" else -1.0)
        now_clear = float(np.min(np.hypot(pts[:, 0], pts[:, 1]))) - c.hull_radius_m
        t = np.clip(pts[:, 0] / travel, 0.0, 1.0)
        along = np.hypot(pts[:, 0] - t * travel, pts[:, 1]) - c.hull_radius_m
        i = int(np.argmin(along))
        path_clear = float(along[i])
        if path_clear < c.clearance_m and path_clear < now_clear - 0.01:
            fwd, stbd = pts[i]
            where = f"{math.hypot(fwd, stbd):.2f} m at {math.degrees(math.atan2(stbd, fwd)):+.0f} deg"
            return self._refuse(
                f"{direction} {velocity} refused: sonar return {where} would come within "
                f"{max(path_clear, 0.0):.2f} m of the hull (clearance {c.clearance_m:g} m)",
                path_clear,
            )
        return Verdict(True, clearance_m=path_clear)

    def fence_margin_m(self, x: float, y: float) -> float:
        """Hull surface to the nearest side of the fence at (x, y) (negative: across it)."""
        n0, n1, e0, e1 = self.config.fence_ned_m
        return min(x - n0, n1 - x, y - e0, e1 - y) - self.config.hull_radius_m

    def check_fence(self, direction: Direction, velocity: VelocityLevel, nav: NavState | None) -> Verdict:
        """The geofence part of `check`: the fence is convex, so the motion's end decides."""
        c = self.config
        if nav is None:
            return self._refuse(f"{direction} {velocity} refused: no navigation state to check the fence")
        x, y = float(nav.position_ned_m[0]), float(nav.position_ned_m[1])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(_yaw(nav))):
            return self._refuse(f"{direction} {velocity} refused: the navigation state is not finite")
        travel = (nominal_travel_m(velocity) + c.overshoot_m) * (1.0 if direction == "forward" else -1.0)
        now = self.fence_margin_m(x, y)
        end = self.fence_margin_m(x + travel * math.cos(_yaw(nav)), y + travel * math.sin(_yaw(nav)))
        if end < c.fence_clearance_m and end < now - 0.01:
            return self._refuse(
                f"{direction} {velocity} refused: fence {max(now, 0.0):.2f} m from the hull would come within "
                f"{max(end, 0.0):.2f} m (clearance {c.fence_clearance_m:g} m)",
                end,
            )
        return Verdict(True, clearance_m=end)

    def _refuse(self, reason: str, clearance_m: float = 0.0) -> Verdict:
        self.interventions += 1
        return Verdict(False, reason, clearance_m)

    def nearest_ahead_m(self, nav: NavState | None, now_ns: int, half_width_m: float = 0.6) -> float:
        """Range to the nearest return in the corridor ahead (inf when none): for the gauge and people."""
        if nav is None:
            return math.inf
        pts = self.returns_body(nav, now_ns)
        ahead = pts[(pts[:, 0] > 0) & (np.abs(pts[:, 1]) < half_width_m)] if pts.size else pts
        return float(np.min(ahead[:, 0])) if ahead.size else math.inf

    def summary(self, nav: NavState | None, now_ns: int) -> bytes:
        """SonarSummary.nearest_dm: per 45-degree body sector, the nearest return (dm, 1..254), 255 none, 0 unknown."""
        out = [NOT_SCANNED] * SONAR_SECTORS
        if nav is None:
            return bytes(out)
        yaw = _yaw(nav)
        px, py = nav.position_ned_m[0], nav.position_ned_m[1]
        width = 2 * math.pi / SONAR_SECTORS
        for _, bearing, x, y in self._recent(now_ns):
            if x == x:
                rel = math.atan2(y - py, x - px) - yaw
                dm = max(1, min(254, int(round(math.hypot(x - px, y - py) * 10))))
            else:
                rel, dm = bearing - yaw, NO_RETURN
            k = int(math.floor((rel + width / 2) / width)) % SONAR_SECTORS
            if out[k] == NOT_SCANNED or dm < out[k]:
                out[k] = dm
        return bytes(out)
