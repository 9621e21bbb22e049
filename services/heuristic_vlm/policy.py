"""Rule-based executor: camera image + prompt text -> one JSON decision, with what it saw and why.

Everything it knows comes from the request: the mission (read by the grammar into its typed
steps), the current sub-task, the vehicle state line (position and heading when the navigation
gives them) and the image; its memory from one step to the next is the end of its own last reply
(`worldmap`: the objects it has seen with the evidence for each, where it has looked, which
mission step it is on). Each step:

1. **Sees**: the water's murkiness from the frame (`water`), every object in view whatever its
   colour, each colour named against its local water (`vision`, `colour`), the tank's tiled walls
   and an opening in a barrier. A detection farther than this water lets anything be seen, or
   outside the search area, is reported and ignored.
2. **Remembers**: detections (and any other sensor's contacts, e.g. a sonar's) fuse into tracks in
   world coordinates; a track counts after `CONFIRM_HITS` frames, its colour and letter after
   enough agreeing votes; a track that should be in view and is not loses credit. The cells the
   camera looked at within the visibility range are marked seen.
3. **Acts** on the mission's steps in order (go to / pass through / read): a confirmed target is
   approached around every known obstacle (tangent paths, avoid constraints as wider clearances);
   an unconfirmed candidate is approached to look closer; otherwise it searches: turns and moves
   towards the nearest part of the search area it has not seen. The speed is the fastest whose one
   cycle of travel stays within what it can see. `mission_done` comes only with the target
   confirmed in front of it, or, once every reachable part of the search area has been seen
   without it, with the answer "not found" and what was seen instead.

Every choice is said in the reasoning.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence

import numpy as np

from services.heuristic_vlm import search, water
from services.heuristic_vlm.planner import parse_mission
from services.heuristic_vlm.vision import CameraModel, Detection, Gap, Scene, describe, detect, detect_gap
from services.heuristic_vlm.worldmap import (
    GRID_HALF_M,
    Contact,
    Memory,
    Pose,
    Track,
    dead_reckon,
    pose_from_state,
    read_memory,
    write_memory,
)
from shared.messages import ModelDecision
from shared.mission_spec import MissionSpec, Step, TargetRef
from shared.motion import VELOCITY_LEVELS, nominal_travel_m, nominal_turn_rad
from shared.text import unquoted

LEVELS = VELOCITY_LEVELS
# The convention of the judge (shared/scenario.py NOT_FOUND; that module describes worlds, so the
# model does not import it): the answer that closes a mission whose target is not there.
NOT_FOUND = "not found"
BUOY_STOP_SURFACE_M = 0.2  # camera to a buoy's surface: reached (the hull is then ~0.4 m from it)
BUOY_MIN_SURFACE_M = 0.12  # the hull (0.3 m) touches at ~0.1 m
BOARD_STOP_RANGE_M = 0.6  # camera to a board's face: in front of it (the hull is then ~0.8 m away)
BOARD_READ_RANGE_M = 1.1  # close enough to report its letter (the answer counts within 1.5 m of the hull)
WALL_TRUST_M = 3.0  # a tiled wall's range from its grout lines is used up to this far
SEEN_RANGE_FRACTION = 0.7  # of the visibility range: where the detector still finds an object reliably
MAX_SEEN_M = 8.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class PolicyParams:
    camera: CameraModel = dataclasses.field(default_factory=CameraModel)
    # One cycle's nominal travel and turn at low/medium/high (shared/motion.py).
    forward_m: tuple[float, ...] = tuple(nominal_travel_m(v) for v in LEVELS)
    turn_deg: tuple[float, ...] = tuple(math.degrees(nominal_turn_rad(v)) for v in LEVELS)
    vehicle_radius_m: float = 0.3
    pass_margin_m: float = 0.3  # beyond touching, when passing an object (the avoid clearance is 0.2 m)
    stop_surface_m: float = 0.5  # camera to the goal's surface: reached
    min_surface_m: float = 0.3  # never plan to end a step closer than this to any surface
    hidden_behind_m: float = 2.0  # where a hidden farthest pillar is assumed, beyond the one hiding it
    search_radius_m: float = GRID_HALF_M  # the search area around the start when the mission names none


@dataclasses.dataclass
class Landmark:
    """A point to go to or keep clear of, in the body frame of now (x forward, y right)."""

    name: str
    x: float
    y: float
    role: str = ""
    radius: float = 0.25
    margin: float = 0.3  # kept beyond touching when passing it
    seen: bool = False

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
    state: str = ""  # the vehicle state line
    sub_index: int = 0  # the current sub-task, 1-based (0: none)
    sub_count: int = 0
    plan: str = ""


_LAST = re.compile(r"^Your last decision:\s*(forward|backward|left|right|hold)\s+(low|medium|high)\b[:.\-\s]*(.*)$", re.M)


def read_prompt(system: str, user: str) -> PromptView:
    def line(prefix: str) -> str:
        m = re.search(rf"^{prefix}\s*(.*)$", user, re.M)
        return unquoted(m.group(1)) if m else ""  # the prompt quotes the mission and the sub-task as JSON strings

    sub = re.search(r"^Current sub-task(?: \((\d+) of (\d+)\))?[^:]*:\s*(.*)$", user, re.M)
    last = _LAST.search(user)
    plan = re.search(r"^Plan:\s*\n((?:.*\n)*?)Current sub-task", user, re.M)
    state = re.search(r"^Vehicle state:\s*(.*)$", user, re.M)
    return PromptView(
        mission=line("Mission:"),
        sub_task=unquoted(sub.group(3)) if sub else "",
        done_when=line("Done when:"),
        last_decision=last.group(1) if last else "",
        last_velocity=last.group(2) if last else "",
        last_reasoning=last.group(3) if last else "",
        mode="dbm" if sub else "sbm",
        state=state.group(1) if state else "",
        sub_index=int(sub.group(1)) if sub and sub.group(1) else 0,
        sub_count=int(sub.group(2)) if sub and sub.group(2) else 0,
        plan=plan.group(1) if plan else "",
    )


PolicyReply = ModelDecision  # the one decision type of every brain (shared/messages.py)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Choice:
    decision: str
    velocity: str
    why: str
    reached: bool = False


# --- geometry of one step (body frame) ---------------------------------------------------------


def _seg_dist(px: float, py: float, gx: float, gy: float) -> tuple[float, float]:
    """Distance from point p to the segment origin->g, and the projection parameter."""
    L2 = gx * gx + gy * gy
    if L2 < 1e-9:
        return math.hypot(px, py), 0.0
    t = max(0.0, min(1.0, (px * gx + py * gy) / L2))
    return math.hypot(px - t * gx, py - t * gy), t


def _pass_c(o: Landmark, p: PolicyParams) -> float:
    return o.radius + p.vehicle_radius_m + o.margin


def _clear(ax: float, ay: float, obstacles: Sequence[Landmark], p: PolicyParams, share: float) -> bool:
    """The straight move origin->a keeps its passing clearance from every obstacle (or does not get closer)."""
    for o in obstacles:
        d, _ = _seg_dist(o.x, o.y, ax, ay)
        if d < min(_pass_c(o, p) * share, o.dist() - 0.02):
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


def _aim(goal: Landmark, obstacles: Sequence[Landmark], p: PolicyParams, side: str) -> tuple[float, float, str]:
    """(path length, heading now, why): straight to the goal if clear, else around the first obstacle
    in the way. `side` (left/right) is where to pass the obstacle labelled middle, if the plan says."""
    gx, gy = goal.x, goal.y
    blockers = []
    for o in obstacles:
        d, t = _seg_dist(o.x, o.y, gx, gy)
        if d < min(_pass_c(o, p), o.dist() - 0.02) and 0.0 < t < 1.0:
            blockers.append((t, o))
    if not blockers:
        return math.hypot(gx, gy), math.atan2(gy, gx), "heading for it"
    _, o = min(blockers, key=lambda b: b[0])
    best: tuple[float, float, str] | None = None
    for length, heading, s in _around(o, gx, gy, _pass_c(o, p)):
        if o.role == "middle" and side in ("left", "right") and s != side:
            length += 20.0  # the plan says which side; the other only if nothing else is possible
        probe_x, probe_y = math.cos(heading), math.sin(heading)
        if not _clear(probe_x, probe_y, [m for m in obstacles if m is not o], p, 0.97):
            length += 2.0  # another obstacle is in the way of this side
        if best is None or length < best[0]:
            best = (length, heading, f"passing {o.name} {o.dist():.1f} m away on its {s} side")
    assert best is not None
    return best


TURN_COST_M_PER_RAD = 1.5  # a heading error costs like this much extra path
REVERSAL_COST_M = 0.1  # undoing the last turn at once is how a 1-second policy oscillates
# Extra room to keep ahead at medium/high: ranges from a murky image err, and a fast step carries on
# a little while braking.
SPEED_MARGIN_M = (0.0, 0.2, 0.45)


def _stop_dist(goal: Landmark, p: PolicyParams) -> float:
    return goal.radius + p.camera.camera_ahead_m + p.stop_surface_m


def _path_cost(goal: Landmark, obstacles: Sequence[Landmark], p: PolicyParams, side: str, goal_is_object: bool) -> tuple[float, str]:
    length, heading, why = _aim(goal, obstacles, p, side)
    stop = _stop_dist(goal, p) if goal_is_object else 0.0
    return max(length - stop, 0.0) + TURN_COST_M_PER_RAD * abs(heading), why


def _moved(marks: Sequence[Landmark], decision: str, velocity: str, p: PolicyParams) -> list[Landmark]:
    out = [dataclasses.replace(m) for m in marks]
    lvl = LEVELS.index(velocity)
    for m in out:
        if decision == "forward":
            m.x -= p.forward_m[lvl]
        elif decision in ("left", "right"):
            th = math.radians(p.turn_deg[lvl]) * (1 if decision == "right" else -1)
            c, s = math.cos(th), math.sin(th)
            m.x, m.y = m.x * c + m.y * s, -m.x * s + m.y * c
    return out


def _forward_safe(step: float, goal: Landmark | None, obstacles: Sequence[Landmark], p: PolicyParams) -> bool:
    lvl = min(range(3), key=lambda i: abs(p.forward_m[i] - step))
    margin = SPEED_MARGIN_M[lvl]
    for o in [*obstacles, goal] if goal is not None else obstacles:
        d, _ = _seg_dist(o.x, o.y, step, 0.0)
        surface_after = math.hypot(o.x - step, o.y) - o.radius - p.camera.camera_ahead_m
        keep = o.radius + p.vehicle_radius_m + 0.05 if o is goal else _pass_c(o, p) * 0.85
        ahead = abs(math.atan2(o.y, o.x - step)) < math.radians(45)
        if (d < keep and d < o.dist() - 0.02) or surface_after < p.min_surface_m + (margin if ahead else 0.0):
            return False
    if goal is not None:
        surface = goal.dist() - goal.radius - p.camera.camera_ahead_m
        if surface - step < p.stop_surface_m - 0.15 + margin:
            return False  # would overshoot into the goal
    return True


def navigate(goal: Landmark, obstacles: Sequence[Landmark], p: PolicyParams, side: str, goal_is_object: bool,
             last_decision: str = "", max_level: int = 2, reversals: int = 0) -> Choice:  # fmt: skip
    """One-step lookahead over the commands: the one that most shortens the (detour) path to the
    goal, counting heading error as path, among those that keep clear of every obstacle; forward
    no faster than `max_level`."""
    goal_surface = goal.dist() - goal.radius - p.camera.camera_ahead_m
    if goal_is_object and goal.seen and goal_surface <= p.stop_surface_m and abs(goal.bearing()) < math.radians(25):
        return Choice(decision="hold", velocity="low", why="it is right in front of me", reached=True)
    _, why_now = _path_cost(goal, obstacles, p, side, goal_is_object)
    g = goal if goal_is_object else None
    if goal_is_object and goal.seen and goal_surface <= p.stop_surface_m + 0.15 and not _forward_safe(
        p.forward_m[0], g, obstacles, p
    ):
        return Choice(decision="hold", velocity="low", why="it is right in front of me", reached=True)
    best = Choice(decision="hold", velocity="low", why=why_now)
    best_cost = math.inf
    for decision in ("forward", "right", "left"):
        for lvl, velocity in enumerate(LEVELS):
            if decision == "forward" and (lvl > max_level or not _forward_safe(p.forward_m[lvl], g, obstacles, p)):
                continue
            moved = _moved([goal, *obstacles], decision, velocity, p)
            cost, _ = _path_cost(moved[0], moved[1:], p, side, goal_is_object)
            if decision in ("left", "right") and last_decision in ("left", "right") and decision != last_decision:
                # Undoing the last turn at once is how a 1-second policy dithers: dearer each time.
                cost += REVERSAL_COST_M * (1 + 4 * reversals)
            if cost < best_cost - 1e-6:
                best, best_cost = Choice(decision=decision, velocity=velocity, why=why_now), cost
    return best


# --- seeing and remembering ------------------------------------------------------------------


@dataclasses.dataclass
class World:
    """One step's view of the world: the frame's findings and the memory they were fused into."""

    mem: Memory
    pose: Pose
    water_ntu: float
    scene: Scene | None
    gap: Gap | None
    dets: list[Detection]
    ignored: list[str]
    p: PolicyParams

    def vis(self, kind: str) -> float:
        return water.visibility_m(self.water_ntu, kind)

    def seen_range(self, kind: str) -> float:
        return min(SEEN_RANGE_FRACTION * self.vis(kind), MAX_SEEN_M)

    def max_level(self) -> int:
        """The fastest forward whose cycle of travel stays within the view beyond the hull."""
        reach = min(self.vis(k) for k in ("pillar", "buoy", "board", "gate")) - self.p.vehicle_radius_m
        level = 0
        for i, d in enumerate(self.p.forward_m):
            if d <= max(reach, self.p.forward_m[0]):
                level = i
        return level

    def body(self, t: Track) -> tuple[float, float]:
        return self.pose.to_body(t.x, t.y)


def _kind_radius(kind: str, cam: CameraModel) -> float:
    return {"pillar": cam.pillar_radius_m, "buoy": cam.buoy_radius_m, "board": 0.0}.get(kind, 0.3)


def _contact(d: Detection, cam: CameraModel) -> Contact:
    bx, by = d.body_xy(cam)
    return Contact(range_m=math.hypot(bx, by), bearing_rad=math.atan2(by, bx), kind=d.kind, colour=d.colour,
                   colour_conf=d.colour_conf, letter=d.letter, radius_m=_kind_radius(d.kind, cam))  # fmt: skip


def fuse(w: World, contacts: Sequence[Contact], clipped: Sequence[bool]) -> None:
    """Associate this step's contacts with the tracks; add new ones; count what should have been seen."""
    mem, pose = w.mem, w.pose
    half_fov = math.radians(w.p.camera.hfov_deg) / 2.0
    pairs: list[tuple[float, int, int]] = []
    pos = []
    for ci, c in enumerate(contacts):
        bx, by = c.range_m * math.cos(c.bearing_rad), c.range_m * math.sin(c.bearing_rad)
        wx, wy = pose.to_world(bx, by)
        pos.append((wx, wy))
        for ti, t in enumerate(mem.tracks):
            if c.kind != "unknown" and t.kind not in (c.kind, "unknown"):
                continue
            tb = math.atan2(*reversed(w.body(t)))
            if clipped[ci]:  # the width (so the range) of a cut band is a bound: match on bearing
                dth = abs(math.atan2(math.sin(tb - c.bearing_rad), math.cos(tb - c.bearing_rad)))
                cost, gate = dth * max(math.hypot(*w.body(t)), 1.0), 0.5
            else:
                cost, gate = math.hypot(t.x - wx, t.y - wy), max(0.6, 0.3 * c.range_m)
            if cost < gate:
                pairs.append((cost, ci, ti))
    used_c: set[int] = set()
    used_t: set[int] = set()
    for _, ci, ti in sorted(pairs):
        if ci in used_c or ti in used_t:
            continue
        used_c.add(ci)
        used_t.add(ti)
        c, t = contacts[ci], mem.tracks[ti]
        t.hits += 1
        t.misses = 0
        t.seen_now = True
        if t.kind == "unknown" and c.kind != "unknown":
            t.kind = c.kind
        if not clipped[ci]:
            # Nearer sightings measure better: they pull harder.
            k = 0.7 if c.range_m <= t.near_m + 0.2 else 0.4
            t.x, t.y = (1 - k) * t.x + k * pos[ci][0], (1 - k) * t.y + k * pos[ci][1]
            t.near_m = min(t.near_m, c.range_m)
        else:
            bx, by = w.body(t)
            r = math.hypot(bx, by)
            t.x, t.y = pose.to_world(r * math.cos(c.bearing_rad), r * math.sin(c.bearing_rad))
        if c.colour:
            t.colours[c.colour] = t.colours.get(c.colour, 0) + 1
        if c.letter:
            t.letters[c.letter] = t.letters.get(c.letter, 0) + 1
    for ci, c in enumerate(contacts):
        if ci in used_c or (clipped[ci] and c.range_m > 1.0):
            continue
        t = Track(name=mem.next_name(), kind=c.kind, x=pos[ci][0], y=pos[ci][1], near_m=c.range_m, seen_now=True)
        if c.colour:
            t.colours[c.colour] = 1
        if c.letter:
            t.letters[c.letter] = 1
        mem.tracks.append(t)
    nearest = min((c.range_m for c in contacts if c.source == "camera"), default=math.inf)
    keep: list[Track] = []
    for t in mem.tracks:
        bx, by = w.body(t)
        r = math.hypot(bx, by)
        if not t.seen_now:
            in_view = abs(math.atan2(by, bx)) < half_fov - math.radians(5) and bx > 0.3
            visible = r - w.p.camera.camera_ahead_m < 0.8 * w.vis(t.kind) and r < nearest + 0.3
            if in_view and visible:
                t.misses += 1
            if (not t.confirmed and t.misses >= 2) or t.misses >= 4:
                continue  # not there after all (a phantom, or it was somewhere else)
        if math.hypot(t.x - mem.start.x, t.y - mem.start.y) > GRID_HALF_M * 1.3:
            continue
        keep.append(t)
    # Two tracks of one kind on one spot are one object seen twice.
    merged: list[Track] = []
    for t in sorted(keep, key=lambda t: -t.hits):
        twin = next((m for m in merged if m.kind == t.kind and math.hypot(m.x - t.x, m.y - t.y) < 0.45), None)
        if twin is None:
            merged.append(t)
            continue
        twin.hits = max(twin.hits, t.hits)
        for name, n in t.colours.items():
            twin.colours[name] = twin.colours.get(name, 0) + n
        for name, n in t.letters.items():
            twin.letters[name] = twin.letters.get(name, 0) + n
        twin.seen_now = twin.seen_now or t.seen_now
    mem.tracks = sorted(merged, key=lambda t: t.name)


def perceive(view: PromptView, image: np.ndarray | None, p: PolicyParams,
             contacts: Sequence[Contact] = ()) -> World:  # fmt: skip
    """Read the memory, place the vehicle, look at the frame and fuse what it shows."""
    mem = read_memory(view.last_reasoning)
    nav = pose_from_state(view.state)
    pose = nav if nav is not None else dead_reckon(mem.pose, view.last_decision, view.last_velocity, p.forward_m, p.turn_deg)
    if mem.fresh:
        mem.start = Pose(pose.x, pose.y, pose.yaw)
    mem.pose = pose
    mem.t += 1
    for t in mem.tracks:
        t.seen_now = False
    w = World(mem=mem, pose=pose, water_ntu=water.smoothed(mem.water[-5:]), scene=None, gap=None, dets=[], ignored=[],
              p=p)  # fmt: skip
    if image is None:
        return w
    mem.water = [*mem.water, water.classify_frame(image)][-6:]
    w.water_ntu = water.smoothed(mem.water[-5:])
    cam = p.camera
    w.scene = detect(image, cam, w.water_ntu)
    if not isinstance(spec := parse_mission(view.mission), str) and any(st.action == "pass_through" for st in spec.steps):
        w.gap = detect_gap(image, cam, water_ntu=w.water_ntu)
    for d in w.scene.detections:
        bx, by = d.body_xy(cam)
        wx, wy = pose.to_world(bx, by)
        # Nothing of this kind stands out of this water beyond its visibility range (a third more for
        # the range's own error: a thinner pillar than the assumed one reads farther).
        too_far = d.range_m > 1.3 * w.vis(d.kind) + 0.3
        outside = max(abs(wx - mem.start.x), abs(wy - mem.start.y)) > GRID_HALF_M
        if too_far or outside:
            why = "farther than this water shows anything" if too_far else "outside the search area"
            w.ignored.append(f"{describe(d)} ({why})")
            continue
        w.dets.append(d)
    cs = [_contact(d, cam) for d in w.dets]
    flags = [d.clipped or d.occluded for d in w.dets]
    extra = [c for c in contacts if c.range_m > 0.0]
    fuse(w, [*cs, *extra], [*flags, *([False] * len(extra))])
    sought = _sought_kind(view.mission)
    shadows = [search.Shadow(d.bearing_rad, d.half_angle_rad, d.range_m) for d in w.dets if d.range_m < w.seen_range(sought)]
    # Walls only where their range is measured well (near) and the water lets them be seen.
    walls = [search.WallSeen(wl.span_rad[0] - 0.05, wl.span_rad[1] + 0.05, wl.range_m) for wl in w.scene.walls
             if wl.range_m < min(WALL_TRUST_M, w.vis("gate") * 1.2)]  # fmt: skip
    search.look(mem, pose, math.radians(cam.hfov_deg), w.seen_range(sought), cam.camera_ahead_m, shadows, walls)
    # What was remembered beyond a wall now seen cannot be there.
    for wl in walls:
        gone = [t for t in mem.tracks if wl.left_rad <= _cam_bearing(w, t) <= wl.right_rad
                and _cam_range(w, t) > 1.5 * wl.range_m + 1.0]  # fmt: skip
        mem.tracks = [t for t in mem.tracks if t not in gone]
    return w


def _cam_bearing(w: World, t: Track) -> float:
    bx, by = w.body(t)
    return math.atan2(by, bx - w.p.camera.camera_ahead_m)


def _cam_range(w: World, t: Track) -> float:
    bx, by = w.body(t)
    return math.hypot(bx - w.p.camera.camera_ahead_m, by)


def _sought_kind(mission: str) -> str:
    spec = parse_mission(mission)
    if isinstance(spec, str) or not spec.steps:
        return "pillar"
    kind = spec.steps[-1].target.kind
    return kind if kind in ("pillar", "buoy", "board") else "gate"


# --- what the mission asks ---------------------------------------------------------------------


def _matches(t: Track, ref: TargetRef, confirmed: bool) -> bool:
    """Whether a track is (confirmed: certainly; else: possibly) the object a reference names."""
    if t.kind != ref.kind:
        return False
    if confirmed and not t.confirmed:
        return False
    if ref.colour:
        if confirmed and t.colour != ref.colour:
            return False
        if not confirmed and t.colour and t.colour != ref.colour:
            return False
    if ref.letter:
        if confirmed and t.letter != ref.letter:
            return False
        if not confirmed and t.letter and t.letter != ref.letter:
            return False
    return True


def _from_start(mem: Memory, t: Track) -> tuple[float, float]:
    """(distance, bearing) of a track seen from where the mission began, facing as it began."""
    bx, by = mem.start.to_body(t.x, t.y)
    return math.hypot(bx, by), math.atan2(by, bx)


def _ranked(mem: Memory, ref: TargetRef, pool: list[Track]) -> list[Track]:
    if ref.side:
        pool = [t for t in pool if (_from_start(mem, t)[1] > 0) == (ref.side == "right")]
    key = {"nearest": lambda t: _from_start(mem, t)[0], "farthest": lambda t: -_from_start(mem, t)[0],
           "leftmost": lambda t: _from_start(mem, t)[1], "rightmost": lambda t: -_from_start(mem, t)[1]}.get(ref.rank)
    if key is not None:
        pool = sorted(pool, key=key)
        return pool[ref.ordinal - 1 : ref.ordinal] if len(pool) >= ref.ordinal else []
    if ref.rank == "middle":
        by_dist = sorted(pool, key=lambda t: _from_start(mem, t)[0])
        return [by_dist[len(by_dist) // 2]] if len(by_dist) >= 3 else []
    return pool


def _avoided(mem: Memory, spec: MissionSpec) -> dict[str, float]:
    """Track name -> the clearance its avoid constraint asks (0: the default)."""
    out: dict[str, float] = {}
    for a in spec.avoid:
        pool = [t for t in mem.tracks if _matches(t, dataclasses.replace(a.target, rank="", ordinal=1), False)]
        chosen = pool if a.every or not a.target.rank else _ranked(mem, a.target, [t for t in pool if t.confirmed])
        for t in chosen:
            out[t.name] = max(out.get(t.name, 0.0), a.clearance_m)
    return out


def _landmark(w: World, t: Track, clearance: float | None = None) -> Landmark:
    bx, by = w.body(t)
    cam = w.p.camera
    r = {"pillar": cam.pillar_radius_m, "buoy": cam.buoy_radius_m, "board": 0.35}.get(t.kind, 0.3)
    margin = w.p.pass_margin_m if clearance is None else max(w.p.pass_margin_m, clearance + 0.15)
    return Landmark(t.name, bx, by, "", r, margin, t.seen_now)


def _wall_marks(w: World, within_m: float = 2.5) -> list[Landmark]:
    """Cells where a wall was seen, near the vehicle, as small obstacles."""
    out = []
    idx = np.argwhere(w.mem.blocked)
    for i, j in idx:
        cx, cy = w.mem.centre(int(i), int(j))
        bx, by = w.pose.to_body(cx, cy)
        if math.hypot(bx, by) < within_m:
            out.append(Landmark("wall", bx, by, "wall", 0.25, 0.1, True))
    return out


@dataclasses.dataclass
class Outcome:
    """What one mission step decided."""

    choice: Choice
    done: bool = False  # the step is done
    answer: str = ""
    say: str = ""  # what the step reports (goal, search, ...)


def _side_from_plan(view: PromptView) -> str:
    m = re.search(r"\bon its (left|right)\b", (view.sub_task + " " + view.plan + " " + view.mission).lower())
    return m.group(1) if m else ""


def _search_step(w: World, view: PromptView, what: str, near: tuple[float, float] | None = None) -> Outcome:
    """Look where it has not looked yet; when all the reachable search area is seen: not there."""
    mem, pose, p = w.mem, w.pose, w.p
    share, left = search.coverage(mem, pose, p.search_radius_m)
    wp = mem.waypoint
    if wp is None or not search.unseen_at(mem, *wp):
        wp = search.next_look(mem, pose, p.search_radius_m, near)
        mem.waypoint = wp
    if wp is None:
        return Outcome(Choice(decision="hold", velocity="low", why=f"I have seen all of the search area I can reach "
                                                                     f"({100 * share:.0f} %) and {what} is not in it"),
                       done=True, answer=NOT_FOUND)  # fmt: skip
    bx, by = pose.to_body(*wp)
    dist, bearing = math.hypot(bx, by), math.atan2(by, bx)
    sr = w.seen_range(_sought_kind(view.mission))
    stats = f"{100 * share:.0f} % of the search area seen"
    if dist < sr * 0.8:
        # Close enough to see it: face it; a spot still unseen when faced is hidden: give it up.
        if abs(bearing) < math.radians(25):
            search.mark_seen(mem, *wp)
            mem.waypoint = None
            return Outcome(Choice(decision="hold", velocity="low", why=f"searching for {what}: the spot ({wp[0]:.1f}, "
                                                                        f"{wp[1]:.1f}) is hidden from here; choosing another"),
                           say=stats)  # fmt: skip
        level = 2 if abs(bearing) > math.radians(47) else 1 if abs(bearing) > math.radians(28) else 0
        turn = "right" if bearing > 0 else "left"
        return Outcome(Choice(decision=turn, velocity=LEVELS[level],
                              why=f"searching for {what}: turning to look at unseen water {math.degrees(abs(bearing)):.0f} "
                                  f"deg {turn}"), say=stats)  # fmt: skip
    goal = Landmark("search", bx, by, "search", 0.0, 0.0, False)
    obstacles = [_landmark(w, t) for t in mem.tracks] + _wall_marks(w)
    c = navigate(goal, obstacles, p, "", False, view.last_decision, w.max_level(), w.mem.reversals)
    return Outcome(dataclasses.replace(c, why=f"searching for {what}: going to look at unseen water {dist:.1f} m "
                                              f"{_dir(bearing)} ({c.why})"), say=stats)  # fmt: skip


def _dir(bearing: float) -> str:
    if abs(bearing) < math.radians(5):
        return "ahead"
    return f"{math.degrees(abs(bearing)):.0f} deg {'right' if bearing > 0 else 'left'}"


def _stop_params(p: PolicyParams, kind: str) -> PolicyParams:
    if kind == "buoy":
        return dataclasses.replace(p, stop_surface_m=BUOY_STOP_SURFACE_M, min_surface_m=BUOY_MIN_SURFACE_M)
    if kind == "board":
        return dataclasses.replace(p, stop_surface_m=BOARD_STOP_RANGE_M, min_surface_m=0.25)
    return p


def _go_to(w: World, view: PromptView, spec: MissionSpec, step: Step) -> Outcome:
    ref = step.target
    mem, p = w.mem, w.p
    what = ref.phrase()
    avoid = _avoided(mem, spec)
    side = _side_from_plan(view)
    confirmed = _ranked(mem, ref, [t for t in mem.tracks if _matches(t, ref, True)])
    goal: Track | None = None
    say = ""
    hidden: Landmark | None = None
    if ref.rank == "farthest" and any(a.target.rank == "middle" for a in spec.avoid):
        goal, hidden, say = _farthest_past_middle(w, ref)
    elif confirmed:
        goal = confirmed[0]
        say = f"{goal.name} is {what} (seen {goal.hits} times)."
    if goal is None and hidden is None:
        candidates = [t for t in mem.tracks if _matches(t, ref, False) and not _matches(t, ref, True)]
        if ref.rank and not ref.colour and not ref.letter:
            candidates = [t for t in candidates if not t.confirmed]
        if candidates:
            t = min(candidates, key=lambda t: math.hypot(*w.body(t)))
            goal = t
            say = (f"{t.name} may be {what} ({t.kind} seen {t.hits} times, colour "
                   f"{t.colour or _votes_text(t)}); I go closer to be sure.")  # fmt: skip
    if goal is None and hidden is None:
        seen = _seen_summary(mem)
        out = _search_step(w, view, what)
        if out.done:
            out.say = f"I did not find {what}; I saw {seen}."
        else:
            out.say = f"I have not found {what} yet ({out.say}); I know of {seen}."
        return out
    sp = _stop_params(p, ref.kind)
    obstacles = [_landmark(w, t, avoid.get(t.name)) for t in mem.tracks if goal is None or t is not goal]
    for o in obstacles:
        if avoid.get(o.name) is not None and any(a.target.rank == "middle" for a in spec.avoid):
            o.role = "middle"
    obstacles += _wall_marks(w)
    if hidden is not None:
        c = navigate(hidden, obstacles, sp, side, False, view.last_decision, w.max_level(), w.mem.reversals)
        return Outcome(c, say=say)
    assert goal is not None
    lm = _landmark(w, goal)
    c = navigate(lm, obstacles, sp, side, True, view.last_decision, w.max_level(), w.mem.reversals)
    is_it = goal.confirmed and _matches(goal, dataclasses.replace(ref, rank="", side="", ordinal=1), True)
    if c.reached and not is_it:
        # In front of a candidate that is not confirmed yet: hold and look again.
        c = Choice(decision="hold", velocity="low", why=f"looking at {goal.name} again to be sure it is {what}")
    return Outcome(c, done=c.reached and is_it, say=say)


def _votes_text(t: Track) -> str:
    if not t.colours:
        return "not named yet"
    return "votes " + ", ".join(f"{k} {n}" for k, n in sorted(t.colours.items(), key=lambda kv: -kv[1]))


def _seen_summary(mem: Memory) -> str:
    known = [t for t in mem.tracks if t.confirmed]
    if not known:
        return "no object"
    parts = []
    for t in known:
        d, b = _from_start(mem, t)
        colour = t.colour or "unsure-coloured"
        letter = f" with the letter {t.letter}" if t.letter else ""
        parts.append(f"a {colour} {t.kind}{letter} {d:.1f} m from the start")
    return ", ".join(parts)


def _farthest_past_middle(w: World, ref: TargetRef) -> tuple[Track | None, Landmark | None, str]:
    """'The farthest pillar, avoiding the middle one': with fewer than three in view the farthest
    hides behind the one that looks farthest; go round that one until it shows."""
    mem, p = w.mem, w.p
    pool = [t for t in mem.tracks if _matches(t, dataclasses.replace(ref, rank="", ordinal=1), False) and t.hits >= 2]
    ranked = sorted(pool, key=lambda t: _from_start(mem, t)[0])
    if len(ranked) >= 3:
        far = ranked[-1]
        mem.note = ""
        return far, None, f"{far.name} is the farthest of the {len(ranked)} pillars from the start; the middle one is {ranked[-2].name}."
    if not ranked:
        return None, None, ""
    hider = ranked[-1]
    if mem.note.startswith("hidden"):
        hx, hy = (float(v) for v in mem.note.split()[1:3])
    else:
        d, _ = _from_start(mem, hider)
        ux, uy = (hider.x - mem.start.x) / max(d, 1e-6), (hider.y - mem.start.y) / max(d, 1e-6)
        hx, hy = hider.x + ux * p.hidden_behind_m, hider.y + uy * p.hidden_behind_m
        mem.note = f"hidden {hx:.2f} {hy:.2f}"
    bx, by = w.pose.to_body(hx, hy)
    if math.hypot(bx, by) < 0.8:
        mem.note = "nohidden"
        return hider, None, f"No pillar showed up behind {hider.name}; the farthest I know, {hider.name}, is the goal."
    if mem.note == "nohidden":
        return hider, None, f"{hider.name} is the farthest pillar I know."
    return None, Landmark("hidden", bx, by, "hidden", 0.0, 0.0, False), (
        f"Fewer than three pillars are known, so the farthest is probably hidden behind the farthest I see "
        f"({hider.name}, the middle one); I go around it.")  # fmt: skip


GATE_EXIT_MARGIN_M = 0.5  # beyond the opening's far end before the gate counts as passed


def _pass_through(w: World, view: PromptView, step: Step) -> Outcome:
    """Through an opening in a wall: keep its centre ahead and count down the distance to its far end
    (measured from the opening's apparent width, then dead-reckoned once it fills the view)."""
    mem, p = w.mem, w.p
    to_go = mem.gate_to_go
    if to_go is not None:
        if view.last_decision == "forward" and view.last_velocity in LEVELS:
            to_go -= p.forward_m[LEVELS.index(view.last_velocity)]
        elif view.last_decision == "backward" and view.last_velocity in LEVELS:
            to_go += p.forward_m[LEVELS.index(view.last_velocity)]
        if to_go <= 0.02:
            mem.gate_to_go = None
            return Outcome(Choice(decision="hold", velocity="low", why="through the opening"), done=True,
                           say="Gate: passed.")  # fmt: skip
    gap = w.gap
    aim = math.radians(10.0)
    if gap is not None:
        seen = (f"I see an opening in the wall {math.degrees(abs(gap.bearing_rad)):.0f} deg "
                f"{'right' if gap.bearing_rad > 0 else 'left'}, its far end about {gap.range_m:.1f} m away.")  # fmt: skip
        if abs(gap.bearing_rad) < aim and gap.half_angle_rad < math.radians(35):
            measured = gap.range_m + GATE_EXIT_MARGIN_M
            to_go = measured if to_go is None else min(to_go, measured)
    else:
        seen = "I see no opening in a wall."
    mem.gate_to_go = to_go
    state = "Gate: ahead." if to_go is None else f"Gate: {to_go:.2f} m to go."
    tol = math.radians(20.0) if (to_go is not None and to_go < 2.5) else aim
    if gap is not None and abs(gap.bearing_rad) >= tol:
        turn = "right" if gap.bearing_rad > 0 else "left"
        if view.last_decision in ("left", "right") and view.last_decision != turn and abs(gap.bearing_rad) < 2 * tol:
            return Outcome(Choice(decision="forward", velocity="low", why="just turned the other way; edging on through the opening"),
                           say=f"{seen} {state}")  # fmt: skip
        return Outcome(Choice(decision=turn, velocity="low", why="turning to line up with the opening"), say=f"{seen} {state}")
    if gap is not None or to_go is not None:
        rem = to_go if to_go is not None else gap.range_m if gap is not None else 0.0
        level = 2 if rem > 2.5 and gap is not None and abs(gap.bearing_rad) < math.radians(5) else 1
        if rem < 1.0:
            level = 0
        level = min(level, w.max_level())
        return Outcome(Choice(decision="forward", velocity=LEVELS[level], why="going through the middle of the opening"),
                       say=f"{seen} {state}")  # fmt: skip
    out = _search_step(w, view, step.target.phrase())
    if out.done:
        # Everything seen and no opening: say so rather than declare the mission done.
        out = Outcome(Choice(decision="right", velocity="low", why="no opening found anywhere I can reach; turning to look again"))
        mem.seen[:] = False
    out.say = f"{seen} {state} {out.say}"
    return out


def _read(w: World, view: PromptView, step: Step) -> Outcome:
    """Get close enough to a board to read its letter over several frames, then report it."""
    ref = step.target
    mem, p = w.mem, w.p
    boards = [t for t in mem.tracks if t.kind == "board" and _matches(t, dataclasses.replace(ref, letter=""), False)]
    pick = _ranked(mem, dataclasses.replace(ref, letter=""), [t for t in boards if t.confirmed]) or boards
    if not pick:
        out = _search_step(w, view, ref.phrase())
        out.say = f"I have not found {ref.phrase()} yet. {out.say}"
        return out
    t = min(pick, key=lambda t: math.hypot(*w.body(t)))
    lm = _landmark(w, t)
    dist = lm.dist() - p.camera.camera_ahead_m
    if t.letter and t.confirmed and dist <= BOARD_READ_RANGE_M + 0.3:
        return Outcome(Choice(decision="hold", velocity="low", why=f"I read the letter {t.letter} on {t.name}"),
                       done=True, answer=t.letter, say=f"{t.name} shows the letter {t.letter} ({t.letters[t.letter]} reads).")  # fmt: skip
    sp = _stop_params(p, "board")
    sp = dataclasses.replace(sp, stop_surface_m=BOARD_READ_RANGE_M - 0.3)
    obstacles = [_landmark(w, o) for o in mem.tracks if o is not t] + _wall_marks(w)
    c = navigate(lm, obstacles, sp, "", True, view.last_decision, w.max_level(), w.mem.reversals)
    if c.reached:
        c = Choice(decision="hold", velocity="low", why="the letter is not read clearly yet; looking again")
    reads = ", ".join(f"{k} {n}" for k, n in t.letters.items()) or "none yet"
    return Outcome(c, say=f"I approach {t.name} to read its letter (reads: {reads}).")


# --- the step ------------------------------------------------------------------------------------


def _safety(w: World) -> Choice | None:
    """Something right in front of the lens comes first, whatever the mission."""
    s = w.scene
    if s is None:
        return None
    if s.filled:
        return Choice(decision="backward", velocity="low", why="a surface fills the whole view; backing off")
    for d in s.detections:
        if abs(d.bearing_rad) - d.half_angle_rad < math.radians(10) and d.surface_m < w.p.min_surface_m - 0.1:
            return Choice(decision="backward", velocity="low", why=f"a {d.kind} is too close ahead; backing off")
    for wl in s.walls:
        if wl.range_m < 0.6 and wl.span_rad[0] < 0.3 and wl.span_rad[1] > -0.3:
            return Choice(decision="backward", velocity="low", why="the tank wall is right ahead; backing off")
    return None


def _says(w: World) -> str:
    if w.scene is None:
        return "The image does not decode, so I see nothing."
    seen = "; ".join(describe(d) + (f" showing the letter {d.letter}" if d.letter else "") for d in
                     sorted(w.dets, key=lambda d: d.bearing_rad)) or "no object"  # fmt: skip
    text = f"I see {seen}."
    if w.ignored:
        text += f" I ignore {'; '.join(w.ignored)}."
    if w.gap is not None and w.gap.colour:
        text += f" The wall around the opening is {w.gap.colour}."
    for wl in w.scene.walls:
        text += f" A tiled wall about {wl.range_m:.1f} m {_dir(wl.bearing_rad)}."
    vis = w.vis("pillar")
    text += (f" The water looks like {water.describe(w.water_ntu)} (~{w.water_ntu:g} NTU): I can see about "
             f"{vis:.1f} m, so at most {LEVELS[w.max_level()]} speed forward.")  # fmt: skip
    return text


def decide(view: PromptView, image: np.ndarray | None, p: PolicyParams, contacts: Sequence[Contact] = ()) -> PolicyReply:
    """One decision. `contacts`: another sensor's sightings this step (a sonar's), fused like the camera's."""
    spec = parse_mission(view.mission)
    w = perceive(view, image, p, contacts)
    mem = w.mem

    def reply(c: Choice, sub_done: bool = False, mission_done: bool = False, answer: str = "", extra: str = "") -> PolicyReply:
        turns = ("left", "right")
        undid = c.decision in turns and view.last_decision in turns and c.decision != view.last_decision
        mem.reversals = mem.reversals + 1 if undid else 0 if c.decision != view.last_decision or c.decision not in turns else mem.reversals
        text = " ".join([_says(w), extra, f"{c.why[0].upper()}{c.why[1:]}: {c.decision} {c.velocity}.", write_memory(mem)])
        return PolicyReply(reasoning=" ".join(text.split()), decision=c.decision, velocity=c.velocity,  # type: ignore[arg-type]
                           sub_task_done=sub_done, mission_done=mission_done, answer=answer)  # fmt: skip

    if isinstance(spec, str):
        return reply(Choice(decision="hold", velocity="low", why=f"I cannot act on this mission ({spec})"))
    if image is None:
        return reply(Choice(decision="hold", velocity="low", why="no usable image: holding"))
    safe = _safety(w)
    if safe is not None:
        return reply(safe)
    notes: list[str] = []
    advanced = False
    for _ in range(len(spec.steps)):
        k = min(mem.step, len(spec.steps) - 1)
        step = spec.steps[k]
        head = f"Step {k + 1} of {len(spec.steps)}: {step.action.replace('_', ' ')} {step.target.phrase()}."
        if step.action == "pass_through":
            out = _pass_through(w, view, step)
        elif step.action == "read":
            out = _read(w, view, step)
        else:
            out = _go_to(w, view, spec, step)
        notes += [head, out.say]
        last = k == len(spec.steps) - 1
        if out.done and out.answer == NOT_FOUND:
            return reply(out.choice, False, True, NOT_FOUND, " ".join(notes))
        if out.done and not last:
            mem.step = k + 1
            mem.waypoint = None
            mem.note = ""
            advanced = True
            notes.append(f"Step {k + 1} is done.")
            continue  # this step already works on the next one
        if out.done and last:
            return reply(out.choice, _sub_done(view, True), True, out.answer, " ".join(notes))
        return reply(out.choice, _sub_done(view, advanced or _locate_done(view, out)), False, "", " ".join(notes))
    return reply(Choice(decision="hold", velocity="low", why="nothing left to do"), False, False, "", " ".join(notes))


def _locate_done(view: PromptView, out: Outcome) -> bool:
    """A 'find X' sub-task of the plan is done once X is confirmed (the step goes on to approach it)."""
    if not re.search(r"\b(find|locate|search|look for|identify|turn to)\b", view.sub_task.lower()):
        return False
    return " is the " in out.say or "is the farthest" in out.say


def _sub_done(view: PromptView, done: bool) -> bool:
    """The plan's pointer moves on with the mission's steps, but never past its last sub-task (the
    mission's end is `mission_done`'s to say)."""
    if view.mode != "dbm" or not done:
        return False
    return view.sub_count == 0 or view.sub_index < view.sub_count
