"""Enhance benchmark: fps per stage and for the default pipeline (one core), metric cost, quality and detection.

    .venv/bin/python -m bench.run enhance

Timing: cv2.setNumThreads(1), medians over repeated calls on a 5 NTU synthetic frame (the stages' cost
barely depends on content). `enhance_fps_*` is the pipeline alone on a decoded frame; `enhance_service_fps_*`
is the service's whole per-frame work (JPEG decode, pipeline, UIQM+UCIQE before and after on the 320-px
metric copy, JPEG encode). Quality: UCIQE/UIQM (services/enhance/metrics.py) and the pillar detection rate of
tools/enhance_compare.detect_pillar, raw vs enhanced, mean over the evaluation frames at each turbidity; the
headline names use frames rendered by the camera service, `*_synthetic` the image-formation-model frames.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable

import cv2
import numpy as np

from bench.common import median, record
from services.enhance import metrics
from services.enhance.pipeline import DEFAULT_STAGES, STAGES, PipelineParams, enhance
from services.enhance.service import EnhanceConfig, Enhancer
from shared.messages import CameraFrame
from tools.enhance_compare import (
    NTU_LEVELS,
    Evaluation,
    camera_frames,
    eval_frames,
    evaluate,
    synthetic_frame,
)

SIZES = ((640, 480), (320, 240))


def timed_ms(fn: Callable[[], object], budget_s: float = 1.0, max_n: int = 400) -> float:
    fn()  # warm-up (allocations, OpenCV's first-call setup)
    samples: list[float] = []
    end = time.perf_counter() + budget_s
    while len(samples) < max_n and (len(samples) < 5 or time.perf_counter() < end):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    return median(samples)


def speed() -> dict[str, tuple[float, str]]:
    out: dict[str, tuple[float, str]] = {}
    params = PipelineParams()
    for w, h in SIZES:
        img, _ = synthetic_frame(5.0, 0.4, 0.5, w, h)
        tag = f"{w}x{h}"
        for stage in STAGES:
            ms = timed_ms(
                functools.partial(enhance, img, (stage,), params), 0.6 if stage != "fusion" else 1.5
            )
            out[f"enhance_stage_{stage}_fps_{tag}"] = (1e3 / ms, "fps")
        ms = timed_ms(functools.partial(enhance, img, DEFAULT_STAGES, params), 1.5)
        out[f"enhance_fps_{tag}"] = (1e3 / ms, "fps")
        out[f"enhance_ms_{tag}"] = (ms, "ms")
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
        assert ok
        frame = CameraFrame(seq=1, width=w, height=h, encoding="jpeg", data=buf.tobytes())
        enhancer = Enhancer(EnhanceConfig())
        ms = timed_ms(functools.partial(enhancer.process, frame, 0), 1.5)
        out[f"enhance_service_fps_{tag}"] = (1e3 / ms, "fps")
    big, _ = synthetic_frame(5.0, 0.4, 0.5, 640, 480)
    small = metrics.downscale(big, 320)
    out["enhance_metric_uiqm_ms_320x240"] = (timed_ms(lambda: metrics.uiqm(small)), "ms")
    out["enhance_metric_uciqe_ms_320x240"] = (timed_ms(lambda: metrics.uciqe(small)), "ms")
    out["enhance_metric_uiqm_ms_640x480"] = (timed_ms(lambda: metrics.uiqm(big), 1.0, 50), "ms")
    out["enhance_metric_uciqe_ms_640x480"] = (timed_ms(lambda: metrics.uciqe(big), 1.0, 50), "ms")
    return out


def quality_figures(evals: list[Evaluation], suffix: str) -> dict[str, tuple[float, str]]:
    out: dict[str, tuple[float, str]] = {}
    for e in evals:
        n = f"{e.ntu:g}".replace(".", "p") + "ntu"
        print(
            f"  [{suffix or 'camera'}] {e.ntu:4g} NTU {e.pipeline}: UCIQE {e.uciqe_raw:.3f} -> {e.uciqe:.3f}, "
            f"UIQM {e.uiqm_raw:.3f} -> {e.uiqm:.3f}, detect {e.detect_rate_raw:.2f} -> {e.detect_rate:.2f}, "
            f"false detections {e.false_pos_raw} -> {e.false_pos} ({e.frames_n} frames)"
        )
        out[f"uciqe_raw_{n}{suffix}"] = (e.uciqe_raw, "UCIQE")
        out[f"uciqe_enhanced_{n}{suffix}"] = (e.uciqe, "UCIQE")
        out[f"uiqm_raw_{n}{suffix}"] = (e.uiqm_raw, "UIQM")
        out[f"uiqm_enhanced_{n}{suffix}"] = (e.uiqm, "UIQM")
        out[f"uciqe_gain_{n}{suffix}"] = (e.uciqe - e.uciqe_raw, "UCIQE")
        out[f"uiqm_gain_{n}{suffix}"] = (e.uiqm - e.uiqm_raw, "UIQM")
        out[f"detect_rate_raw_{n}{suffix}"] = (e.detect_rate_raw, "fraction")
        out[f"detect_rate_enhanced_{n}{suffix}"] = (e.detect_rate, "fraction")
        out[f"false_detections_raw_{n}{suffix}"] = (float(e.false_pos_raw), "frames")
        out[f"false_detections_enhanced_{n}{suffix}"] = (float(e.false_pos), "frames")
    return out


def main() -> None:
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        figures = speed()
        figures.update(
            quality_figures(
                [evaluate(n, DEFAULT_STAGES, frames=list(eval_frames(n))) for n in NTU_LEVELS], "_synthetic"
            )
        )
        try:
            cam = [evaluate(n, DEFAULT_STAGES, frames=list(camera_frames(n))) for n in NTU_LEVELS]
        # The camera is a separate part: if it is missing or broken, say so and keep the rest.
        except Exception as e:
            print(f"  camera renderer failed ({type(e).__name__}: {e}); headline quality figures left out")
        else:
            figures.update(quality_figures(cam, ""))
    finally:
        cv2.setNumThreads(threads)
    assert all(np.isfinite(v) for v, _ in figures.values())
    record(figures)


if __name__ == "__main__":
    main()
