"""What the rule-based model sees in one camera image: objects against the water, by shape and colour (OpenCV, no I/O).

Every object is found the same way whatever its colour: as a region whose colour (CIELAB, the
lightness at half weight since the lamp and the vignetting vary it smoothly) differs from the water
beside it, the water estimated from the frame itself with the objects masked out (a running median,
then the water on either side interpolated across what stood out). Its colour is then named by
`colour.classify` (the object's colour against that water, corrected for the water's cast), so a
red pillar and a yellow buoy are found by the same detector and named apart afterwards.

- pillars: vertical bands on the column profile (median over rows, so sensor noise does not
  matter), their edges where the band falls to a share of its contrast; range from the apparent
  angular width of a cylinder of known radius: D = r / sin(half angle);
- buoys and boards: compact regions in 2-D; a board is a filled square panel (its letter read by
  template correlation), a buoy a round blob; range from the apparent size of a known sphere or
  panel;
- walls: the opening in a barrier (`detect_gap`), and the tank's tiled walls from the spacing of
  their grout lines (`detect_tiles`);
- a surface right in front of the lens (`Scene.filled`).

Only the image and the camera's field of view are used: no scenario, no simulator state.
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
    board_width_m: float = 0.8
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
    contrast: float  # colour difference from the water (CIELAB units)
    clipped: bool  # touches the image border: the width (so the range) is a bound
    occluded: bool  # shares an edge with a nearer object
    letter: str = ""
    colour: str = ""  # the named colour, "" when not sure
    colour_conf: float = 0.0
    hue_deg: float = 0.0  # the corrected hue, for the reasoning
    chroma: tuple[float, float, float] = (0.0, 0.0, 0.0)  # colour.features: what the colour was named from

    def body_xy(self, cam: CameraModel) -> tuple[float, float]:
        """Centre in the body frame (x forward, y right), m."""
        return (
            cam.camera_ahead_m + self.range_m * math.cos(self.bearing_rad),
            self.range_m * math.sin(self.bearing_rad),
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Wall:
    """A tiled tank wall: its grout lines' spacing gives its range."""

    bearing_rad: float
    range_m: float
    span_rad: tuple[float, float]  # left and right bearing of the part seen


@dataclasses.dataclass(frozen=True, kw_only=True)
class Scene:
    detections: tuple[Detection, ...]
    width_px: int
    height_px: int
    background: float  # lightness of the water (CIELAB L)
    noise: float
    filled: bool  # a surface fills the view: something is right in front of the camera
    walls: tuple[Wall, ...] = ()
    water_ntu: float = 0.5  # the water class the colours were named for

    def pillars(self) -> list[Detection]:
        return [d for d in self.detections if d.kind == "pillar"]

    def of_kind(self, kind: str) -> list[Detection]:
        return [d for d in self.detections if d.kind == kind]


ANALYSIS_WIDTH_PX = 320
MIN_CONTRAST = 6.0  # CIELAB difference from the water below which a band is water texture
MAX_RANGE_M = 12.0
EDGE_FRACTION = 0.35  # edges where the band falls to this share of its contrast (lower: ranges err short, the safe side)
PEAKED_EDGE_FRACTION = 0.12
L_WEIGHT = 0.5  # lightness counts half: the lamp and the vignetting vary it smoothly over the view
MAX_PILLAR_WIDTH_FRAC = 0.6  # a band wider than this is a wall or a surface, not a pillar
HALO_RATIO = 3.0


def decode_image(data: bytes) -> np.ndarray | None:
    """BGR image from JPEG/PNG bytes, None if it does not decode (or is over the codec's pixel limit)."""
    try:
        return frames.decode_image(data)
    except frames.FrameError:
        return None


def _analysis(bgr: np.ndarray) -> np.ndarray:
    h0, w0 = bgr.shape[:2]
    if w0 > ANALYSIS_WIDTH_PX:
        scale = ANALYSIS_WIDTH_PX / w0
        bgr = cv2.resize(bgr, (ANALYSIS_WIDTH_PX, max(8, round(h0 * scale))), interpolation=cv2.INTER_AREA)
    return bgr


def to_lab(bgr: np.ndarray) -> np.ndarray:
    """CIELAB (L 0..100, a, b) of 8-bit BGR, float32."""
    return cv2.cvtColor(np.ascontiguousarray(bgr, np.float32) / 255.0, cv2.COLOR_BGR2Lab)


def delta_e(lab: np.ndarray, ref: np.ndarray) -> np.ndarray:
    d = lab - ref
    return np.sqrt((L_WEIGHT * d[..., 0]) ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2)


def _running_median(prof: np.ndarray, k: int) -> np.ndarray:
    """Per-channel running median of a (w, c) profile, window k (edge-padded)."""
    half = k // 2
    pad = np.pad(prof, ((half, half), (0, 0)), mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, k, axis=0)  # (w, c, k)
    return np.median(win, axis=2)


def _edge_segments(lab: np.ndarray, noise_floor: float) -> np.ndarray:
    """Columns of the profile that lie between two sharp colour edges and differ from the columns on
    both sides of them: objects, however wide (a near pillar spoils any running median)."""
    w = lab.shape[0]
    if w < 12:
        return np.zeros(w, bool)
    grad = np.zeros(w, np.float32)
    grad[2:-2] = delta_e(lab[4:], lab[:-4])
    thr = max(MIN_CONTRAST, 6.0 * noise_floor)
    peaks = [i for i in range(1, w - 1) if grad[i] >= thr and grad[i] >= grad[i - 1] and grad[i] > grad[i + 1]]
    cuts = [0, *peaks, w]
    segs = [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b - a >= 2]
    out = np.zeros(w, bool)
    means = [lab[a:b].mean(axis=0) for a, b in segs]
    for k, (a, b) in enumerate(segs):
        if b - a > MAX_PILLAR_WIDTH_FRAC * w:
            continue
        if k == 0 or k == len(segs) - 1:
            # At the border there is one side to compare with: an object cut by the edge is the narrower.
            j = 1 if k == 0 else k - 1
            if 0 <= j < len(segs) and j != k and b - a < min(segs[j][1] - segs[j][0], 0.3 * w) \
                    and float(delta_e(means[k], means[j])) > thr:
                out[a:b] = True
            continue
        near = [means[k - 1], means[k + 1]]
        if all(float(delta_e(means[k], m)) > thr for m in near):
            out[a:b] = True
    return out


def _water_profile(prof_bgr: np.ndarray, noise_floor: float) -> tuple[np.ndarray, np.ndarray]:
    """The water's colour under each column (BGR and Lab) with what stands out masked: a wide
    running median first, then the water columns on either side interpolated across each object."""
    w = prof_bgr.shape[0]
    k = max(3, int(w * 0.8) | 1)
    lab = to_lab(prof_bgr.reshape(1, w, 3)).reshape(w, 3)
    bg0 = _running_median(lab, k)
    d0 = delta_e(lab, bg0)
    obj = (d0 > max(MIN_CONTRAST * 0.7, 4.0 * noise_floor)) | _edge_segments(lab, noise_floor)
    obj = cv2.dilate(obj.astype(np.uint8).reshape(1, -1), np.ones((1, 7), np.uint8)).ravel().astype(bool)
    water = ~obj
    cols = np.arange(w, dtype=np.float32)
    if water.sum() >= max(8, int(0.1 * w)):
        bg_bgr = np.stack([np.interp(cols, cols[water], prof_bgr[water, c]) for c in range(3)], axis=1)
    else:
        bg_bgr = np.repeat(np.median(prof_bgr, axis=0, keepdims=True), w, axis=0)
    sm = max(3, (w // 16) | 1)
    bg_bgr = cv2.blur(bg_bgr.reshape(1, w, 3).astype(np.float32), (sm, 1), borderType=cv2.BORDER_REPLICATE).reshape(w, 3)
    return bg_bgr, to_lab(bg_bgr.reshape(1, w, 3)).reshape(w, 3)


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


def _focal_px(w: int, cam: CameraModel) -> float:
    return (w / 2.0) / math.tan(math.radians(cam.hfov_deg) / 2.0)


def _name(o: np.ndarray, w: np.ndarray, water_ntu: float, kind: str) -> dict[str, object]:
    """The Detection fields of an object's colour (mean `o` against the water `w` beside it)."""
    reading = colours.classify(o, w, water_ntu, kind)
    f = colours.features(o, w)
    return {"colour": reading.name, "colour_conf": reading.confidence, "hue_deg": colours.hue_deg(o, w),
            "chroma": (round(float(f[0]), 4), round(float(f[1]), 4), round(float(f[2]), 4))}


def detect(bgr: np.ndarray, cam: CameraModel = DEFAULT_CAMERA, water_ntu: float = 0.5) -> Scene:
    """Every object in view, whatever its colour: pillars, buoys and boards, each with its named
    colour for water of class `water_ntu` (the policy's estimate, `water.py`), and the tank walls."""
    bgr = _analysis(bgr)
    lab = to_lab(bgr)
    walls, grout = _tiles(bgr, cam)
    pillars, water_l, noise, filled, prof_rel = _pillars(bgr, lab, cam, water_ntu)
    # A tiled wall's grout lines are thin dark bands from floor to surface: not pillars.
    pillars = [p for p in pillars if not any(p.x0_px - 3 <= g <= p.x1_px + 3 for g in grout) or p.x1_px - p.x0_px > 12]
    compact = _compact(bgr, lab, cam, water_ntu, pillars)
    # A weak band over or beside a much stronger object is the enhancer's halo around it (its dehazing
    # and colour balance act locally and tint the water nearby the opposite way), not an object.
    def halo(p: Detection) -> bool:
        for c in (*compact, *pillars):
            if c is p:
                continue
            gap = max(c.x0_px - p.x1_px, p.x0_px - c.x1_px)
            near = gap < max(c.x1_px - c.x0_px, 20.0)
            if near and (p.contrast < 0.5 * c.contrast if gap < 0 else p.contrast < c.contrast / HALO_RATIO):
                return True
        return False

    pillars = [p for p in pillars if not halo(p)]
    dets = sorted([*pillars, *compact], key=lambda d: d.x0_px)
    h, w = bgr.shape[:2]
    return Scene(detections=tuple(dets), width_px=w, height_px=h, background=water_l, noise=noise, filled=filled,
                 walls=tuple(walls), water_ntu=water_ntu)  # fmt: skip


def _pillars(bgr: np.ndarray, lab: np.ndarray, cam: CameraModel,
             water_ntu: float) -> tuple[list[Detection], float, float, bool, np.ndarray]:  # fmt: skip
    h, w = bgr.shape[:2]
    r0, r1 = int(0.1 * h), max(int(0.9 * h), int(0.1 * h) + 1)
    prof_bgr = np.median(bgr[r0:r1:3].astype(np.float32), axis=0)  # every 3rd row: as robust, 3x faster
    prof_bgr = cv2.GaussianBlur(prof_bgr.reshape(1, w, 3), (3, 1), 0).reshape(w, 3)
    prof_lab = to_lab(prof_bgr.reshape(1, w, 3)).reshape(w, 3)
    noise = float(np.median(delta_e(prof_lab[1:], prof_lab[:-1]))) * 1.5 + 1e-3
    bg_bgr, bg_lab = _water_profile(prof_bgr, noise)
    rel = delta_e(prof_lab, bg_lab)
    thresh = max(MIN_CONTRAST, 6.0 * noise, 0.12 * float(rel.max()))
    f_px = _focal_px(w, cam)
    chroma = float(np.median(np.hypot(prof_lab[:, 1], prof_lab[:, 2])))
    lightness = float(np.median(prof_lab[:, 0]))
    # A coloured or lit surface filling the view: no water left to compare with.
    filled = bool(float(rel.max()) < MIN_CONTRAST * 2.0 and chroma > 30.0 and lightness > 35.0)

    pieces: list[tuple[int, int]] = []
    for a, b in _runs(rel > thresh):
        pieces.extend(_split_run(rel, a, b, 0.0, max(3.0, 4.0 * noise)))
    pieces.sort()
    dets: list[Detection] = []
    for i, (a, b) in enumerate(pieces):
        seg = rel[a:b]
        contrast = float(seg.max())
        if contrast < MIN_CONTRAST or b - a < 3:
            continue  # a band of one or two columns is noise or a wall seam
        left, right, lo, hi = _edges(rel, a, b, w, EDGE_FRACTION * contrast)
        l2, r2, lo2, hi2 = _edges(rel, a, b, w, PEAKED_EDGE_FRACTION * contrast)
        if (r2 - l2) > 1.4 * (right - left):
            # A peaked band (the lamp's hot spot on a near pillar in murky water): its flanks are
            # the pillar's edges; taking the narrow lit part would put the pillar farther than it is.
            left, right, lo, hi = l2, r2, lo2, hi2
        clipped = left <= 0.5 or right >= w - 0.5
        if right - left > MAX_PILLAR_WIDTH_FRAC * w:
            continue  # a wall or a surface across the view, not a pillar
        mid = (lo + hi) // 2
        cols = slice(max(lo, mid - 1), min(hi + 1, mid + 2))
        # Row by row against the water beside it at the same height (the water is not the same colour
        # from the surface down to the floor): a pillar differs at every row, a buoy or a board only at its own.
        side = _side_columns(rel, thresh, int(math.floor(left)), int(math.ceil(right)), w)
        beside = np.median(lab[:, side], axis=1) if side else np.repeat(bg_lab[mid][None], h, axis=0)
        column = delta_e(np.median(lab[:, cols], axis=1), beside)
        on = column > max(EDGE_FRACTION * contrast, MIN_CONTRAST)
        if float(np.mean(on[r0:r1])) < 0.5:
            continue  # not a vertical band from floor to surface: a buoy or a board (found in 2-D)
        touching = (i > 0 and pieces[i - 1][1] >= a) or (i + 1 < len(pieces) and pieces[i + 1][0] <= b)
        th_l = math.atan((left - w / 2.0) / f_px)
        th_r = math.atan((right - w / 2.0) / f_px)
        half_angle = max((th_r - th_l) / 2.0, 1e-3)
        rng = cam.pillar_radius_m / math.sin(min(half_angle, 1.5))
        if rng > MAX_RANGE_M:
            continue  # too thin to be an object of the known size at any range we can see through
        o, wat = _band_colours(bgr, rel, thresh, on, int(math.floor(left)), int(math.ceil(right)), lo, hi, bg_bgr)
        dets.append(Detection(kind="pillar", x0_px=left, x1_px=right, width_px=w, bearing_rad=(th_l + th_r) / 2.0,
                              half_angle_rad=half_angle, range_m=rng, surface_m=max(rng - cam.pillar_radius_m, 0.0),
                              contrast=contrast, clipped=clipped, occluded=touching,
                              **_name(o, wat, water_ntu, "pillar")))  # type: ignore[arg-type]  # fmt: skip
    # A weak band that shares an edge with a much stronger one is the enhancer's halo beside it
    # (its dehazing and colour balance act locally), not an object.
    dets = [d for d in dets if not any(o is not d and o.contrast > HALO_RATIO * d.contrast
                                       and min(abs(o.x1_px - d.x0_px), abs(o.x0_px - d.x1_px)) < 3 for o in dets)]
    # A band that shares an edge with a nearer band is the occluded one.
    out: list[Detection] = []
    for d in dets:
        if d.occluded:
            nearer = any(o is not d and o.range_m < d.range_m and min(abs(o.x1_px - d.x0_px), abs(o.x0_px - d.x1_px)) < 3
                         for o in dets)  # fmt: skip
            d = dataclasses.replace(d, occluded=nearer)
        out.append(d)
    return out, float(np.median(bg_lab[:, 0])), noise, filled, rel


def _side_columns(rel: np.ndarray, thresh: float, x0: int, x1: int, w: int) -> list[int]:
    """Water columns just left and right of a band (none that belong to another object)."""
    return [c for c in (*range(x0 - 8, x0 - 2), *range(x1 + 2, x1 + 8)) if 0 <= c < w and rel[c] < thresh]


def _band_colours(bgr: np.ndarray, rel: np.ndarray, thresh: float, rows: np.ndarray, x0: int, x1: int, lo: int,
                  hi: int, bg_bgr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Mean colour of a band's core (the middle half of its columns, at the rows that stand out) and of
    the water beside it at the same rows, a little away from its edges (the blur and the enhancer's
    halo sit right at them)."""
    h, w = bgr.shape[:2]
    rows = rows if rows.any() else np.ones(h, bool)
    q = max(0, (hi - lo) // 4)
    core = bgr[rows, max(lo + q, 0) : max(hi + 1 - q, lo + q + 1)].reshape(-1, 3).astype(np.float32)
    gap = max(4, (x1 - x0) // 4)
    side = [c for c in (*range(x0 - gap - 10, x0 - gap), *range(x1 + gap, x1 + gap + 10)) if 0 <= c < w and rel[c] < thresh]
    if side:
        water = bgr[rows][:, side].reshape(-1, 3).astype(np.float32).mean(axis=0)
    else:
        water = bg_bgr[max(lo, 0) : hi + 1].mean(axis=0)
    return core.mean(axis=0), water


def _blob_colours(bgr: np.ndarray, de: np.ndarray, thr: float, x: int, y: int, bw: int, bh: int,
                  comp: np.ndarray, contrast: float, water: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Mean colour of a compact object's most distinct pixels (a board's dark letter left out) and of
    the water in a ring around it (not another object)."""
    h, w = bgr.shape[:2]
    box = bgr[y : y + bh, x : x + bw].astype(np.float32)
    strong = comp & (de[y : y + bh, x : x + bw] >= 0.5 * contrast)
    o = box[strong].mean(axis=0) if strong.sum() >= 3 else box[comp].mean(axis=0)
    pad = max(4, min(bw, bh) // 2)
    y0, y1, x0, x1 = max(0, y - pad), min(h, y + bh + pad), max(0, x - pad), min(w, x + bw + pad)
    ring = np.ones((y1 - y0, x1 - x0), bool)
    ring[y - y0 : y - y0 + bh, x - x0 : x - x0 + bw] = False
    ring &= de[y0:y1, x0:x1] < thr
    if ring.sum() >= 8:
        return o, bgr[y0:y1, x0:x1][ring].astype(np.float32).mean(axis=0)
    return o, water[y : y + bh, x : x + bw][comp].mean(axis=0)


BLOB_MIN_CONTRAST = 7.0  # CIELAB difference from the local water
BLOB_MAX_HEIGHT_FRAC = 0.55  # taller than this is a pillar, not a buoy or a board
BOARD_FILL = 0.86  # a panel fills its bounding box; a sphere ~0.79 of it
BOARD_MAX_RANGE_M = 9.0
BOARD_READ_MAX_RANGE_M = 4.0  # a letter read from farther is a guess


def _local_water(bgr: np.ndarray) -> np.ndarray:
    """The water's colour at every pixel with compact objects left out: a median, then a blur of
    the pixels that did not stand out from it (at a quarter of the resolution)."""
    h, w = bgr.shape[:2]
    q = cv2.resize(bgr, (max(8, w // 4), max(8, h // 4)), interpolation=cv2.INTER_AREA)
    k = max(5, (min(q.shape[:2]) // 2) | 1)
    med = cv2.medianBlur(q, k)
    de = delta_e(to_lab(q), to_lab(med))
    noise = float(np.median(de)) * 1.5 + 1e-3
    keep = (de < max(BLOB_MIN_CONTRAST * 0.7, 3.0 * noise)).astype(np.float32)
    keep = cv2.erode(keep, np.ones((3, 3), np.uint8))
    kb = max(3, (q.shape[1] // 3) | 1)
    num = cv2.blur(q.astype(np.float32) * keep[..., None], (kb, kb), borderType=cv2.BORDER_REFLECT)
    den = cv2.blur(keep, (kb, kb), borderType=cv2.BORDER_REFLECT)[..., None]
    bg = np.where(den > 0.05, num / np.maximum(den, 1e-6), med.astype(np.float32))
    return cv2.resize(bg, (w, h), interpolation=cv2.INTER_LINEAR)


def _filled(mask: np.ndarray) -> np.ndarray:
    """The mask with its holes filled (a board's letter, a buoy's specular spot): outer contours drawn solid."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = np.zeros(mask.shape, np.uint8)
    cv2.drawContours(out, contours, -1, 1, thickness=cv2.FILLED)
    return out.astype(bool)


def _compact(bgr: np.ndarray, lab: np.ndarray, cam: CameraModel, water_ntu: float,
             pillars: list[Detection]) -> list[Detection]:  # fmt: skip
    """Buoys and boards: compact regions that stand out from the local water."""
    h, w = bgr.shape[:2]
    water = _local_water(bgr)
    # Sensor noise (raised by the enhancer's gains) averaged out first: objects span many pixels.
    de = delta_e(cv2.GaussianBlur(lab, (5, 5), 0), to_lab(water))
    noise = float(np.median(de)) * 1.5 + 1e-3
    thr = max(BLOB_MIN_CONTRAST * 0.6, 3.0 * noise)
    mask = (de > thr).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))  # a board's dark letter
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    f_px = _focal_px(w, cam)
    gray_full = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    out: list[Detection] = []
    for i in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[i])
        if area < 5 or bh > BLOB_MAX_HEIGHT_FRAC * h or bw > 0.6 * w or not 0.4 <= bw / max(bh, 1) <= 2.5:
            continue
        if (y <= 0 or y + bh >= h) and bh < 0.3 * h:
            continue  # a sliver of the surface or the floor at the border
        if any(min(x + bw, d.x1_px) - max(x, d.x0_px) > 0.6 * bw for d in pillars):
            continue  # part of a pillar already found on the column profile
        comp = labels[y : y + bh, x : x + bw] == i
        contrast = float(de[y : y + bh, x : x + bw][comp].max())
        if contrast < max(BLOB_MIN_CONTRAST, 5.0 * noise):
            continue
        # Its size where it stands out by a share of its own contrast (the low threshold that found it
        # also takes in the blur's skirt and the enhancer's halo, which would read as nearer).
        core = comp & (de[y : y + bh, x : x + bw] >= EDGE_FRACTION * contrast)
        ys, xs = np.nonzero(core)
        if ys.size < 4:
            continue
        x, y, bw, bh = x + int(xs.min()), y + int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1
        comp = core[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
        comp = _filled(cv2.morphologyEx(comp.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)))
        if not 0.4 <= bw / max(bh, 1) <= 2.5:
            continue
        fill = float(comp.mean())
        if fill < 0.5:
            continue  # a ragged patch (the floor's grid, the surface's glitter), not an object
        kind: Kind = "board" if (fill >= BOARD_FILL and min(bw, bh) >= 6) else "buoy"
        letter = ""
        if kind == "board" and bw >= 8:
            letter, _ = read_letter(gray_full[y : y + bh, x : x + bw])
        elif min(bw, bh) >= 12:
            # A panel seen at a slant fills less of its box: a readable letter still makes it a board.
            letter, score = read_letter(gray_full[y : y + bh, x : x + bw])
            if letter and score > 0.7:
                kind = "board"
            else:
                letter = ""
        left, right = float(x), float(x + bw)
        if bw < 10:
            left, right = left - 0.5, right + 0.5  # a small blob's threshold cuts the blur's skirt
        th_l = math.atan((left - w / 2.0) / f_px)
        th_r = math.atan((right - w / 2.0) / f_px)
        half_angle = max((th_r - th_l) / 2.0, 1e-3)
        if kind == "board":
            rng = (cam.board_width_m / 2.0) / math.tan(min(half_angle, 1.5))
            surface = rng
            if rng > BOARD_MAX_RANGE_M:
                continue
            if rng > BOARD_READ_MAX_RANGE_M:
                letter = ""
        else:
            rng = cam.buoy_radius_m / math.sin(min(half_angle, 1.5))
            surface = max(rng - cam.buoy_radius_m, 0.0)
            if rng > MAX_RANGE_M:
                continue
        o, wat = _blob_colours(bgr, de, thr, x, y, bw, bh, comp, contrast, water)
        out.append(Detection(kind=kind, x0_px=left, x1_px=right, width_px=w, bearing_rad=(th_l + th_r) / 2.0,
                             half_angle_rad=half_angle, range_m=rng, surface_m=surface, contrast=contrast,
                             clipped=x <= 0 or x + bw >= w or y <= 0 or y + bh >= h, occluded=False, letter=letter,
                             **_name(o, wat, water_ntu, kind)))  # type: ignore[arg-type]  # fmt: skip
    # A patch inside a bigger one's span (a board's letter, a reflection) is not another object.
    out = [d for d in out if not any(o is not d and o.x0_px <= d.x0_px and d.x1_px <= o.x1_px
                                     and o.x1_px - o.x0_px > d.x1_px - d.x0_px for o in out)]  # fmt: skip
    return out


def describe(det: Detection) -> str:
    side = "ahead" if abs(det.bearing_rad) < math.radians(4) else ("right" if det.bearing_rad > 0 else "left")
    ang = abs(math.degrees(det.bearing_rad))
    where = "straight ahead" if side == "ahead" else f"{ang:.0f} deg {side}"
    extra = " (cut by the image edge)" if det.clipped else (" (partly hidden)" if det.occluded else "")
    name = f"{det.colour} {det.kind}" if det.colour else f"{det.kind} of unsure colour"
    article = "an" if name[0] in "aeiou" else "a"
    return f"{article} {name} {where}, about {det.surface_m:.1f} m away{extra}"


TILE_M = 0.5  # the tank's wall tiles (the renderer's pool tiles)


def detect_tiles(bgr: np.ndarray, cam: CameraModel = DEFAULT_CAMERA) -> list[Wall]:
    """A tiled wall ahead: vertical grout lines (dark, thin, evenly spaced) across the middle rows;
    their spacing s (px) puts the wall at f * TILE_M / s."""
    return _tiles(_analysis(bgr), cam)[0]


def _tiles(bgr: np.ndarray, cam: CameraModel) -> tuple[list[Wall], list[int]]:
    """(the wall, the columns of its grout lines)."""
    h, w = bgr.shape[:2]
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    band = gray[int(0.4 * h) : int(0.6 * h)]
    prof = np.median(band, axis=0)
    hp = prof - cv2.blur(prof.reshape(1, -1), (9, 1), borderType=cv2.BORDER_REPLICATE).ravel()
    noise = float(np.median(np.abs(np.diff(prof)))) * 1.5 + 0.3
    dips = [i for i in range(2, w - 2) if hp[i] < -max(3.0 * noise, 2.0) and hp[i] <= hp[i - 1] and hp[i] <= hp[i + 1]]
    if len(dips) < 3:
        return [], []
    gaps = np.diff(dips)
    keep = gaps >= 4
    if keep.sum() < 2:
        return [], []
    med = float(np.median(gaps[keep]))
    regular = np.abs(gaps - med) < 0.25 * med
    if regular.sum() < 2:
        return [], []
    # The dips that belong to the regular run of lines.
    lines = sorted({dips[k] for k in np.flatnonzero(regular)} | {dips[k + 1] for k in np.flatnonzero(regular)})
    f_px = _focal_px(w, cam)
    # A wall seen at a slant shows its vertical lines closer together (that spacing reads long); its
    # horizontal lines' spacing gives the depth along the camera axis whatever the slant: use those
    # (rows between the middle two vertical lines) when they show, else the vertical lines'.
    mid = len(lines) // 2
    a, b = lines[max(mid - 1, 0)] + 2, lines[mid] - 1
    rng = math.inf  # a wall shows both sets of lines; vertical ones alone are pillars' edges or the floor's grid
    if b - a >= 3:
        rows = np.median(gray[:, a:b], axis=1)
        hp_r = rows - cv2.blur(rows.reshape(-1, 1), (1, 9), borderType=cv2.BORDER_REPLICATE).ravel()
        n_r = float(np.median(np.abs(np.diff(rows)))) * 1.5 + 0.3
        rdips = [i for i in range(2, h - 2) if hp_r[i] < -max(3.0 * n_r, 2.0) and hp_r[i] <= hp_r[i - 1] and hp_r[i] <= hp_r[i + 1]]
        rg = np.diff(rdips)
        rg = rg[rg >= 4]
        if rg.size >= 2:
            rmed = float(np.median(rg))
            if (np.abs(rg - rmed) < 0.2 * rmed).sum() >= 2:
                bearing = math.atan(((a + b) / 2.0 - w / 2.0) / f_px)
                rng = f_px * TILE_M / rmed / max(math.cos(bearing), 0.3)
    if not math.isfinite(rng):
        return [], []
    th_l = math.atan((lines[0] - med / 2 - w / 2.0) / f_px)
    th_r = math.atan((lines[-1] + med / 2 - w / 2.0) / f_px)
    return [Wall(bearing_rad=(th_l + th_r) / 2.0, range_m=rng, span_rad=(th_l, th_r))], lines


LETTERS = "ABCDEFGHIJKLMNOPQRSTUVWXYZ"
_GLYPH_PX = 24


def _glyph(binary: np.ndarray) -> np.ndarray | None:
    """The ink's bounding box of a 0/1 image, resized to a fixed square (float32, zero mean)."""
    ys, xs = np.nonzero(binary)
    if ys.size < 4:
        return None
    crop = binary[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1].astype(np.float32)
    g = cv2.resize(crop, (_GLYPH_PX, _GLYPH_PX), interpolation=cv2.INTER_AREA)
    g -= float(g.mean())
    n = float(np.linalg.norm(g))
    return g / n if n > 1e-6 else None


def _templates() -> dict[str, np.ndarray]:
    """A..Z as a board shows them: dark FONT_HERSHEY_SIMPLEX strokes on a light square."""
    out = {}
    for ch in LETTERS:
        img = np.zeros((96, 96), np.uint8)
        (lw, lh), _ = cv2.getTextSize(ch, cv2.FONT_HERSHEY_SIMPLEX, 2.688, 8)
        cv2.putText(img, ch, ((96 - lw) // 2, (96 + lh) // 2), cv2.FONT_HERSHEY_SIMPLEX, 2.688, 255, 8, cv2.LINE_AA)
        g = _glyph(img > 127)
        if g is not None:
            out[ch] = g
    return out


_TEMPLATES = _templates()
MIN_LETTER_SCORE = 0.55  # correlation with the best template
MIN_LETTER_MARGIN = 0.05  # over the second best: an ambiguous read is no read


def read_letter(board_gray: np.ndarray) -> tuple[str, float]:
    """The letter on a board's face (grey crop), by correlation with the templates; ('', score) if unsure."""
    if board_gray.size == 0 or min(board_gray.shape) < 8:
        return "", 0.0
    g = cv2.resize(board_gray, (max(48, board_gray.shape[1]), max(48, board_gray.shape[0])), interpolation=cv2.INTER_CUBIC)
    h, w = g.shape
    inner = g[int(0.08 * h) : int(0.92 * h), int(0.08 * w) : int(0.92 * w)]
    _, ink = cv2.threshold(inner, 0, 1, cv2.THRESH_BINARY_INV + cv2.THRESH_OTSU)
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



GAP_MIN_CONTRAST = 8.0  # wall over open water in the (B - G) column profile, 8-bit units


@dataclasses.dataclass(frozen=True, kw_only=True)
class Gap:
    bearing_rad: float  # of the opening's centre; positive = right
    half_angle_rad: float
    range_m: float  # to the opening, from its apparent width
    wall_share: float  # share of the columns that are wall
    colour: str = ""  # of the wall around the opening
    chroma: tuple[float, float, float] = (0.0, 0.0, 0.0)


def _two_means(prof: np.ndarray) -> np.ndarray | None:
    """Columns split into two colour groups (CIELAB), as a boolean array; None if they are alike."""
    de_far = delta_e(prof, prof[int(np.argmax(delta_e(prof, np.median(prof, axis=0))))])
    lab = de_far > 0.5 * float(de_far.max())
    for _ in range(6):
        if lab.all() or not lab.any():
            return None
        c1, c0 = prof[lab].mean(axis=0), prof[~lab].mean(axis=0)
        new = delta_e(prof, c1) < delta_e(prof, c0)
        if np.array_equal(new, lab):
            break
        lab = new
    if lab.all() or not lab.any() or float(delta_e(prof[lab].mean(axis=0), prof[~lab].mean(axis=0))) < GAP_MIN_CONTRAST:
        return None
    return lab


def detect_gap(bgr: np.ndarray, cam: CameraModel = DEFAULT_CAMERA, gap_width_m: float = 1.2,
               water_ntu: float = 0.5) -> Gap | None:  # fmt: skip
    """The widest opening in a wall across the view. Walls of the library's blue are bluer than
    the open water beyond them ((B - G) column profile, relative to its own range, so an enhancer's
    colour cast does not matter); walls of another colour are the columns of the other colour group
    (two-means over the CIELAB column profile), the opening the group's run between two walls.
    None when no wall with an opening is in view."""
    h0, w0 = bgr.shape[:2]
    small8 = cv2.resize(bgr, (80, max(8, round(h0 * 80 / w0))), interpolation=cv2.INTER_AREA)
    small = small8.astype(np.float32)
    h, w = small.shape[:2]
    rows = slice(int(0.2 * h), int(0.8 * h))
    score = small[..., 0] - small[..., 1]
    prof = np.median(score[rows], axis=0)
    lo, hi = float(np.percentile(prof, 5)), float(np.percentile(prof, 95))
    if hi - lo >= GAP_MIN_CONTRAST:
        open_cols = prof < lo + 0.5 * (hi - lo)
    else:
        groups = _two_means(np.median(to_lab(small8)[rows], axis=0))
        if groups is None:
            return None
        # The opening is the group with a run bounded by the other group on both sides.
        best: np.ndarray | None = None
        for cand in (groups, ~groups):
            inner = [r for r in _runs(cand) if r[0] > 0 and r[1] < w and r[1] - r[0] >= 2]
            if inner and (best is None or float(cand.mean()) < float(best.mean())):
                best = cand
        if best is None:
            return None
        open_cols = best
    runs = [r for r in _runs(open_cols) if r[1] - r[0] >= 2]
    if not runs or float(np.mean(open_cols)) > 0.9:
        return None
    # An opening has wall on both sides; open water at the edge of the view may be the barrier's end.
    inner = [r for r in runs if r[0] > 0 and r[1] < w]
    a, b = max(inner or runs, key=lambda r: r[1] - r[0])
    f_px = (w / 2.0) / math.tan(math.radians(cam.hfov_deg) / 2.0)
    th_l = math.atan((a - w / 2.0) / f_px)
    th_r = math.atan((b - w / 2.0) / f_px)
    half = max((th_r - th_l) / 2.0, 1e-3)
    wall_px = small[rows][:, ~open_cols].reshape(-1, 3)
    open_px = small[rows, a:b].reshape(-1, 3)
    named = _name(wall_px.mean(axis=0), open_px.mean(axis=0), water_ntu, "gate")
    return Gap(bearing_rad=(th_l + th_r) / 2.0, half_angle_rad=half, range_m=(gap_width_m / 2.0) / math.tan(half),
               wall_share=float(1.0 - np.mean(open_cols)), colour=str(named["colour"]),
               chroma=named["chroma"])  # type: ignore[arg-type]  # fmt: skip
