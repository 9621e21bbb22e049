"""Colour as physics sees it: the embedded brain's named colours on rendered frames (issue 22 item 3).

Every colour of the library (red, orange, yellow, green, blue, white) on the object kinds pillar,
buoy and board (gates are not measured: the brain names no colour for an opening) is rendered by the camera renderer
(services/camera/render.py) in a tank at 0.5, 5 and 10 NTU, enhanced by the default pipeline as
the brain sees it, at a range drawn in [0.3 m, min(0.8 x the kind's visibility range, 6 m)] and a
bearing in +-30 deg, with the tank's far wall 2-6 m behind the object. The brain's own pipeline
then names it: the water class from the frame alone (`water.classify_frame`), the kind's detector
run with every colour score (the detection nearest the true bearing), and that detection's colour
against the water beside it (`vision.object_colour`: the colour adapted to the local water, named
by its nearest calibrated examples, see colour.py). An object the detector misses or whose colour
it leaves unnamed counts as wrong.

Figures: `colour_accuracy_<ntu>ntu` (share named right; targets >= 0.95 at 0.5 NTU, >= 0.85 at 5),
`colour_accuracy_<ntu>ntu_<kind>`, the same on held-out draws (`..._heldout`, seed 4, 3x the
draws: the detectors were last mended on the benchmark draws' failures), each with its Wilson 95 %
interval in bench/colour/confusion.md beside the confusion matrices.

`python -m bench.bench_colour --calibrate` measures the colour examples and the water classes
the brain uses (services/heuristic_vlm/calibration.json) on other draws (seed 1, 192 poses per
water class, kind and colour; the benchmark draws with seed 2), so the figures are measured on
poses the calibration never saw. The colour method was chosen on seed 3, the table's size and
class window on seeds 6-9; none of those draws is a figure's.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import random
import re
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TypeVar

import numpy as np

from bench.common import record
from services.camera.render import Renderer, RenderParams
from services.enhance.pipeline import DEFAULT_STAGES, PipelineParams, enhance
from services.heuristic_vlm import colour, vision, water
from services.mission.benchmark import wilson
from services.mission.evaluation import visibility
from services.mission.evaluation.generators import COLOUR_RGB, FAMILIES, board, buoy, generate, pillar, wall
from shared.scenario import Scenario, Start, Tank, Water, WorldObject

HERE = Path(__file__).resolve().parent
T = TypeVar("T")
# Gates are left out: the brain finds an opening by the wall's (B - G) profile and names no colour
# for it yet (`_object` can still draw one).
KINDS = ("pillar", "buoy", "board")
FIGURE_NTUS = (0.5, 5.0, 10.0)
LETTERS = "ABCDEFGHJKLMNPRSTUVWXYZ"
CAMERA_X_M = 0.2
DEPTH_M = 1.5
CAL_SEED, BENCH_SEED = 1, 2
# Draws no detector change was ever looked at: the detectors were last mended on BENCH_SEED's
# failures, so its figure is the one the issue names and this one says how far it carries.
HELDOUT_SEED = 4
CAL_POSES, BENCH_POSES = 192, 8  # per (class, kind, colour)
HELDOUT_POSES = 24  # the held-out figure on 3x the draws: its interval is the narrower
WATER_FRAMES = 36  # generated layouts per water class for the water classifier (x2: open and near an object)


@dataclasses.dataclass(frozen=True)
class Draw:
    kind: str
    colour: str
    ntu: float
    range_m: float  # camera to the object's near surface
    bearing_rad: float  # right positive
    behind_m: float  # the tank's far wall beyond the object
    seed: int


def _object(d: Draw, rng: random.Random) -> tuple[WorldObject, ...]:
    c, s = math.cos(d.bearing_rad), math.sin(d.bearing_rad)
    if d.kind == "pillar":
        r = rng.uniform(0.2, 0.3)
        return (pillar("object", (CAMERA_X_M + (d.range_m + r) * c, (d.range_m + r) * s), d.colour, r),)
    if d.kind == "buoy":
        dist = d.range_m + 0.2
        return (buoy("object", (CAMERA_X_M + dist * c, dist * s), d.colour, rng.uniform(1.35, 1.65)),)
    if d.kind == "board":
        letter = rng.choice(LETTERS) if d.colour == "white" else ""
        return (board("object", (CAMERA_X_M + d.range_m * c, d.range_m * s), letter, d.colour),)
    # A gate: a barrier across the view at range_m, its opening (1.0-1.6 m) beside the bearing's ray
    # so a post stands on it (a centred gate's posts leave the view when close).
    width = rng.uniform(1.0, 1.6)
    x = CAMERA_X_M + d.range_m
    y = x * math.tan(d.bearing_rad)
    side = rng.choice((-1.0, 1.0))
    a, b = (y, y + side * width) if side > 0 else (y + side * width, y)
    walls = (wall("left", (x, a), (x, a - 12.0)), wall("right", (x, b), (x, b + 12.0)))
    return tuple(dataclasses.replace(w, color_rgb=COLOUR_RGB[d.colour]) for w in walls)


def render(d: Draw) -> np.ndarray:
    """The enhanced frame of one draw (640 x 480, as the camera service sends it)."""
    rng = random.Random(d.seed)
    objs = _object(d, rng)
    far = CAMERA_X_M + d.range_m + d.behind_m
    sc = Scenario(
        name="colour",
        tank=Tank(
            x_min_m=-3.0,
            x_max_m=far,
            y_min_m=-rng.uniform(6.0, 10.0),
            y_max_m=rng.uniform(6.0, 10.0),
            floor_depth_m=3.0,
        ),
        water=Water(turbidity_ntu=d.ntu, jerlov_type="II", surface_irradiance=visibility.irradiance(d.ntu)),
        start=Start(position_m=(0.0, 0.0, DEPTH_M)),
        objects=objs,
    )
    raw = Renderer(sc, RenderParams(turbidity_ntu=d.ntu, seed=d.seed)).render(
        (0.0, 0.0, DEPTH_M), (0.0, 0.0, 0.0), d.seed
    )
    return enhance(raw, DEFAULT_STAGES, PipelineParams())


def draws(seed: int, ntus: Sequence[float], poses: int) -> list[Draw]:
    rng = random.Random(f"colour:{seed}")
    out = []
    for ntu in ntus:
        for kind in KINDS:
            vis = visibility.range_for(kind, ntu)
            for name in colour.NAMES:
                for _ in range(poses):
                    r = rng.uniform(0.3, max(0.35, min(0.8 * vis, 6.0)))
                    out.append(
                        Draw(
                            kind,
                            name,
                            ntu,
                            round(r, 3),
                            math.radians(rng.uniform(-30.0, 30.0)),
                            rng.uniform(2.0, 6.0),
                            rng.randrange(1 << 30),
                        )
                    )
    return out


def _found(d: Draw, img: np.ndarray) -> vision.Detection | None:
    """The brain's detection of the draw's object: the one nearest its true bearing among what the
    kind's detector finds with every colour score (pillars: `vision.detect`; buoys: `detect_blobs`;
    boards: `detect_boards`)."""
    if d.kind == "pillar":
        dets = [x for x in vision.detect(img, colours=vision.COLOURS).detections if x.kind == "pillar"]
    elif d.kind == "buoy":
        dets = [b for c in vision.COLOURS for b in vision.detect_blobs(img, colour=c)]
    else:
        dets = vision.detect_boards(img, colours=vision.COLOURS)
    near = [x for x in dets if abs(x.bearing_rad - d.bearing_rad) <= x.half_angle_rad + math.radians(4.0)]
    return min(near, key=lambda x: (abs(x.bearing_rad - d.bearing_rad), -x.contrast), default=None)


def read(d: Draw, img: np.ndarray, water_ntu: float) -> tuple[str, tuple[float, ...] | None]:
    """(named colour, '' when unsure, or 'missed'; the colour features) of a draw's object, as the brain
    reads it (`vision.object_features`, `colour.classify`)."""
    det = _found(d, img)
    fw = vision.object_features(img, det) if det is not None else None
    if det is None or fw is None:
        return "missed", None
    return colour.classify(fw[0], fw[1], water_ntu, d.kind).name, tuple(
        float(v) for v in colour.features(*fw)
    )


def _map(fn: Callable[[Draw], T], todo: list[Draw], workers: int) -> list[T]:
    """`fn` of every draw, in order; over `workers` processes when more than one (each draw renders
    its own frame, so the draws are independent)."""
    if workers <= 1:
        return [fn(d) for d in todo]
    with ProcessPoolExecutor(workers) as pool:
        return list(pool.map(fn, todo, chunksize=8))


def _example(d: Draw) -> tuple[float, str, str, np.ndarray] | None:
    """One colour example: the draw's features, read in its true water class (measured, not guessed)."""
    _, f = read(d, render(d), d.ntu)
    return None if f is None else (d.ntu, d.kind, d.colour, np.asarray(f))


def calibrate(path: Path = colour.CALIBRATION, workers: int = 1) -> None:
    """Measure the colour examples (per water class and kind) and the water classifier's reference
    frames; write them with the visibility ranges to calibration.json."""
    t0 = time.perf_counter()
    got = _map(_example, draws(CAL_SEED, water.WATER_CLASSES, CAL_POSES), workers)
    samples = [s for s in got if s is not None]
    data = {
        "about": "Measured by `python -m bench.bench_colour --calibrate` on rendered frames (services/camera/"
        "render.py), never read by the brain at run time except as this table.",
        "colour": colour.calibration_entry(samples),
        "water": _water_reference(),
    }
    data["water"]["visibility"] = {
        k: {f"{float(n):g}": r for n, r in by.items()} for k, by in visibility.load_table().items()
    }
    # One line per feature vector: thousands of examples stay a readable, diffable file.
    text = re.sub(
        r"\[\s+([^\[\]]*?)\s+\]",
        lambda m: "[" + re.sub(r"\s+", " ", m.group(1)) + "]",
        json.dumps(data, indent=1),
    )
    path.write_text(text + "\n")
    colour._table.cache_clear()
    water._table.cache_clear()
    print(
        f"calibration written to {path} in {time.perf_counter() - t0:.0f} s ({len(samples)} colour examples)"
    )


def _water_reference() -> dict[str, object]:
    """Features of frames from generated layouts (seeds 20000+, never the benchmark's) at every
    water class, at random poses and beside an object, enhanced and raw (enhancement can be off)."""
    rng = random.Random("water:1")
    feats: list[list[float]] = []
    classes: list[float] = []
    fams = list(FAMILIES)
    for i in range(WATER_FRAMES):
        sc = generate(fams[i % len(fams)], 20000 + i).scenario
        objs = [o for o in sc.objects if o.kind != "wall"] or list(sc.objects)
        for ntu in water.WATER_CLASSES:
            s2 = dataclasses.replace(
                sc, water=dataclasses.replace(sc.water, surface_irradiance=visibility.irradiance(ntu))
            )
            t = sc.tank
            poses = [
                (
                    rng.uniform(t.x_min_m + 0.8, t.x_max_m - 0.8),
                    rng.uniform(t.y_min_m + 0.8, t.y_max_m - 0.8),
                    rng.uniform(-math.pi, math.pi),
                )
            ]
            o = objs[rng.randrange(len(objs))]
            dist, ang = rng.uniform(0.5, 1.6), rng.uniform(-math.pi, math.pi)
            x, y = (
                o.position_m[0] + (dist + o.radius_m) * math.cos(ang),
                o.position_m[1] + (dist + o.radius_m) * math.sin(ang),
            )
            poses.append(
                (x, y, math.atan2(o.position_m[1] - y, o.position_m[0] - x) + rng.uniform(-0.4, 0.4))
            )
            r = Renderer(s2, RenderParams(turbidity_ntu=ntu, seed=i))
            for x, y, yaw in poses:
                raw = r.render((x, y, DEPTH_M), (0.0, 0.0, yaw), i)
                for img in (raw, enhance(raw, DEFAULT_STAGES, PipelineParams())):
                    feats.append([round(float(v), 4) for v in water.frame_features(img)])
                    classes.append(ntu)
    a = np.asarray(feats, np.float32)
    return {
        "features": feats,
        "classes": classes,
        "mean": [round(float(v), 4) for v in a.mean(axis=0)],
        "std": [round(float(v), 4) for v in a.std(axis=0)],
    }


def _named(d: Draw) -> tuple[float, str]:
    """(the water class the frame was named, the colour the brain named) of one draw."""
    img = render(d)
    est = water.classify_frame(img)
    return est, read(d, img, est)[0]


def measure(
    ntus: Sequence[float] = FIGURE_NTUS, poses: int = BENCH_POSES, seed: int = BENCH_SEED, workers: int = 1
) -> tuple[dict[str, tuple[float, str]], str]:
    """The figures and the confusion matrices (Markdown)."""
    conf: dict[float, Counter[tuple[str, str]]] = defaultdict(Counter)
    per_kind: dict[tuple[float, str], list[bool]] = defaultdict(list)
    water_right: dict[float, list[bool]] = defaultdict(list)
    todo = draws(seed, ntus, poses)
    for d, (est, got) in zip(todo, _map(_named, todo, workers), strict=True):
        water_right[d.ntu].append(est == d.ntu)
        conf[d.ntu][(d.colour, got or "unsure")] += 1
        per_kind[(d.ntu, d.kind)].append(got == d.colour)
    figures: dict[str, tuple[float, str]] = {}
    cols = [*colour.NAMES, "unsure", "missed"]
    lines = [
        "# Colour confusion: the embedded brain's named colours on rendered frames",
        "",
        (__doc__ or "").split("\n\n")[1].replace("\n", " "),
        "",
        "Made by `python -m bench.bench_colour` (rows: true colour; columns: what the brain named).",
        "",
    ]
    for ntu in ntus:
        c = conf[ntu]
        n = sum(c.values())
        acc = sum(v for (t, g), v in c.items() if t == g) / max(1, n)
        figures[f"colour_accuracy_{ntu:g}ntu"] = (acc, "ratio")
        for k in KINDS:
            xs = per_kind[(ntu, k)]
            figures[f"colour_accuracy_{ntu:g}ntu_{k}"] = (sum(xs) / max(1, len(xs)), "ratio")
        wr = water_right[ntu]
        lo, hi = wilson(sum(v for (t, g), v in c.items() if t == g), n)
        lines += [
            f"## {ntu:g} NTU: accuracy {acc:.3f} (n={n}, Wilson 95 % {lo:.3f}-{hi:.3f}); "
            + ", ".join(f"{k} {figures[f'colour_accuracy_{ntu:g}ntu_{k}'][0]:.2f}" for k in KINDS)
            + f"; water class named right in {sum(wr) / max(1, len(wr)):.2f} of the frames",
            "",
            "| true \\ named | " + " | ".join(cols) + " |",
            "| --- |" + " --- |" * len(cols),
        ]
        for t in colour.NAMES:
            lines.append(f"| {t} | " + " | ".join(str(c.get((t, g), 0)) for g in cols) + " |")
        lines.append("")
    return figures, "\n".join(lines) + "\n"


LOW_LIGHT = 0.35  # the benchmark's low-light daylight (services/mission/evaluation/visibility.py)
RANGE_POSES = 12  # per (kind, colour)


def range_lowlight(poses: int = RANGE_POSES) -> tuple[dict[str, tuple[float, str]], str]:
    """Ranges in low light (issue 22 item 4): pillars and buoys of every colour the brain's detectors
    score, camera to centre 0.5-2.0 m at +-25 deg, 0.5 NTU and x0.35 daylight, enhanced; the range
    of the detection nearest the true bearing, found as the policy finds it (the mission's colour),
    against the true one. p90 of |error| / true range over the detected ones; misses counted apart."""
    rng = random.Random("range:lowlight")
    errs: dict[str, list[float]] = defaultdict(list)
    missed = 0
    total = 0
    for kind in ("pillar", "buoy"):
        for name in vision.COLOURS:
            for _ in range(poses):
                centre = rng.uniform(0.5, 2.0)
                bearing = math.radians(rng.uniform(-25.0, 25.0))
                seed = rng.randrange(1 << 30)
                c, s_ = math.cos(bearing), math.sin(bearing)
                xy = (CAMERA_X_M + centre * c, centre * s_)
                obj = (
                    pillar("object", xy, name, 0.25)
                    if kind == "pillar"
                    else buoy("object", xy, name, DEPTH_M)
                )
                sc = Scenario(
                    name="range",
                    tank=Tank(
                        x_min_m=-3.0,
                        x_max_m=CAMERA_X_M + centre + rng.uniform(2.0, 6.0),
                        y_min_m=-8.0,
                        y_max_m=8.0,
                        floor_depth_m=3.0,
                    ),
                    water=Water(turbidity_ntu=0.5, jerlov_type="II", surface_irradiance=LOW_LIGHT),
                    start=Start(position_m=(0.0, 0.0, DEPTH_M)),
                    objects=(obj,),
                )
                raw = Renderer(sc, RenderParams(turbidity_ntu=0.5, seed=seed)).render(
                    (0.0, 0.0, DEPTH_M), (0.0, 0.0, 0.0), seed
                )
                img = enhance(raw, DEFAULT_STAGES, PipelineParams())
                dets = (
                    [x for x in vision.detect(img, colours=(name,)).detections if x.kind == "pillar"]
                    if kind == "pillar"
                    else vision.detect_blobs(img, colour=name)
                )
                near = [
                    x for x in dets if abs(x.bearing_rad - bearing) <= x.half_angle_rad + math.radians(4.0)
                ]
                total += 1
                if not near:
                    missed += 1
                    continue
                best = min(near, key=lambda x: abs(x.bearing_rad - bearing))
                errs[kind].append(abs(best.range_m - centre) / centre * 100.0)
    allv = [e for v in errs.values() for e in v]
    p90 = float(np.percentile(allv, 90)) if allv else float("nan")
    figures = {"range_error_pct_p90_lowlight": (p90, "%")}
    for k, v in errs.items():
        figures[f"range_error_pct_p90_lowlight_{k}"] = (float(np.percentile(v, 90)), "%")
    md = (
        f"## Ranges in low light (0.5 NTU, x{LOW_LIGHT} daylight, 0.5-2.0 m)\n\n"
        f"p90 |error| {p90:.1f} % over {len(allv)} detections of {total} objects ({missed} missed); "
        + ", ".join(
            f"{k}: p90 {np.percentile(v, 90):.1f} %, median {np.median(v):.1f} % (n={len(v)})"
            for k, v in errs.items()
        )
        + "\n"
    )
    return figures, md


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        prog="python -m bench.bench_colour", description=(__doc__ or "").split("\n\n")[0]
    )
    p.add_argument(
        "--calibrate", action="store_true", help="measure the brain's colour and water tables first"
    )
    p.add_argument("--poses", type=int, default=BENCH_POSES, help="draws per (NTU, kind, colour)")
    p.add_argument(
        "--heldout-poses",
        type=int,
        default=HELDOUT_POSES,
        help="held-out draws per (NTU, kind, colour)",
    )
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes (default: the cores)")
    args = p.parse_args(list(argv or []))  # bench.run calls main() with its own argv left alone
    if args.calibrate:
        calibrate(workers=args.workers)
    t0 = time.perf_counter()
    figures, md = measure(poses=args.poses, workers=args.workers)
    held, held_md = measure(poses=args.heldout_poses, seed=HELDOUT_SEED, workers=args.workers)
    md += (
        f"\n# Held-out draws (seed {HELDOUT_SEED}, {args.heldout_poses} per NTU, kind and colour; no detector"
        " change was made on them)\n\n"
        + ", ".join(f"{k.removeprefix('colour_accuracy_')} {v:.3f}" for k, (v, _) in held.items())
        + "\n\n"
        + held_md[held_md.index("## ") :]
    )
    figures.update({f"{k}_heldout": v for k, v in held.items()})
    range_figures, range_md = range_lowlight()
    figures.update(range_figures)
    md += "\n" + range_md
    out = HERE / "colour"
    out.mkdir(exist_ok=True)
    (out / "confusion.md").write_text(md)
    print(md)
    print(f"colour bench wall time {time.perf_counter() - t0:.0f} s (not recorded: a shared machine's)")
    record(figures)


if __name__ == "__main__":
    main(sys.argv[1:])
