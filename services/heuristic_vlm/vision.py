"""What the rule-based model sees in one camera image: pillars (and round blobs) by colour (OpenCV, no I/O).

Pillars are vertical bands that stand out from the water in a colour score (yellowness
(R+G)/2 - B by default; red, orange, blue or green when the mission names them), found on a column
profile (median over rows, so sensor noise does not matter) above a local water baseline, with
their edges where the band falls to a share of its contrast. Range comes from the apparent angular
width of a cylinder of known radius: D = r / sin(half angle). Only the image and the camera's field
of view are used: no scenario, no simulator state.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import cv2
import numpy as np

from services.heuristic_vlm import colour as colours
from shared import frames

Kind = Literal["pillar", "board", "buoy"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class CameraModel:
    hfov_deg: float = 80.0  # horizontal field of view of the forward camera
    pillar_radius_m: float = 0.25  # known size of the mission's pillars
    buoy_radius_m: float = 0.2
    camera_ahead_m: float = 0.2  # camera in front of the body origin


@dataclasses.dataclass(frozen=True, kw_only=True)
class Detection:
    kind: Kind
    x0_px: float  # left edge, in pixels of the analysed image
    x1_px: float  # right edge
    width_px: int  # image width the columns refer to
    bearing_rad: float  # of the centre; positive = right of the camera axis
    half_angle_rad: float
    range_m: float  # camera to the object's centre
    surface_m: float  # camera to the object's surface
    contrast: float  # peak yellowness over the water
    clipped: bool  # touches the image border: the width (so the range) is a bound
    occluded: bool  # shares an edge with a nearer object
    letter: str = ""
    colour: str = "yellow"

    def body_xy(self, cam: CameraModel) -> tuple[float, float]:
        """Centre in the body frame (x forward, y right), m."""
        return (
            cam.camera_ahead_m + self.range_m * math.cos(self.bearing_rad),
            self.range_m * math.sin(self.bearing_rad),
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Scene:
    detections: tuple[Detection, ...]
    width_px: int
    height_px: int
    background: float  # yellowness of the water
    noise: float
    filled: bool  # a yellow surface fills the view: something is right in front of the camera

    def pillars(self) -> list[Detection]:
        return [d for d in self.detections if d.kind == "pillar"]


ANALYSIS_WIDTH_PX = 320
MIN_CONTRAST = 9.0  # yellowness units (8-bit), below which a band is water texture
MAX_RANGE_M = 12.0
PILLAR_ASPECT = 2.5  # rows over columns of a band that stands up like a pillar, not a sphere
MIN_HUE_SCORE = 10.0  # red/blue/...: the band must really be that hue, not just less water-coloured
EDGE_FRACTION = (
    0.35  # edges where the band falls to this share of its contrast (lower: ranges err short, the safe side)
)
PEAKED_EDGE_FRACTION = 0.12
# A white body's score (its darkest channel) falls off towards its shaded rims sooner than a hue's
# does: its edges are taken lower on the band, else it reads narrower and farther than it is
# (measured: 25-35 % too far at 0.5-2 m, bench/bench_colour.py's low-light ranges).
WHITE_EDGE_FRACTION = 0.15


def decode_image(data: bytes) -> np.ndarray | None:
    """BGR image from JPEG/PNG bytes, None if it does not decode (or is over the codec's pixel limit)."""
    try:
        return frames.decode_image(data)
    except frames.FrameError:
        return None


def yellowness(bgr: np.ndarray) -> np.ndarray:
    f = bgr.astype(np.float32)
    return (f[..., 2] + f[..., 1]) * 0.5 - f[..., 0]


def colour_score(bgr: np.ndarray, colour: str) -> np.ndarray:
    """How much each pixel looks like `colour` rather than blue-green water (8-bit units)."""
    if colour == "yellow":
        return yellowness(bgr)
    f = bgr.astype(np.float32)
    b, g, r = f[..., 0], f[..., 1], f[..., 2]
    if colour == "red":
        return r - np.maximum(g, b)
    if colour == "orange":
        return r - b
    if colour == "blue":
        return b - np.maximum(r, g)
    if colour == "green":
        return g - np.maximum(r, b)
    if colour == "white":
        # Bright in every channel: water is dark in red (and murk in blue), a hue in at least one.
        lo = np.minimum(np.minimum(r, g), b)
        return lo - 0.25 * (np.maximum(np.maximum(r, g), b) - lo)
    raise ValueError(f"no colour score for {colour!r}")


COLOURS = ("yellow", "red", "orange", "blue", "green", "white")


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True."""
    d = np.diff(np.concatenate(([0], mask.astype(np.int8), [0])))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def _split_run(prof: np.ndarray, a: int, b: int, bg: float, min_dip: float) -> list[tuple[int, int]]:
    """Split a band where two objects sit side by side in the image: a dip between two peaks,
    or a sharp step from a bright (near) object to a dim (far) one."""
    if b - a < 6:
        return [(a, b)]
    seg = prof[a:b]
    best_k, best_depth = -1, 0.0
    for k in range(2, len(seg) - 2):
        left_peak = float(seg[:k].max())
        right_peak = float(seg[k + 1 :].max())
        depth = min(left_peak, right_peak) - float(seg[k])
        # A dip counts relative to the dimmer of the two peaks (a far pillar is dim).
        # Two objects side by side show water (or nearly) between them; a dip that stays high is the
        # lamp's washed-out centre on one near pillar.
        if depth > best_depth and depth >= max(min_dip, 0.45 * (min(left_peak, right_peak) - bg)):
            best_k, best_depth = k, depth
    if best_k < 0:
        grad = np.abs(np.diff(seg))
        inner = grad[2:-2]
        if inner.size == 0:
            return [(a, b)]
        k = int(np.argmax(inner)) + 2
        if grad[k] < max(min_dip * 2.0, 0.3 * (float(seg.max()) - bg)):
            return [(a, b)]
        best_k = k + 1
    cut = a + best_k
    return _split_run(prof, a, cut, bg, min_dip) + _split_run(prof, cut, b, bg, min_dip)


DEFAULT_CAMERA = CameraModel()


def _baseline(prof: np.ndarray) -> np.ndarray:
    """The water's yellowness under each column: a wide grey opening of the profile (objects
    narrower than half the image are removed), so an uneven background (vignetting, the lamp,
    an enhancer's colour cast) does not read as objects."""
    w = prof.size
    k = max(3, int(w * 0.8) | 1)
    pad = np.pad(prof.astype(np.float32), (k, k), mode="edge").reshape(1, -1)
    kernel = np.ones((1, k), np.uint8)
    opened = cv2.dilate(cv2.erode(pad, kernel), kernel).ravel()[k:-k]
    return np.minimum(opened, float(np.percentile(prof, 50)))


def _edge(prof: np.ndarray, i_in: int, i_out: int, half: float) -> float:
    """Sub-pixel position (column boundaries at integers) where the profile crosses `half`
    between column i_in (>= half) and its neighbour i_out (< half)."""
    a, b = float(prof[i_in]), float(prof[i_out])
    frac = 0.5 if a == b else (a - half) / (a - b)
    centre_in = i_in + 0.5
    return centre_in + (frac if i_out > i_in else -frac)


def _edges(rel: np.ndarray, a: int, b: int, w: int, level: float) -> tuple[float, float, int, int]:
    """Sub-pixel left/right edges of the piece [a, b) where it falls to `level`, searched within the
    piece (a neighbour may touch it); also the first/last column at or above the level."""
    pk = a + int(np.argmax(rel[a:b]))
    lo = pk
    while lo > a and rel[lo - 1] >= level:
        lo -= 1
    hi = pk
    while hi < b - 1 and rel[hi + 1] >= level:
        hi += 1
    if lo == a and a > 0 and rel[a - 1] >= level:
        left = float(a)  # the split point with a neighbour
    elif lo > 0:
        left = _edge(rel, lo, lo - 1, level)
    else:
        left = 0.0
    if hi == b - 1 and b < w and rel[b] >= level:
        right = float(b)
    elif hi < w - 1:
        right = _edge(rel, hi, hi + 1, level)
    else:
        right = float(w)
    return left, right, lo, hi


def detect(
    bgr: np.ndarray, cam: CameraModel = DEFAULT_CAMERA, colours: tuple[str, ...] = ("yellow",)
) -> Scene:
    """Objects of the given colours (the mission's; yellow when it names none)."""
    h0, w0 = bgr.shape[:2]
    if w0 > ANALYSIS_WIDTH_PX:
        scale = ANALYSIS_WIDTH_PX / w0
        bgr = cv2.resize(bgr, (ANALYSIS_WIDTH_PX, max(8, round(h0 * scale))), interpolation=cv2.INTER_AREA)
    scenes = [_detect_colour(bgr, cam, c) for c in dict.fromkeys(colours or ("yellow",))]
    first = scenes[0]
    if len(scenes) == 1:
        return first
    # One band can score for two colours (yellow is also reddish): the stronger reading wins.
    merged: list[Detection] = []
    for d in sorted((d for sc in scenes for d in sc.detections), key=lambda d: -d.contrast):
        overlap = any(
            min(d.x1_px, o.x1_px) - max(d.x0_px, o.x0_px) > 0.5 * min(d.x1_px - d.x0_px, o.x1_px - o.x0_px)
            for o in merged
        )
        if not overlap:
            merged.append(d)
    merged.sort(key=lambda d: d.x0_px)
    return dataclasses.replace(first, detections=tuple(merged), filled=any(sc.filled for sc in scenes))


def _white_over_water(bgr: np.ndarray, rows: slice) -> np.ndarray:
    """How much brighter than the water under its column each pixel is in its least-raised channel.
    A white object takes the water's cast with range (red fades first: at 3 m it is cyan), so whiteness
    is measured against the water per channel, not as a grey pixel."""
    f = bgr.astype(np.float32)
    base = np.stack([_baseline(np.median(f[rows, :, c], axis=0)) for c in range(3)], axis=-1)
    return np.min(f - base[None, :, :], axis=2)


def _detect_colour(bgr: np.ndarray, cam: CameraModel, colour: str) -> Scene:
    h, w = bgr.shape[:2]
    rows = slice(int(0.1 * h), max(int(0.9 * h), int(0.1 * h) + 1))
    y = _white_over_water(bgr, rows) if colour == "white" else colour_score(bgr, colour)
    band = y[rows]
    prof = np.median(band, axis=0)
    prof = cv2.GaussianBlur(prof.reshape(1, -1).astype(np.float32), (3, 1), 0).ravel()
    # Things of the opposite hue (a blue pillar on a red score) dip far below the water; they must
    # not drag the water level down, or the water itself would read as an object.
    base = _baseline(np.maximum(prof, np.float32(np.percentile(prof, 25))))
    rel = prof - base  # score above the local water
    bg = float(np.median(base))
    noise = float(np.median(np.abs(np.diff(prof)))) * 1.5 + 1e-3
    thresh = max(MIN_CONTRAST, 6.0 * noise, 0.12 * float(rel.max()))
    f_px = (w / 2.0) / math.tan(math.radians(cam.hfov_deg) / 2.0)

    # A yellow surface filling the view: nothing water-like left to compare with.
    filled = bool(float(np.percentile(prof, 10)) > 25.0 and float(rel.max()) < MIN_CONTRAST * 3)

    pieces: list[tuple[int, int]] = []
    for a, b in _runs(rel > thresh):
        pieces.extend(_split_run(rel, a, b, 0.0, max(4.0, 4.0 * noise)))
    pieces.sort()
    dets: list[Detection] = []
    for i, (a, b) in enumerate(pieces):
        seg = rel[a:b]
        contrast = float(seg.max())
        if contrast < MIN_CONTRAST or b - a < 3:
            continue  # a band of one or two columns is noise or a wall seam
        if colour != "yellow" and (contrast < 2.0 * MIN_CONTRAST or float(prof[a:b].max()) < MIN_HUE_SCORE):
            # An enhancer's colour cast makes soft humps in the other hues over water that is still
            # not that colour; an object of the colour scores positive in absolute terms.
            continue
        edge_fraction = WHITE_EDGE_FRACTION if colour == "white" else EDGE_FRACTION
        left, right, lo, hi = _edges(rel, a, b, w, edge_fraction * contrast)
        l2, r2, lo2, hi2 = _edges(rel, a, b, w, PEAKED_EDGE_FRACTION * contrast)
        if (r2 - l2) > 1.4 * (right - left):
            # A peaked band (the lamp's hot spot on a near pillar in murky water): its flanks are
            # the pillar's edges; taking the narrow lit part would put the pillar farther than it is.
            left, right, lo, hi = l2, r2, lo2, hi2
        half = EDGE_FRACTION * contrast
        mid = (lo + hi) // 2
        cols = slice(max(lo, mid - 1), min(hi + 1, mid + 2))
        column = np.median(y[:, cols], axis=1) - float(base[mid])
        tall = column > half
        vertical = float(np.mean(tall))
        clipped = left <= 0.5 or right >= w - 0.5
        # Half the view's height, or (a far pillar spans less of it) far taller than wide: a sphere
        # is as tall as it is wide.
        upright = vertical >= 0.5 or np.count_nonzero(tall) >= PILLAR_ASPECT * (right - left)
        kind: Kind = "pillar" if upright else "buoy"
        touching = (i > 0 and pieces[i - 1][1] >= a) or (i + 1 < len(pieces) and pieces[i + 1][0] <= b)
        th_l = math.atan((left - w / 2.0) / f_px)
        th_r = math.atan((right - w / 2.0) / f_px)
        half_angle = max((th_r - th_l) / 2.0, 1e-3)
        radius = cam.pillar_radius_m if kind == "pillar" else cam.buoy_radius_m
        rng = radius / math.sin(min(half_angle, 1.5))
        if rng > MAX_RANGE_M:
            continue  # too thin to be an object of the known size at any range we can see through
        dets.append(
            Detection(
                kind=kind,
                x0_px=left,
                x1_px=right,
                width_px=w,
                bearing_rad=(th_l + th_r) / 2.0,
                half_angle_rad=half_angle,
                range_m=rng,
                surface_m=max(rng - radius, 0.0),
                contrast=contrast,
                clipped=clipped,
                occluded=touching,
                colour=colour,
            )
        )
    # A band that shares an edge with a nearer band is the occluded one.
    out: list[Detection] = []
    for d in dets:
        if d.occluded:
            nearer = any(
                o is not d
                and o.range_m < d.range_m
                and min(abs(o.x1_px - d.x0_px), abs(o.x0_px - d.x1_px)) < 3
                for o in dets
            )
            d = dataclasses.replace(d, occluded=nearer)
        out.append(d)
    return Scene(detections=tuple(out), width_px=w, height_px=h, background=bg, noise=noise, filled=filled)


def describe(det: Detection) -> str:
    side = "ahead" if abs(det.bearing_rad) < math.radians(4) else ("right" if det.bearing_rad > 0 else "left")
    ang = abs(math.degrees(det.bearing_rad))
    where = "straight ahead" if side == "ahead" else f"{ang:.0f} deg {side}"
    extra = " (cut by the image edge)" if det.clipped else (" (partly hidden)" if det.occluded else "")
    name = det.kind if det.colour == "yellow" else f"{det.colour} {det.kind}"
    article = "an" if name[0] in "aeiou" else "a"
    return f"{article} {name} {where}, about {det.surface_m:.1f} m away{extra}"


BLOB_MIN_CONTRAST = 8.0  # colour score over the local water, 8-bit units
BLOB_MAX_HEIGHT_FRAC = 0.9  # taller than this is a pillar, not a buoy


def detect_blobs(
    bgr: np.ndarray, cam: CameraModel = DEFAULT_CAMERA, colour: str = "orange"
) -> list[Detection]:
    """Compact round blobs of `colour` (buoys): the colour score over a wide local average of the
    water, thresholded, as connected components that are about as wide as tall and do not span the
    view's height. Range from the apparent diameter of a sphere of known radius."""
    h0, w0 = bgr.shape[:2]
    if w0 > ANALYSIS_WIDTH_PX:
        scale = ANALYSIS_WIDTH_PX / w0
        bgr = cv2.resize(bgr, (ANALYSIS_WIDTH_PX, max(8, round(h0 * scale))), interpolation=cv2.INTER_AREA)
    h, w = bgr.shape[:2]
    s = cv2.GaussianBlur(colour_score(bgr, colour), (3, 3), 0)
    k = max(3, (w // 5) | 1)
    bg = cv2.blur(s, (k, k), borderType=cv2.BORDER_REFLECT)
    rel = s - bg
    noise = float(np.median(np.abs(rel))) * 1.5 + 1e-3
    peak = float(rel.max())
    if peak < max(BLOB_MIN_CONTRAST, 5.0 * noise):
        return []
    f = bgr.astype(np.float32)
    # The hue, not only a brighter patch: a white board also rises over blue water in R - B.
    # Orange (240, 110, 20) is greener than it is blue, a white or grey panel is not; red is redder than green.
    hue = f[..., 1] - f[..., 0] if colour == "orange" else f[..., 2] - f[..., 1]
    warm = hue - cv2.blur(hue, (k, k), borderType=cv2.BORDER_REFLECT)
    cut = 0.1 if colour == "white" else 0.4  # a white sphere's rim is shaded sooner (see WHITE_EDGE_FRACTION)
    mask = (rel > max(cut * peak, 0.5 * BLOB_MIN_CONTRAST, 3.0 * noise)).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    f_px = (w / 2.0) / math.tan(math.radians(cam.hfov_deg) / 2.0)
    out: list[Detection] = []
    for i in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[i])
        if area < 3 or bh > BLOB_MAX_HEIGHT_FRAC * h or not 0.4 <= bw / max(bh, 1) <= 2.5:
            continue
        if bw >= 8 and area > 0.9 * bw * bh:
            continue  # square-filled: a panel, not a sphere
        comp = rel[y : y + bh, x : x + bw]
        contrast = float(comp.max())
        if contrast < max(BLOB_MIN_CONTRAST, 5.0 * noise):
            continue
        if colour in ("orange", "red") and float(warm[y : y + bh, x : x + bw].max()) < 0.3 * contrast:
            continue
        left, right = float(x), float(x + bw)
        # A small blob's threshold at 40 % of its peak cuts the blur's skirt: widen a little.
        if bw < 10:
            left, right = left - 0.5, right + 0.5
        th_l = math.atan((left - w / 2.0) / f_px)
        th_r = math.atan((right - w / 2.0) / f_px)
        half_angle = max((th_r - th_l) / 2.0, 1e-3)
        rng = cam.buoy_radius_m / math.sin(min(half_angle, 1.5))
        if rng > MAX_RANGE_M:
            continue
        out.append(
            Detection(
                kind="buoy",
                x0_px=left,
                x1_px=right,
                width_px=w,
                bearing_rad=(th_l + th_r) / 2.0,
                half_angle_rad=half_angle,
                range_m=rng,
                surface_m=max(rng - cam.buoy_radius_m, 0.0),
                contrast=contrast,
                clipped=left <= 0.5 or right >= w - 0.5 or y <= 0 or y + bh >= h,
                occluded=False,
                colour=colour,
            )
        )
    out.sort(key=lambda d: -d.contrast)
    return out[:3]


def object_colour(bgr: np.ndarray, det: Detection, water_ntu: float = 0.5) -> colours.Reading:
    """The named colour of a detection whatever colour found it: its mean colour against the water
    beside it (`object_features`), named by `colour.classify` for water of class `water_ntu` (the
    cast and the enhancer's gains divided out, see colour.py)."""
    fw = object_features(bgr, det)
    if fw is None:
        return colours.Reading("", 0.0)
    kind = det.kind if det.kind in ("pillar", "buoy", "board") else ""
    return colours.classify(fw[0], fw[1], water_ntu, kind)


def object_features(bgr: np.ndarray, det: Detection) -> tuple[np.ndarray, np.ndarray] | None:
    """(object mean colour, water mean colour): the core of a detection (the middle half of its
    columns, at the rows where it stands out of the water beside it) and the water just left and
    right of it at the same rows (the water is not one colour from the surface to the floor)."""
    h0, w0 = bgr.shape[:2]
    if w0 != det.width_px:
        bgr = cv2.resize(
            bgr, (det.width_px, max(8, round(h0 * det.width_px / w0))), interpolation=cv2.INTER_AREA
        )
    h, w = bgr.shape[:2]
    f = bgr.astype(np.float32)
    x0, x1 = max(0, int(math.floor(det.x0_px))), min(w, int(math.ceil(det.x1_px)))
    if x1 - x0 < 1:
        return None
    q = (x1 - x0) // 4
    core = f[:, x0 + q : max(x1 - q, x0 + q + 1)].mean(axis=1)
    side: list[int] = []
    # The water a quarter of the object's width beside it; for one that nearly fills the view (a board
    # closer than a metre), the water just beside it, the only water left in view.
    for gap in (max(3, (x1 - x0) // 4), 3):
        side = [c for c in (*range(x0 - gap - 8, x0 - gap), *range(x1 + gap, x1 + gap + 8)) if 0 <= c < w]
        if side:
            break
    if not side:
        return None
    water_rows = np.median(f[:, side], axis=1)
    diff = np.linalg.norm(core - water_rows, axis=1)
    rows = diff >= 0.5 * float(diff.max()) if float(diff.max()) > 0 else np.ones(h, bool)
    return core[rows].mean(axis=0), water_rows[rows].mean(axis=0)


LETTERS = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
_GLYPH_PX = 24
BOARD_MIN_CONTRAST = 6.0  # brightness over the local water, 8-bit units
BOARD_MAX_RANGE_M = 7.0
BOARD_READ_MAX_RANGE_M = 4.0  # a letter read from farther is a guess
NEAR_PANEL_WATER_PCT = 10.0  # the water's colour score: a near board leaves at least this share of the view
NEAR_PANEL_MIN_SHARE = 0.15  # of the view: panels this big are measured against the water, not the window


def _glyph(binary: np.ndarray) -> np.ndarray | None:
    """The ink's bounding box of a 0/1 image, resized to a fixed square (float32, zero mean)."""
    ys, xs = np.nonzero(binary)
    if ys.size < 4:
        return None
    crop = binary[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1].astype(np.float32)
    g = cv2.resize(crop, (_GLYPH_PX, _GLYPH_PX), interpolation=cv2.INTER_AREA).astype(np.float32)
    g -= float(g.mean())
    n = float(np.linalg.norm(g))
    return g / n if n > 1e-6 else None


def _templates() -> dict[str, np.ndarray]:
    """A..Z as a board shows them: dark FONT_HERSHEY_SIMPLEX strokes on a light square."""
    out = {}
    for ch in LETTERS:
        img = np.zeros((96, 96), np.uint8)
        (lw, lh), _ = cv2.getTextSize(ch, cv2.FONT_HERSHEY_SIMPLEX, 2.688, 8)
        cv2.putText(
            img, ch, ((96 - lw) // 2, (96 + lh) // 2), cv2.FONT_HERSHEY_SIMPLEX, 2.688, 255, 8, cv2.LINE_AA
        )
        g = _glyph(img > 127)
        if g is not None:
            out[ch] = g
    return out


_TEMPLATES = _templates()
MIN_LETTER_SCORE = 0.55  # correlation with the best template
MIN_LETTER_MARGIN = 0.05  # over the second best: an ambiguous read is no read


def _ink(inner: np.ndarray) -> np.ndarray:
    """The letter's strokes (0/1) in a board crop: dark against the board around them, not touching the crop's edge.

    The board's own brightness is taken out first (the crop over its morphological closing, a kernel
    wider than a stroke): the lamp lights a board's middle more than its rim, and one threshold over
    the raw crop took the dim rim as ink. Ink that reaches the crop's edge is the water or the tank
    beside a board seen at an angle, or the rim; a letter stands inside its board."""
    f = inner.astype(np.float32)
    k = max(3, (min(f.shape) // 4) | 1)
    board = cv2.morphologyEx(f, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    board = cv2.GaussianBlur(board, (0, 0), k / 3)
    rel = np.clip(f / np.maximum(board, 1.0) * 200.0, 0, 255).astype(np.uint8)
    _, ink = cv2.threshold(rel, 0, 1, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(ink, connectivity=8)
    ih, iw = ink.shape
    edge = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    contact = np.bincount(edge, minlength=n)  # pixels of each component on the crop's edge
    # (A letter's own tip may touch, as a Q's tail does: only a stretch of edge is the surroundings.)
    keep = (contact <= 0.2 * (ih + iw) / 2) & (stats[:, cv2.CC_STAT_AREA] >= 0.002 * ih * iw)
    keep[0] = False  # the background label
    return keep[labels].astype(np.uint8)


def read_letter(board_gray: np.ndarray) -> tuple[str, float]:
    """The letter on a board's face (grey crop), by correlation with the templates; ('', score) if unsure."""
    if board_gray.size == 0 or min(board_gray.shape) < 8:
        return "", 0.0
    g = cv2.resize(
        board_gray,
        (max(48, board_gray.shape[1]), max(48, board_gray.shape[0])),
        interpolation=cv2.INTER_CUBIC,
    )
    h, w = g.shape
    ink = _ink(g[int(0.08 * h) : int(0.92 * h), int(0.08 * w) : int(0.92 * w)])
    if not 0.03 < float(ink.mean()) < 0.6:
        return "", 0.0
    ys, xs = np.nonzero(ink)
    if ys.size and (np.ptp(xs) + 1) < 0.3 * (np.ptp(ys) + 1):
        return "I", 1.0  # a bar: its ink box is all ink, nothing to correlate
    glyph = _glyph(ink)
    if glyph is None:
        return "", 0.0
    scores = sorted(((float(np.sum(glyph * t)), ch) for ch, t in _TEMPLATES.items()), reverse=True)
    (best, ch), (second, _) = scores[0], scores[1]
    if best < MIN_LETTER_SCORE or best - second < MIN_LETTER_MARGIN:
        return "", best
    return ch, best


def detect_boards(
    bgr: np.ndarray,
    cam: CameraModel = DEFAULT_CAMERA,
    board_width_m: float = 0.8,
    colours: tuple[str, ...] = (),
) -> list[Detection]:
    """Bright square panels (boards) and the letter each shows, when it can be read; with `colours`,
    also panels of those colours that are no brighter than the water (a red or blue board). Range
    from the apparent width of a board of known size seen face on."""
    h0, w0 = bgr.shape[:2]
    full_gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    scale = 1.0
    if w0 > ANALYSIS_WIDTH_PX:
        scale = ANALYSIS_WIDTH_PX / w0
        bgr = cv2.resize(bgr, (ANALYSIS_WIDTH_PX, max(8, round(h0 * scale))), interpolation=cv2.INTER_AREA)
    h, w = bgr.shape[:2]
    gray = cv2.GaussianBlur(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32), (3, 3), 0)
    k = max(3, (w // 3) | 1)
    rel = gray - cv2.blur(gray, (k, k), borderType=cv2.BORDER_REFLECT)
    noise = float(np.median(np.abs(np.diff(gray, axis=1)))) * 1.5 + 1e-3
    thr = max(BOARD_MIN_CONTRAST, 4.0 * noise)
    mask: np.ndarray = (rel > thr).astype(np.uint8)
    # The letter is dark: close it into the panel.
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    f_px = (w / 2.0) / math.tan(math.radians(cam.hfov_deg) / 2.0)
    # (box, colour it was found by, local contrast): bright panels first, then panels of a colour.
    comps: list[tuple[tuple[int, int, int, int], str, np.ndarray]] = []
    n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    for i in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[i])
        if bw >= 5 and bh >= 5 and area >= 0.6 * bw * bh and 0.5 <= bw / bh <= 1.8:
            comps.append(((x, y, bw, bh), "white", rel))
    near_comps: list[tuple[tuple[int, int, int, int], str, np.ndarray]] = []
    for c in dict.fromkeys(colours):
        score = cv2.GaussianBlur(colour_score(bgr, c), (3, 3), 0)
        crel = score - cv2.blur(score, (k, k), borderType=cv2.BORDER_REFLECT)
        # Pixel-to-pixel noise, as for the bright panels (a near panel fills the window: its |crel| is no noise).
        cnoise = float(np.median(np.abs(np.diff(score, axis=1)))) * 1.5 + 1e-3
        hue = ((crel > max(BOARD_MIN_CONTRAST, 4.0 * cnoise)) & (score > MIN_HUE_SCORE)).astype(np.uint8)
        # Closed over the letter and the speckle's holes, then opened so a ragged outline (the sensor
        # noise on a far, dim panel) does not read as a shape with many corners.
        closed = cv2.morphologyEx(hue, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        for box in _panels(cv2.morphologyEx(closed, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))):
            if not any(_iou(box, b) > 0.5 for b, _, _ in comps):
                comps.append((box, c, crel))
        # A near panel fills the window the contrast is taken over, so only its rim stands out: against
        # the water instead (the score's low percentile: what the panel leaves of the view), for panels
        # too big for the window alone.
        frel = score - float(np.percentile(score, NEAR_PANEL_WATER_PCT))
        near = ((frel > max(BOARD_MIN_CONTRAST, 4.0 * cnoise)) & (score > MIN_HUE_SCORE)).astype(np.uint8)
        near_closed = cv2.morphologyEx(near, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
        for box in _panels(cv2.morphologyEx(near_closed, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))):
            bx, by, bbw, bbh = box
            cut = bx <= 0 or by <= 0 or bx + bbw >= w or by + bbh >= h  # a near board runs out of the view
            if cut and bbw * bbh >= NEAR_PANEL_MIN_SHARE * w * h:
                near_comps.append((box, c, frel))
    out = _board_detections(comps, full_gray, scale, w, f_px, board_width_m)
    # A bright patch inside a board's span (its letter's counter, a reflection) is not another board.
    out = [
        d
        for d in out
        if not any(
            o is not d and o.x0_px <= d.x0_px and d.x1_px <= o.x1_px and o.x1_px - o.x0_px > d.x1_px - d.x0_px
            for o in out
        )
    ]
    # Near panels only where the window found none: over a board it found, the big region is its water.
    for d in _board_detections(near_comps, full_gray, scale, w, f_px, board_width_m):
        if not any(d.x0_px < o.x1_px and o.x0_px < d.x1_px for o in out):
            out.append(d)
    out.sort(key=lambda d: d.x0_px)
    return out


MERGED_PANEL_ASPECT = 1.2  # wider than this over its height, a panel box may hold two boards seen overlapping


def _read_panel(
    full_gray: np.ndarray, scale: float, x: int, y: int, bw: int, bh: int
) -> tuple[int, int, str]:
    """The letter of a panel box (analysis pixels), and the box it was read in: (x, width, letter).

    A near board overlapping a farther one in view makes one box wider than a face-on board is tall.
    Its letter then does not read, and its range from that width is too short (the vehicle thought it
    was close enough and circled). Boards are square: a square the box's height, at its left or right
    end, is the nearer board; the one whose letter reads is taken."""

    def read(x0: int, w0: int) -> tuple[str, float]:
        crop = full_gray[int(y / scale) : int((y + bh) / scale), int(x0 / scale) : int((x0 + w0) / scale)]
        return read_letter(crop.astype(np.uint8)) if w0 >= 8 else ("", 0.0)

    letter, _ = read(x, bw)
    if letter or bw <= MERGED_PANEL_ASPECT * bh or bh < 8:
        return x, bw, letter
    # (Not the bar rule's "I": the cut through the other board's letter can be a bar.)
    reads = [(r, x0) for x0 in (x, x + bw - bh) if (r := read(x0, bh))[0] not in ("", "I")]
    if not reads:
        return x, bw, ""
    (best, _), x0 = max(reads, key=lambda r: r[0][1])
    return x0, bh, best


def _board_detections(
    comps: list[tuple[tuple[int, int, int, int], str, np.ndarray]],
    full_gray: np.ndarray,
    scale: float,
    w: int,
    f_px: float,
    board_width_m: float,
) -> list[Detection]:
    """Detections of panel boxes (analysis pixels): bearing, range from the apparent width, letter."""
    out: list[Detection] = []
    for (x, y, bw, bh), found_colour, rel_c in comps:
        x, bw, letter = _read_panel(full_gray, scale, x, y, bw, bh)
        th_l = math.atan((x - w / 2.0) / f_px)
        th_r = math.atan((x + bw - w / 2.0) / f_px)
        half_angle = max((th_r - th_l) / 2.0, 1e-3)
        clipped = x <= 0 or x + bw >= w
        rng = (board_width_m / 2.0) / math.tan(min(half_angle, 1.5))
        if rng > BOARD_MAX_RANGE_M:
            continue  # a far bright patch (a tank corner) rather than a board we could read
        if rng > BOARD_READ_MAX_RANGE_M:
            letter = ""
        out.append(
            Detection(
                kind="board",
                x0_px=float(x),
                x1_px=float(x + bw),
                width_px=w,
                bearing_rad=(th_l + th_r) / 2.0,
                half_angle_rad=half_angle,
                range_m=rng,
                surface_m=rng,
                contrast=float(rel_c[y : y + bh, x : x + bw].max()),
                clipped=clipped,
                occluded=False,
                letter=letter,
                colour=found_colour,
            )
        )
    return out


def _iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    ix = max(0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / max(1, a[2] * a[3] + b[2] * b[3] - inter)


PANEL_MIN_FILL = 0.75  # of a panel's outline its mask covers: a board's letter leaves less of a hole


def _panels(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Boxes of the mask's regions shaped like a panel seen in perspective: a convex quadrilateral
    (its outline simplifies to 4-6 corners, the image edge cutting one adds some; a round buoy keeps
    more) that fills its convex hull."""
    out = []
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    for cnt in contours:
        x, y, bw, bh = cv2.boundingRect(cnt)
        if bw < 5 or bh < 5 or not 0.4 <= bw / bh <= 2.2:
            continue
        area = cv2.contourArea(cnt)
        hull = cv2.contourArea(cv2.convexHull(cnt))
        if hull <= 0 or area < 0.9 * hull:
            continue
        if np.count_nonzero(mask[y : y + bh, x : x + bw]) < PANEL_MIN_FILL * area:
            continue  # a frame around something (the water around a near board), not a panel
        corners = cv2.approxPolyDP(cnt, 0.04 * cv2.arcLength(cnt, True), True)
        if 4 <= len(corners) <= 6:
            out.append((x, y, bw, bh))
    return out


GAP_MIN_CONTRAST = 8.0  # wall over open water in the (B - G) column profile, 8-bit units


@dataclasses.dataclass(frozen=True, kw_only=True)
class Gap:
    bearing_rad: float  # of the opening's centre; positive = right
    half_angle_rad: float
    range_m: float  # to the opening, from its apparent width
    wall_share: float  # share of the columns that are wall


def detect_gap(bgr: np.ndarray, cam: CameraModel = DEFAULT_CAMERA, gap_width_m: float = 1.2) -> Gap | None:
    """The widest opening in a wall across the view: walls are bluer than the open water beyond
    them ((B - G) column profile, relative to its own range, so an enhancer's colour cast does not
    matter). None when no wall with an opening is in view."""
    h0, w0 = bgr.shape[:2]
    small = cv2.resize(bgr, (80, max(8, round(h0 * 80 / w0))), interpolation=cv2.INTER_AREA).astype(
        np.float32
    )
    h, w = small.shape[:2]
    score = small[..., 0] - small[..., 1]
    prof = np.median(score[int(0.2 * h) : int(0.8 * h)], axis=0)
    lo, hi = float(np.percentile(prof, 5)), float(np.percentile(prof, 95))
    if hi - lo < GAP_MIN_CONTRAST:
        return None
    open_cols = prof < lo + 0.5 * (hi - lo)
    runs = [r for r in _runs(open_cols) if r[1] - r[0] >= 2]
    if not runs or float(np.mean(open_cols)) > 0.9:
        return None
    a, b = max(runs, key=lambda r: r[1] - r[0])
    f_px = (w / 2.0) / math.tan(math.radians(cam.hfov_deg) / 2.0)
    th_l = math.atan((a - w / 2.0) / f_px)
    th_r = math.atan((b - w / 2.0) / f_px)
    half = max((th_r - th_l) / 2.0, 1e-3)
    return Gap(
        bearing_rad=(th_l + th_r) / 2.0,
        half_angle_rad=half,
        range_m=(gap_width_m / 2.0) / math.tan(half),
        wall_share=float(1.0 - np.mean(open_cols)),
    )
