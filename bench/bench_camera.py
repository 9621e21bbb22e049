"""Camera: render rate of the underwater renderer and JPEG encode time, on one core.

The case-study view along a short yaw sweep (three pillars, tank, floor, surface), 0.5 NTU.
Baselines in the same run: ray casting at the full 640x480 (no internal down-scaling), and the
numpy path of the renderer (`compiled=False`, pixel-identical frames) at 320x240.
"""

from __future__ import annotations

import time

import cv2

from bench.common import median, record
from services.camera.render import Renderer, RenderParams
from services.camera.service import encode_image
from shared.scenario import load_scenario


def _fps(renderer: Renderer, n: int) -> float:
    for i in range(3):
        renderer.render((0.0, 0.0, 1.5), (0.0, 0.0, 0.02 * i), i)
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        renderer.render((0.1 * (i % 10), 0.0, 1.5), (0.0, 0.02, -0.3 + 0.03 * (i % 20)), i)
        times.append(time.perf_counter() - t0)
    return 1.0 / median(times)


def main() -> None:
    cv2.setNumThreads(1)  # one core: OpenCV's blur/resize/encode pool off (numpy is single-threaded here)
    sc = load_scenario("case_study")
    fps_640 = _fps(Renderer(sc, RenderParams(width=640, height=480)), 120)
    fps_320 = _fps(Renderer(sc, RenderParams(width=320, height=240)), 150)
    fps_320_numpy = _fps(Renderer(sc, RenderParams(width=320, height=240), compiled=False), 100)
    fps_640_native = _fps(Renderer(sc, RenderParams(width=640, height=480, max_render_width=640)), 40)
    fps_320_turbid = _fps(Renderer(sc, RenderParams(width=320, height=240, turbidity_ntu=18.0)), 100)
    img = Renderer(sc, RenderParams(width=640, height=480)).render((0.0, 0.0, 1.5), (0.0, 0.0, 0.0), 0)
    enc = []
    for _ in range(200):
        t0 = time.perf_counter()
        data = encode_image(img, "jpeg", 85)
        enc.append(time.perf_counter() - t0)
    record(
        {
            "camera_render_fps_640x480": (fps_640, "frames/s (1 core, ray-cast at 320x240, upscaled)"),
            "camera_render_fps_320x240": (fps_320, "frames/s (1 core)"),
            "camera_render_fps_320x240_numpy": (fps_320_numpy, "frames/s (1 core, numpy path: baseline)"),
            "camera_render_speedup_vs_numpy": (fps_320 / fps_320_numpy, "x (pixel-identical frames)"),
            "camera_render_fps_640x480_native": (
                fps_640_native,
                "frames/s (1 core, ray-cast at 640x480: baseline)",
            ),
            "camera_render_speedup_640x480_vs_native": (fps_640 / fps_640_native, "x"),
            "camera_render_fps_320x240_18ntu": (fps_320_turbid, "frames/s (1 core)"),
            "camera_jpeg_encode_ms_640x480": (1e3 * median(enc), "ms (quality 85)"),
            "camera_jpeg_bytes_640x480": (float(len(data)), "bytes (quality 85)"),
            # The names issue 3 asks for in bench/results.json.
            "render_fps_320x240": (fps_320, "frames/s (1 core)"),
            "render_fps_640x480": (fps_640, "frames/s (1 core)"),
        }
    )


if __name__ == "__main__":
    main()
