"""Named colours as the camera shows them through water: an object's colour against its local water.

An object seen through water is its own colour veiled by the water's (the path radiance adds the
water's colour, and red fades first with range), and the enhancer's colour balance moves every
hue with the frame's content. So a colour is never read from a pixel alone: the object's mean
colour `o` is divided by the mean colour `w` of the water right beside it (a von Kries adaptation
to the local water, which cancels the enhancer's per-channel gains and most of the cast), and the
corrected colour is placed in the HSV chroma plane (saturation x cos/sin hue) with its lightness
over the water. Each named colour has a region there per water class (`water.WATER_CLASSES`): a
centre and a spread per axis, measured on rendered frames (`python -m bench.bench_colour
--calibrate` writes `calibration.json`; the benchmark then measures on other poses). A colour is
named when the corrected colour lies inside one region (Mahalanobis distance <= `MAX_DISTANCE`)
and clearly nearer to it than to the next; otherwise it is left unnamed ("") and the policy waits
for a better look.

No I/O at import: the table is read on first use.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import numpy as np

# The library's named colours a camera can tell apart (black objects do not occur in it).
NAMES = ("red", "orange", "yellow", "green", "blue", "white")
CALIBRATION = Path(__file__).resolve().parent / "calibration.json"
MAX_DISTANCE = 3.5  # standard deviations from a colour's centre: beyond, the colour is not named
MIN_MARGIN = 0.6  # the next colour must be this many standard deviations farther


@dataclasses.dataclass(frozen=True)
class Reading:
    """A colour as read once: its name ('' when unsure), how sure (0..1), and the runner-up."""

    name: str
    confidence: float
    second: str = ""


def features(o_bgr: np.ndarray, w_bgr: np.ndarray) -> np.ndarray:
    """(s cos h, s sin h, lightness over the water) of the object's colour adapted to its water."""
    o = np.asarray(o_bgr, np.float64)
    w = np.maximum(np.asarray(w_bgr, np.float64), 4.0)
    v = o / w
    top = float(v.max())
    if top <= 1e-9:
        return np.zeros(3)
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
    lum_o = float(o @ (0.114, 0.587, 0.299))
    lum_w = float(np.asarray(w_bgr, np.float64) @ (0.114, 0.587, 0.299))
    light = math.log((lum_o + 4.0) / (lum_w + 4.0))
    return np.array([s * math.cos(math.radians(h)), s * math.sin(math.radians(h)), light])


@dataclasses.dataclass(frozen=True)
class Region:
    centre: np.ndarray
    spread: np.ndarray  # standard deviation per axis (floored)


@functools.lru_cache(maxsize=4)
def _table(path: Path = CALIBRATION) -> dict[float, dict[str, Region]]:
    """{water class NTU: {colour: Region}}; empty when not calibrated yet."""
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    out: dict[float, dict[str, Region]] = {}
    for cls, regions in data.get("colour", {}).items():
        out[float(cls)] = {
            name: Region(
                np.asarray(r["centre"], np.float64), np.maximum(np.asarray(r["spread"], np.float64), 0.04)
            )
            for name, r in regions.items()
        }
    return out


def classify(o_bgr: np.ndarray, w_bgr: np.ndarray, water_ntu: float, kind: str = "") -> Reading:
    """The named colour of an object of mean colour `o_bgr` beside water of `w_bgr`, in water of the
    class nearest `water_ntu`. `kind` (pillar, buoy, board) picks a kind's own regions when the
    table has them (a lamp-lit sphere and a flat panel differ), else the class's shared ones."""
    table = _table()
    if not table:
        return _fallback(o_bgr, w_bgr)
    cls = min(table, key=lambda c: abs(math.log((c + 0.5) / (water_ntu + 0.5))))
    regions = table[cls]
    own = {n.split(":", 1)[1]: r for n, r in regions.items() if n.startswith(f"{kind}:")}
    pool = own or {n: r for n, r in regions.items() if ":" not in n}
    f = features(o_bgr, w_bgr)
    scored = sorted((float(np.sqrt(np.sum(((f - r.centre) / r.spread) ** 2))), n) for n, r in pool.items())
    if not scored:
        return Reading("", 0.0)
    (d1, n1), (d2, n2) = scored[0], scored[1] if len(scored) > 1 else (math.inf, "")
    conf = max(0.0, min(1.0, (d2 - d1) / 2.0)) * max(0.0, 1.0 - d1 / (2.0 * MAX_DISTANCE))
    if d1 > MAX_DISTANCE or d2 - d1 < MIN_MARGIN:
        return Reading("", round(conf, 2), n1)
    return Reading(n1, round(max(conf, 0.05), 2), n2)


# Hue ranges (deg, corrected space) used until the table is calibrated: the colour wheel's sectors.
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
        return Reading("white" if f[2] > 0.15 else "", 0.3)
    h = math.degrees(math.atan2(f[1], f[0])) % 360.0
    for name, a, b in _SECTORS:
        if a <= h < b:
            return Reading(name, 0.3)
    return Reading("", 0.0)
