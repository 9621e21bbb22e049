"""Where the executor has looked, and where to look next: coverage of the search area and its frontier.

Each frame marks the cells of the memory's grid (worldmap.Memory) that the camera saw: inside its
horizontal field of view, within the visibility range of the object kind sought in this water,
not in the shadow of an object in front, and not beyond a wall it saw (those are marked seen too:
nothing can hide there; the wall's own cells are marked blocked). A sonar's contacts can widen
what is known the same way (`look` takes any sightings).

The next place to look is the nearest cell of the search area not seen yet that the vehicle can
reach (connected to it through cells not blocked), with a turn costing like distance: the
expanding search of the perception oracle, from the vehicle's own view. When no such cell is
left, the reachable area has been covered: the target is not there.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import cv2
import numpy as np

from services.heuristic_vlm.worldmap import CELL_M, GRID_HALF_M, GRID_N, Memory, Pose

TURN_COST_M_PER_RAD = 0.8


@dataclasses.dataclass(frozen=True)
class Shadow:
    """An object in view: what lies behind it (within its angular width, beyond its range) is hidden."""

    bearing_rad: float
    half_angle_rad: float
    range_m: float


@dataclasses.dataclass(frozen=True)
class WallSeen:
    """A wall across part of the view at a range: beyond it is outside, it is blocked."""

    left_rad: float
    right_rad: float
    range_m: float


def _cells(mem: Memory) -> tuple[np.ndarray, np.ndarray]:
    idx = np.arange(GRID_N, dtype=np.float64)
    xs = mem.start.x - GRID_HALF_M + (idx + 0.5) * CELL_M
    ys = mem.start.y - GRID_HALF_M + (idx + 0.5) * CELL_M
    return np.meshgrid(xs, ys, indexing="ij")


def look(mem: Memory, pose: Pose, hfov_rad: float, range_m: float, camera_ahead_m: float,
         shadows: Sequence[Shadow] = (), walls: Sequence[WallSeen] = ()) -> None:  # fmt: skip
    """Mark what this frame saw (in place)."""
    X, Y = _cells(mem)
    cx, cy = pose.to_world(camera_ahead_m, 0.0)
    dx, dy = X - cx, Y - cy
    dist = np.hypot(dx, dy)
    bearing = np.arctan2(dy, dx) - pose.yaw
    bearing = np.arctan2(np.sin(bearing), np.cos(bearing))
    # A cell counts as seen when its centre is in view (half a cell of slack at the edges of the view).
    widen = np.arctan2(CELL_M / 2.0, np.maximum(dist, 1e-6))
    in_fov = np.abs(bearing) <= hfov_rad / 2.0 + widen
    seen = in_fov & (dist <= range_m + CELL_M / 2.0)
    for s in shadows:
        behind = (np.abs(bearing - s.bearing_rad) < max(s.half_angle_rad - 0.02, 0.0)) & (dist > s.range_m + 0.4)
        seen &= ~behind
    for w in walls:
        span = (bearing >= w.left_rad) & (bearing <= w.right_rad) & in_fov
        mem.blocked |= span & (np.abs(dist - w.range_m) <= CELL_M * 0.75)
        seen |= span & (dist > w.range_m)
        seen &= ~(span & (dist > w.range_m) & ~in_fov)
    mem.seen |= seen


def reachable(mem: Memory, pose: Pose) -> np.ndarray:
    """Cells connected to the vehicle's through cells not blocked (8-connected)."""
    free = (~mem.blocked).astype(np.uint8)
    here = mem.cell(pose.x, pose.y)
    if here is None:
        return np.zeros_like(mem.blocked)
    _, labels = cv2.connectedComponents(free, connectivity=8)
    if not free[here]:
        return np.zeros_like(mem.blocked)
    return np.asarray(labels == labels[here])


def search_area(mem: Memory, radius_m: float) -> np.ndarray:
    X, Y = _cells(mem)
    return np.hypot(X - mem.start.x, Y - mem.start.y) <= radius_m


def coverage(mem: Memory, pose: Pose, radius_m: float) -> tuple[float, int]:
    """(share of the reachable search area seen, cells still to look at)."""
    area = search_area(mem, radius_m) & reachable(mem, pose)
    n = int(area.sum())
    if n == 0:
        return 1.0, 0
    left = int((area & ~mem.seen).sum())
    return 1.0 - left / n, left


def next_look(mem: Memory, pose: Pose, radius_m: float, near: tuple[float, float] | None = None) -> tuple[float, float] | None:
    """The next place to look (world x, y), None when the reachable search area is all seen.
    `near`: a place to search around first (where a lost target was last seen)."""
    area = search_area(mem, radius_m) & reachable(mem, pose) & ~mem.seen
    if not area.any():
        return None
    X, Y = _cells(mem)
    dist = np.hypot(X - pose.x, Y - pose.y)
    turn = np.abs(np.arctan2(np.sin(np.arctan2(Y - pose.y, X - pose.x) - pose.yaw),
                             np.cos(np.arctan2(Y - pose.y, X - pose.x) - pose.yaw)))  # fmt: skip
    cost = dist + TURN_COST_M_PER_RAD * turn
    if near is not None:
        cost = cost + 0.5 * np.hypot(X - near[0], Y - near[1])
    cost = np.where(area, cost, np.inf)
    i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
    return mem.centre(int(i), int(j))


def unseen_at(mem: Memory, x: float, y: float) -> bool:
    c = mem.cell(x, y)
    return c is not None and not mem.seen[c] and not mem.blocked[c]


def mark_seen(mem: Memory, x: float, y: float, radius_m: float = 0.0) -> None:
    """Give up on a spot (it cannot be seen from where it can be reached)."""
    X, Y = _cells(mem)
    mem.seen |= np.hypot(X - x, Y - y) <= max(radius_m, CELL_M * 0.75)


def bearing_to(pose: Pose, x: float, y: float) -> float:
    a = math.atan2(y - pose.y, x - pose.x) - pose.yaw
    return math.atan2(math.sin(a), math.cos(a))
