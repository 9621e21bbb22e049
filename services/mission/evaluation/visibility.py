"""Visibility, measured: the largest range at which each object kind stands out of the water.

For each object kind (pillar r 0.25 m yellow, buoy r 0.2 m orange, white 0.8 m board with a black
letter, a 1.2 m gate in a barrier of walls with one post on the axis) and turbidity,
the object is put straight ahead of the camera, on its axis, at range r (camera to the object's
near surface), in open water over a 3 m floor at the benchmark's lighting (Jerlov II, daylight
1.0, x0.35 from 18 NTU as in the benchmark's low-light cells, the vehicle's lamp on), and the
frame is rendered with services/camera/render.py twice: with the object and without it.

Contrast measure: Weber contrast C = |L_o - L_b| / L_b of the luminance (Rec. 709 weights) of
the rendered frame in linear radiance (the image-forming light the sensor integrates, after the
water's attenuation, forward scatter and backscatter veil, before auto exposure and gamma; gain
cancels in the ratio), L_o averaged over the pixels where the object is the first thing a ray
hits and L_b over the same pixels without the object, both within +-5 deg of the horizon so the
background is water, not the surface or the floor. Threshold: C >= 0.02 (the common human
threshold; about one 8-bit step at mid grey after the sensor's gamma) on at least 4 pixels at the
renderer's internal resolution. The range is the largest r on a geometric grid from 0.2 to 25 m
where the object passes, refined by bisection to 2 cm; 25 m means "at least 25 m".

The NTU -> attenuation relation of the renderer (services/camera/render.py `water_optics`):
beam attenuation c = c_water + NTU/0.85 m^-1 per RGB channel, with particle scattering b = 0.85 c_p
(Kirk: b/NTU ~ 1 m^-1 for turbid waters; single-scattering albedo 0.85 of mineral silt) and the
clear water's absorption from the Jerlov type's diffuse attenuation K_d at 650/525/450 nm. Sources:
/work/shared/reference/physics-control-vision-links.md section 3.3 (Kirk, "Light and
Photosynthesis in Aquatic Ecosystems"; the table c ~ NTU/0.85 + 0.05), which gives the
black-target sighting range 4.8/c (Davies-Colley 1988) that this measurement can be set against.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from services.camera.render import Renderer, RenderParams, water_optics
from services.mission.evaluation.generators import board, buoy, pillar, wall
from shared.scenario import Scenario, Start, Tank, Water, WorldObject

KINDS = ("pillar", "buoy", "board", "gate")
NTUS = (0.5, 2.0, 5.0, 10.0, 18.0)
WEBER_THRESHOLD = 0.02
MIN_PIXELS = 4
HORIZON_BAND_RAD = math.radians(5.0)
MAX_RANGE_M = 25.0
MIN_RANGE_M = 0.2
GRID_POINTS = 24
# The benchmark's lighting (services/mission/benchmark.py): daylight scaled down from 18 NTU.
LOW_LIGHT_FROM_NTU = 18.0
LOW_LIGHT_IRRADIANCE = 0.35
GATE_WIDTH_M = 1.2
TABLE = Path(__file__).resolve().parent / "visibility_ranges.json"
CAMERA_X_M = 0.2  # the camera sits 0.2 m ahead of the vehicle's origin (RenderParams.camera_offset_body_m)
START_DEPTH_M = 1.5


def irradiance(ntu: float) -> float:
    return LOW_LIGHT_IRRADIANCE if ntu >= LOW_LIGHT_FROM_NTU else 1.0


def _objects(kind: str, range_m: float) -> tuple[WorldObject, ...]:
    """The object of `kind` with its near surface `range_m` ahead of the camera, on the axis."""
    x = CAMERA_X_M + range_m
    if kind == "pillar":
        return (pillar("object", (x + 0.25, 0.0), "yellow", 0.25),)
    if kind == "buoy":
        return (buoy("object", (x + 0.2, 0.0), "orange", START_DEPTH_M),)
    if kind == "board":
        return (board("object", (x, 0.0), "K"),)  # facing the camera, white with a black letter
    if kind == "gate":
        # A gate in a barrier wall with its right post on the axis (a centred 1.2 m gate leaves both
        # posts outside the 80 deg view closer than 0.72 m, whatever the water).
        return (
            wall("gate_left", (x, -GATE_WIDTH_M), (x, -GATE_WIDTH_M - 12.0)),
            wall("gate_right", (x, 0.0), (x, 12.0)),
        )
    raise ValueError(f"unknown kind {kind!r} (kinds: {', '.join(KINDS)})")


def scene(kind: str, range_m: float | None, ntu: float) -> Scenario:
    """Open water over a 3 m floor; `range_m` None: the empty water (the background)."""
    return Scenario(
        name=f"visibility_{kind}",
        tank=Tank(
            x_min_m=-30.0, x_max_m=60.0, y_min_m=-40.0, y_max_m=40.0, floor_depth_m=3.0, open_water=True
        ),
        water=Water(turbidity_ntu=ntu, jerlov_type="II", surface_irradiance=irradiance(ntu)),
        start=Start(position_m=(0.0, 0.0, START_DEPTH_M)),
        objects=() if range_m is None else _objects(kind, range_m),
    )


def _params(ntu: float, noise: bool = False, seed: int = 0) -> RenderParams:
    return RenderParams(turbidity_ntu=ntu, noise=noise, seed=seed)


def _luminance(lin: np.ndarray) -> np.ndarray:
    return 0.2126 * lin[..., 0] + 0.7152 * lin[..., 1] + 0.0722 * lin[..., 2]


@lru_cache(maxsize=16)
def _background(ntu: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Luminance and range of the empty water, and the horizon band mask (internal resolution)."""
    r = Renderer(scene("pillar", None, ntu), _params(ntu))
    lin, rng = r.render_linear((0.0, 0.0, START_DEPTH_M), (0.0, 0.0, 0.0))
    # Elevation of each pixel's ray: the band keeps rows within +-5 deg of the horizon.
    rays = r.rays_cam.reshape(3, r.h, r.w)
    elevation = np.arctan2(-rays[2], rays[0])
    return _luminance(lin), rng, np.abs(elevation) <= HORIZON_BAND_RAD


def contrast(kind: str, range_m: float, ntu: float) -> tuple[float, int]:
    """(Weber contrast, pixels) of the object of `kind` at `range_m` in `ntu` water."""
    bg_lum, bg_rng, band = _background(ntu)
    r = Renderer(scene(kind, range_m, ntu), _params(ntu))
    lin, rng = r.render_linear((0.0, 0.0, START_DEPTH_M), (0.0, 0.0, 0.0))
    mask = (rng < bg_rng - 1e-3) & band
    n = int(mask.sum())
    if n == 0:
        return 0.0, 0
    lo, lb = float(_luminance(lin)[mask].mean()), float(bg_lum[mask].mean())
    return (abs(lo - lb) / lb if lb > 0 else math.inf), n


def _passes(kind: str, range_m: float, ntu: float, threshold: float) -> bool:
    c, n = contrast(kind, range_m, ntu)
    return c >= threshold and n >= MIN_PIXELS


def visibility_range_m(kind: str, ntu: float, threshold: float = WEBER_THRESHOLD) -> float:
    """The largest range (m) at which `kind` passes the contrast threshold; 0 if it never does."""
    grid = np.geomspace(MIN_RANGE_M, MAX_RANGE_M, GRID_POINTS)
    ok = [_passes(kind, float(r), ntu, threshold) for r in grid]
    if not any(ok):
        return 0.0
    last = max(i for i, v in enumerate(ok) if v)
    if last == len(grid) - 1:
        return MAX_RANGE_M
    lo, hi = float(grid[last]), float(grid[last + 1])
    while hi - lo > 0.02:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if _passes(kind, mid, ntu, threshold) else (lo, mid)
    return round(lo, 2)


def figure_name(kind: str, ntu: float) -> str:
    return f"visibility_range_m_{kind}_{ntu:g}ntu"


def measure(
    kinds: Sequence[str] = KINDS, ntus: Sequence[float] = NTUS, threshold: float = WEBER_THRESHOLD
) -> dict[str, dict[str, float]]:
    """{kind: {"<ntu>": range_m}}."""
    return {k: {f"{n:g}": visibility_range_m(k, n, threshold) for n in ntus} for k in kinds}


def black_target_m(ntu: float) -> float:
    """The reference's black-target sighting range 4.8/c, with c of the renderer's green channel."""
    return 4.8 / float(water_optics(Water(turbidity_ntu=ntu, jerlov_type="II")).c[1])


def load_table(path: Path = TABLE) -> dict[str, dict[str, float]]:
    return json.loads(path.read_text())


def range_for(kind: str, ntu: float, table: dict[str, dict[str, float]] | None = None) -> float:
    """The measured range for `kind` at `ntu`, interpolated log-log between the measured NTUs."""
    t = (table or _table())[kind if kind in KINDS else "pillar"]
    pts = sorted((float(n), float(r)) for n, r in t.items())
    if ntu <= pts[0][0]:
        return pts[0][1]
    if ntu >= pts[-1][0]:
        return pts[-1][1]
    for (n0, r0), (n1, r1) in zip(pts, pts[1:], strict=False):
        if n0 <= ntu <= n1:
            if r0 <= 0 or r1 <= 0:
                return r0 + (r1 - r0) * (ntu - n0) / (n1 - n0)
            f = (math.log(ntu) - math.log(n0)) / (math.log(n1) - math.log(n0))
            return math.exp(math.log(r0) + f * (math.log(r1) - math.log(r0)))
    return pts[-1][1]


@lru_cache(maxsize=1)
def _table() -> dict[str, dict[str, float]]:
    return load_table()


def contact_sheet(ranges: dict[str, dict[str, float]], path: Path) -> Path:
    """One tile per kind (rows) and NTU (columns): the camera frame with the object at its range."""
    rows = []
    for kind, by_ntu in ranges.items():
        tiles = []
        for key, r in by_ntu.items():
            ntu = float(key)
            at = max(MIN_RANGE_M, min(r, MAX_RANGE_M))
            p = RenderParams(turbidity_ntu=ntu, noise=True, seed=0, width=320, height=240)
            img = Renderer(scene(kind, at, ntu), p).render((0.0, 0.0, START_DEPTH_M), (0.0, 0.0, 0.0), 0)
            cv2.rectangle(img, (0, 0), (320, 22), (0, 0, 0), -1)
            label = f"{kind} {ntu:g} NTU: {r:.2f} m" + (" (cap)" if r >= MAX_RANGE_M else "")
            cv2.putText(img, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(img)
        rows.append(np.hstack(tiles))
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.vstack(rows))
    return path


def markdown(ranges: dict[str, dict[str, float]], threshold: float) -> str:
    ntus = list(next(iter(ranges.values())))
    lines = [
        "# Visibility range by object kind and turbidity (measured on rendered frames)",
        "",
        f"Weber contrast >= {threshold:g} of the object against the water behind it, on-axis, benchmark lighting",
        "(x0.35 daylight from 18 NTU), lamp on. Black-target reference 4.8/c from the renderer's c (green).",
        "",
        "| kind | " + " | ".join(f"{n} NTU" for n in ntus) + " |",
        "| --- | " + " | ".join("---" for _ in ntus) + " |",
    ]
    for kind, by in ranges.items():
        lines.append(f"| {kind} | " + " | ".join(f"{by[n]:.2f} m" for n in ntus) + " |")
    lines.append(
        "| 4.8/c (black target) | " + " | ".join(f"{black_target_m(float(n)):.2f} m" for n in ntus) + " |"
    )
    doc = __doc__ or ""
    relation = doc[doc.index("The NTU -> attenuation") :].strip()
    return "\n".join(lines) + "\n\n" + " ".join(relation.split()) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="uvla visibility", description=(__doc__ or "").split("\n\n")[0])
    p.add_argument(
        "--kinds", default=",".join(KINDS), help=f"comma-separated object kinds (default {','.join(KINDS)})"
    )
    p.add_argument(
        "--ntu", default=",".join(f"{n:g}" for n in NTUS), help="comma-separated turbidities (NTU)"
    )
    p.add_argument("--threshold", type=float, default=WEBER_THRESHOLD, help="Weber contrast threshold")
    p.add_argument(
        "--out", default="out/visibility", help="directory for table.md, ranges.json, contact_sheet.png"
    )
    p.add_argument(
        "--write-table", action="store_true", help="also update the table the perception oracle reads"
    )
    args = p.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    bad = [k for k in kinds if k not in KINDS]
    if bad:
        print(f"uvla visibility: unknown kind {bad[0]!r} (kinds: {', '.join(KINDS)})", file=sys.stderr)
        return 2
    try:
        ntus = [float(x) for x in args.ntu.split(",") if x]
    except ValueError:
        print(f"uvla visibility: --ntu takes numbers, got {args.ntu!r}", file=sys.stderr)
        return 2
    if not ntus or any(not 0 <= n <= 1000 for n in ntus) or not 0 < args.threshold < 1:
        print("uvla visibility: NTU in [0, 1000] and a threshold in (0, 1)", file=sys.stderr)
        return 2
    ranges = measure(kinds, ntus, args.threshold)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "ranges.json").write_text(json.dumps(ranges, indent=2) + "\n")
    (out / "table.md").write_text(markdown(ranges, args.threshold))
    contact_sheet(ranges, out / "contact_sheet.png")
    if args.write_table:
        TABLE.write_text(json.dumps(ranges, indent=2) + "\n")
    print((out / "table.md").read_text())
    for kind, by in ranges.items():
        for n, r in by.items():
            print(f"{figure_name(kind, float(n))} = {r:.2f} m")
    print(f"contact sheet: {out / 'contact_sheet.png'}")
    return 0
