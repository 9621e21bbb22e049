"""How murky the water is, from the frame alone, and so how far the camera can see.

Turbid water shows itself in every frame: the vehicle's lamp lights the particles in front of
the lens (a glow in the middle of the view), the veil is greyer and flatter than clear water's
blue-green, and the auto exposure's gain raises the sensor noise. Five numbers per frame measure
that (the glow's contrast centre vs corners, the pixel-to-pixel noise, the strongest local
structure, the median saturation and the mean level) and a 3-nearest-neighbour vote over frames
rendered at known turbidity (`calibration.json`, written by `python -m bench.bench_colour
--calibrate`) names the water class: 0.5 / 2 / 5 / 10 / 18 NTU-equivalent. A tie goes to the
murkier class (the safe side: slower, and less claimed as seen). The policy smooths the class
over its last frames (their upper quartile) because one frame with an object filling the view can
look like another water.

The class gives the visibility ranges of each object kind, as measured by `uvla visibility`
(Weber contrast 0.02 in the rendered frame; copied into the calibration so the brain imports no
benchmark code).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from pathlib import Path

import cv2
import numpy as np

WATER_CLASSES = (0.5, 2.0, 5.0, 10.0, 18.0)
CALIBRATION = Path(__file__).resolve().parent / "calibration.json"
# Used until calibrated, and for kinds the table lacks: the pillar row of `uvla visibility`.
DEFAULT_VISIBILITY_M = {0.5: 10.6, 2.0: 3.8, 5.0: 1.57, 10.0: 0.86, 18.0: 0.62}
KNN = 3


def frame_features(bgr: np.ndarray) -> np.ndarray:
    """The five numbers of a frame (on a 160 x 120 copy, so they do not depend on its size)."""
    small = cv2.resize(bgr, (160, 120), interpolation=cv2.INTER_AREA).astype(np.float32)
    g = small.mean(axis=2)
    h, w = g.shape
    centre = float(g[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3].mean())
    ch, cw = h // 5, w // 5
    corners = float(
        np.mean([g[:ch, :cw].mean(), g[:ch, -cw:].mean(), g[-ch:, :cw].mean(), g[-ch:, -cw:].mean()])
    )
    glow = (centre - corners) / (centre + corners + 1.0)
    noise = float(np.median(np.abs(np.diff(g, axis=1))))
    smooth = cv2.GaussianBlur(g, (5, 5), 0)
    structure = math.log1p(float(np.percentile(np.abs(cv2.Laplacian(smooth, cv2.CV_32F)), 99)))
    sat = float(np.median(cv2.cvtColor(small.astype(np.uint8), cv2.COLOR_BGR2HSV)[..., 1])) / 50.0
    return np.array([glow, noise, structure, sat, float(g.mean()) / 50.0], np.float32)


@dataclasses.dataclass(frozen=True)
class _Table:
    x: np.ndarray  # standardised features of the reference frames
    y: np.ndarray  # their water class (NTU)
    mean: np.ndarray
    std: np.ndarray
    visibility: dict[str, dict[float, float]]


@functools.lru_cache(maxsize=2)
def _table(path: Path = CALIBRATION) -> _Table | None:
    if not path.exists():
        return None
    data = json.loads(path.read_text()).get("water")
    if not data:
        return None
    x = np.asarray(data["features"], np.float32)
    mean, std = np.asarray(data["mean"], np.float32), np.maximum(np.asarray(data["std"], np.float32), 1e-3)
    vis = {k: {float(n): float(r) for n, r in v.items()} for k, v in data.get("visibility", {}).items()}
    return _Table(
        x=(x - mean) / std, y=np.asarray(data["classes"], np.float32), mean=mean, std=std, visibility=vis
    )


def classify_frame(bgr: np.ndarray) -> float:
    """The water class (NTU-equivalent) this one frame looks like."""
    t = _table()
    f = frame_features(bgr)
    if t is None:
        # Uncalibrated: only the lamp's glow, the clearest sign (thresholds from the raw/enhanced frames).
        return 0.5 if f[0] < 0.5 and f[2] > 1.6 else 5.0
    d = np.linalg.norm(t.x - (f - t.mean) / t.std, axis=1)
    near = np.argsort(d)[:KNN]
    votes: dict[float, int] = {}
    for c in t.y[near].tolist():
        votes[float(c)] = votes.get(float(c), 0) + 1
    best = max(votes.values())
    return max(c for c, n in votes.items() if n == best)  # a tie: the murkier


def smoothed(classes: list[float]) -> float:
    """The water over the last frames: the upper quartile of their classes. One odd frame either way
    is outvoted, but a frame near an object in murky water often reads clearer than the water is,
    and reading the water too clear is the unsafe side (too fast, too much claimed as seen)."""
    if not classes:
        return WATER_CLASSES[2]
    s = sorted(classes)
    return s[min(len(s) - 1, int(0.75 * (len(s) - 1) + 0.5))]


def visibility_m(water_ntu: float, kind: str = "pillar") -> float:
    """How far an object of `kind` stands out of this water (m, camera to its surface)."""
    t = _table()
    table = (t.visibility.get(kind) or t.visibility.get("pillar")) if t is not None else None
    table = table or DEFAULT_VISIBILITY_M
    cls = min(table, key=lambda c: abs(math.log((c + 0.5) / (water_ntu + 0.5))))
    return table[cls]


def describe(water_ntu: float) -> str:
    if water_ntu <= 0.5:
        return "clear water"
    if water_ntu <= 2.0:
        return "slightly turbid water"
    if water_ntu <= 5.0:
        return "turbid water"
    if water_ntu <= 10.0:
        return "murky water"
    return "very murky, dim water"
