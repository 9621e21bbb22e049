"""Rule-based executor: camera image + prompt text -> one JSON decision, with what it saw.

It keeps a small map of the pillars it has seen in the vehicle's body frame and writes it at the
end of its reasoning ("Map: A(x,y,role) ..."). The next prompt carries that reasoning back (the
executor prompt shows the model its last decision), so the map is propagated by the last
command's nominal motion and corrected by what the new image shows. Everything it knows comes
from the request's text and image.

Navigation: the goal is a pillar (or, while the farthest pillar is hidden, a point behind the
pillar that hides it); a pillar in the way is passed through a detour point beside it at a safe
margin; a turn is chosen when the heading error is large, else the longest forward step that
keeps clear of every pillar and does not overshoot the goal.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Sequence
from typing import cast

import numpy as np

from services.heuristic_vlm import water
from services.heuristic_vlm.planner import parse_mission
from services.heuristic_vlm.sonar_view import (
    ECHO_RADIUS_M,
    SAME_ECHO_M,
    SEARCHING,
    Contact,
    EchoMemory,
    assist,
    centre_body,
    outline_body,
    to_body,
    update_echoes,
)
from services.heuristic_vlm.vision import (
    COLOURS,
    CameraModel,
    Detection,
    Scene,
    describe,
    detect,
    detect_blobs,
    detect_boards,
    detect_gap,
    object_colour,
)
from shared.messages import ModelDecision
from shared.mission_spec import MissionSpec, TargetRef
from shared.motion import DIRECTIONS, VELOCITY_LEVELS, Direction, VelocityLevel
from shared.text import unquoted

LEVELS = ("low", "medium", "high")
BUOY_STOP_SURFACE_M = 0.2  # camera to a buoy's surface: reached (the hull is then ~0.4 m from it)
BUOY_MIN_SURFACE_M = 0.12  # the hull (0.3 m) touches at ~0.1 m
VIRTUAL = ("hidden", "start", "board", "unread")  # map points that are not pillars (boards: named by their
# letter; "unread": a board seen whose letter is not read yet, kept so that it can be gone back to)
CONFIRM_HITS = 2  # images a pillar or buoy must be matched in before it counts as reached
# The judge's convention (shared/scenario.py NOT_FOUND; that module describes worlds, which the
# model does not see): the answer that ends a mission whose target is not there.
NOT_FOUND = "not found"
VIS_FRACTION = 0.8  # one cycle's travel plus its braking margin stays within this share of what it can see
WATER_MEMORY = 5  # frames over which the water's class is smoothed


@dataclasses.dataclass(frozen=True, kw_only=True)
class PolicyParams:
    camera: CameraModel = dataclasses.field(default_factory=CameraModel)
    # One command's travel at low/medium/high: shared/motion.py's nominal 0.13/0.325/0.52 m and
    # 18.6/37.2/55.9 deg, rounded as the policy was tuned (its closed-loop tests hold on these values).
    forward_m: tuple[float, float, float] = (0.13, 0.33, 0.52)
    turn_deg: tuple[float, float, float] = (19.0, 37.0, 56.0)
    vehicle_radius_m: float = 0.3
    pass_margin_m: float = 0.3  # beyond touching, when passing a pillar (the avoid clearance is 0.2 m)
    stop_surface_m: float = 0.5  # camera to the goal's surface: reached
    min_surface_m: float = 0.3  # never plan to end a step closer than this to any surface
    hidden_behind_m: float = 2.0  # where the hidden farthest pillar is assumed, beyond the one hiding it
    max_level: int = (
        2  # the fastest forward level allowed (0 low .. 2 high): set from the visibility each step
    )
    visibility_m: float = 10.0  # how far a pillar stands out of the water: estimated each step
    water_ntu: float = 0.5  # the water's class (NTU-equivalent): estimated each step


@dataclasses.dataclass
class Landmark:
    name: str
    x: float  # body frame, m, forward
    y: float  # right
    role: str = ""  # far | middle | "" for pillars; hidden, start: virtual points
    misses: int = 0  # consecutive images in which it should have been seen and was not
    colour: str = "yellow"
    seen: bool = False  # matched to a detection in the current image
    hits: int = 1  # images it was matched in: the evidence for it (CONFIRM_HITS before it counts as reached)

    def dist(self) -> float:
        return math.hypot(self.x, self.y)

    def bearing(self) -> float:
        return math.atan2(self.y, self.x)


@dataclasses.dataclass(frozen=True, kw_only=True)
class PromptView:
    mission: str
    sub_task: str
    done_when: str
    last_decision: str
    last_velocity: str
    last_reasoning: str
    mode: str  # dbm | sbm
    # From the "Vehicle state:" line when it says them: (north m, east m, heading rad) and the
    # operating area (north_min, north_max, east_min, east_max), m.
    pose: tuple[float, float, float] | None = None
    area: tuple[float, float, float, float] | None = None


_LAST = re.compile(
    r"^Your last decision:\s*(forward|backward|left|right|hold)\s+(low|medium|high)\b[:.\-\s]*(.*)$", re.M
)


def read_prompt(system: str, user: str) -> PromptView:
    def line(prefix: str) -> str:
        m = re.search(rf"^{prefix}\s*(.*)$", user, re.M)
        return (
            unquoted(m.group(1)) if m else ""
        )  # the prompt quotes the mission and the sub-task as JSON strings

    sub = re.search(r"^Current sub-task[^:]*:\s*(.*)$", user, re.M)
    last = _LAST.search(user)
    state = line("Vehicle state:")
    pm, am = _POSE.search(state), _AREA.search(state)
    return PromptView(
        mission=line("Mission:"),
        sub_task=unquoted(sub.group(1)) if sub else "",
        done_when=line("Done when:"),
        last_decision=last.group(1) if last else "",
        last_velocity=last.group(2) if last else "",
        last_reasoning=last.group(3) if last else "",
        mode="dbm" if sub else "sbm",
        pose=(float(pm[1]), float(pm[2]), math.radians(float(pm[3]))) if pm else None,
        area=(float(am[1]), float(am[2]), float(am[3]), float(am[4])) if am else None,
    )


_NUM = r"(-?\d+(?:\.\d+)?)"
_POSE = re.compile(rf"position north {_NUM} m, east {_NUM} m;.*?heading {_NUM} deg")
_AREA = re.compile(rf"operating area north {_NUM} to {_NUM} m, east {_NUM} to {_NUM} m")
AREA_MARGIN_M = 0.2  # a detection's centre this far inside the operating area's edge, or it is not an object


def inside_area(view: PromptView, d: Detection, cam: CameraModel) -> bool:
    """Whether a detection lies inside the operating area (True when the prompt gives no area, or the
    range is only a bound: a band cut by the image edge is nearer than its width says)."""
    if d.clipped:
        return True
    return body_in_area(view, *d.body_xy(cam), AREA_MARGIN_M)


def body_in_area(view: PromptView, bx: float, by: float, margin_m: float) -> bool:
    """Whether a body-frame point (forward, right) lies `margin_m` inside the operating area (True
    when the prompt gives no area or no pose)."""
    if view.pose is None or view.area is None:
        return True
    x, y, yaw = view.pose
    north = x + bx * math.cos(yaw) - by * math.sin(yaw)
    east = y + bx * math.sin(yaw) + by * math.cos(yaw)
    n0, n1, e0, e1 = view.area
    return n0 + margin_m < north < n1 - margin_m and e0 + margin_m < east < e1 - margin_m


def _left_out(dets: list[Detection], kept: list[Detection], why: str) -> tuple[list[Detection], str]:
    """`kept`, and the sentence that says how many of `dets` were left out and why ("" if none)."""
    gone = len(dets) - len(kept)
    return kept, (f"I leave out {gone} detection{'s' if gone > 1 else ''} {why}." if gone else "")


def _in_area(view: PromptView, dets: list[Detection], cam: CameraModel) -> tuple[list[Detection], str]:
    return _left_out(dets, [d for d in dets if inside_area(view, d, cam)], "beyond the operating area's edge")


# A detection farther than this many times what the water lets the camera see (plus a margin for
# the range's error) is noise of a murky frame, not an object.
VISIBLE_FACTOR = 3.0
VISIBLE_MARGIN_M = 0.5


def _in_sight(dets: list[Detection], water_ntu: float) -> tuple[list[Detection], str]:
    kept = [
        d
        for d in dets
        if d.clipped or d.range_m <= VISIBLE_FACTOR * water.visibility_m(water_ntu, d.kind) + VISIBLE_MARGIN_M
    ]
    return _left_out(dets, kept, "farther than this water lets me see")


_MAP_ENTRY = re.compile(
    r"([A-Z])\((-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?),([a-z]*)(?:,(\d+))?(?:,([a-z]+))?(?:,h(\d+))?\)"
)


def read_map(text: str) -> list[Landmark]:
    m = re.search(r"Map:(.*)$", text)
    if not m:
        return []
    return [
        Landmark(n, float(x), float(y), role, int(miss or 0), colour or "yellow", hits=int(hits or 1))
        for n, x, y, role, miss, colour, hits in _MAP_ENTRY.findall(m.group(1))
    ]


def _tail(m: Landmark) -> str:
    if m.hits > 1 and m.role not in VIRTUAL:
        return f",{m.misses},{m.colour},h{min(m.hits, 99)}"
    if m.colour != "yellow":
        return f",{m.misses},{m.colour}"
    return f",{m.misses}" if m.misses else ""


def _goal(spec: MissionSpec) -> TargetRef:
    """The object the mission ends at (this executor follows one target, after an optional gate)."""
    return spec.steps[-1].target


def _via(spec: MissionSpec) -> TargetRef | None:
    """A gate to pass through before the goal."""
    return next((s.target for s in spec.steps[:-1] if s.action == "pass_through"), None)


def _mission_colours(spec: MissionSpec) -> tuple[str, ...]:
    """The colours to look for: those the mission names (target first), else yellow."""
    named = [
        t.colour
        for t in (_goal(spec), *(s.target for s in spec.steps), *(a.target for a in spec.avoid))
        if t.colour in COLOURS
    ]
    return tuple(dict.fromkeys(named)) or ("yellow",)


def write_map(marks: Sequence[Landmark]) -> str:
    if not marks:
        return "Map: (empty)"
    return "Map: " + " ".join(f"{m.name}({m.x:.2f},{m.y:.2f},{m.role}{_tail(m)})" for m in marks)


def propagate(marks: list[Landmark], decision: str, velocity: str, p: PolicyParams) -> None:
    """Move remembered points by the last command's nominal motion (body frame of now)."""
    if velocity not in LEVELS:
        return
    lvl = LEVELS.index(velocity)
    for m in marks:
        if decision == "forward":
            m.x -= p.forward_m[lvl]
        elif decision == "backward":
            m.x += p.forward_m[lvl]
        elif decision in ("left", "right"):
            th = math.radians(p.turn_deg[lvl]) * (1 if decision == "right" else -1)
            c, s = math.cos(th), math.sin(th)
            m.x, m.y = m.x * c + m.y * s, -m.x * s + m.y * c


def _next_name(marks: Sequence[Landmark]) -> str:
    used = {m.name for m in marks}
    for ch in "ABCDEFGHIJKLMNOPQRSTUVWXYZ":
        if ch not in used:
            return ch
    return "Z"


def fuse(marks: list[Landmark], dets: Sequence[Detection], p: PolicyParams) -> list[Landmark]:
    """Associate this image's pillars with the remembered ones; add new ones; forget stale ones."""
    cam = p.camera
    half_fov = math.radians(cam.hfov_deg) / 2.0
    pillars = [m for m in marks if m.role not in VIRTUAL]
    # All plausible (detection, landmark) pairs, cheapest first: a greedy global assignment, so a
    # detection never takes a landmark that fits another detection better.
    pairs: list[tuple[float, int, str]] = []
    for i, d in enumerate(dets):
        bx, by = d.body_xy(cam)
        reliable = not (d.clipped or d.occluded)
        for m in pillars:
            if m.colour != d.colour:
                continue
            dth = abs(
                math.atan2(math.sin(m.bearing() - d.bearing_rad), math.cos(m.bearing() - d.bearing_rad))
            )
            if reliable:
                cost, gate = math.hypot(m.x - bx, m.y - by), max(0.5, 0.25 * d.range_m)
            else:  # the width (so the range) of a cut or hidden band is a bound: match on bearing
                cost, gate = dth * max(m.dist(), 1.0), 0.5
            if cost < gate:
                pairs.append((cost + (0.0 if reliable else 0.3), i, m.name))
    by_name = {m.name: m for m in pillars}
    matched: set[str] = set()
    used: set[int] = set()
    for _, i, name in sorted(pairs):
        if i in used or name in matched:
            continue
        used.add(i)
        matched.add(name)
        d, best = dets[i], by_name[name]
        best.misses = 0
        best.seen = True
        best.hits += 1
        if not (d.clipped or d.occluded):
            bx, by = d.body_xy(cam)
            best.x, best.y = 0.3 * best.x + 0.7 * bx, 0.3 * best.y + 0.7 * by
        else:
            r = best.dist()
            best.x, best.y = r * math.cos(d.bearing_rad), r * math.sin(d.bearing_rad)
    for i, d in enumerate(dets):
        if i not in used and not d.clipped:
            bx, by = d.body_xy(cam)
            lm = Landmark(_next_name(marks), bx, by, colour=d.colour, seen=True)
            marks.append(lm)
            matched.add(lm.name)
    nearest_seen = min((d.range_m for d in dets), default=math.inf)
    keep: list[Landmark] = []
    for m in marks:
        if m.role not in VIRTUAL and m.name not in matched:
            in_view = abs(m.bearing()) < half_fov - math.radians(4) and m.x > 0.3
            if in_view and m.dist() < nearest_seen + 0.3:
                m.misses += 1  # should have been seen and nothing was in front of it
            if m.misses >= 2 or m.dist() > 12.0:
                continue
        keep.append(m)
    return keep


def _seg_dist(px: float, py: float, gx: float, gy: float) -> tuple[float, float]:
    """Distance from point p to the segment origin->g, and the projection parameter."""
    L2 = gx * gx + gy * gy
    if L2 < 1e-9:
        return math.hypot(px, py), 0.0
    t = max(0.0, min(1.0, (px * gx + py * gy) / L2))
    return math.hypot(px - t * gx, py - t * gy), t


@dataclasses.dataclass(frozen=True, kw_only=True)
class Choice:
    decision: str  # a Direction and a VelocityLevel: checked where the reply is made (_as_reply)
    velocity: str
    why: str
    reached: bool = False


def _clear(ax: float, ay: float, obstacles: Sequence[Landmark], need_m: float) -> bool:
    """The straight move origin->a keeps `need_m` from every obstacle centre (or does not get closer)."""
    for o in obstacles:
        d, _ = _seg_dist(o.x, o.y, ax, ay)
        if d < min(need_m, o.dist() - 0.02):
            return False
    return True


def _around(o: Landmark, gx: float, gy: float, c: float) -> list[tuple[float, float, str]]:
    """The two shortest paths from here to g that keep c from o's centre (tangent, arc, tangent):
    (length, initial heading, side of o passed on)."""
    sx, sy = -o.x, -o.y
    gx_o, gy_o = gx - o.x, gy - o.y
    ds, dg = math.hypot(sx, sy), math.hypot(gx_o, gy_o)
    a_s = math.acos(min(1.0, c / ds)) if ds > c else 0.0
    a_g = math.acos(min(1.0, c / dg)) if dg > c else 0.0
    th_s, th_g = math.atan2(sy, sx), math.atan2(gy_o, gx_o)
    out = []
    for rho in (1.0, -1.0):
        t_s = th_s + rho * a_s
        t_g = th_g - rho * a_g
        arc = (rho * (t_g - t_s)) % (2.0 * math.pi)
        length = math.sqrt(max(ds * ds - c * c, 0.0)) + math.sqrt(max(dg * dg - c * c, 0.0)) + c * arc
        if ds > c * 1.02:
            tx, ty = o.x + c * math.cos(t_s), o.y + c * math.sin(t_s)
            heading = math.atan2(ty, tx)
        else:  # on the margin already: move along it
            heading = math.atan2(rho * math.cos(th_s), -rho * math.sin(th_s))
        rel = math.atan2(math.sin(heading - o.bearing()), math.cos(heading - o.bearing()))
        out.append((length, heading, "right" if rel > 0 else "left"))
    return out


def _aim(
    goal: Landmark, obstacles: Sequence[Landmark], p: PolicyParams, side: str
) -> tuple[float, float, str]:
    """(path length, heading now, why): straight to the goal if clear, else around the first pillar
    in the way. `side` (left/right) is where to pass the pillar labelled middle, if the plan says."""
    r = p.camera.pillar_radius_m
    pass_c = r + p.vehicle_radius_m + p.pass_margin_m
    gx, gy = goal.x, goal.y
    blockers = []
    for o in obstacles:
        d, t = _seg_dist(o.x, o.y, gx, gy)
        if d < min(pass_c, o.dist() - 0.02) and 0.0 < t < 1.0:
            blockers.append((t, o))
    if not blockers:
        return math.hypot(gx, gy), math.atan2(gy, gx), "heading for the goal"
    _, o = min(blockers, key=lambda b: b[0])
    best: tuple[float, float, str] | None = None
    for length, heading, s in _around(o, gx, gy, pass_c):
        if o.role == "middle" and side in ("left", "right") and s != side:
            length += 20.0  # the plan says which side; the other only if nothing else is possible
        probe_x, probe_y = math.cos(heading), math.sin(heading)
        if not _clear(probe_x, probe_y, [m for m in obstacles if m is not o], pass_c * 0.97):
            length += 2.0  # another pillar is in the way of this side
        if best is None or length < best[0]:
            best = (length, heading, f"passing the pillar {o.dist():.1f} m away on its {s} side")
    assert best is not None
    return best


TURN_COST_M_PER_RAD = 1.5  # a heading error costs like this much extra path
REVERSAL_COST_M = 0.1  # undoing the last turn at once is how a 1-second policy oscillates


def _path_cost(
    goal: Landmark, obstacles: Sequence[Landmark], p: PolicyParams, side: str, goal_is_pillar: bool
) -> tuple[float, str]:
    length, heading, why = _aim(goal, obstacles, p, side)
    stop = p.camera.pillar_radius_m + p.camera.camera_ahead_m + p.stop_surface_m if goal_is_pillar else 0.0
    return max(length - stop, 0.0) + TURN_COST_M_PER_RAD * abs(heading), why


def _moved(marks: Sequence[Landmark], decision: str, velocity: str, p: PolicyParams) -> list[Landmark]:
    out = [dataclasses.replace(m) for m in marks]
    propagate(out, decision, velocity, p)
    return out


# Extra room to keep ahead at medium/high: ranges from a murky image err long, and a fast step
# carries on a little while braking.
SPEED_MARGIN_M = (0.0, 0.2, 0.45)


def _forward_safe(
    step: float, goal: Landmark, obstacles: Sequence[Landmark], p: PolicyParams, goal_is_pillar: bool
) -> bool:
    r = p.camera.pillar_radius_m
    margin = SPEED_MARGIN_M[p.forward_m.index(step)] if step in p.forward_m else 0.0
    for o in [*obstacles, goal] if goal_is_pillar else obstacles:
        d, _ = _seg_dist(o.x, o.y, step, 0.0)
        surface_after = math.hypot(o.x - step, o.y) - r - p.camera.camera_ahead_m
        keep = (
            r + p.vehicle_radius_m + 0.05 if o is goal else (r + p.vehicle_radius_m + p.pass_margin_m) * 0.85
        )
        ahead = abs(math.atan2(o.y, o.x - step)) < math.radians(45)
        if (d < keep and d < o.dist() - 0.02) or surface_after < p.min_surface_m + (margin if ahead else 0.0):
            return False
    if goal_is_pillar:
        surface = goal.dist() - r - p.camera.camera_ahead_m
        if surface - step < p.stop_surface_m - 0.15 + margin:
            return False  # would overshoot into the goal
    return True


def navigate(
    goal: Landmark,
    obstacles: Sequence[Landmark],
    p: PolicyParams,
    side: str,
    goal_is_pillar: bool,
    last_decision: str = "",
) -> Choice:
    """One-step lookahead over the ten commands: the one that most shortens the (detour) path to
    the goal, counting heading error as path, among those that keep clear of every pillar."""
    r = p.camera.pillar_radius_m
    goal_surface = goal.dist() - r - p.camera.camera_ahead_m
    if (
        goal_is_pillar
        and goal.seen
        and goal_surface <= p.stop_surface_m
        and abs(goal.bearing()) < math.radians(25)
    ):
        return Choice(decision="hold", velocity="low", why="the goal is right in front of me", reached=True)
    now, why_now = _path_cost(goal, obstacles, p, side, goal_is_pillar)
    if (
        goal_is_pillar
        and goal.seen
        and goal_surface <= p.stop_surface_m + 0.15
        and not _forward_safe(p.forward_m[0], goal, obstacles, p, goal_is_pillar)
    ):
        return Choice(decision="hold", velocity="low", why="the goal is right in front of me", reached=True)
    # Rotating in place is always safe, so there is always a move; holding would only wait.
    best = Choice(decision="hold", velocity="low", why=why_now)
    best_cost = math.inf
    for decision in ("forward", "right", "left"):
        for lvl, velocity in enumerate(LEVELS):
            if decision == "forward" and (
                lvl > p.max_level or not _forward_safe(p.forward_m[lvl], goal, obstacles, p, goal_is_pillar)
            ):
                continue
            moved = _moved([goal, *obstacles], decision, velocity, p)
            cost, why = _path_cost(moved[0], moved[1:], p, side, goal_is_pillar)
            if (
                decision in ("left", "right")
                and last_decision in ("left", "right")
                and decision != last_decision
            ):
                cost += REVERSAL_COST_M
            if cost < best_cost - 1e-6:
                best, best_cost = (
                    Choice(decision=_direction(decision), velocity=_level(velocity), why=why_now),
                    cost,
                )
    return best


PolicyReply = ModelDecision  # the one decision type of every brain (shared/messages.py)


def _direction(d: str) -> Direction:
    if d not in DIRECTIONS:
        raise ValueError(f"not a direction: {d!r}")
    return cast(Direction, d)


def _level(v: str) -> VelocityLevel:
    if v not in VELOCITY_LEVELS:
        raise ValueError(f"not a velocity level: {v!r}")
    return cast(VelocityLevel, v)


_WATER = re.compile(r"Water: ((?:\d+(?:\.\d+)?)(?:,\d+(?:\.\d+)?)*) NTU")


def _names_colour(spec: MissionSpec) -> bool:
    return any(t.colour for t in (*(st.target for st in spec.steps), *(a.target for a in spec.avoid)))


def _check_colours(
    image: np.ndarray, dets: list[Detection], water_ntu: float
) -> tuple[list[Detection], list[str]]:
    out, said = [], []
    for d in dets:
        r = object_colour(image, d, water_ntu)
        if r.name and r.name != d.colour and r.name in COLOURS:
            said.append(
                f"The {d.colour}-scoring {d.kind} {math.degrees(d.bearing_rad):+.0f} deg is {r.name} "
                f"against its water (confidence {r.confidence:.2f})."
            )
            d = dataclasses.replace(d, colour=r.name)
        out.append(d)
    return out, said


def speed_cap(visibility_m: float, p: PolicyParams) -> int:
    """The fastest forward level whose one cycle of travel, plus the braking margin kept at that
    speed, stays within VIS_FRACTION of what the camera can see: an object that comes into view
    is then still ahead of where this step ends."""
    ok = [
        lvl
        for lvl in range(len(LEVELS))
        if p.forward_m[lvl] + SPEED_MARGIN_M[lvl] <= VIS_FRACTION * visibility_m
    ]
    return max(ok, default=0)


def _speed_from_water(
    view: PromptView, image: np.ndarray | None, p: PolicyParams
) -> tuple[PolicyParams, str]:
    """The water's class from this frame and the last ones (remembered in the reply as "Water: ..."),
    how far a pillar stands out of it, and so the forward speed allowed this step."""
    m = _WATER.search(view.last_reasoning)
    history = [float(x) for x in m.group(1).split(",")] if m else []
    if image is not None:
        history.append(water.classify_frame(image))
    history = history[-WATER_MEMORY:]
    if not history:
        return dataclasses.replace(
            p, max_level=0, visibility_m=0.5, water_ntu=18.0
        ), "I cannot tell the water: at most low speed forward."
    ntu = water.smoothed(history)
    vis = water.visibility_m(ntu, "pillar")
    lvl = speed_cap(vis, p)
    memo = ",".join(f"{c:g}" for c in history)
    return dataclasses.replace(p, max_level=lvl, visibility_m=vis, water_ntu=ntu), (
        f"The water looks like {water.describe(ntu)} (Water: {memo} NTU over the last frames): a pillar stands out "
        f"up to about {vis:.1f} m, so at most {LEVELS[lvl]} speed forward."
    )


def _subtask_kind(text: str) -> str:
    t = text.lower()
    if re.search(r"\b(pass|detour|around|clear of|go past|get past)\b", t):
        return "pass"
    if re.search(r"\b(approach|reach|go to|move to|stop within)\b", t):
        return "approach"
    if re.search(r"\b(find|locate|search|look|identify|turn to)\b", t):
        return "locate"
    if re.search(r"\b(read|report)\b", t):
        return "read"
    return "approach"


def decide(
    view: PromptView, image: np.ndarray | None, p: PolicyParams, sonar: Sequence[Contact] | None = None
) -> PolicyReply:
    """One decision from the camera image (and, when the request has a sonar fan, its contacts).

    --- sonar: where the sonar enters the policy -----------------------------------------------------
    With the navigation in the prompt and murky water (the camera sees less than CLEAR_VIS_M), the
    echoes are remembered from step to step (sonar_view `update_echoes`) and `_finish` uses them
    three ways: the camera's candidates for the target are
    checked against them (`_check_with_sonar`: moved onto their echo, or left out where the sonar
    hears nothing), they are obstacles to plan around, and with nothing to go for in view the search
    closes in on each echo in turn (`_seek_echo`) before it searches blind. Then, on every reply, a
    forward step into an echo becomes a turn (sonar_view.assist), and without the navigation a search
    rotation turns towards the nearest echo. Without a fan (`sonar` None) nothing changes.
    """
    echoes = update_echoes(view.last_reasoning, sonar, view.pose, view.area) if sonar and view.pose else None
    reply = _refused_turn(view, _decide_camera(view, image, p, echoes))
    if sonar is None:
        return reply
    spec = parse_mission(view.mission)
    kind = "" if isinstance(spec, str) else _goal(spec).kind
    # Without the navigation to remember echoes by (or in clear water, where the camera leads), the
    # search turns to the nearest one it hears.
    # Close in on a buoy further than on a pillar: its goal radius is smaller (0.6 m against 0.8 m).
    seek = kind in ("pillar", "buoy") and (echoes is None or not echoes.leading)
    return assist(reply, sonar, seek=seek, seek_stop_m=0.5 if kind == "buoy" else None)


# The vehicle's collision guard (a geofence, a sonar return) replaced the last move by hold; the
# memory it hands back starts with the reason (shared/vlm/brains.py `overridden`).
GUARD_NOTE = "(collision guard:"


def _refused(view: PromptView) -> bool:
    return view.last_decision == "hold" and view.last_reasoning.startswith(GUARD_NOTE)


def _refused_turn(view: PromptView, reply: PolicyReply) -> PolicyReply:
    """After a refused move, do not ask for the same kind of move again at once: turn (the way it last
    turned, else right) so the next view shows what to go round; the turn is in the reasoning."""
    if not _refused(view) or reply.decision not in ("forward", "backward") or reply.mission_done:
        return reply
    turn = "left" if re.search(r": left (low|medium|high)\.", view.last_reasoning) else "right"
    said = (
        f"The collision guard refused my last move, so I turn {turn} instead of going "
        f"{reply.decision} again: {turn} medium."
    )
    text, sep, map_text = reply.reasoning.partition("Map:")  # the map stays last (read_map)
    return dataclasses.replace(
        reply,
        decision=_direction(turn),
        velocity="medium",
        reasoning=f"{text.rstrip()} {said} {sep}{map_text}".rstrip(),
    )


def _decide_camera(
    view: PromptView, image: np.ndarray | None, p: PolicyParams, echoes: EchoMemory | None = None
) -> PolicyReply:
    spec = parse_mission(view.mission)
    colours = _mission_colours(spec) if not isinstance(spec, str) else ("yellow",)
    scene: Scene | None = detect(image, p.camera, colours) if image is not None else None
    marks = read_map(view.last_reasoning)
    propagate(marks, view.last_decision, view.last_velocity, p)
    if not any(m.role == "start" for m in marks):
        # Where the mission began: "farthest" and "middle" are measured from here, not from the
        # vehicle's changing position.
        marks.append(Landmark("Z", 0.0, 0.0, "start"))
    buoy_goal = not isinstance(spec, str) and _goal(spec).kind == "buoy"
    dets = [d for d in scene.detections if d.kind == "pillar"] if scene else []
    if buoy_goal and image is not None and not isinstance(spec, str):
        # A buoy is a small round blob: found in 2-D, not on the column profile that finds pillars.
        blob_colour = _goal(spec).colour if _goal(spec).colour in COLOURS else "orange"
        blobs = detect_blobs(image, p.camera, blob_colour)[:1]
        dets = [
            d for d in dets if not any(min(d.x1_px, b.x1_px) > max(d.x0_px, b.x0_px) for b in blobs)
        ] + blobs
        # Success is measured to the buoy's surface from the hull: come closer than to a pillar.
        p = dataclasses.replace(p, stop_surface_m=BUOY_STOP_SURFACE_M, min_surface_m=BUOY_MIN_SURFACE_M)
    dets, outside_said = _in_area(view, dets, p.camera)
    p, water_said = _speed_from_water(view, image, p)
    if echoes is not None and p.visibility_m >= CLEAR_VIS_M:
        # Clear water: the camera sees the tank and leads; the sonar only keeps forward steps off
        # what it hears (sonar_view.assist), as without the navigation.
        echoes.leading = False
        echoes = None
    dets, unseen_said = _in_sight(dets, p.water_ntu)
    outside_said = " ".join(x for x in (outside_said, unseen_said) if x)
    recoloured: list[str] = []
    if image is not None and not isinstance(spec, str) and _names_colour(spec):
        # A colour score also rises on a neighbouring hue (an orange buoy scores as red, a green
        # search finds it too): the detection's own colour against its water has the last word;
        # one named otherwise stays, as that colour, an obstacle.
        dets, recoloured = _check_colours(image, dets, p.water_ntu)
    marks = fuse(marks, dets, p)
    nothing = "no buoy" if buoy_goal else "no pillar"
    seen = "; ".join(describe(d) for d in sorted(dets, key=lambda d: d.bearing_rad)) if dets else nothing
    said = [f"I see {seen}." if scene is not None else "The image does not decode, so I see nothing."]
    said.extend(recoloured)
    if outside_said:
        said.append(outside_said)
    said.append(water_said)

    def reply(
        c: Choice, sub_done: bool, mission_done: bool, extra: str = "", answer: str = ""
    ) -> PolicyReply:
        memo = [echoes.said, echoes.text()] if echoes is not None else []
        text = " ".join(
            [
                *said,
                extra,
                *memo,
                f"{c.why[0].upper()}{c.why[1:]}: {c.decision} {c.velocity}.",
                write_map(marks),
            ]
        )
        return PolicyReply(
            reasoning=" ".join(text.split()),
            decision=_direction(c.decision),
            velocity=_level(c.velocity),
            sub_task_done=sub_done,
            mission_done=mission_done,
            answer=answer,
        )

    if isinstance(spec, str):
        return reply(
            Choice(decision="hold", velocity="low", why=f"I cannot act on this mission ({spec})"),
            False,
            False,
        )
    if _goal(spec).kind == "board":
        return _decide_board(view, spec, image, marks, p)
    gate_passed_now = False
    if _via(spec) is not None:
        to_go = _read_gate(view.last_reasoning, view.last_decision, view.last_velocity, p)
        if to_go is None or to_go > 0.0:
            return _decide_gate(view, image, marks, p, to_go)
        gate_passed_now = "Gate: passed" not in view.last_reasoning
        said.insert(0, "Gate: passed.")
        if gate_passed_now and re.search(r"\b(through|tunnel|gate)\b", view.sub_task.lower()):
            # The gate's sub-task is done; this step already works on the next one.
            r = _finish(view, spec, scene, dets, marks, p, reply, echoes)
            return dataclasses.replace(r, sub_task_done=True)
    return _finish(view, spec, scene, dets, marks, p, reply, echoes)


def _finish(
    view: PromptView,
    spec: MissionSpec,
    scene: Scene | None,
    dets: list[Detection],
    marks: list[Landmark],
    p: PolicyParams,
    reply: Callable[..., PolicyReply],
    echoes: EchoMemory | None = None,
) -> PolicyReply:
    """Pillars and buoys: the goal, a path around the pillars in the way, the step along it; with
    the sonar's echoes, a search that closes in on each one in turn (`_seek_echo`)."""
    if scene is not None and scene.filled:
        return reply(
            Choice(decision="backward", velocity="low", why="a surface fills the whole view; backing off"),
            False,
            False,
        )
    # Never move towards a pillar that fills the centre of the view.
    for d in dets:
        if abs(d.bearing_rad) - d.half_angle_rad < math.radians(10) and d.surface_m < p.min_surface_m - 0.05:
            return reply(
                Choice(decision="backward", velocity="low", why="a pillar is too close ahead; backing off"),
                False,
                False,
            )

    side = ""
    task_text = view.sub_task or view.mission
    m = re.search(r"\bon its (left|right)\b", task_text.lower())
    if m:
        side = m.group(1)
    kind = _subtask_kind(view.sub_task) if view.sub_task else "mission"

    # A pillar stands through the water column; a buoy floats up to 0.3 m off the vehicle's depth,
    # 0.5 m off the head's, outside the 25 deg vertical beam within 2 m: unheard is no phantom there.
    drop = _goal(spec).kind != "buoy"
    sonar_note = _check_with_sonar(marks, echoes, drop) if echoes is not None else ""
    # With the sonar, what hides behind a pillar is heard, unless it is in that pillar's acoustic
    # shadow: a guess where the target may hide only once no echo is left to close in on.
    guess = echoes is None or not echoes.candidates
    goal, note = _choose_goal(spec, marks, p, view, guess_hidden=guess)
    note = f"{sonar_note} {note}".strip()
    pillars = [mk for mk in marks if mk.role not in VIRTUAL]
    if (goal is None or goal.role == "hidden") and echoes is not None and view.pose is not None:
        sought = _seek_echo(view.pose, view, echoes, pillars, p, _goal(spec))
        if sought is not None:
            return reply(sought, False, False, note)
    if goal is None:
        # A search leg keeps clear of what the sonar hears as well as of the pillars it has seen.
        heard = _echo_obstacles(echoes, [(mk.x, mk.y) for mk in pillars]) if echoes is not None else []
        c, state, not_found = _explore(view, [*pillars, *heard], p, _goal(spec))
        if not_found:
            return reply(c, True, True, f"{note} {state}", answer=NOT_FOUND)
        return reply(c, False, False, f"{note} {state}")
    obstacles = [mk for mk in pillars if mk is not goal]
    if echoes is not None:
        # What the sonar hears is in the way too, less the goal's own echo and those of the
        # pillars the camera knows (moved onto their echoes by _check_with_sonar).
        obstacles += _echo_obstacles(echoes, [(mk.x, mk.y) for mk in pillars])
    c = navigate(goal, obstacles, p, side, goal.role != "hidden", view.last_decision)
    far_known = any(mk.role == "far" for mk in marks)
    if c.reached and goal.hits < CONFIRM_HITS:
        # One frame is no evidence: hold and look again before saying it is reached.
        c = dataclasses.replace(
            c, reached=False, why=f"{c.why}; seen in {goal.hits} frame only, I look once more"
        )
    sub_done = False
    if kind == "locate":
        sub_done = len(pillars) >= (2 if spec.avoid else 1)
    elif kind == "pass":
        sub_done = far_known
    elif kind in ("approach", "mission", "read"):
        sub_done = c.reached
    mission_done = c.reached and goal.role != "hidden"
    return reply(c, sub_done or mission_done, mission_done, note)


# Where the hull's centre can go: the guard keeps its surface 0.3 m off the operating area's edge.
HIDDEN_AREA_MARGIN_M = 0.7


def _choose_goal(
    spec: MissionSpec,
    marks: list[Landmark],
    p: PolicyParams,
    view: PromptView | None = None,
    guess_hidden: bool = True,
) -> tuple[Landmark | None, str]:
    pillars = [m for m in marks if m.role not in VIRTUAL]
    hidden = [m for m in marks if m.role == "hidden"]
    start = next((m for m in marks if m.role == "start"), Landmark("Z", 0.0, 0.0, "start"))

    def from_start(m: Landmark) -> float:
        return math.hypot(m.x - start.x, m.y - start.y)

    sel = _goal(spec).rank
    if not pillars and not hidden:
        return None, ""
    if _goal(spec).colour:
        # A coloured target: only that colour qualifies; everything else is an obstacle.
        others = sorted((m for m in pillars if m.colour != _goal(spec).colour), key=from_start)
        unchecked = [m for m in others if m.role != "checked"]
        pillars = [m for m in pillars if m.colour == _goal(spec).colour]
        if pillars:
            for h in hidden:
                marks.remove(h)
        elif hidden:
            h = hidden[0]
            reachable = view is None or body_in_area(view, h.x, h.y, HIDDEN_AREA_MARGIN_M)
            if h.dist() < 0.6 or not reachable:
                # Been where it could hide (or that place is beyond the operating area): not there.
                # The object that could hide it is marked checked, so the next guess is another one.
                marks.remove(h)
                for m in others:
                    if m.role == "hider":
                        m.role = "checked"
                where = "behind it either" if reachable else "behind it: that is beyond the operating area"
                return None, f"The {_goal(spec).colour} {_goal(spec).kind} was not {where}."
            return (
                h,
                f"The {_goal(spec).colour} {_goal(spec).kind} may be hidden; I go round the pillar in front.",
            )
        elif unchecked and guess_hidden:
            hider = unchecked[-1]
            hider.role = "hider"
            span = max(from_start(hider), 1e-6)
            ux, uy = (hider.x - start.x) / span, (hider.y - start.y) / span
            h = Landmark(
                _next_name(marks),
                hider.x + ux * p.hidden_behind_m,
                hider.y + uy * p.hidden_behind_m,
                "hidden",
            )
            marks.append(h)
            start.role = "start"
            return h, (
                f"I do not see the {_goal(spec).colour} {_goal(spec).kind}; it may be hidden behind the "
                f"{hider.colour} pillar, so I go round it."
            )
        else:
            return None, f"I do not see the {_goal(spec).colour} {_goal(spec).kind} yet."
    if sel == "farthest":
        needs_three = any(a.target.rank == "middle" for a in spec.avoid)
        ranked = sorted(pillars, key=from_start)
        old_far = next((m for m in pillars if m.role == "far"), None)
        if ranked and (not needs_three or len(ranked) >= 3 or old_far is not None):
            far = ranked[-1]
            if old_far is not None and old_far is not far and from_start(far) < from_start(old_far) + 0.3:
                far = old_far  # hysteresis: a map that wobbles must not swap the goal back and forth
            for m in pillars:
                m.role = ""
            far.role = "far"
            others = [m for m in ranked if m is not far]
            if needs_three and others:
                others[-1].role = "middle"
            for h in hidden:
                marks.remove(h)
            return far, "The goal is the pillar farthest from where I started."
        if needs_three and pillars:
            if hidden:
                h = hidden[0]
                if h.dist() < 0.6:
                    # Reached the point where the hidden pillar should be visible: none is.
                    marks.remove(h)
                    ranked[-1].role = "far"
                    return ranked[-1], "No hidden pillar showed up; the farthest one I know is the goal."
                return h, "The farthest pillar is still hidden; I keep going around the middle one."
            hider = ranked[-1]
            hider.role = "middle"
            span = max(from_start(hider), 1e-6)
            ux, uy = (hider.x - start.x) / span, (hider.y - start.y) / span
            h = Landmark(
                _next_name(marks),
                hider.x + ux * p.hidden_behind_m,
                hider.y + uy * p.hidden_behind_m,
                "hidden",
            )
            marks.append(h)
            return h, (
                "Fewer than three pillars are in view, so the farthest is probably hidden behind the farthest "
                "one I see (the middle pillar); I go around it."
            )
        return None, ""
    if not pillars:
        return None, ""
    if sel == "nearest":
        return min(pillars, key=Landmark.dist), "The nearest pillar is the goal."
    if sel == "leftmost":
        return min(pillars, key=Landmark.bearing), "The left-most pillar is the goal."
    if sel == "rightmost":
        return max(pillars, key=Landmark.bearing), "The right-most pillar is the goal."
    if sel == "middle" and len(pillars) >= 3:
        return sorted(pillars, key=Landmark.dist)[len(pillars) // 2], "The middle pillar is the goal."
    return min(pillars, key=lambda m: abs(m.bearing())), "The pillar closest to my heading is the goal."


def _target_name(target: TargetRef) -> str:
    """ "red pillar", "buoy": how the reasoning names what it looks for."""
    return f"{target.colour + ' ' if target.colour else ''}{target.kind}"


# The sonar-led search: hull centre to an echo's object surface where it has been to it. Inside a
# pillar's goal radius (0.8 m) and the lamp's reach in the murkiest water (about 0.6 m of camera to
# surface); for a buoy inside its 0.6 m (3-D, it may sit 0.3 m above or below).
ECHO_STOP_M = {"pillar": 0.6, "buoy": 0.45}
ECHO_GUARD_GIVE_UP_M = 1.5  # the guard stopped a move this close to the echo: it is as near as it gets


SONAR_COVER_M = (0.6, 8.0)  # body origin to an object's centre: where the sonar's fan hears a pillar
SONAR_COVER_RAD = math.radians(80.0)  # the fan's 180 deg sector, less its edges


def _echo_of(m: Landmark, echoes: EchoMemory) -> tuple[float, float] | None:
    """The centre of the compact echo at a landmark's bearing (within 12 deg) and rough range: a
    range from a murky image's apparent width (a band cut by the frame's edge, a lamp-lit blur) errs
    by tens of percent, its bearing by a few degrees."""
    best: tuple[float, float] | None = None
    for c in echoes.heard:
        if c.kind != "object":
            continue
        x, y = centre_body(c)
        off = abs(
            math.atan2(math.sin(math.atan2(y, x) - m.bearing()), math.cos(math.atan2(y, x) - m.bearing()))
        )
        if off < math.radians(12.0) and abs(math.hypot(x, y) - m.dist()) < max(0.6, 0.4 * m.dist()):
            if best is None or math.dist((x, y), (m.x, m.y)) < math.dist(best, (m.x, m.y)):
                best = (x, y)
    return best


def _check_with_sonar(marks: list[Landmark], echoes: EchoMemory, drop: bool = True) -> str:
    """The pillars the camera has seen, checked against what the sonar hears: one with an echo is
    moved onto it (the sonar's range is good to centimetres); one where the sonar, covering that
    place, hears nothing is a trick of the murk (the lamp's hot spot read as a white pillar, lit water
    read as a colour) and is left out of the map: neither a goal nor an obstacle, unless `drop` is
    off. The sentence for the reasoning."""
    dropped = 0
    for m in list(marks):
        if m.role in VIRTUAL:
            continue
        echo = _echo_of(m, echoes)
        if echo is not None:
            m.x, m.y = echo
        elif drop and SONAR_COVER_M[0] < m.dist() < SONAR_COVER_M[1] and abs(m.bearing()) < SONAR_COVER_RAD:
            marks.remove(m)
            dropped += 1
    if not dropped:
        return ""
    return f"The sonar hears nothing where I saw {dropped} pillar(s); I leave them out as tricks of the murk."


def _echo_obstacles(echoes: EchoMemory, known: Sequence[tuple[float, float]]) -> list[Landmark]:
    """This step's echoes as pillar-sized points to keep clear of (body frame), less those of the
    objects already `known` (the goal, the map's pillars): one object, one obstacle."""
    return [
        Landmark("_", x, y)
        for c in echoes.heard
        if all(math.dist(centre_body(c), k) > SAME_ECHO_M for k in known)
        for x, y in outline_body(c)
    ]


def _seek_echo(
    pose: tuple[float, float, float],
    view: PromptView,
    echoes: EchoMemory,
    known: Sequence[Landmark],
    p: PolicyParams,
    target: TargetRef,
) -> Choice | None:
    """Nothing to go for in the camera's view, but the sonar hears objects it cannot see: close in
    on the nearest one not yet checked, around the other echoes and the pillars the camera knows,
    until the camera can tell what it is (a target in view takes over from here on, by
    `_choose_goal`). One that has been reached, cannot be approached further or is no longer heard is
    checked, and the next one is taken. None when no echo is left: the camera's own search goes on."""
    stop_m = ECHO_STOP_M.get(target.kind, ECHO_STOP_M["pillar"])
    name = _target_name(target)
    if echoes.goal is not None and _refused(view):
        x, y = to_body(pose, *echoes.goal)
        if math.hypot(x, y) - ECHO_RADIUS_M < ECHO_GUARD_GIVE_UP_M:
            echoes.check_goal(f"The collision guard stopped me by the echo and no {name} is in view there.")
    for _ in range(3):
        if echoes.goal is None:
            if not echoes.candidates:
                return None

            def cost(item: tuple[tuple[float, float], Contact]) -> float:
                x, y = to_body(pose, *item[0])
                return math.hypot(x, y) + TURN_COST_M_PER_RAD * abs(math.atan2(y, x))

            echoes.goal = min(echoes.candidates, key=cost)[0]
        gx, gy = to_body(pose, *echoes.goal)
        if math.hypot(gx, gy) - ECHO_RADIUS_M <= stop_m + 0.05:
            echoes.check_goal(f"I am by the echo {math.hypot(gx, gy):.1f} m away and see no {name} there.")
            continue
        obstacles = _echo_obstacles(echoes, [(gx, gy), *((k.x, k.y) for k in known)])
        # The sonar hears what lies ahead beyond the camera's reach: the speed is not the water's.
        pp = dataclasses.replace(p, stop_surface_m=stop_m - p.camera.camera_ahead_m, max_level=2)
        goal = Landmark("_", gx, gy, seen=True)
        c = navigate(goal, [*obstacles, *known], pp, "", True, view.last_decision)
        if c.reached:
            echoes.check_goal(f"I am by the echo {goal.dist():.1f} m away and see no {name} there.")
            continue
        side = math.degrees(goal.bearing())
        where = "ahead" if abs(side) < 3 else f"{abs(side):.0f} deg {'right' if side > 0 else 'left'}"
        return dataclasses.replace(
            c,
            why=(
                f"no {name} in view; the sonar hears an object {goal.dist():.1f} m {where}, beyond what the "
                f"camera sees, and I close in to look at it ({c.why})"
            ),
        )
    return None


_SEARCH = re.compile(r"Search: turned (\d+) deg, leg (\d+) of (\d+), (\d+(?:\.\d+)?) m to go")
SEARCH_LEG_M = 1.2  # one straight leg between two full turns
CLEAR_VIS_M = 6.0  # seeing this far, one full turn looks over the tank: no leg


def _explore(
    view: PromptView, known: Sequence[Landmark], p: PolicyParams, target: TargetRef
) -> tuple[Choice, str, bool]:
    """Active search for a target not in view, with its progress remembered in the reply ("Search:
    turned N deg, leg k of K, d m to go"): a full turn on the spot, then a straight leg along the
    heading it started from (where the mission's objects lie), then a full turn again, and so on;
    as many legs as the water needs (none in clear water, where one turn sees the tank: a blind leg
    there only risks the objects of colours it does not look for). When the
    last turn is done the target is not there: (choice, memory text, not found)."""
    m = _SEARCH.search(view.last_reasoning)
    turned, leg, legs, to_go = (
        (int(m.group(1)), int(m.group(2)), int(m.group(3)), float(m.group(4))) if m else (0, 0, -1, 0.0)
    )
    lvl = LEVELS.index(view.last_velocity) if view.last_velocity in LEVELS else 0
    if m and view.last_decision in ("left", "right"):
        turned += round(p.turn_deg[lvl])
    elif m and view.last_decision == "forward":
        to_go = max(0.0, to_go - p.forward_m[lvl])
    if legs < 0:
        legs = 0 if p.visibility_m >= CLEAR_VIS_M else 3
    if m and _refused(view) and to_go > 0.0:
        # The guard stopped this leg at the operating area's edge: end it and turn half round, so the
        # full turn ends facing away from the edge and the next leg goes back into the water.
        to_go, turned = 0.0, 180
    name = _target_name(target)
    turn = view.last_decision if view.last_decision in ("left", "right") else "right"

    def memo(t: int, k: int, d: float) -> str:
        return f"Search: turned {t} deg, leg {k} of {legs}, {d:.2f} m to go."

    if to_go > 0.05:
        step_lvl = max((v for v in range(p.max_level + 1) if p.forward_m[v] <= to_go + 0.1), default=0)
        if _forward_safe(p.forward_m[step_lvl], Landmark("_", 99.0, 0.0), known, p, False):
            c = Choice(
                decision="forward",
                velocity=LEVELS[step_lvl],
                why=f"no {name} in view; searching: leg {leg} of {legs} ahead, {to_go:.1f} m to go",
            )
            return c, memo(turned, leg, to_go), False
        to_go = 0.0  # something known is in the way of this leg: end it here and look around
    if turned < 360:
        c = Choice(
            decision=turn,
            velocity="medium",
            why=f"no {name} in view; {SEARCHING}: turning on the spot, {turned} of 360 deg done",
        )
        return c, memo(turned, leg, 0.0), False
    if leg < legs:
        # A full turn is done; the heading is back where it began: the next leg goes that way.
        c = Choice(
            decision="forward",
            velocity=LEVELS[min(p.max_level, 1)],
            why=f"no {name} in a full turn; searching: leg {leg + 1} of {legs} straight ahead",
        )
        return c, memo(0, leg + 1, SEARCH_LEG_M), False
    seen = ", ".join(sorted({f"a {k.colour} pillar" for k in known})) or "nothing"
    c = Choice(
        decision="hold",
        velocity="low",
        why=f"I searched with {legs} legs and {legs + 1} full turns and saw no {name}; I saw {seen} instead",
    )
    return c, f"The {name} is not found.", True


def _search(view: PromptView, marks: Sequence[Landmark]) -> Choice:
    # Keep turning the same way as last time so a search sweeps the whole circle.
    d = view.last_decision if view.last_decision in ("left", "right") else "right"
    return Choice(decision=d, velocity="medium", why=f"nothing to go for in view; {SEARCHING}")


SAME_BOARD_M = 0.7  # map points of boards nearer than this are one board
BOARD_STOP_RANGE_M = 0.6  # camera to a board's face: in front of it (the hull is then ~0.8 m away)
BOARD_SURVEY_RANGE_M = 2.6  # camera to the middle of a row of boards: all letters readable
BOARD_READ_RANGE_M = 1.1  # close enough to report its letter (the answer counts within 1.5 m of the hull)
# The farthest a letter is reported from (camera to board): 1.5 m from the vehicle's centre less the
# camera's 0.2 m ahead and 0.1 m for the range's error (reported from 1.4 m, answers came out 1.51-1.66 m away).
BOARD_REPORT_RANGE_M = 1.2
_BOARD_RADIUS_EQ_M = 0.25  # navigate() measures surfaces with the pillar radius; boards are flat faces


def _board_params(p: PolicyParams, stop_range_m: float) -> PolicyParams:
    return dataclasses.replace(p, stop_surface_m=stop_range_m - _BOARD_RADIUS_EQ_M, min_surface_m=0.25)


def _decide_board(
    view: PromptView, spec: MissionSpec, image: np.ndarray | None, marks: list[Landmark], p: PolicyParams
) -> PolicyReply:
    """Boards: find them, read their letters (remembered by letter in the map), go to the one the
    mission names, or to the board in front to report its letter."""
    cam = p.camera
    boards, _ = _in_area(view, detect_boards(image, cam) if image is not None else [], cam)
    boards, _ = _in_sight(boards, p.water_ntu)
    known = {m.name: m for m in marks if m.role == "board"}
    for d in boards:
        if d.letter and not d.clipped:
            bx, by = d.body_xy(cam)
            m = known.get(d.letter)
            if m is None:
                m = Landmark(d.letter, bx, by, "board", colour="white")
                marks.append(m)
                known[d.letter] = m
            else:
                m.x, m.y = 0.3 * m.x + 0.7 * bx, 0.3 * m.y + 0.7 * by
            m.seen = True

    def is_known(d: Detection) -> bool:
        bx, by = d.body_xy(cam)
        return bool(d.letter) or any(math.hypot(m.x - bx, m.y - by) < SAME_BOARD_M for m in known.values())

    unread = [d for d in boards if not is_known(d)]
    _remember_unread(marks, unread, list(known.values()), cam)
    seen = (
        "; ".join(
            describe(d) + (f" showing the letter {d.letter}" if d.letter else " (letter not readable yet)")
            for d in boards
        )
        or "no board"
    )
    said = f"I see {seen}." if image is not None else "The image does not decode, so I see nothing."

    def reply(c: Choice, done: bool = False, answer: str = "", extra: str = "") -> PolicyReply:
        text = " ".join(
            [said, extra, f"{c.why[0].upper()}{c.why[1:]}: {c.decision} {c.velocity}.", write_map(marks)]
        )
        return PolicyReply(
            reasoning=" ".join(text.split()),
            decision=_direction(c.decision),
            velocity=_level(c.velocity),
            sub_task_done=done,
            mission_done=done,
            answer=answer,
        )

    for d in boards:
        if abs(d.bearing_rad) < math.radians(20) and d.range_m < 0.4:
            return reply(
                Choice(decision="backward", velocity="low", why="a board is too close ahead; backing off")
            )
    want = _goal(spec).letter
    others = [m for m in known.values() if m.name != want]
    if want and want in known:
        goal = known[want]
        if goal.dist() - cam.camera_ahead_m <= BOARD_STOP_RANGE_M + 0.05 and abs(
            goal.bearing()
        ) < math.radians(25):
            # Too close to see it whole any more: the map says it is right in front.
            c = Choice(decision="hold", velocity="low", why="the board is right in front of me")
            return reply(c, True, want, f"The board with the letter {want} is right in front of me.")
        c = navigate(goal, others, _board_params(p, BOARD_STOP_RANGE_M), "", True, view.last_decision)
        if c.reached:
            return reply(c, True, want, f"The board with the letter {want} is right in front of me.")
        return reply(c, False, "", f"The board with the letter {want} is the goal.")
    if not want:
        # Identify: the board in front (the nearest one), read from close enough to report.
        near = min(boards, key=lambda d: d.range_m, default=None)
        if near is not None and near.letter and near.range_m <= BOARD_REPORT_RANGE_M:
            c = Choice(
                decision="hold", velocity="low", why=f"I can read the board: the letter is {near.letter}"
            )
            return reply(c, True, near.letter)
        read = [m for m in known.values() if m.dist() - cam.camera_ahead_m <= BOARD_REPORT_RANGE_M]
        if read:
            # Read a little farther away, and now close enough to report (the letter may blur up close).
            m = min(read, key=Landmark.dist)
            c = Choice(
                decision="hold", velocity="low", why=f"I read this board before: the letter is {m.name}"
            )
            return reply(c, True, m.name)
        if near is not None:
            bx, by = near.body_xy(cam)
            goal = Landmark("B", bx, by, "board")
            c = navigate(goal, [], _board_params(p, BOARD_READ_RANGE_M - 0.2), "", True, view.last_decision)
            if c.reached:  # as close as it should get and still no letter: look again a little closer
                c = Choice(
                    decision="forward", velocity="low", why="the letter is not readable yet; edging closer"
                )
            return reply(c, extra="I approach the board to read its letter.")
        back = _back_to_unread(view, marks, [], p)
        if back is not None:
            return reply(back[0], extra=back[1])
        return reply(_search(view, marks), extra="I do not see the board yet.")
    if unread:
        # Boards stand side by side: from a couple of metres in front of the middle of those in view
        # every letter is readable, so go there first, then closer to one still unread.
        pts = [d.body_xy(cam) for d in boards if not d.clipped] or [d.body_xy(cam) for d in unread]
        cx, cy = sum(x for x, _ in pts) / len(pts), sum(y for _, y in pts) / len(pts)
        goal = Landmark("B", cx, cy, "board")
        c = navigate(goal, others, _board_params(p, BOARD_SURVEY_RANGE_M), "", True, view.last_decision)
        if c.reached or len(pts) == 1:
            d = min(unread, key=lambda d: abs(d.bearing_rad))
            bx, by = d.body_xy(cam)
            goal = Landmark("B", bx, by, "board")
            c = navigate(goal, others, _board_params(p, BOARD_READ_RANGE_M), "", True, view.last_decision)
            if c.reached:
                c = Choice(
                    decision="forward", velocity="low", why="the letter is not readable yet; edging closer"
                )
        return reply(
            c, extra=f"I go closer to the boards whose letters I cannot read yet, looking for {want}."
        )
    # Every board in view is read and none shows the letter: look further along the row, on the side
    # away from the boards already read when they all lie on one side.
    if others:
        sides = {m.bearing() > 0 for m in others}
        if view.last_decision in ("left", "right"):
            turn = view.last_decision  # keep sweeping one way
        elif len(sides) == 1:
            turn = "left" if sides == {True} else "right"
        else:
            turn = "right"
        c = Choice(decision=turn, velocity="low", why=f"no board in view shows {want}; looking further along")
        return reply(c, extra=f"I have read {', '.join(sorted(m.name for m in others))}.")
    back = _back_to_unread(view, marks, others, p)
    if back is not None:
        return reply(back[0], extra=back[1])
    return reply(_search(view, marks), extra=f"I do not see a board with the letter {want} yet.")


UNREAD_MISS_RANGE_M = 4.0  # nearer than this an unread board in view should be found again (else: forgotten)


def _remember_unread(
    marks: list[Landmark], unread: Sequence[Detection], read: Sequence[Landmark], cam: CameraModel
) -> None:
    """Keep where the boards whose letters are not read yet were seen (map role "unread").

    A board far off is found at the edge of the view and lost again head-on, where the lamp's veil
    is brightest (a board 6.5 m straight ahead in clear water): the vehicle turned back and forth at
    the start until the time limit. Remembered, it can be gone to. One not found again twice where
    it should be (in view and nearer than UNREAD_MISS_RANGE_M) was not a board and is forgotten."""
    for m in [m for m in marks if m.role == "unread"]:
        if any(math.hypot(k.x - m.x, k.y - m.y) < SAME_BOARD_M for k in read):
            marks.remove(m)  # its letter is read now
    for d in unread:
        if d.clipped:
            continue  # the range of a cut board is a bound
        bx, by = d.body_xy(cam)
        near = min(
            (m for m in marks if m.role == "unread"),
            key=lambda m: math.hypot(m.x - bx, m.y - by),
            default=None,
        )
        if near is not None and math.hypot(near.x - bx, near.y - by) < max(0.7, 0.25 * d.range_m):
            near.x, near.y, near.misses, near.seen = 0.3 * near.x + 0.7 * bx, 0.3 * near.y + 0.7 * by, 0, True
        else:
            marks.append(Landmark(_next_name(marks), bx, by, "unread", colour="white", seen=True))
    half_fov = math.radians(cam.hfov_deg) / 2.0 - math.radians(4.0)
    for m in [m for m in marks if m.role == "unread" and not m.seen]:
        if abs(m.bearing()) < half_fov and m.x > 0.3 and m.dist() < UNREAD_MISS_RANGE_M:
            m.misses += 1
        if m.misses >= 2:
            marks.remove(m)


def _back_to_unread(
    view: PromptView, marks: list[Landmark], others: Sequence[Landmark], p: PolicyParams
) -> tuple[Choice, str] | None:
    """With no board in view: towards the nearest remembered unread board, and what to say; None if none."""
    m = min((m for m in marks if m.role == "unread"), key=Landmark.dist, default=None)
    if m is None:
        return None
    c = navigate(m, others, _board_params(p, BOARD_READ_RANGE_M), "", True, view.last_decision)
    if c.reached:  # there, and no board in view: it was not one
        marks.remove(m)
        return None
    return c, f"I go back to the board I saw {m.dist():.1f} m away whose letter I could not read yet."


GATE_EXIT_MARGIN_M = 0.5  # beyond the opening's far end before the gate counts as passed
_GATE = re.compile(r"Gate: (passed|(\d+(?:\.\d+)?) m to go|ahead)")


def _read_gate(text: str, decision: str, velocity: str, p: PolicyParams) -> float | None:
    """How far is left to go through the gate (None: not found yet; <= 0: passed), from the last
    reply, less the last command's forward step."""
    m = _GATE.search(text)
    if m is None or m.group(1) == "ahead":
        return None
    if m.group(1) == "passed":
        return 0.0
    to_go = float(m.group(2))
    if decision == "forward" and velocity in LEVELS:
        to_go -= p.forward_m[LEVELS.index(velocity)]
    elif decision == "backward" and velocity in LEVELS:
        to_go += p.forward_m[LEVELS.index(velocity)]
    return max(to_go, 0.0) if to_go > 0.02 else 0.0


def _decide_gate(
    view: PromptView, image: np.ndarray | None, marks: list[Landmark], p: PolicyParams, to_go: float | None
) -> PolicyReply:
    """Through an opening in a wall: keep its centre ahead and count down the distance to its far end
    (measured from the opening's apparent width, then dead-reckoned once it fills the view)."""
    gap = detect_gap(image, p.camera) if image is not None else None
    aim = math.radians(10.0)
    if gap is not None:
        seen = (
            f"I see an opening in the wall {math.degrees(abs(gap.bearing_rad)):.0f} deg "
            f"{'right' if gap.bearing_rad > 0 else 'left'}, its far end about {gap.range_m:.1f} m away."
        )
        if abs(gap.bearing_rad) < aim and gap.half_angle_rad < math.radians(35):
            measured = gap.range_m + GATE_EXIT_MARGIN_M
            to_go = measured if to_go is None else min(to_go, measured)
    else:
        seen = "I see no opening in a wall."

    def reply(decision: str, velocity: str, why: str) -> PolicyReply:
        state = "Gate: ahead." if to_go is None else f"Gate: {to_go:.2f} m to go."
        text = f"{seen} {why[0].upper()}{why[1:]}: {decision} {velocity}. {state} {write_map(marks)}"
        return PolicyReply(
            reasoning=text,
            decision=_direction(decision),
            velocity=_level(velocity),
            sub_task_done=False,
            mission_done=False,
        )

    # A low turn is ~19 deg: inside the opening, or right after turning the other way, a smaller
    # error is better left alone than overcorrected back and forth.
    tol = math.radians(20.0) if (to_go is not None and to_go < 2.5) else aim
    if gap is not None and abs(gap.bearing_rad) >= tol:
        side = "right" if gap.bearing_rad > 0 else "left"
        if (
            view.last_decision in ("left", "right")
            and view.last_decision != side
            and abs(gap.bearing_rad) < 2 * tol
        ):
            return reply("forward", "low", "just turned the other way; edging on through the opening")
        return reply(side, "low", "turning to line up with the opening")
    if gap is not None or to_go is not None:
        rem = to_go if to_go is not None else gap.range_m if gap is not None else 0.0
        velocity = (
            "high" if rem > 2.5 and gap is not None and abs(gap.bearing_rad) < math.radians(5) else "medium"
        )
        if rem < 1.0:
            velocity = "low"
        velocity = LEVELS[min(LEVELS.index(velocity), p.max_level)]  # no faster than the water lets it see
        return reply("forward", velocity, "going through the middle of the opening")
    d = view.last_decision if view.last_decision in ("left", "right") else "right"
    return reply(d, "low", "no opening in view; rotating to search")
