"""Scenarios: the world a mission runs in (tank, objects, water, start pose, success criterion).

One definition, read by the simulator (physics, collisions, success), the camera (what it
renders), the mission runner and the report (maps, distances). A scenario is a TOML file; the
built-in library lives in `shared/scenarios/<name>.toml`. Positions are local NED (x north,
y east, z down, m); objects stand on the floor unless they say otherwise.

A brain that finds no object matching its mission says so with a decision that closes the
mission (`mission_done = true`) and answers `"not found"` (`NOT_FOUND`); a scenario whose target
is absent on purpose judges exactly that (`Success.kind = "absent"`).

Validation is strict: an unknown key, a missing field or a wrong type is a `ScenarioError` that
names the field (a scenario with every field wrong reports the first one, never crashes).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from shared.config import ConfigError, build

Vec2 = tuple[float, float]
Vec3 = tuple[float, float, float]
RGB = tuple[int, int, int]

ObjectKind = Literal["pillar", "board", "wall", "buoy"]


# What a brain answers (with mission_done) when the object its mission names is not there.
NOT_FOUND = "not found"


class ScenarioError(ValueError):
    """A scenario file is missing, unreadable or invalid; the message names the field."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class WorldObject:
    """Something in the water the vehicle can see and hit.

    pillar: vertical cylinder at `position_m` (x, y) of `radius_m`, from the floor up `height_m`.
    board:  a flat panel centred at `position_m` (x, y) and `z_m` (centre depth), facing
            `facing_rad` (the direction its front points, NED yaw), `width_m` x `height_m`,
            showing `letter` in `letter_rgb` on `color_rgb`.
    wall:   a vertical segment from `position_m` to `end_m`, `thickness_m` thick.
    buoy:   a sphere of `radius_m` centred at `position_m` and `z_m`.
    """

    id: str
    kind: ObjectKind
    position_m: Vec2
    radius_m: float = 0.25
    height_m: float = 0.0  # 0: floor to surface
    z_m: float = 1.5
    end_m: Vec2 | None = None
    thickness_m: float = 0.1
    facing_rad: float = math.pi
    width_m: float = 1.0
    color_rgb: RGB = (230, 200, 40)
    letter: str = ""
    letter_rgb: RGB = (20, 20, 20)

    def __post_init__(self) -> None:
        if not self.id:
            raise ConfigError("id: must not be empty")
        for name in ("radius_m", "width_m", "thickness_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name}: must be > 0")
        if self.kind == "wall" and self.end_m is None:
            raise ConfigError("end_m: a wall needs an end point")
        if len(self.letter) > 1:
            raise ConfigError("letter: one character")

    def distance_m(self, x: float, y: float, z: float | None = None) -> float:
        """Horizontal distance from (x, y) to the object's surface (negative inside).

        For a buoy the 3-D distance when `z` is given.
        """
        px, py = self.position_m
        if self.kind == "pillar":
            return math.hypot(x - px, y - py) - self.radius_m
        if self.kind == "buoy":
            dz = 0.0 if z is None else z - self.z_m
            return math.sqrt((x - px) ** 2 + (y - py) ** 2 + dz**2) - self.radius_m
        if self.kind == "board":
            # Thin panel: segment of `width_m` across the facing direction.
            hx, hy = -math.sin(self.facing_rad), math.cos(self.facing_rad)
            a = (px - hx * self.width_m / 2, py - hy * self.width_m / 2)
            b = (px + hx * self.width_m / 2, py + hy * self.width_m / 2)
            return _segment_distance(x, y, a, b) - self.thickness_m / 2
        assert self.end_m is not None
        return _segment_distance(x, y, self.position_m, self.end_m) - self.thickness_m / 2


def _segment_distance(x: float, y: float, a: Vec2, b: Vec2) -> float:
    ax, ay = a
    bx, by = b
    dx, dy = bx - ax, by - ay
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, ((x - ax) * dx + (y - ay) * dy) / L2))
    return math.hypot(x - (ax + t * dx), y - (ay + t * dy))


@dataclasses.dataclass(frozen=True, kw_only=True)
class Tank:
    """Rectangular tank (walls at the bounds) with a floor; `open_water` has no walls."""

    x_min_m: float = -5.0
    x_max_m: float = 15.0
    y_min_m: float = -8.0
    y_max_m: float = 8.0
    floor_depth_m: float = 3.0
    open_water: bool = False
    floor_rgb: RGB = (120, 110, 90)

    def __post_init__(self) -> None:
        if not (self.x_min_m < self.x_max_m and self.y_min_m < self.y_max_m):
            raise ConfigError("tank bounds: min must be < max")
        if not self.floor_depth_m > 0:
            raise ConfigError("floor_depth_m: must be > 0")

    def wall_distance_m(self, x: float, y: float) -> float:
        """Distance to the nearest tank wall (negative outside); +inf in open water."""
        if self.open_water:
            return math.inf
        return min(x - self.x_min_m, self.x_max_m - x, y - self.y_min_m, self.y_max_m - y)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Water:
    """Optical and current conditions. NTU drives the camera's attenuation and backscatter."""

    turbidity_ntu: float = 0.5
    jerlov_type: str = "II"
    surface_irradiance: float = 1.0  # relative; < 1 for dusk or a covered tank
    current_mps: Vec3 = (0.0, 0.0, 0.0)  # constant part, NED
    gauss_markov_sigma_mps: float = 0.0  # turbulence: stationary std of the Gauss-Markov part
    gauss_markov_tau_s: float = 10.0

    def __post_init__(self) -> None:
        if not 0 <= self.turbidity_ntu <= 1000:
            raise ConfigError("turbidity_ntu: must be in [0, 1000]")
        if self.gauss_markov_sigma_mps < 0 or not self.gauss_markov_tau_s > 0:
            raise ConfigError("gauss_markov_*: sigma >= 0 and tau > 0")
        if not 0 <= self.surface_irradiance <= 10:
            raise ConfigError("surface_irradiance: must be in [0, 10]")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Start:
    position_m: Vec3 = (0.0, 0.0, 1.5)  # x, y, depth
    yaw_rad: float = 0.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class Success:
    """How the simulator judges the episode.

    reach: the vehicle comes within `goal_radius_m` of the surface of object `goal`;
    identify: the mission must report `answer` (e.g. the letter on a board) and, if `goal` is
    set, get within `goal_radius_m` of it;
    absent: the object the mission names is not in the world (`goal` stays empty); the brain must
    say so: a decision with `mission_done = true` and `answer = "not found"` (`NOT_FOUND`; case and
    surrounding spaces ignored) within the time limit. Any other declared answer fails, and so does
    "not found" in a reach or identify episode (the target is there).
    `avoid` objects must keep `clearance_m` of clearance. A collision beyond `max_collisions`, or
    `time_limit_s` of sim time, fails the episode.
    """

    kind: Literal["reach", "identify", "absent"] = "reach"
    goal: str = ""
    goal_radius_m: float = 0.8
    answer: str = ""
    avoid: tuple[str, ...] = ()
    clearance_m: float = 0.2
    max_collisions: int = 0
    time_limit_s: float = 180.0

    def __post_init__(self) -> None:
        if not self.goal_radius_m > 0 or not self.time_limit_s > 0:
            raise ConfigError("goal_radius_m and time_limit_s: must be > 0")
        if self.kind == "absent" and self.goal:
            raise ConfigError("goal: an absent target has no goal object")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Scenario:
    name: str
    description: str = ""
    mission: str = ""  # the default mission text for this world
    seed: int = 0
    tank: Tank = dataclasses.field(default_factory=Tank)
    water: Water = dataclasses.field(default_factory=Water)
    start: Start = dataclasses.field(default_factory=Start)
    objects: tuple[WorldObject, ...] = ()
    success: Success = dataclasses.field(default_factory=Success)
    # Surfacing windows, sim seconds [start, end): the link emulator opens the surface link then.
    surface_windows_s: tuple[tuple[float, float], ...] = ((0.0, 5.0),)

    def __post_init__(self) -> None:
        ids = [o.id for o in self.objects]
        if len(set(ids)) != len(ids):
            raise ConfigError("objects: ids must be unique")
        for ref in (self.success.goal, *self.success.avoid):
            if ref and ref not in ids:
                raise ConfigError(f"success: unknown object id {ref!r}")
        for a, b in self.surface_windows_s:
            if not 0 <= a < b:
                raise ConfigError("surface_windows_s: each window is [start, end) with 0 <= start < end")

    def object(self, object_id: str) -> WorldObject:
        for o in self.objects:
            if o.id == object_id:
                return o
        raise KeyError(object_id)

    def goal_distance_m(self, x: float, y: float, z: float | None = None) -> float | None:
        return self.object(self.success.goal).distance_m(x, y, z) if self.success.goal else None


def parse_scenario(data: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    try:
        values = dict(data)
        values["objects"] = tuple(values.get("objects", ()))
        return build(Scenario, values)
    except ConfigError as e:
        raise ScenarioError(f"{source}: {e}") from None


def builtin_scenarios() -> list[str]:
    root = resources.files("shared") / "scenarios"
    return sorted(p.name[: -len(".toml")] for p in root.iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A scenario by built-in name (`case_study`) or by path to a TOML file."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        try:
            text = path.read_text()
        except OSError as e:
            raise ScenarioError(f"cannot read scenario {path}: {e.strerror}") from None
        source = str(path)
    else:
        res = resources.files("shared") / "scenarios" / f"{name_or_path}.toml"
        if not res.is_file():
            raise ScenarioError(
                f"unknown scenario {name_or_path!r} (built in: {', '.join(builtin_scenarios())})"
            )
        text = res.read_text()
        source = name_or_path
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{source}: {e}") from None
    return parse_scenario(data, source)
