"""BENCHMARK ONLY: two oracle policies that read the ground truth, as ceilings for the success table.

Never imported by the stack (a test checks it): a real vehicle has no ground truth. Both oracles
are executors in the `shared.vlm.brains.Executor.decide` interface, plugged into the same
cerebellum -> MPC -> simulator loop as the embedded brain (the benchmark composes the stack in one
process and hands the cerebellum an oracle instead of the model client); they decide one discrete
command a step like any brain, so the MPC, the lockstep, the think latency and the judge are the
same. They read the vehicle's true pose from `nav/state` on the bus and the world from the scenario.

- map oracle: knows every object's true position (and the letters, and whether the named target
  exists). It plans a shortest path for the hull around every obstacle on a 10 cm floor plan and
  follows it. What it fails at is lost to behaviour and control (the discrete commands, the MPC).
- perception oracle: knows only what a perfect detector would report: objects inside the camera's
  80 deg horizontal field of view, within the measured visibility range of their kind at this
  turbidity (services/mission/evaluation/visibility.py, `visibility_ranges.json`), not hidden
  behind a wall or a board; walls piece by piece as they come into view. Besides its detections it
  knows only the tank's extent (the search area a mission would give). It remembers what it has
  seen where (it has the true pose), searches the tank for what it has not (the nearest unseen
  water first), and declares "not found" once every reachable part of the tank has been seen
  without the target. Its speed is capped by how far it can see. What it loses against the map
  oracle is lost to seeing; what the embedded brain loses against it is lost to the brain.

Both are told which object is the goal (and which to avoid) by the scenario's success criterion
and the typed mission, so language understanding is not part of either ceiling.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from services.mission.evaluation import visibility
from services.mission.evaluation.generators import HULL_RADIUS_M, distance_grid, skeleton, wall
from shared import keys
from shared.bus import Bus
from shared.messages import ModelDecision, NavState, SubTask
from shared.mission_spec import MissionSpec
from shared.motion import VelocityLevel, nominal_travel_m, nominal_turn_rad
from shared.scenario import NOT_FOUND, Scenario, WorldObject
from shared.vlm.client import ChatResult

CELL_M = 0.1
MARGIN_M = 0.07  # kept clear of every obstacle beyond the hull (a 1 m gate leaves 0.15 m a side)
GOAL_MARGIN_M = 0.03  # the goal itself may be approached closer
GOAL_INSIDE_M = 0.2  # aim this far inside the goal radius
AVOID_MARGIN_M = 0.2
LOOKAHEAD_M = 1.5
TURN_THRESHOLD_RAD = 0.3
HFOV_RAD = math.radians(80.0)
CAMERA_AHEAD_M = 0.2
SEEN_CELL_M = 0.25
INF = np.float32(np.inf)
_NEIGHBOURS = [(di, dj, math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]


def _shift(a: np.ndarray, di: int, dj: int) -> np.ndarray:
    """b[i, j] = a[i + di, j + dj], inf outside."""
    b = np.full_like(a, INF)
    nx, ny = a.shape
    b[max(0, -di) : nx - max(0, di), max(0, -dj) : ny - max(0, dj)] = a[
        max(0, di) : nx - max(0, -di), max(0, dj) : ny - max(0, -dj)
    ]
    return b


def cost_to_go(free: np.ndarray, goal: np.ndarray, max_iter: int = 2000) -> np.ndarray:
    """Path length (cells, 8-connected) from every free cell to the nearest goal cell; inf if none."""
    d = np.where(goal & free, np.float32(0), INF).astype(np.float32)
    for _ in range(max_iter):
        n = d.copy()
        for di, dj, c in _NEIGHBOURS:
            np.minimum(n, _shift(d, di, dj) + np.float32(c), out=n)
        n[~free] = INF
        n[goal & free] = 0
        if np.array_equal(n, d):
            break
        d = n
    return d


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _reply(
    reasoning: str, decision: str = "hold", velocity: str = "low", done: bool = False, answer: str = ""
) -> ModelDecision:
    return ModelDecision(
        reasoning=reasoning,
        decision=decision,  # type: ignore[arg-type]
        velocity=velocity,  # type: ignore[arg-type]
        sub_task_done=False,
        mission_done=done,
        answer=answer,
    )


class Grid:
    """The tank floor plan at CELL_M: cell centres and conversions."""

    def __init__(self, scenario: Scenario) -> None:
        t = scenario.tank
        self.x0, self.y0 = t.x_min_m, t.y_min_m
        self.nx = max(1, int(math.ceil((t.x_max_m - t.x_min_m) / CELL_M)))
        self.ny = max(1, int(math.ceil((t.y_max_m - t.y_min_m) / CELL_M)))
        xs = self.x0 + (np.arange(self.nx) + 0.5) * CELL_M
        ys = self.y0 + (np.arange(self.ny) + 0.5) * CELL_M
        self.X, self.Y = np.meshgrid(xs, ys, indexing="ij")
        inner = HULL_RADIUS_M + 0.1
        self.in_tank = (
            (self.X > t.x_min_m + inner)
            & (self.X < t.x_max_m - inner)
            & (self.Y > t.y_min_m + inner)
            & (self.Y < t.y_max_m - inner)
        )

    def cell(self, x: float, y: float) -> tuple[int, int]:
        return (
            min(max(int((x - self.x0) / CELL_M), 0), self.nx - 1),
            min(max(int((y - self.y0) / CELL_M), 0), self.ny - 1),
        )

    def centre(self, i: int, j: int) -> tuple[float, float]:
        return float(self.X[i, j]), float(self.Y[i, j])


class Navigator:
    """Shortest hull path on the floor plan of the known obstacles, turned into one discrete command."""

    def __init__(self, scenario: Scenario, grid: Grid, depth_m: float) -> None:
        self.scenario = scenario
        self.grid = grid
        self.depth_m = depth_m
        self.avoid = set(scenario.success.avoid)
        self._key: tuple[Any, ...] | None = None
        self.free = grid.in_tank.copy()
        self.d = np.full((grid.nx, grid.ny), INF, np.float32)

    def _clearance(self, o: WorldObject, goal_id: str) -> float:
        if o.id == goal_id:
            return HULL_RADIUS_M + GOAL_MARGIN_M
        if o.id.split("#")[0] in self.avoid:
            return max(HULL_RADIUS_M, self.scenario.success.clearance_m) + AVOID_MARGIN_M
        return HULL_RADIUS_M + MARGIN_M

    def plan(self, obstacles: Sequence[WorldObject], goal: np.ndarray, goal_id: str) -> None:
        """Cost-to-go towards the `goal` cells around the obstacles (recomputed only when they change)."""
        key = (tuple(o.id for o in obstacles), goal_id, goal.tobytes())
        if key == self._key:
            return
        self._key = key
        g = self.grid
        free = g.in_tank.copy()
        for o in obstacles:
            free &= distance_grid(o, g.X, g.Y) >= self._clearance(o, goal_id)
        self.free = free
        self.d = cost_to_go(free, goal)

    def goal_cells(self, goal: WorldObject, radius_m: float) -> np.ndarray:
        g = self.grid
        if goal.kind == "buoy":
            horizontal = np.hypot(g.X - goal.position_m[0], g.Y - goal.position_m[1])
            dist = np.sqrt(horizontal**2 + (self.depth_m - goal.z_m) ** 2) - goal.radius_m
        else:
            dist = distance_grid(goal, g.X, g.Y)
        return dist <= max(0.1, radius_m - GOAL_INSIDE_M)

    def _line_free(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        n = max(2, int(math.hypot(b[0] - a[0], b[1] - a[1]) / (CELL_M / 2)) + 1)
        for k in range(1, n):
            t = k / (n - 1)
            i, j = self.grid.cell(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
            if not self.free[i, j]:
                return False
        return True

    def _free_ahead_m(self, x: float, y: float, yaw: float, limit_m: float = 1.0) -> float:
        step = CELL_M / 2
        s = 0.0
        while s < limit_m:
            i, j = self.grid.cell(x + (s + step) * math.cos(yaw), y + (s + step) * math.sin(yaw))
            if not self.free[i, j]:
                return s
            s += step
        return limit_m

    def command(self, x: float, y: float, yaw: float, max_travel_m: float = math.inf) -> tuple[str, str, str]:
        """(direction, velocity, why) along the planned path from the true pose."""
        g = self.grid
        i, j = g.cell(x, y)
        d = self.d
        if not math.isfinite(float(d[i, j])):
            # Inside an obstacle's margin (or cut off): head for the nearest cell with a way to the goal.
            ok = np.isfinite(d)
            if not ok.any():
                return "hold", "low", "no free path to the goal on the known map"
            dist = np.hypot(g.X - x, g.Y - y) + np.where(ok, 0.0, np.inf)
            ti, tj = np.unravel_index(int(np.argmin(dist)), dist.shape)
            aim = g.centre(int(ti), int(tj))
            why = "back onto the free path"
        else:
            if d[i, j] == 0:
                return "hold", "low", "at the goal"
            path = [(i, j)]
            ci, cj = i, j
            for _ in range(int(LOOKAHEAD_M / CELL_M) + 2):
                best = min(
                    (
                        (ci + di, cj + dj)
                        for di, dj, _ in _NEIGHBOURS
                        if 0 <= ci + di < g.nx and 0 <= cj + dj < g.ny
                    ),
                    key=lambda c: float(d[c]),
                )
                if not float(d[best]) < float(d[ci, cj]):
                    break
                ci, cj = best
                path.append(best)
                if d[best] == 0:
                    break
            aim = g.centre(*path[1]) if len(path) > 1 else g.centre(i, j)
            for c in reversed(path[1:]):
                p = g.centre(*c)
                if math.hypot(p[0] - x, p[1] - y) <= LOOKAHEAD_M and self._line_free((x, y), p):
                    aim = p
                    break
            why = f"path {float(d[i, j]) * CELL_M:.1f} m to go"
        bearing = math.atan2(aim[1] - y, aim[0] - x)
        err = _wrap(bearing - yaw)
        dist_aim = math.hypot(aim[0] - x, aim[1] - y)
        if abs(err) > TURN_THRESHOLD_RAD:
            level = "low"
            levels: tuple[VelocityLevel, ...] = ("medium", "high")
            for lv in levels:
                if nominal_turn_rad(lv) <= abs(err) + 0.1:
                    level = lv
            return (
                ("right" if err > 0 else "left"),
                level,
                f"{why}; turn {math.degrees(err):+.0f} deg to the path",
            )
        ahead = self._free_ahead_m(x, y, yaw)
        to_go = float(d[i, j]) * CELL_M if math.isfinite(float(d[i, j])) else dist_aim
        level = ""
        for lv in ("low", "medium", "high"):
            travel = nominal_travel_m(lv)
            if (
                travel + 0.05 <= ahead
                and travel <= max(to_go + 0.1, nominal_travel_m("low"))
                and travel <= max_travel_m
            ):
                level = lv
        if not level:
            if ahead < 0.05:
                return "backward", "low", f"{why}; too close ahead ({ahead:.2f} m free), back off"
            level = "low"
        return (
            "forward",
            level,
            f"{why}; heading error {math.degrees(err):+.0f} deg, {ahead:.1f} m free ahead",
        )


class _Oracle(abc.ABC):
    """The executor interface (`decide`) on top of the true pose from the bus."""

    name = "oracle"

    def __init__(self, scenario: Scenario, spec: MissionSpec, bus: Bus, ntu: float) -> None:
        self.scenario = scenario
        self.spec = spec
        self.ntu = ntu
        self.navs = bus.subscribe(keys.NAV_STATE)
        self.grid = Grid(scenario)
        self.nav = Navigator(scenario, self.grid, scenario.start.position_m[2])
        self.steps = 0

    def reset(self) -> None:  # noqa: B027 - a no-op of the Executor interface, not an abstract hook
        """The Executor interface: nothing of the model's to forget."""

    def decide(
        self,
        mission: str,
        sub_task: SubTask | None,
        sub_task_index: int,
        plan: Sequence[SubTask],
        history: Sequence[str],
        state_text: str,
        image_jpeg: bytes,
    ) -> tuple[ModelDecision, ChatResult]:
        nav = self.navs.last()
        self.steps += 1
        reply = _reply("no vehicle state yet") if nav is None else self.policy(nav)
        reply = ModelDecision(
            reasoning=f"{self.name}: {reply.reasoning}",
            decision=reply.decision,
            velocity=reply.velocity,
            sub_task_done=False,
            mission_done=reply.mission_done,
            answer=reply.answer,
        )
        return reply, ChatResult(
            content="",
            reasoning="",
            latency_s=0.0,
            prompt_tokens=0,
            completion_tokens=0,
            retries=0,
            model=self.name,
        )

    @abc.abstractmethod
    def policy(self, nav: NavState) -> ModelDecision:
        """The decision for this state (each oracle its own)."""

    def _pose(self, nav: NavState) -> tuple[float, float, float]:
        x, y, _ = nav.position_ned_m
        return float(x), float(y), float(nav.euler_rad[2])

    def _go(
        self,
        pose: tuple[float, float, float],
        goal: WorldObject,
        obstacles: Sequence[WorldObject],
        max_travel_m: float = math.inf,
    ) -> ModelDecision:
        s = self.scenario.success
        x, y, yaw = pose
        dist = goal.distance_m(x, y, self.nav.depth_m)
        if s.kind == "identify" and dist <= s.goal_radius_m - 0.15:
            return _reply(
                f"at {goal.id} ({dist:.2f} m); it reads {goal.letter!r}", done=True, answer=goal.letter
            )
        self.nav.plan(obstacles, self.nav.goal_cells(goal, s.goal_radius_m), goal.id)
        d, v, why = self.nav.command(x, y, yaw, max_travel_m)
        return _reply(f"goal {goal.id} {dist:.2f} m away; {why}", d, v)


class MapOracle(_Oracle):
    """Knows every object's true position: plans around all of them to the goal."""

    name = "oracle_map"

    def policy(self, nav: NavState) -> ModelDecision:
        s = self.scenario.success
        if s.kind == "absent" or not s.goal:
            return _reply("the map holds no object the mission names", done=True, answer=NOT_FOUND)
        return self._go(self._pose(nav), self.scenario.object(s.goal), self.scenario.objects)


def _segments_block(
    cam: tuple[float, float], pts: np.ndarray, segs: Sequence[tuple[np.ndarray, np.ndarray]]
) -> np.ndarray:
    """For each point, whether the sight line from `cam` crosses one of the segments (a, b)."""
    blocked = np.zeros(len(pts), bool)
    c = np.asarray(cam, float)
    r = pts - c
    for a, b in segs:
        s = b - a
        denom = r[:, 0] * s[1] - r[:, 1] * s[0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((a[0] - c[0]) * s[1] - (a[1] - c[1]) * s[0]) / denom  # along the sight line
            u = ((a[0] - c[0]) * r[:, 1] - (a[1] - c[1]) * r[:, 0]) / denom  # along the segment
        blocked |= (np.abs(denom) > 1e-12) & (t > 1e-3) & (t < 1 - 1e-3) & (u >= 0) & (u <= 1)
    return blocked


class PerceptionOracle(_Oracle):
    """True detections within the field of view and the measured visibility range, remembered; a search."""

    name = "oracle_perception"

    def __init__(self, scenario: Scenario, spec: MissionSpec, bus: Bus, ntu: float) -> None:
        super().__init__(scenario, spec, bus, ntu)
        self.known: dict[str, WorldObject] = {}
        self.ranges = {k: visibility.range_for(k, ntu) for k in visibility.KINDS}
        seek = spec.steps[-1].target.kind if spec.steps else "pillar"
        self.seek_range_m = self.ranges.get(seek, self.ranges["pillar"])
        # Speed from how far it sees: one cycle's travel stays within the view beyond the hull.
        self.max_travel_m = max(nominal_travel_m("low"), min(self.ranges.values()) - HULL_RADIUS_M)
        t = scenario.tank
        xs = np.arange(t.x_min_m + SEEN_CELL_M / 2, t.x_max_m, SEEN_CELL_M)
        ys = np.arange(t.y_min_m + SEEN_CELL_M / 2, t.y_max_m, SEEN_CELL_M)
        sx, sy = np.meshgrid(xs, ys, indexing="ij")
        self.cells = np.stack([sx.ravel(), sy.ravel()], 1)
        ij = np.array([self.grid.cell(float(cx), float(cy)) for cx, cy in self.cells])
        self.cell_i, self.cell_j = ij[:, 0], ij[:, 1]
        self.seen = np.zeros(len(self.cells), bool)
        self.target_cell = -1
        # What blocks the view: walls and boards (pillars and buoys are thin; their shadows are left out).
        self.screens = []
        for o in scenario.objects:
            if o.kind in ("wall", "board"):
                pts, _ = skeleton(o)
                self.screens.append((o.id, pts[0], pts[-1]))

    def _camera(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        x, y, yaw = pose
        return x + CAMERA_AHEAD_M * math.cos(yaw), y + CAMERA_AHEAD_M * math.sin(yaw)

    def _in_view(
        self,
        cam: tuple[float, float],
        yaw: float,
        pts: np.ndarray,
        range_m: float,
        half_width_m: float = 0.0,
        skip: str = "",
    ) -> np.ndarray:
        rel = pts - np.asarray(cam)
        dist = np.hypot(rel[:, 0], rel[:, 1])
        bearing = np.arctan2(rel[:, 1], rel[:, 0]) - yaw
        bearing = np.arctan2(np.sin(bearing), np.cos(bearing))
        widen = np.arctan2(half_width_m, np.maximum(dist, 1e-6))
        ok = (dist - half_width_m <= range_m) & (np.abs(bearing) <= HFOV_RAD / 2 + widen)
        segs = [(a, b) for oid, a, b in self.screens if oid != skip]
        if ok.any() and segs:
            ok[ok] &= ~_segments_block(cam, pts[ok], segs)
        return ok

    def _look(self, pose: tuple[float, float, float]) -> None:
        cam = self._camera(pose)
        yaw = pose[2]
        for o in self.scenario.objects:
            if o.id in self.known:
                continue
            if o.kind == "wall":
                pts, _ = skeleton(o)
                pts = pts[::2]  # every 10 cm
                vis = self._in_view(cam, yaw, pts, self.ranges["gate"], skip=o.id)
                for k in (int(i) for i in np.flatnonzero(vis)):
                    piece = f"{o.id}#{k}"
                    if piece not in self.known:
                        a = pts[k]
                        b = pts[min(k + 1, len(pts) - 1)] if k + 1 < len(pts) else pts[k - 1]
                        self.known[piece] = wall(
                            piece, (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))
                        )
                continue
            kind = o.kind
            half = o.radius_m if kind in ("pillar", "buoy") else o.width_m / 2
            if self._in_view(cam, yaw, np.array([o.position_m], float), self.ranges[kind], half, skip=o.id)[
                0
            ]:
                self.known[o.id] = o
        self.seen |= self._in_view(cam, yaw, self.cells, self.seek_range_m)

    def policy(self, nav: NavState) -> ModelDecision:
        pose = self._pose(nav)
        self._look(pose)
        s = self.scenario.success
        obstacles = list(self.known.values())
        if s.goal and s.goal in self.known:
            return self._go(pose, self.known[s.goal], obstacles, self.max_travel_m)
        return self._search(pose, obstacles)

    def _search(self, pose: tuple[float, float, float], obstacles: list[WorldObject]) -> ModelDecision:
        x, y, yaw = pose
        g = self.grid
        # Unseen water the hull can reach on what is known so far.
        self.nav.plan(obstacles, np.zeros((g.nx, g.ny), bool), "")
        free = self.nav.free
        cell_free = free[self.cell_i, self.cell_j]
        unseen = ~self.seen & cell_free
        if self.target_cell >= 0 and not unseen[self.target_cell]:
            self.target_cell = -1
        if self.target_cell < 0:
            if not unseen.any():
                return _reply(
                    f"searched every reachable part of the tank ({int(self.seen.sum())} cells seen); "
                    "the target is not there",
                    done=True,
                    answer=NOT_FOUND,
                )
            rel = self.cells - np.array([x, y])
            dist = np.hypot(rel[:, 0], rel[:, 1])
            turn = np.abs(
                np.arctan2(
                    np.sin(np.arctan2(rel[:, 1], rel[:, 0]) - yaw),
                    np.cos(np.arctan2(rel[:, 1], rel[:, 0]) - yaw),
                )
            )
            cost = np.where(unseen, dist + 0.5 * turn, np.inf)
            self.target_cell = int(np.argmin(cost))
        tx, ty = self.cells[self.target_cell]
        goal = np.hypot(g.X - tx, g.Y - ty) <= max(CELL_M, self.seek_range_m * 0.8)
        self.nav.plan(obstacles, goal, f"search:{self.target_cell}")
        if not np.isfinite(self.nav.d).any() or not np.isfinite(self.nav.d[g.cell(x, y)]):
            # That spot cannot be reached on the known map: count it as seen and pick another next step.
            self.seen[self.target_cell] = True
            self.target_cell = -1
            return _reply(f"search: ({tx:.1f}, {ty:.1f}) is out of reach; choosing another spot")
        if self.nav.d[g.cell(x, y)] == 0:
            # Close enough to see it: face it (a spot still unseen when faced is hidden: give it up).
            err = _wrap(math.atan2(ty - y, tx - x) - yaw)
            if abs(err) < HFOV_RAD / 4:
                self.seen[self.target_cell] = True
                self.target_cell = -1
                return _reply(f"search: ({tx:.1f}, {ty:.1f}) faced but hidden; choosing another spot")
            level = "high" if abs(err) > 1.0 else "medium" if abs(err) > 0.6 else "low"
            return _reply(
                f"search: turning {math.degrees(err):+.0f} deg to look at ({tx:.1f}, {ty:.1f})",
                "right" if err > 0 else "left",
                level,
            )
        d, v, why = self.nav.command(x, y, yaw, self.max_travel_m)
        seen_pct = 100.0 * float((self.seen & cell_free).sum()) / max(1, int(cell_free.sum()))
        return _reply(
            f"searching ({seen_pct:.0f} % of the water seen, {len(self.known)} objects known); "
            f"next unseen spot ({tx:.1f}, {ty:.1f}); {why}",
            d,
            v,
        )


ORACLES = {"oracle_map": MapOracle, "oracle_perception": PerceptionOracle}


def make_oracle(name: str, scenario: Scenario, spec: MissionSpec, bus: Bus, ntu: float) -> _Oracle:
    return ORACLES[name](scenario, spec, bus, ntu)
