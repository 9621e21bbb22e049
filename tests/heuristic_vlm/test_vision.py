"""The detector on views rendered by the camera renderer (case study) and on synthetic frames."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from services.camera.render import RenderParams, render_view
from services.enhance.pipeline import DEFAULT_STAGES, PipelineParams, enhance
from services.heuristic_vlm.vision import CameraModel, decode_image, detect
from shared.scenario import load_scenario

SCENARIO = load_scenario("case_study")
PARAMS = RenderParams(width=320, height=240)


def truth(x: float, y: float, yaw_deg: float) -> list[tuple[str, float, float]]:
    """(id, range from the camera to the pillar centre, bearing deg, + right), for pillars in view."""
    yaw = math.radians(yaw_deg)
    cx, cy = x + 0.2 * math.cos(yaw), y + 0.2 * math.sin(yaw)
    out = []
    for o in SCENARIO.objects:
        dx, dy = o.position_m[0] - cx, o.position_m[1] - cy
        b = math.degrees(math.atan2(dy, dx)) - yaw_deg
        b = (b + 180) % 360 - 180
        if abs(b) < 40:
            out.append((o.id, math.hypot(dx, dy), b))
    return out


def view(x: float, y: float, yaw_deg: float, **kw: float) -> np.ndarray:
    p = RenderParams(width=320, height=240, **kw) if kw else PARAMS
    return render_view(SCENARIO, (x, y, 1.5), (0.0, 0.0, math.radians(yaw_deg)), p)


@pytest.mark.parametrize(
    ("pose", "expect"),
    [
        ((0.0, 0.0, 0.0), ["near_pillar", "middle_pillar"]),  # the far one hides behind the middle one
        ((1.48, 0.51, 0.0), ["middle_pillar", "far_pillar"]),  # side by side: must be split
        ((2.0, 0.51, 0.0), ["middle_pillar", "far_pillar"]),
        ((3.5, -1.0, 17.0), ["far_pillar"]),
        ((4.6, 0.2, 0.0), ["far_pillar"]),
    ],
)
def test_rendered_case_study_views(pose: tuple[float, float, float], expect: list[str]) -> None:
    scene = detect(view(*pose))
    dets = sorted(scene.pillars(), key=lambda d: d.bearing_rad)
    gt = {t[0]: t for t in truth(*pose)}
    assert len(dets) == len(expect), [
        (round(d.range_m, 2), round(math.degrees(d.bearing_rad), 1)) for d in dets
    ]
    for d, name in zip(dets, sorted(expect, key=lambda n: gt[n][2]), strict=True):
        _, rng, bearing = gt[name]
        assert abs(math.degrees(d.bearing_rad) - bearing) < 2.5, (name, d)
        assert abs(d.range_m - rng) < 0.15 * rng + 0.05, (name, d.range_m, rng)


def test_clipped_pillar_is_flagged() -> None:
    scene = detect(view(0.0, 0.0, 19.0))
    edge = [d for d in scene.pillars() if d.x0_px <= 0]
    assert edge and all(d.clipped for d in edge)


def test_enhanced_frames_still_detected() -> None:
    raw = view(0.0, 0.0, 0.0)
    enhanced = enhance(raw, DEFAULT_STAGES, PipelineParams())
    dets = sorted(detect(enhanced).pillars(), key=lambda d: d.bearing_rad)
    assert len(dets) == 2
    assert abs(math.degrees(dets[1].bearing_rad)) < 3 and abs(dets[1].range_m - 3.3) < 0.6


def test_nothing_in_murky_water_or_open_water() -> None:
    assert detect(view(0.0, 0.0, 180.0)).pillars() == []  # facing away
    assert detect(view(0.0, 0.0, 0.0, turbidity_ntu=8.0)).pillars() == []  # too murky to see 1.7 m


def test_turbidity_shortens_what_is_seen() -> None:
    clear = len(detect(view(0.0, 0.0, 0.0)).pillars())
    murky = len(detect(view(0.0, 0.0, 0.0, turbidity_ntu=3.0)).pillars())
    assert clear == 2 and murky <= clear


def test_synthetic_bands_and_filled_view() -> None:
    img = np.zeros((240, 320, 3), np.uint8)
    img[:] = (105, 115, 75)
    img[:, 100:140] = (60, 190, 220)
    scene = detect(img, CameraModel(hfov_deg=80.0))
    (d,) = scene.pillars()
    f = 160 / math.tan(math.radians(40))
    expected_half = (math.atan((140 - 160) / f) - math.atan((100 - 160) / f)) / 2
    assert abs(d.half_angle_rad - expected_half) < 0.01
    assert abs(d.range_m - 0.25 / math.sin(expected_half)) < 0.1
    full = np.zeros((240, 320, 3), np.uint8)
    full[:] = (60, 190, 220)
    assert detect(full).filled


def test_decode_rejects_garbage() -> None:
    assert decode_image(b"") is None
    assert decode_image(b"not an image") is None
    ok, buf = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))
    assert decode_image(buf.tobytes()) is not None


def test_coloured_pillars_by_the_missions_colours() -> None:
    sc = load_scenario("obstacle_target")  # blue pillar at 2.6 m straight ahead, red one behind it
    img = render_view(sc, (0.0, 0.0, 1.5), (0.0, 0.0, 0.0), PARAMS)
    for frame in (img, enhance(img, DEFAULT_STAGES, PipelineParams())):
        dets = detect(frame, colours=("red", "blue")).pillars()
        blue = [d for d in dets if d.colour == "blue"]
        assert len(blue) == 1 and abs(math.degrees(blue[0].bearing_rad)) < 3
        assert 1.7 < blue[0].range_m < 2.6  # 2.4 m; its 0.3 m radius reads as the assumed 0.25 (short: safe)
        assert not [d for d in dets if d.colour == "red" and d.range_m < 3.0]  # the red one is hidden, far
    # A yellow-only search does not report the blue pillar as yellow.
    assert all(d.colour == "yellow" for d in detect(img).detections)


def _draw(kind: str, colour: str, range_m: float, bearing_deg: float, ntu: float = 0.5) -> object:
    from bench.bench_colour import Draw

    return Draw(kind, colour, ntu, range_m, math.radians(bearing_deg), 3.0, seed=7)


@pytest.mark.parametrize(
    ("kind", "colour", "range_m", "bearing_deg", "ntu"),
    [
        ("pillar", "white", 1.5, 10.0, 0.5),  # no hue to score: found by its brightness in every channel
        ("buoy", "white", 1.2, -8.0, 0.5),
        ("board", "red", 1.8, 5.0, 0.5),  # darker than the water in grey: found by its hue
        ("board", "blue", 2.0, -10.0, 0.5),
        ("pillar", "orange", 2.5, 0.0, 0.5),
        ("buoy", "green", 1.5, 12.0, 0.5),
        (
            "pillar",
            "white",
            3.5,
            8.0,
            0.5,
        ),  # red gone at range: cyan, brighter than the water in every channel
        ("board", "blue", 5.5, 12.0, 0.5),  # far and dim: the sensor noise frays its outline
        ("board", "yellow", 0.95, 16.0, 0.5),  # near: the water round it is one blue frame, not a panel
        # Nearer still, the board fills the window its contrast is taken over and runs out of the view.
        ("board", "yellow", 0.62, -1.0, 0.5),
        ("board", "orange", 0.76, -17.0, 0.5),
        # Far in clear water a pillar spans under half the view's height: it was read as a buoy.
        ("pillar", "blue", 5.2, -9.3, 0.5),
        ("pillar", "blue", 5.5, 20.0, 0.5),
        # Up close in murk the lamp's warm hot spot moves every hue: told apart by more examples
        # (192 poses a cell), from the water classes round the frame's (a near board reads as 18 NTU).
        ("board", "orange", 0.9, 7.5, 5.0),
        ("pillar", "red", 0.34, -14.7, 5.0),
        ("buoy", "orange", 0.4, 27.0, 5.0),
        ("buoy", "yellow", 0.37, 17.3, 5.0),
        ("pillar", "orange", 0.67, 8.4, 10.0),
    ],
)
def test_every_colour_on_every_kind_is_found_and_named(
    kind: str, colour: str, range_m: float, bearing_deg: float, ntu: float
) -> None:
    # The colour benchmark's own renderer and reader (bench/bench_colour.py), one pose each.
    from bench.bench_colour import read, render
    from services.heuristic_vlm import water

    d = _draw(kind, colour, range_m, bearing_deg, ntu)
    img = render(d)  # type: ignore[arg-type]
    got, features = read(d, img, water.classify_frame(img))  # type: ignore[arg-type]
    assert features is not None, "missed"
    assert got == colour


def test_the_examples_span_the_water_classes_round_the_frames() -> None:
    from services.heuristic_vlm import colour

    # A near board can make 5 NTU water read as 18: its examples must still be in the pool.
    assert 5.0 in colour._near_classes(18.0)
    assert colour._near_classes(0.5) == [0.5, 2.0, 5.0]
    assert colour._near_classes(5.0) == [0.5, 2.0, 5.0, 10.0, 18.0]


def test_a_table_of_other_features_is_not_used(tmp_path: Path) -> None:
    from services.heuristic_vlm import colour

    old = {"colour": {"scale": [1.0] * 6, "examples": {"0.5": [[[0.1] * 6, "red", "pillar"]]}}}
    (tmp_path / "cal.json").write_text(json.dumps(old))
    assert colour._table(tmp_path / "cal.json") is None  # falls back to the hue sectors, not a crash
    assert colour._table() is not None  # the shipped table matches the features


def test_a_white_pillars_range_is_read_to_its_rims() -> None:
    # A white body's darkest channel falls off at its shaded rims: read at a hue's edge fraction it
    # came out 25-35 % too far.
    from bench.bench_colour import CAMERA_X_M, render
    from services.heuristic_vlm.vision import detect as find

    d = _draw("pillar", "white", 1.2, 0.0)
    dets = [x for x in find(render(d), colours=("white",)).detections if x.kind == "pillar"]  # type: ignore[arg-type]
    assert dets, "missed"
    best = min(dets, key=lambda x: abs(x.bearing_rad))
    # _object puts the pillar's near surface at range_m from the camera (radius 0.2-0.3 m).
    assert 1.2 + 0.15 < best.range_m < 1.2 + 0.4, best.range_m
    assert CAMERA_X_M == 0.2


def test_colour_is_unnamed_when_unlike_every_example() -> None:
    from services.heuristic_vlm import colour

    # Calibrated: a black object beside water as bright as a white panel is like no example.
    r = colour.classify(np.array([1.0, 1.0, 1.0]), np.array([250.0, 250.0, 250.0]), 0.5, "pillar")
    assert r.name == "" and r.confidence < 0.5
