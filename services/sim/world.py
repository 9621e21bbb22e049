"""The scenario world around the vehicle: currents, collisions, and the episode judge (no I/O).

Collisions treat the vehicle as a vertical cylinder (`radius_m`, `half_height_m`) around its
origin. A contact is resolved by projecting the vehicle back onto the obstacle's surface and
removing the inward component of its velocity, after every integration substep, so it can never
end a step inside an object (no tunnelling at any speed the thrusters can reach: a substep moves
it millimetres, the thinnest wall plus the vehicle radius is decimetres).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

from shared.scenario import NOT_FOUND, Scenario, WorldObject

# A contact ends only after the vehicle has moved this far clear, so grinding along a wall is one
# collision, not one per substep.
CONTACT_RELEASE_M = 0.02
Status = Literal["running", "success", "failure"]
# The vehicle origin cannot rise above the surface (it floats there, half out of the water).
SURFACE_DEPTH_M = 0.0


class GaussMarkovCurrent:
    """Constant current plus a first-order Gauss-Markov part per horizontal axis (NED, m/s).

    Exact discretisation: c_{k+1} = a c_k + sigma sqrt(1 - a^2) w_k, a = exp(-dt/tau), so the
    stationary std is sigma at any step size. Seeded: same seed, same turbulence.
    """

    def __init__(
        self, mean_mps: tuple[float, float, float], sigma_mps: float, tau_s: float, seed: int
    ) -> None:
        self.mean = np.asarray(mean_mps, dtype=float)
        self.sigma = float(sigma_mps)
        self.tau_s = float(tau_s)
        self.rng = np.random.Generator(np.random.PCG64(seed))
        # Start from the stationary distribution so statistics do not depend on episode length.
        self.gm = np.zeros(3)
        if self.sigma > 0:
            self.gm[:2] = self.rng.normal(0.0, self.sigma, 2)

    def value(self) -> np.ndarray:
        return self.mean + self.gm

    def advance(self, dt_s: float) -> np.ndarray:
        if self.sigma > 0:
            a = math.exp(-dt_s / self.tau_s)
            self.gm[:2] = a * self.gm[:2] + self.sigma * math.sqrt(1.0 - a * a) * self.rng.normal(0.0, 1.0, 2)
        return self.value()


@dataclasses.dataclass
class Contact:
    """One obstacle the vehicle penetrated: outward unit normal (NED) and penetration depth (m)."""

    obstacle: str
    normal: np.ndarray
    depth_m: float


def _closest_on_segment(
    x: float, y: float, a: tuple[float, float], b: tuple[float, float]
) -> tuple[float, float]:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 == 0 else max(0.0, min(1.0, ((x - ax) * dx + (y - ay) * dy) / L2))
    return ax + t * dx, ay + t * dy


class CollisionWorld:
    """Obstacles of a scenario: objects, tank walls, floor; the surface is a boundary, not a hit."""

    def __init__(self, scenario: Scenario, radius_m: float, half_height_m: float) -> None:
        self.scenario = scenario
        self.radius_m = radius_m
        self.half_height_m = half_height_m
        self.in_contact: set[str] = set()
        self.collisions = 0
        self.events: list[str] = []  # obstacles hit since the last `take_events`

    def _vertical_overlap(self, o: WorldObject, z: float) -> bool:
        floor = self.scenario.tank.floor_depth_m
        if o.kind == "board" and o.height_m > 0:
            top, bottom = o.z_m - o.height_m / 2, o.z_m + o.height_m / 2
        else:
            top, bottom = (floor - o.height_m if o.height_m > 0 else 0.0), floor
        return z + self.half_height_m > top and z - self.half_height_m < bottom

    def _object_contact(self, o: WorldObject, x: float, y: float, z: float) -> Contact | None:
        """Penetration of the vehicle hull into `o` (None when clear)."""
        if o.kind == "buoy":
            d = np.array([x - o.position_m[0], y - o.position_m[1], z - o.z_m])
            # The hull as a sphere of the larger half-extent is good enough for a floating marker.
            dist = float(np.linalg.norm(d)) - o.radius_m - self.radius_m
            if dist >= 0:
                return None
            n = d / (np.linalg.norm(d) or 1.0)
            return Contact(o.id, n, -dist)
        if not self._vertical_overlap(o, z):
            return None
        if o.kind == "pillar":
            cx, cy = o.position_m
            half = o.radius_m
        else:
            if o.kind == "board":
                hx, hy = -math.sin(o.facing_rad), math.cos(o.facing_rad)
                px, py = o.position_m
                a = (px - hx * o.width_m / 2, py - hy * o.width_m / 2)
                b = (px + hx * o.width_m / 2, py + hy * o.width_m / 2)
            else:
                assert o.end_m is not None
                a, b = o.position_m, o.end_m
            cx, cy = _closest_on_segment(x, y, a, b)
            half = o.thickness_m / 2
        dx, dy = x - cx, y - cy
        r = math.hypot(dx, dy)
        dist = r - half - self.radius_m
        if dist >= 0:
            return None
        if r < 1e-12:
            # Dead centre (only reachable by a reset inside an object): push out along +x.
            n = np.array([1.0, 0.0, 0.0])
        else:
            n = np.array([dx / r, dy / r, 0.0])
        return Contact(o.id, n, -dist)

    def contacts(self, pos: np.ndarray) -> list[Contact]:
        x, y, z = float(pos[0]), float(pos[1]), float(pos[2])
        out: list[Contact] = []
        tank = self.scenario.tank
        if not tank.open_water:
            r = self.radius_m
            for depth, n in (
                (tank.x_min_m + r - x, (1.0, 0.0, 0.0)),
                (x - (tank.x_max_m - r), (-1.0, 0.0, 0.0)),
                (tank.y_min_m + r - y, (0.0, 1.0, 0.0)),
                (y - (tank.y_max_m - r), (0.0, -1.0, 0.0)),
            ):
                if depth > 0:
                    out.append(Contact("tank", np.array(n), depth))
        floor_pen = z + self.half_height_m - tank.floor_depth_m
        if floor_pen > 0:
            out.append(Contact("floor", np.array([0.0, 0.0, -1.0]), floor_pen))
        for o in self.scenario.objects:
            c = self._object_contact(o, x, y, z)
            if c is not None:
                out.append(c)
        return out

    def clearance_m(self, pos: np.ndarray, obstacle: str) -> float:
        """Distance of the hull to an obstacle (for contact release), +inf when unknown."""
        x, y, z = float(pos[0]), float(pos[1]), float(pos[2])
        if obstacle == "floor":
            return self.scenario.tank.floor_depth_m - z - self.half_height_m
        if obstacle == "tank":
            return self.scenario.tank.wall_distance_m(x, y) - self.radius_m
        try:
            o = self.scenario.object(obstacle)
        except KeyError:
            return math.inf
        if o.kind != "buoy" and not self._vertical_overlap(o, z):
            return math.inf
        return o.distance_m(x, y, z) - self.radius_m

    def resolve(self, pos: np.ndarray, vel_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """Project out of every obstacle and cancel inward velocity; count new contacts.

        Returns (position, velocity in NED, whether anything was touched). A few passes settle
        corners (a pillar next to a wall) where one push moves the vehicle into the other.
        """
        touched = False
        pos = pos.copy()
        vel = vel_ned.copy()
        for _ in range(4):
            cs = self.contacts(pos)
            if not cs:
                break
            touched = True
            for c in cs:
                pos = pos + c.normal * c.depth_m
                vn = float(vel @ c.normal)
                if vn < 0:
                    vel = vel - vn * c.normal
                if c.obstacle not in self.in_contact:
                    self.in_contact.add(c.obstacle)
                    self.collisions += 1
                    self.events.append(c.obstacle)
        # The surface is where the vehicle floats, not an obstacle it can crash into.
        if pos[2] < SURFACE_DEPTH_M:
            pos[2] = SURFACE_DEPTH_M
            if vel[2] < 0:
                vel[2] = 0.0
            touched = True
        for name in list(self.in_contact):
            if self.clearance_m(pos, name) > CONTACT_RELEASE_M:
                self.in_contact.discard(name)
        return pos, vel, touched

    def take_events(self) -> list[str]:
        out, self.events = self.events, []
        return out


@dataclasses.dataclass(frozen=True)
class Verdict:
    status: Status
    reason: str
    distance_to_goal_m: float | None


class EpisodeJudge:
    """Judges an episode against `scenario.success`. Once decided, the verdict stays."""

    def __init__(self, scenario: Scenario) -> None:
        self.scenario = scenario
        self.success = scenario.success
        self.verdict = Verdict("running", "", self._goal_distance(np.array(scenario.start.position_m)))
        self._declared: tuple[bool, str] | None = None  # (mission_done, answer) from the executor

    def _goal_distance(self, pos: np.ndarray) -> float | None:
        d = self.scenario.goal_distance_m(float(pos[0]), float(pos[1]), float(pos[2]))
        return None if d is None else max(0.0, d)

    def declare(self, mission_done: bool, answer: str) -> None:
        """The executor's decision: a mission it says is done is judged on the next update."""
        if mission_done:
            self._declared = (True, answer)

    def fail(self, reason: str) -> Verdict:
        if self.verdict.status == "running":
            self.verdict = Verdict("failure", reason, self.verdict.distance_to_goal_m)
        return self.verdict

    def update(self, pos: np.ndarray, collisions: int, hits: list[str], elapsed_s: float) -> Verdict:
        dist = self._goal_distance(pos)
        if self.verdict.status != "running":
            self.verdict = dataclasses.replace(self.verdict, distance_to_goal_m=dist)
            return self.verdict
        s = self.success
        x, y, z = float(pos[0]), float(pos[1]), float(pos[2])
        status: Status = "running"
        reason = ""
        in_goal = dist is not None and dist <= s.goal_radius_m
        if collisions > s.max_collisions:
            status, reason = (
                "failure",
                f"collision with {hits[-1] if hits else 'an obstacle'} ({collisions} > {s.max_collisions})",
            )
        if status == "running":
            for a in s.avoid:
                d = self.scenario.object(a).distance_m(x, y, z)
                if d < s.clearance_m:
                    status, reason = "failure", f"came within {d:.2f} m of {a} (clearance {s.clearance_m} m)"
                    break
        if status == "running" and s.kind == "reach" and in_goal:
            status, reason = "success", f"reached {s.goal} ({dist:.2f} m <= {s.goal_radius_m} m)"
        if status == "running" and self._declared is not None:
            _, answer = self._declared
            self._declared = None
            status, reason = self._judge_declared(answer, dist, in_goal)
        if status == "running" and elapsed_s >= s.time_limit_s:
            status, reason = "failure", f"time limit {s.time_limit_s} s reached"
        self.verdict = Verdict(status, reason, dist)
        return self.verdict

    def _judge_declared(self, answer: str, dist: float | None, in_goal: bool) -> tuple[Status, str]:
        s = self.success
        where = "" if dist is None else f" {dist:.2f} m from {s.goal}"
        said_not_found = answer.strip().casefold() == NOT_FOUND
        if s.kind == "absent":
            if said_not_found:
                return "success", "reported the target as not found (it is absent)"
            return "failure", f"declared done with answer {answer!r}, but the target is absent"
        if said_not_found:
            return "failure", f"reported the target as not found, but it is there{where}"
        if s.kind == "identify":
            if answer.strip().casefold() != s.answer.strip().casefold():
                return "failure", f"wrong answer {answer!r} (expected {s.answer!r})"
            if s.goal and not in_goal:
                return "failure", f"right answer but declared{where} (> {s.goal_radius_m} m)"
            return "success", f"identified {s.answer!r}" + (where if s.goal else "")
        # reach: the executor stopped before getting there.
        return "failure", f"mission declared done{where} (> {s.goal_radius_m} m)"
