"""Named colours as the camera shows them through water: an object's colour against its local water.

An object seen through water is its own colour veiled by the water's (the path radiance adds the
water's colour, and red fades first with range), and the enhancer's colour balance moves every
hue with the frame's content. So a colour is never read from a pixel alone. Five features
describe it (`features`): the object's mean colour `o` adapted to the mean colour `w` of the water
right beside it (`o / (w + ADAPT_FLOOR)`, a von Kries adaptation that cancels the enhancer's
per-channel gains and most of the cast; the floor keeps a channel the water has almost none of,
the red of clear water, from being blown up), placed in the HSV chroma plane (saturation x cos/sin
hue); the object's own chroma in the enhanced frame; and its lightness over the water. (The log of
the detector's range as a sixth feature was tried and left out: it named no more benchmark draws
right once the table was larger, and 11 of 60 generated layouts at 5 NTU succeeded with it against
19 without. A likely cause, not pinned down: in a mission the range comes from the detector's
guess of the kind, which the benchmark's draws never get wrong.)

A colour is named by its nearest calibrated examples (distance-weighted k nearest neighbours, on
features scaled per axis): rendered frames of every colour on every kind at every water class,
measured by `python -m bench.bench_colour --calibrate` into `calibration.json` (the benchmark then
measures on other poses). The examples come from the water class nearest the one the frame was
classed as and its two neighbours each side (a frame's class is often off), and from the object's
own kind (a lamp-lit sphere and a flat panel differ). The colour is left unnamed ("") when the object is
unlike every example (nearest farther than `MAX_DISTANCE`) or the vote is split (`MIN_SHARE`);
the policy then waits for a better look.

Measured on validation draws (seed 3, not the benchmark's) against the regions of one Gaussian
per colour that this replaced: 0.88 / 0.81 / 0.89 of the objects named right at 0.5 / 5 / 10 NTU
against 0.85 / 0.69 / 0.81 (misses of the detectors included). On dev draws (seeds 6-9, 576 per
NTU), a table of 192 poses per class, kind and colour (was 24), the wider class window and far
pillars no longer read as buoys took that to 0.98 / 0.93 / 0.93 from 0.96 / 0.85 / 0.85.

No I/O at import: the table is read on first use.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import numpy as np

from services.heuristic_vlm.water import WATER_CLASSES

# The library's named colours a camera can tell apart (black objects do not occur in it).
NAMES = ("red", "orange", "yellow", "green", "blue", "white")
CALIBRATION = Path(__file__).resolve().parent / "calibration.json"
ADAPT_FLOOR = 60.0  # 8-bit units added to the water's colour before dividing by it
K_NEAREST = 5
MAX_DISTANCE = 4.0  # scaled units to the nearest example: beyond, the colour is not named
MIN_SHARE = 0.5  # the winning colour's share of the neighbours' weight
# A single frame's water class is right in only ~0.4 of the frames at 5-10 NTU (an object that fills
# the view reads as murkier water), and two classes off at times: examples from two classes either
# side named 13 more of 576 dev draws right at 5 NTU than one class either side (538 against 525).
NEAR_CLASSES = 2
N_FEATURES = 5  # of `features`: a table measured with other features is not used


@dataclasses.dataclass(frozen=True)
class Reading:
    """A colour as read once: its name ('' when unsure), how sure (0..1), and the runner-up."""

    name: str
    confidence: float
    second: str = ""


def _chroma(v: np.ndarray) -> tuple[float, float]:
    """(s cos h, s sin h) of a BGR triple (any scale)."""
    top = float(v.max())
    if top <= 1e-9:
        return 0.0, 0.0
    b, g, r = v / top
    mx, mn = max(r, g, b), min(r, g, b)
    s = 0.0 if mx <= 1e-9 else (mx - mn) / mx
    if mx - mn < 1e-9:
        h = 0.0
    elif mx == r:
        h = 60.0 * (((g - b) / (mx - mn)) % 6.0)
    elif mx == g:
        h = 60.0 * ((b - r) / (mx - mn) + 2.0)
    else:
        h = 60.0 * ((r - g) / (mx - mn) + 4.0)
    return s * math.cos(math.radians(h)), s * math.sin(math.radians(h))


def features(o_bgr: np.ndarray, w_bgr: np.ndarray) -> np.ndarray:
    """(adapted chroma x, y; own chroma x, y; log lightness over the water) of an object of mean
    colour `o_bgr` beside water of mean colour `w_bgr`."""
    o = np.asarray(o_bgr, np.float64)
    w = np.maximum(np.asarray(w_bgr, np.float64), 0.0)
    ax, ay = _chroma(o / (w + ADAPT_FLOOR))
    ox, oy = _chroma(o)
    lum_o = float(o @ (0.114, 0.587, 0.299))
    lum_w = float(w @ (0.114, 0.587, 0.299))
    return np.array([ax, ay, ox, oy, math.log((lum_o + 4.0) / (lum_w + 4.0))])


@dataclasses.dataclass(frozen=True)
class Examples:
    """Calibrated examples of one water class: features (scaled), colour index and kind of each."""

    x: np.ndarray  # (n, 5), already divided by the table's scale
    colour: np.ndarray  # (n,) index into NAMES
    kind: np.ndarray  # (n,) str


@dataclasses.dataclass(frozen=True)
class Table:
    scale: np.ndarray  # per-feature standard deviation over all examples
    classes: dict[float, Examples]
    # (classes, kind) -> (features, colour index) of the examples a read compares with: built once,
    # not concatenated from 16,000 examples on every read.
    pools: dict[tuple[tuple[float, ...], str], tuple[np.ndarray, np.ndarray]] = dataclasses.field(
        default_factory=dict, compare=False, repr=False
    )

    def pool(self, classes: tuple[float, ...], kind: str) -> tuple[np.ndarray, np.ndarray] | None:
        """The examples of those water classes, narrowed to `kind`'s when the table has them."""
        key = (classes, kind)
        if key not in self.pools:
            got = [self.classes[c] for c in classes if c in self.classes]
            if not got:
                return None
            x = np.concatenate([p.x for p in got])
            col = np.concatenate([p.colour for p in got])
            own = np.concatenate([p.kind for p in got]) == kind
            self.pools[key] = (x[own], col[own]) if own.any() else (x, col)
        return self.pools[key]


@functools.lru_cache(maxsize=4)
def _table(path: Path = CALIBRATION) -> Table | None:
    """The calibrated examples; None when not calibrated yet (or calibrated with other features)."""
    if not path.exists():
        return None
    data = json.loads(path.read_text()).get("colour", {})
    if "examples" not in data or len(data.get("scale", ())) != N_FEATURES:
        return None
    scale = np.maximum(np.asarray(data["scale"], np.float64), 1e-6)
    classes = {}
    for cls, rows in data["examples"].items():
        a = np.asarray([r[0] for r in rows], np.float64).reshape(-1, len(scale))
        classes[float(cls)] = Examples(
            a / scale,
            np.asarray([NAMES.index(r[1]) for r in rows], np.int64),
            np.asarray([r[2] for r in rows], dtype=object),
        )
    return Table(scale, classes)


def _near_classes(water_ntu: float) -> list[float]:
    """The water class nearest `water_ntu` (in log turbidity) and NEAR_CLASSES neighbours each side."""
    i = min(
        range(len(WATER_CLASSES)), key=lambda j: abs(math.log((WATER_CLASSES[j] + 0.5) / (water_ntu + 0.5)))
    )
    return list(WATER_CLASSES[max(0, i - NEAR_CLASSES) : i + NEAR_CLASSES + 1])


def classify(o_bgr: np.ndarray, w_bgr: np.ndarray, water_ntu: float, kind: str = "") -> Reading:
    """The named colour of an object of mean colour `o_bgr` beside water of `w_bgr`, in water of the
    class nearest `water_ntu`. `kind` (pillar, buoy, board) narrows the examples to that kind's when
    the table has them."""
    table = _table()
    if table is None:
        return _fallback(o_bgr, w_bgr)
    pool = table.pool(tuple(_near_classes(water_ntu)), kind)
    if pool is None:
        return Reading("", 0.0)
    x, col = pool
    f = features(o_bgr, w_bgr) / table.scale
    d = np.sqrt(np.sum((x - f) ** 2, axis=1))
    idx = np.argsort(d)[:K_NEAREST]
    votes = np.zeros(len(NAMES))
    for i in idx:
        votes[col[i]] += 1.0 / (d[i] ** 2 + 1e-3)
    order = np.argsort(-votes)
    share = float(votes[order[0]] / votes.sum())
    first, second = NAMES[order[0]], NAMES[order[1]] if votes[order[1]] > 0 else ""
    conf = round(share * max(0.0, 1.0 - float(d[idx[0]]) / (2.0 * MAX_DISTANCE)), 2)
    if float(d[idx[0]]) > MAX_DISTANCE or share < MIN_SHARE:
        return Reading("", conf, first)
    return Reading(first, max(conf, 0.05), second)


def calibration_entry(samples: list[tuple[float, str, str, np.ndarray]]) -> dict[str, object]:
    """The "colour" part of calibration.json from (water class, kind, colour, features) examples."""
    a = np.asarray([s[3] for s in samples], np.float64)
    examples: dict[str, list[object]] = {}
    for ntu, kind, name, f in samples:
        examples.setdefault(f"{ntu:g}", []).append([[round(float(v), 4) for v in f], name, kind])
    return {"scale": [round(float(v), 4) for v in a.std(axis=0)], "examples": examples}


# Hue ranges (deg, adapted chroma) used until the table is calibrated: the colour wheel's sectors.
_SECTORS = (
    ("red", 345, 12),
    ("orange", 12, 40),
    ("yellow", 40, 75),
    ("green", 75, 165),
    ("blue", 165, 290),
    ("red", 290, 345),
)


def _fallback(o_bgr: np.ndarray, w_bgr: np.ndarray) -> Reading:
    f = features(o_bgr, w_bgr)
    s = math.hypot(f[0], f[1])
    if s < 0.25:
        return Reading("white" if f[4] > 0.15 else "", 0.3)
    h = math.degrees(math.atan2(f[1], f[0])) % 360.0
    for name, a, b in _SECTORS:
        if a <= h < b:
            return Reading(name, 0.3)
    return Reading("", 0.0)
