"""The executor's memory: what it has seen where, and where it has looked, in the mission's frame.

The executor is a model behind a chat API: all it keeps from one step to the next is its own last
reply, which the next prompt shows it. So its memory is written at the end of its reasoning, one
line a model could write too, and read back from there:

    Memory: t=12 P(3.10,-0.42,0.31) S(0.00,0.00,0.00) K2 W5,5,10 G- A(p,4.20,1.10,4,0,r3o1,,1.3) ...
            C<seen cells, base64> B<blocked cells, base64>

- `P` the pose (north, east m; heading rad) and `S` the start pose. The pose comes from the
  prompt's vehicle state when it has one (the navigation's position and heading), else it is
  dead-reckoned from the last command's nominal motion (shared/motion.py).
- `K` the index of the mission step being done; `W` the water classes of the last frames; `G`
  the gate count-down (m left through the current opening, '-' none); `Q` a search waypoint.
- tracks `A(kind, x, y, hits, misses, colour votes, letter votes, nearest range seen from)`: every
  object seen, in world coordinates, with the evidence for it. A track is *confirmed* after
  `CONFIRM_HITS` sightings; its colour and letter are the votes' winners once they have enough.
  Detections from another sensor (a sonar's contacts: range and bearing, no colour) fuse into the
  same tracks (`Contact`).
- `C` the cells of the search area (0.5 m, a square around the start) the camera has looked at
  within its visibility range (or that lie beyond a wall it saw), `B` cells where it saw a wall.

Pure data and text: no I/O.
"""

from __future__ import annotations

import base64
import dataclasses
import math
import re
from collections.abc import Sequence

import numpy as np

CELL_M = 0.5
GRID_HALF_M = 10.0  # the search area: a square this far from the start each way
GRID_N = int(2 * GRID_HALF_M / CELL_M)
CONFIRM_HITS = 3  # sightings in separate frames before a detection counts
COLOUR_VOTES = 2  # votes for a colour (and a clear majority) before it counts
LETTER_VOTES = 2
MAX_TRACKS = 24
COLOUR_CODES = {"red": "r", "orange": "o", "yellow": "y", "green": "g", "blue": "b", "white": "w"}
CODE_COLOURS = {v: k for k, v in COLOUR_CODES.items()}
KIND_CODES = {"pillar": "p", "buoy": "u", "board": "d", "unknown": "x"}
CODE_KINDS = {v: k for k, v in KIND_CODES.items()}


@dataclasses.dataclass
class Pose:
    x: float  # north, m
    y: float  # east, m
    yaw: float  # rad, from north towards east (turning right is positive)

    def to_world(self, bx: float, by: float) -> tuple[float, float]:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + bx * c - by * s, self.y + bx * s + by * c

    def to_body(self, wx: float, wy: float) -> tuple[float, float]:
        dx, dy = wx - self.x, wy - self.y
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return dx * c + dy * s, -dx * s + dy * c


@dataclasses.dataclass(frozen=True)
class Contact:
    """One sighting from any sensor, in the body frame of the current pose: the camera's detections
    and a sonar's contacts alike. kind 'unknown' is an obstacle of unknown identity (a sonar echo)."""

    range_m: float  # body origin to the object's centre
    bearing_rad: float  # right positive
    kind: str = "unknown"
    colour: str = ""
    colour_conf: float = 0.0
    letter: str = ""
    radius_m: float = 0.25
    source: str = "camera"


@dataclasses.dataclass
class Track:
    name: str
    kind: str
    x: float
    y: float
    hits: int = 1
    misses: int = 0
    colours: dict[str, int] = dataclasses.field(default_factory=dict)
    letters: dict[str, int] = dataclasses.field(default_factory=dict)
    near_m: float = math.inf  # the closest range it was seen from
    seen_now: bool = False  # seen in this frame (not written)

    @property
    def confirmed(self) -> bool:
        return self.hits >= CONFIRM_HITS

    @property
    def colour(self) -> str:
        """The colour the votes name ('' until there are enough and a clear majority)."""
        return _winner(self.colours, COLOUR_VOTES)

    @property
    def letter(self) -> str:
        return _winner(self.letters, LETTER_VOTES)

    def radius_m(self) -> float:
        return {"pillar": 0.3, "buoy": 0.2, "board": 0.4}.get(self.kind, 0.3)


def _winner(votes: dict[str, int], need: int) -> str:
    if not votes:
        return ""
    best, n = max(votes.items(), key=lambda kv: kv[1])
    total = sum(votes.values())
    return best if n >= need and n >= 0.6 * total else ""


@dataclasses.dataclass
class Memory:
    t: int = 0
    pose: Pose = dataclasses.field(default_factory=lambda: Pose(0.0, 0.0, 0.0))
    start: Pose = dataclasses.field(default_factory=lambda: Pose(0.0, 0.0, 0.0))
    step: int = 0
    water: list[float] = dataclasses.field(default_factory=list)
    gate_to_go: float | None = None
    waypoint: tuple[float, float] | None = None
    tracks: list[Track] = dataclasses.field(default_factory=list)
    seen: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((GRID_N, GRID_N), bool))
    blocked: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((GRID_N, GRID_N), bool))
    fresh: bool = True  # nothing was read back: the first step of a mission
    note: str = ""  # a short flag kept from one step to the next (e.g. the search sweep's side)
    reversals: int = 0  # turns that undid the turn before, in a row (a 1-second policy dithering)

    # -- the grid ---------------------------------------------------------------------------------
    def cell(self, x: float, y: float) -> tuple[int, int] | None:
        i = int(math.floor((x - self.start.x + GRID_HALF_M) / CELL_M))
        j = int(math.floor((y - self.start.y + GRID_HALF_M) / CELL_M))
        return (i, j) if 0 <= i < GRID_N and 0 <= j < GRID_N else None

    def centre(self, i: int, j: int) -> tuple[float, float]:
        return (self.start.x - GRID_HALF_M + (i + 0.5) * CELL_M, self.start.y - GRID_HALF_M + (j + 0.5) * CELL_M)

    # -- tracks -----------------------------------------------------------------------------------
    def next_name(self) -> str:
        used = {t.name for t in self.tracks}
        for ch in "ABCDEFGHIJKLMNOPQRSTUVWXY":
            if ch not in used:
                return ch
        return "Z"


_POSE = re.compile(r"([PS])\((-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?)\)")
_TRACK = re.compile(r"\b([A-Z])\(([a-z]),(-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?),(\d+),(\d+),([a-z0-9]*),([A-Z0-9]*),"
                    r"(\d+(?:\.\d+)?|-)\)")  # fmt: skip


def _votes(text: str, letters: bool = False) -> dict[str, int]:
    pat = r"([A-Z])(\d+)" if letters else r"([a-z])(\d+)"
    out: dict[str, int] = {}
    for code, n in re.findall(pat, text):
        name = code if letters else CODE_COLOURS.get(code, "")
        if name:
            out[name] = out.get(name, 0) + int(n)
    return out


def _bits(a: np.ndarray) -> str:
    return base64.b64encode(np.packbits(a.ravel()).tobytes()).decode("ascii").rstrip("=")


def _unbits(text: str) -> np.ndarray | None:
    try:
        raw = base64.b64decode(text + "=" * (-len(text) % 4), validate=True)
    except ValueError:
        return None
    bits = np.unpackbits(np.frombuffer(raw, np.uint8))
    if bits.size < GRID_N * GRID_N:
        return None
    return bits[: GRID_N * GRID_N].reshape(GRID_N, GRID_N).astype(bool)


def read_memory(text: str) -> Memory:
    """The memory written at the end of the last reply; a fresh one if there is none (or it is garbled)."""
    m = re.search(r"Memory:(.*)$", text)
    if not m:
        return Memory()
    body = m.group(1)
    mem = Memory(fresh=False)
    if (t := re.search(r"\bt=(\d+)", body)) is not None:
        mem.t = int(t.group(1))
    for tag, x, y, yaw in _POSE.findall(body):
        pose = Pose(float(x), float(y), float(yaw))
        if tag == "P":
            mem.pose = pose
        else:
            mem.start = pose
    if (k := re.search(r"\bK(\d+)\b", body)) is not None:
        mem.step = int(k.group(1))
    if (w := re.search(r"\bW([\d.,]+)", body)) is not None:
        mem.water = [float(v) for v in w.group(1).split(",") if v and v != "."][-8:]
    if (g := re.search(r"\bG(-|\d+(?:\.\d+)?)", body)) is not None and g.group(1) != "-":
        mem.gate_to_go = float(g.group(1))
    if (q := re.search(r"\bQ\((-?\d+(?:\.\d+)?),(-?\d+(?:\.\d+)?)\)", body)) is not None:
        mem.waypoint = (float(q.group(1)), float(q.group(2)))
    if (r := re.search(r"\bR(\d+)\b", body)) is not None:
        mem.reversals = int(r.group(1))
    if (n := re.search(r"\bN\[([a-z0-9 .-]*)\]", body)) is not None:
        mem.note = n.group(1)
    for name, kc, x, y, hits, misses, cv, lv, near in _TRACK.findall(body):
        mem.tracks.append(Track(name=name, kind=CODE_KINDS.get(kc, "unknown"), x=float(x), y=float(y), hits=int(hits),
                                misses=int(misses), colours=_votes(cv), letters=_votes(lv, letters=True),
                                near_m=math.inf if near == "-" else float(near)))  # fmt: skip
    if (c := re.search(r"\bC([A-Za-z0-9+/]+)", body)) is not None and (a := _unbits(c.group(1))) is not None:
        mem.seen = a
    if (b := re.search(r"\bB([A-Za-z0-9+/]+)", body)) is not None and (a := _unbits(b.group(1))) is not None:
        mem.blocked = a
    return mem


def write_memory(mem: Memory) -> str:
    def votes(v: dict[str, int], letters: bool = False) -> str:
        return "".join(f"{k if letters else COLOUR_CODES.get(k, '')}{n}" for k, n in sorted(v.items()) if n > 0)

    parts = [f"Memory: t={mem.t}", f"P({mem.pose.x:.2f},{mem.pose.y:.2f},{mem.pose.yaw:.3f})",
             f"S({mem.start.x:.2f},{mem.start.y:.2f},{mem.start.yaw:.3f})", f"K{mem.step}",
             "W" + ",".join(f"{w:g}" for w in mem.water[-6:]),
             "G-" if mem.gate_to_go is None else f"G{mem.gate_to_go:.2f}"]  # fmt: skip
    if mem.waypoint is not None:
        parts.append(f"Q({mem.waypoint[0]:.2f},{mem.waypoint[1]:.2f})")
    if mem.note:
        parts.append(f"N[{mem.note}]")
    if mem.reversals:
        parts.append(f"R{mem.reversals}")
    for t in mem.tracks[:MAX_TRACKS]:
        near = "-" if not math.isfinite(t.near_m) else f"{t.near_m:.1f}"
        parts.append(f"{t.name}({KIND_CODES.get(t.kind, 'x')},{t.x:.2f},{t.y:.2f},{min(t.hits, 99)},{min(t.misses, 99)},"
                     f"{votes(t.colours)},{votes(t.letters, True)},{near})")  # fmt: skip
    parts.append("C" + _bits(mem.seen))
    parts.append("B" + _bits(mem.blocked))
    return " ".join(parts)


_STATE = re.compile(r"position north (-?\d+(?:\.\d+)?) m, east (-?\d+(?:\.\d+)?) m.*?heading (-?\d+(?:\.\d+)?) deg")


def pose_from_state(state: str) -> Pose | None:
    """The navigation's pose from the prompt's vehicle state line, if it gives one."""
    m = _STATE.search(state)
    if not m:
        return None
    return Pose(float(m.group(1)), float(m.group(2)), math.radians(float(m.group(3))))


def dead_reckon(pose: Pose, decision: str, velocity: str, forward_m: Sequence[float],
                turn_deg: Sequence[float]) -> Pose:  # fmt: skip
    """The pose after the last command's nominal motion."""
    levels = ("low", "medium", "high")
    if velocity not in levels:
        return pose
    lvl = levels.index(velocity)
    if decision in ("forward", "backward"):
        d = forward_m[lvl] * (1.0 if decision == "forward" else -1.0)
        return Pose(pose.x + d * math.cos(pose.yaw), pose.y + d * math.sin(pose.yaw), pose.yaw)
    if decision in ("left", "right"):
        th = math.radians(turn_deg[lvl]) * (1.0 if decision == "right" else -1.0)
        return Pose(pose.x, pose.y, math.atan2(math.sin(pose.yaw + th), math.cos(pose.yaw + th)))
    return pose
