"""Raw vs enhanced frames at 0.5 / 5 / 10 / 18 NTU: a PNG grid, plus the evaluation the bench and tests use.

    .venv/bin/python -m tools.enhance_compare --out out/enhance_compare.png

Frames come from a clean synthetic scene (sand floor, open water, one yellow pillar) degraded with the
image-formation model I = J t + B (1 - t), t = exp(-c d) per channel, c from NTU as in
shared/reference/physics-control-vision-links.md section 3.3 (c ~ NTU/0.85 + water, per channel),
plus sensor noise and a JPEG round trip (frames travel as JPEG), and frames rendered by the camera
service's renderer (services/camera/render.py, `--source camera|synthetic|both`).

The pillar detector here is deliberately simple and lives outside the service: HSV yellow mask
(fixed thresholds, the same for raw and enhanced frames) and the widest run of columns whose mask
coverage exceeds a fraction of the image height. A detection counts when the run's centre lies on the
true pillar.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from services.enhance import metrics
from services.enhance.pipeline import DEFAULT_STAGES, PipelineParams, enhance, pipeline_name

NTU_LEVELS = (0.5, 5.0, 10.0, 18.0)
WATER_C_BGR = (0.03, 0.05, 0.40)  # pure-water beam attenuation (m^-1) at ~450/525/650 nm: red is absorbed
VEIL_BGR = (0.50, 0.52, 0.22)  # background light B_inf (greenish water)
PILLAR_BGR = (0.08, 0.78, 0.88)  # yellow
PILLAR_RADIUS_M = 0.25
FOCAL_PX_640 = 320.0  # 90 degree horizontal field of view at 640 px
CAMERA_HEIGHT_M = 1.0  # above the floor
# Pillar ranges of the evaluation set (m) and lateral positions (fraction of the width).
EVAL_RANGES_M = (0.08, 0.12, 0.18, 0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.5)
EVAL_COLUMNS = (0.3, 0.62)
MAX_PILLAR_WIDTH_PX = 220  # the apparent width is capped so a very close pillar still leaves background


def beam_c_bgr(ntu: float) -> np.ndarray:
    """Per-channel beam attenuation (m^-1): turbidity scattering (b/NTU ~ 1, albedo ~0.85) + water."""
    return np.array([ntu / 0.85 + w for w in WATER_C_BGR], dtype=np.float32)


def visibility_m(ntu: float) -> float:
    """Black-target sighting range 4.8/c (Davies-Colley 1988) with the green channel's c."""
    return 4.8 / float(beam_c_bgr(ntu)[1])


@dataclasses.dataclass(frozen=True)
class Truth:
    ntu: float
    range_m: float
    x0_px: int  # pillar columns [x0, x1), -1 if no pillar
    x1_px: int


def clean_scene(
    width: int, height: int, pillar_range_m: float | None, pillar_col: float, seed: int = 7
) -> tuple[np.ndarray, np.ndarray, Truth]:
    """J (float32 BGR in [0,1]) and range d (m) of a sand floor, open water and one yellow pillar."""
    rng = np.random.default_rng(seed)
    f = FOCAL_PX_640 * width / 640.0
    horizon = int(0.45 * height)
    rows = np.arange(height, dtype=np.float32)[:, None]
    d_floor = np.where(rows > horizon, CAMERA_HEIGHT_M * f / np.maximum(rows - horizon, 1e-3), 50.0)
    d = np.broadcast_to(np.minimum(d_floor, 50.0), (height, width)).astype(np.float32).copy()
    texture = cv2.GaussianBlur(rng.normal(0.0, 1.0, (height, width)).astype(np.float32), (0, 0), 3.0)
    texture = 0.08 * texture / max(float(np.abs(texture).max()), 1e-6)
    sand = np.array((0.45, 0.58, 0.66), dtype=np.float32)
    j = np.empty((height, width, 3), dtype=np.float32)
    j[:] = sand
    j += texture[:, :, None]
    x0 = x1 = -1
    if pillar_range_m is not None:
        w_px = int(min(MAX_PILLAR_WIDTH_PX * width / 640.0, 2 * PILLAR_RADIUS_M * f / pillar_range_m))
        w_px = max(w_px, 4)
        xc = int(pillar_col * width)
        x0, x1 = max(0, xc - w_px // 2), min(width, xc + w_px // 2)
        base = horizon + CAMERA_HEIGHT_M * f / pillar_range_m
        top_rows = slice(0, int(min(height, base)))
        u = (np.arange(x0, x1, dtype=np.float32) - (x0 + x1) / 2.0) / max((x1 - x0) / 2.0, 1.0)
        shade = 0.55 + 0.45 * np.sqrt(np.clip(1.0 - u * u, 0.0, 1.0))  # a lit cylinder
        j[top_rows, x0:x1] = np.array(PILLAR_BGR, dtype=np.float32)[None, None, :] * shade[None, :, None]
        d[top_rows, x0:x1] = pillar_range_m
    truth = Truth(0.0, pillar_range_m or -1.0, x0, x1)
    return np.clip(j, 0.0, 1.0), d, truth


def degrade(j: np.ndarray, d: np.ndarray, ntu: float, seed: int = 11, noise_dn: float = 2.0) -> np.ndarray:
    """I = J t + B (1 - t) with t = exp(-c d) per channel, then noise and 8-bit quantisation."""
    c = beam_c_bgr(ntu)
    t = np.exp(-d[:, :, None] * c[None, None, :])
    veil = np.array(VEIL_BGR, dtype=np.float32)[None, None, :]
    img = j * t + veil * (1.0 - t)
    noise = np.random.default_rng(seed).normal(0.0, noise_dn / 255.0, img.shape).astype(np.float32)
    return np.clip((img + noise) * 255.0 + 0.5, 0, 255).astype(np.uint8)


def jpeg_roundtrip(bgr: np.ndarray, quality: int = 90) -> np.ndarray:
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    out = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
    if out is None:
        raise RuntimeError("JPEG round trip failed")
    return np.asarray(out)


def synthetic_frame(
    ntu: float, range_m: float | None, col: float, width: int = 640, height: int = 480
) -> tuple[np.ndarray, Truth]:
    j, d, truth = clean_scene(width, height, range_m, col)
    frame = jpeg_roundtrip(degrade(j, d, ntu))
    return frame, dataclasses.replace(truth, ntu=ntu)


def eval_frames(ntu: float, width: int = 640, height: int = 480) -> Iterator[tuple[np.ndarray, Truth]]:
    """The evaluation set at one turbidity: every range x column with a pillar, and two without."""
    for r in EVAL_RANGES_M:
        for col in EVAL_COLUMNS:
            yield synthetic_frame(ntu, r, col, width, height)
    for col in EVAL_COLUMNS:
        yield synthetic_frame(ntu, None, col, width, height)


CAMERA_RANGES_M = (0.1, 0.2, 0.3, 0.45, 0.65, 0.9, 1.2, 1.5)  # camera to pillar surface
CAMERA_LATERAL_M = (-0.3, 0.25)  # pillar offset across the view


def camera_frames(ntu: float, width: int = 640, height: int = 480) -> Iterator[tuple[np.ndarray, Truth]]:
    """Case-study frames from the camera service's renderer, looking north at the far pillar.

    Camera positions keep the middle pillar behind the camera; two frames look east at open water
    (no pillar in view) for false detections.
    """
    from services.camera.render import RenderParams, project_point, render_view
    from shared.scenario import load_scenario

    sc = load_scenario("case_study")
    pillar = max((o for o in sc.objects if o.kind == "pillar"), key=lambda o: o.position_m[0])
    params = RenderParams(width=width, height=height, turbidity_ntu=ntu, seed=1)
    px, py = pillar.position_m
    depth = sc.start.position_m[2]
    cam_ahead = params.camera_offset_body_m[0]
    seq = 0
    for r in CAMERA_RANGES_M:
        for lateral in CAMERA_LATERAL_M:
            seq += 1
            pos = (px - pillar.radius_m - r - cam_ahead, py - lateral, depth)
            img = render_view(sc, pos, (0.0, 0.0, 0.0), params, seq=seq)
            uv = project_point((px, py, depth), pos, (0.0, 0.0, 0.0), params)
            half = params.focal_px * pillar.radius_m / (r + pillar.radius_m)
            x0, x1 = (-1, -1) if uv is None else (int(uv[0] - half), int(uv[0] + half))
            yield img, Truth(ntu, r, max(x0, 0) if uv is not None else -1, min(x1, width))
    for k in range(2):
        seq += 1
        pos = (px - 1.0 - 0.5 * k, py + 0.3, depth)
        yield render_view(sc, pos, (0.0, 0.0, math.pi / 2), params, seq=seq), Truth(ntu, -1.0, -1, -1)


def detect_pillar(
    bgr: np.ndarray, min_cover: float = 0.35, min_width_px: int = 4, max_width_frac: float = 0.7
) -> float | None:
    """Centre column (px) of the widest yellow column blob, or None.

    A run wider than `max_width_frac` of the frame is a tinted veil or lamp glow, not a pillar: ignored.
    """
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, (15, 90, 70), (40, 255, 255))
    cover = mask.mean(axis=0) / 255.0
    cols = cover >= min_cover
    best: tuple[int, int] | None = None
    start = -1
    for x, on in enumerate([*cols.tolist(), False]):
        if on and start < 0:
            start = x
        elif not on and start >= 0:
            wide_ok = min_width_px <= x - start <= max_width_frac * len(cols)
            if wide_ok and (best is None or x - start > best[1] - best[0]):
                best = (start, x)
            start = -1
    return None if best is None else (best[0] + best[1]) / 2.0


def hit(center: float | None, truth: Truth) -> bool:
    return center is not None and truth.x0_px >= 0 and truth.x0_px <= center < truth.x1_px


@dataclasses.dataclass
class Evaluation:
    ntu: float
    pipeline: str
    frames_n: int
    uciqe_raw: float
    uciqe: float
    uiqm_raw: float
    uiqm: float
    detect_rate_raw: float
    detect_rate: float
    false_pos_raw: int  # detections on the pillar-less frames (or off the pillar)
    false_pos: int


def evaluate(
    ntu: float,
    stages: Sequence[str] = DEFAULT_STAGES,
    params: PipelineParams | None = None,
    metric_width_px: int = 320,
    frames: Sequence[tuple[np.ndarray, Truth]] | None = None,
) -> Evaluation:
    params = params or PipelineParams()
    frames = list(frames) if frames is not None else list(eval_frames(ntu))
    q_raw, q_enh, m_raw, m_enh = [], [], [], []
    hits_raw = hits_enh = fp_raw = fp_enh = n_pillar = 0
    for raw, truth in frames:
        out = jpeg_roundtrip(enhance(raw, stages, params))
        small_raw, small_out = (
            metrics.downscale(raw, metric_width_px),
            metrics.downscale(out, metric_width_px),
        )
        q_raw.append(metrics.uciqe(small_raw))
        q_enh.append(metrics.uciqe(small_out))
        m_raw.append(metrics.uiqm(small_raw))
        m_enh.append(metrics.uiqm(small_out))
        c_raw, c_enh = detect_pillar(raw), detect_pillar(out)
        if truth.x0_px >= 0:
            n_pillar += 1
            hits_raw += hit(c_raw, truth)
            hits_enh += hit(c_enh, truth)
        fp_raw += c_raw is not None and not hit(c_raw, truth)
        fp_enh += c_enh is not None and not hit(c_enh, truth)
    return Evaluation(
        ntu=ntu,
        pipeline=pipeline_name(stages),
        frames_n=len(frames),
        uciqe_raw=float(np.mean(q_raw)),
        uciqe=float(np.mean(q_enh)),
        uiqm_raw=float(np.mean(m_raw)),
        uiqm=float(np.mean(m_enh)),
        detect_rate_raw=hits_raw / max(n_pillar, 1),
        detect_rate=hits_enh / max(n_pillar, 1),
        false_pos_raw=fp_raw,
        false_pos=fp_enh,
    )


def _label(img: np.ndarray, *lines: str) -> np.ndarray:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (out.shape[1], 6 + 17 * len(lines)), (0, 0, 0), -1)
    for k, text in enumerate(lines):
        cv2.putText(
            out, text, (6, 16 + 17 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA
        )
    return out


def grid_frames(source: str) -> list[tuple[str, float, np.ndarray]]:
    """(label, NTU, frame) of the picture: one synthetic and/or one camera frame per turbidity level."""
    out = []
    for ntu in NTU_LEVELS:
        if source in ("synthetic", "both"):
            # Pillar at half the sighting range: visible but hazy.
            out.append(("synthetic", ntu, synthetic_frame(ntu, 0.5 * visibility_m(ntu), 0.5)[0]))
        if source in ("camera", "both"):
            frames = list(camera_frames(ntu))
            out.append(("camera", ntu, frames[4][0]))  # the pillar 0.3 m ahead, left of centre
    return out


def compare_grid(
    frames: Sequence[tuple[str, float, np.ndarray]],
    stage_sets: Sequence[Sequence[str]],
    params: PipelineParams,
    width: int = 320,
) -> np.ndarray:
    """Rows: frames (by turbidity); columns: raw then each pipeline, each tile labelled with its UCIQE/UIQM."""
    height = width * 3 // 4
    rows = []
    for label, ntu, raw in frames:
        tiles = []
        for stages in [(), *stage_sets]:
            img = enhance(raw, stages, params) if stages else raw
            q, m = metrics.uciqe(metrics.downscale(img, 320)), metrics.uiqm(metrics.downscale(img, 320))
            name = "raw" if not stages else pipeline_name(stages)
            small = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
            tiles.append(_label(small, f"{label} {ntu:g} NTU {name}", f"UCIQE {q:.3f}  UIQM {m:.2f}"))
        rows.append(np.hstack(tiles))
    return np.vstack(rows)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    p.add_argument("--out", default="out/enhance_compare.png", help="PNG to write")
    p.add_argument(
        "--stages", default=",".join(DEFAULT_STAGES), help="comma-separated pipeline (default: service's)"
    )
    p.add_argument("--source", choices=("synthetic", "camera", "both"), default="both", help="which frames")
    p.add_argument("--fusion", action="store_true", help="add a column with the fusion method")
    p.add_argument("--no-eval", action="store_true", help="only write the picture")
    args = p.parse_args(argv)
    stages = tuple(s for s in args.stages.split(",") if s and s != "off")
    sets: list[tuple[str, ...]] = [stages] + ([("fusion",)] if args.fusion else [])
    params = PipelineParams()
    grid = compare_grid(grid_frames(args.source), sets, params)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), grid):
        print(f"could not write {out}")
        return 1
    print(f"wrote {out} ({grid.shape[1]}x{grid.shape[0]})")
    if args.no_eval:
        return 0
    sources = [("synthetic", eval_frames), ("camera", camera_frames)]
    for label, frames_of in sources:
        if args.source not in (label, "both"):
            continue
        for ntu in NTU_LEVELS:
            frames = list(frames_of(ntu))
            for st in sets:
                e = evaluate(ntu, st, params, frames=frames)
                print(
                    f"{label:9s} {ntu:4g} NTU {e.pipeline:26s} UCIQE {e.uciqe_raw:.3f}->{e.uciqe:.3f}  "
                    f"UIQM {e.uiqm_raw:.3f}->{e.uiqm:.3f}  detect {e.detect_rate_raw:.2f}->{e.detect_rate:.2f}  "
                    f"false+ {e.false_pos_raw}->{e.false_pos}  ({e.frames_n} frames)"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
