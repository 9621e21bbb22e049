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
from collections.abc import Sequence

import numpy as np

from services.heuristic_vlm.planner import MissionSpec, parse_mission
from services.heuristic_vlm.vision import COLOURS, CameraModel, Detection, Scene, describe, detect

LEVELS = ("low", "medium", "high")
VIRTUAL = ("hidden", "start")  # map points that are not pillars


@dataclasses.dataclass(frozen=True, kw_only=True)
class PolicyParams:
    camera: CameraModel = dataclasses.field(default_factory=CameraModel)
    forward_m: tuple[float, float, float] = (0.13, 0.33, 0.52)  # one second at low/medium/high
    turn_deg: tuple[float, float, float] = (19.0, 37.0, 56.0)
    vehicle_radius_m: float = 0.3
    pass_margin_m: float = 0.3  # beyond touching, when passing a pillar (the avoid clearance is 0.2 m)
    stop_surface_m: float = 0.5  # camera to the goal's surface: reached
    min_surface_m: float = 0.3  # never plan to end a step closer than this to any surface
    aim_tolerance_deg: float = 9.0
    hidden_behind_m: float = 2.0  # where the hidden farthest pillar is assumed, beyond the one hiding it


@dataclasses.dataclass
class Landmark:
    name: str
    x: float  # body frame, m, forward
    y: float  # right
    role: str = ""  # far | middle | "" for pillars; hidden, start: virtual points
    misses: int = 0  # consecutive images in which it should have been seen and was not
    colour: str = "yellow"
    seen: bool = False  # matched to a detection in the current image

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


_LAST = re.compile(r"^Your last decision:\s*(forward|backward|left|right|hold)\s+(low|medium|high)\b[:.\-\s]*(.*)$", re.M)


def read_prompt(system: str, user: str) -> PromptView:
    def line(prefix: str) -> str:
        m = re.search(rf"^{prefix}\s*(.*)$", user, re.M)
        return m.group(1).strip() if m else ""

    sub = re.search(r"^Current sub-task[^:]*:\s*(.*)$", user, re.M)
    last = _LAST.search(user)
    return PromptView(
        mission=line("Mission:"),
        sub_task=sub.group(1).strip() if sub else "",
        done_when=line("Done when:"),
        last_decision=last.group(1) if last else "",
        last_velocity=last.group(2) if last else "",
        last_reasoning=last.group(3) if last else "",
        mode="dbm" if sub else "sbm",
    )


_MAP_ENTRY = re.compile(r"([A-Z])\((-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?),([a-z]*)(?:,(\d+))?(?:,([a-z]+))?\)")


def read_map(text: str) -> list[Landmark]:
    m = re.search(r"Map:(.*)$", text)
    if not m:
        return []
    return [
        Landmark(n, float(x), float(y), role, int(miss or 0), colour or "yellow")
        for n, x, y, role, miss, colour in _MAP_ENTRY.findall(m.group(1))
    ]


def _tail(m: Landmark) -> str:
    if m.colour != "yellow":
        return f",{m.misses},{m.colour}"
    return f",{m.misses}" if m.misses else ""


def _mission_colours(spec: MissionSpec) -> tuple[str, ...]:
    """The colours to look for: those the mission names (target first), else yellow."""
    named = [t.colour for t in (spec.target, *spec.avoid) if t.colour in COLOURS]
    return tuple(dict.fromkeys(named)) or ("yellow",)


def write_map(marks: Sequence[Landmark]) -> str:
    if not marks:
        return "Map: (empty)"
    return "Map: " + " ".join(
        f"{m.name}({m.x:.2f},{m.y:.2f},{m.role}{_tail(m)})" for m in marks
    )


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
            dth = abs(math.atan2(math.sin(m.bearing() - d.bearing_rad), math.cos(m.bearing() - d.bearing_rad)))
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
    decision: str
    velocity: str
    why: str
    reached: bool = False


def _turn(err_rad: float, p: PolicyParams, why: str) -> Choice:
    deg = abs(math.degrees(err_rad))
    lvl = int(np.argmin([abs(t - deg) for t in p.turn_deg]))
    return Choice(decision="right" if err_rad > 0 else "left", velocity=LEVELS[lvl], why=why)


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


def _aim(goal: Landmark, obstacles: Sequence[Landmark], p: PolicyParams, side: str) -> tuple[float, float, str]:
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


def _path_cost(goal: Landmark, obstacles: Sequence[Landmark], p: PolicyParams, side: str, goal_is_pillar: bool) -> tuple[float, str]:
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


def _forward_safe(step: float, goal: Landmark, obstacles: Sequence[Landmark], p: PolicyParams, goal_is_pillar: bool) -> bool:
    r = p.camera.pillar_radius_m
    margin = SPEED_MARGIN_M[p.forward_m.index(step)] if step in p.forward_m else 0.0
    for o in [*obstacles, goal] if goal_is_pillar else obstacles:
        d, _ = _seg_dist(o.x, o.y, step, 0.0)
        surface_after = math.hypot(o.x - step, o.y) - r - p.camera.camera_ahead_m
        keep = r + p.vehicle_radius_m + 0.05 if o is goal else (r + p.vehicle_radius_m + p.pass_margin_m) * 0.85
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
    if goal_is_pillar and goal.seen and goal_surface <= p.stop_surface_m and abs(goal.bearing()) < math.radians(25):
        return Choice(decision="hold", velocity="low", why="the goal is right in front of me", reached=True)
    now, why_now = _path_cost(goal, obstacles, p, side, goal_is_pillar)
    if goal_is_pillar and goal.seen and goal_surface <= p.stop_surface_m + 0.15 and not _forward_safe(
        p.forward_m[0], goal, obstacles, p, goal_is_pillar
    ):
        return Choice(decision="hold", velocity="low", why="the goal is right in front of me", reached=True)
    # Rotating in place is always safe, so there is always a move; holding would only wait.
    best = Choice(decision="hold", velocity="low", why=why_now)
    best_cost = math.inf
    for decision in ("forward", "right", "left"):
        for lvl, velocity in enumerate(LEVELS):
            if decision == "forward" and not _forward_safe(p.forward_m[lvl], goal, obstacles, p, goal_is_pillar):
                continue
            moved = _moved([goal, *obstacles], decision, velocity, p)
            cost, why = _path_cost(moved[0], moved[1:], p, side, goal_is_pillar)
            if decision in ("left", "right") and last_decision in ("left", "right") and decision != last_decision:
                cost += REVERSAL_COST_M
            if cost < best_cost - 1e-6:
                best, best_cost = Choice(decision=decision, velocity=velocity, why=why_now), cost
    return best


@dataclasses.dataclass(frozen=True, kw_only=True)
class PolicyReply:
    reasoning: str
    decision: str
    velocity: str
    sub_task_done: bool
    mission_done: bool
    answer: str = ""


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


def decide(view: PromptView, image: np.ndarray | None, p: PolicyParams) -> PolicyReply:
    spec = parse_mission(view.mission)
    colours = _mission_colours(spec) if not isinstance(spec, str) else ("yellow",)
    scene: Scene | None = detect(image, p.camera, colours) if image is not None else None
    marks = read_map(view.last_reasoning)
    propagate(marks, view.last_decision, view.last_velocity, p)
    if not any(m.role == "start" for m in marks):
        # Where the mission began: "farthest" and "middle" are measured from here, not from the
        # vehicle's changing position.
        marks.append(Landmark("Z", 0.0, 0.0, "start"))
    wanted = ("pillar", "buoy") if not isinstance(spec, str) and spec.target.kind == "buoy" else ("pillar",)
    dets = [d for d in scene.detections if d.kind in wanted] if scene else []
    marks = fuse(marks, dets, p)
    seen = "; ".join(describe(d) for d in sorted(dets, key=lambda d: d.bearing_rad)) if dets else "no pillar"
    said = [f"I see {seen}." if scene is not None else "The image does not decode, so I see nothing."]

    def reply(c: Choice, sub_done: bool, mission_done: bool, extra: str = "") -> PolicyReply:
        text = " ".join([*said, extra, f"{c.why[0].upper()}{c.why[1:]}: {c.decision} {c.velocity}.", write_map(marks)])
        return PolicyReply(
            reasoning=" ".join(text.split()),
            decision=c.decision,
            velocity=c.velocity,
            sub_task_done=sub_done,
            mission_done=mission_done,
        )

    if isinstance(spec, str):
        return reply(Choice(decision="hold", velocity="low", why=f"I cannot act on this mission ({spec})"), False, False)
    if scene is not None and scene.filled:
        return reply(Choice(decision="backward", velocity="low", why="a surface fills the whole view; backing off"), False, False)
    # Never move towards a pillar that fills the centre of the view.
    for d in dets:
        if abs(d.bearing_rad) - d.half_angle_rad < math.radians(10) and d.surface_m < p.min_surface_m - 0.05:
            return reply(Choice(decision="backward", velocity="low", why="a pillar is too close ahead; backing off"), False, False)

    side = ""
    task_text = view.sub_task or view.mission
    m = re.search(r"\bon its (left|right)\b", task_text.lower())
    if m:
        side = m.group(1)
    kind = _subtask_kind(view.sub_task) if view.sub_task else "mission"

    goal, note = _choose_goal(spec, marks, p)
    pillars = [mk for mk in marks if mk.role not in VIRTUAL]
    if goal is None:
        c = _search(view, marks)
        return reply(c, False, False, note)
    obstacles = [mk for mk in pillars if mk is not goal]
    c = navigate(goal, obstacles, p, side, goal.role != "hidden", view.last_decision)
    far_known = any(mk.role == "far" for mk in marks)
    sub_done = False
    if kind == "locate":
        sub_done = len(pillars) >= (2 if spec.avoid else 1)
    elif kind == "pass":
        sub_done = far_known and not c.why.startswith("detouring")
    elif kind in ("approach", "mission", "read"):
        sub_done = c.reached
    mission_done = c.reached and goal.role != "hidden"
    return reply(c, sub_done or mission_done, mission_done, note)


def _choose_goal(spec: MissionSpec, marks: list[Landmark], p: PolicyParams) -> tuple[Landmark | None, str]:
    pillars = [m for m in marks if m.role not in VIRTUAL]
    hidden = [m for m in marks if m.role == "hidden"]
    start = next((m for m in marks if m.role == "start"), Landmark("Z", 0.0, 0.0, "start"))

    def from_start(m: Landmark) -> float:
        return math.hypot(m.x - start.x, m.y - start.y)

    sel = spec.target.selector
    if not pillars and not hidden:
        return None, ""
    if spec.target.colour:
        # A coloured target: only that colour qualifies; everything else is an obstacle.
        others = sorted((m for m in pillars if m.colour != spec.target.colour), key=from_start)
        pillars = [m for m in pillars if m.colour == spec.target.colour]
        if pillars:
            for h in hidden:
                marks.remove(h)
        elif hidden:
            h = hidden[0]
            if h.dist() < 0.6:
                marks.remove(h)  # been where it could hide: not there; search
                return None, f"The {spec.target.colour} {spec.target.kind} was not behind it either."
            return h, f"The {spec.target.colour} {spec.target.kind} may be hidden; I go round the pillar in front."
        elif others and not any(m.role == "searched" for m in marks):
            hider = others[-1]
            span = max(from_start(hider), 1e-6)
            ux, uy = (hider.x - start.x) / span, (hider.y - start.y) / span
            h = Landmark(_next_name(marks), hider.x + ux * p.hidden_behind_m, hider.y + uy * p.hidden_behind_m, "hidden")
            marks.append(h)
            start.role = "start"
            return h, (
                f"I do not see the {spec.target.colour} {spec.target.kind}; it may be hidden behind the "
                f"{hider.colour} pillar, so I go round it."
            )
        else:
            return None, f"I do not see the {spec.target.colour} {spec.target.kind} yet."
    if sel == "farthest":
        needs_three = any(a.selector == "middle" for a in spec.avoid)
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
            h = Landmark(_next_name(marks), hider.x + ux * p.hidden_behind_m, hider.y + uy * p.hidden_behind_m, "hidden")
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


def _search(view: PromptView, marks: Sequence[Landmark]) -> Choice:
    # Keep turning the same way as last time so a search sweeps the whole circle.
    d = view.last_decision if view.last_decision in ("left", "right") else "right"
    return Choice(decision=d, velocity="medium", why="nothing to go for in view; rotating to search")
