"""The renderer: determinism, geometry (where things appear), turbidity, letters."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest

from services.camera.render import (
    Renderer,
    RenderParams,
    project_point,
    render_view,
    render_with_range,
    water_optics,
)
from shared.scenario import Scenario, load_scenario, parse_scenario

START = (0.0, 0.0, 1.5)
LEVEL = (0.0, 0.0, 0.0)


def world(*objects: dict[str, Any], ntu: float = 0.5) -> Scenario:
    return parse_scenario(
        {
            "name": "test",
            "tank": {"x_min_m": -3, "x_max_m": 12, "y_min_m": -6, "y_max_m": 6, "floor_depth_m": 3.0},
            "water": {"turbidity_ntu": ntu},
            "objects": list(objects),
        }
    )


def pillar(x: float, y: float, r: float = 0.25, rgb: tuple[int, int, int] = (20, 20, 20)) -> dict[str, Any]:
    return {"id": f"p{x}_{y}", "kind": "pillar", "position_m": [x, y], "radius_m": r, "color_rgb": list(rgb)}


def gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)


def object_columns(with_obj: np.ndarray, without: np.ndarray, row: int, thresh: float = 2.0) -> np.ndarray:
    """Columns of `row` where the object changes the image."""
    diff = np.abs(with_obj.astype(np.float32) - without.astype(np.float32)).max(axis=2)
    return np.flatnonzero(diff[row] > thresh)


# Fixed exposure (gain 1), no noise, no blur: pixel differences are the geometry alone.
QUIET = RenderParams(
    width=640,
    height=480,
    noise=False,
    max_render_width=640,
    forward_scatter=False,
    min_gain=1.0,
    max_gain=1.0,
    max_exposure=1.0,
)


def test_same_inputs_and_seed_give_identical_images() -> None:
    sc = load_scenario("case_study")
    p = RenderParams(width=320, height=240, seed=7)
    a = Renderer(sc, p).render(START, (0.0, 0.01, 0.2), seq=5)
    b = Renderer(sc, p).render(START, (0.0, 0.01, 0.2), seq=5)
    assert a.shape == (240, 320, 3) and a.dtype == np.uint8
    assert np.array_equal(a, b)
    assert not np.array_equal(
        a, Renderer(sc, p).render(START, (0.0, 0.01, 0.2), seq=6)
    )  # new noise per frame
    assert not np.array_equal(
        a, render_view(sc, START, (0.0, 0.01, 0.2), RenderParams(width=320, height=240, seed=8), 5)
    )


def test_output_size_follows_params_at_any_internal_resolution() -> None:
    sc = load_scenario("case_study")
    for w, h, mrw in ((640, 480, 320), (320, 240, 320), (200, 150, 64)):
        img = render_view(sc, START, LEVEL, RenderParams(width=w, height=h, max_render_width=mrw))
        assert img.shape == (h, w, 3)


@pytest.mark.parametrize("distance_m", [2.0, 4.0])
def test_pillar_ahead_is_centred_where_projection_says(distance_m: float) -> None:
    empty = render_view(world(), START, LEVEL, QUIET)
    img = render_view(world(pillar(distance_m, 0.0)), START, LEVEL, QUIET)
    cols = object_columns(img, empty, row=240)
    assert cols.size > 0
    u, _ = project_point((distance_m, 0.0, 1.5), START, LEVEL, QUIET)  # type: ignore[misc]
    assert abs(u - 320.0) < 1e-9
    assert abs((cols.min() + cols.max() + 1) / 2 - u) <= 2.0
    # Apparent width: the tangent rays from the camera (0.2 m ahead of the vehicle centre).
    rng = distance_m - QUIET.camera_offset_body_m[0]
    half = math.asin(0.25 / rng)
    expected_px = 2 * QUIET.focal_px * math.tan(half)
    assert abs(cols.size - expected_px) <= 3.0


def test_pillar_width_shrinks_with_distance() -> None:
    empty = render_view(world(), START, LEVEL, QUIET)
    widths = [
        object_columns(render_view(world(pillar(d, 0.0)), START, LEVEL, QUIET), empty, 240).size
        for d in (1.5, 2.5, 4)
    ]
    assert widths[0] > widths[1] > widths[2] > 0


def test_pillar_to_the_right_appears_right_of_centre() -> None:
    empty = render_view(world(), START, LEVEL, QUIET)
    img = render_view(world(pillar(3.0, 1.0)), START, LEVEL, QUIET)
    cols = object_columns(img, empty, row=240)
    u, _ = project_point((3.0, 1.0, 1.5), START, LEVEL, QUIET)  # type: ignore[misc]
    assert cols.min() > 320 and u > 320
    assert abs((cols.min() + cols.max() + 1) / 2 - u) <= 2.5
    # Yawing right by the pillar's bearing (from the vehicle centre) brings it near the centre column.
    yawed = (0.0, 0.0, math.atan2(1.0, 3.0))
    cols2 = object_columns(
        render_view(world(pillar(3.0, 1.0)), START, yawed, QUIET),
        render_view(world(), START, yawed, QUIET),
        row=240,
    )
    u2, _ = project_point((3.0, 1.0, 1.5), START, yawed, QUIET)  # type: ignore[misc]
    assert abs(u2 - 320) < 40
    assert abs((cols2.min() + cols2.max() + 1) / 2 - u2) <= 2.5


def test_range_map_matches_geometry() -> None:
    img, rng = render_with_range(world(pillar(4.0, 0.0)), START, LEVEL, QUIET)
    assert rng.shape == img.shape[:2]
    centre_range = float(rng[240, 320])
    assert abs(centre_range - (4.0 - 0.25 - 0.2)) < 0.02
    assert float(rng[479, 320]) < float(rng[240, 0])  # bottom row sees the floor nearby


def rms_contrast(img: np.ndarray) -> float:
    """RMS contrast (Peli): the standard deviation of the normalised intensities."""
    return float((gray(img) / 255.0).std())


def test_contrast_falls_with_turbidity() -> None:
    sc = world(pillar(1.2, 0.0, rgb=(230, 200, 40)), pillar(2.5, -0.8, rgb=(240, 240, 240)), pillar(3.0, 1.0))
    contrasts = [
        rms_contrast(
            render_view(sc, START, LEVEL, RenderParams(turbidity_ntu=n, noise=False, vignetting=0.0))
        )
        for n in (0.5, 5, 18)
    ]
    assert contrasts[0] > contrasts[1] > contrasts[2]
    assert contrasts[2] < 0.6 * contrasts[0]


def test_target_contrast_falls_with_range_and_turbidity_as_the_model_says() -> None:
    """Object-vs-veil difference drops about like e^(-g z) (the image-forming attenuation)."""

    def signal(d: float, ntu: float) -> float:
        p = RenderParams(
            width=320, height=240, turbidity_ntu=ntu, noise=False, vignetting=0.0, lamp_power=0.0
        )
        a = Renderer(world(pillar(d, 0.0, r=0.4, rgb=(250, 250, 250))), p).render_linear(START, LEVEL)[0]
        b = Renderer(world(), p).render_linear(START, LEVEL)[0]
        return float(np.abs(a[120, 160] - b[120, 160])[1])  # green channel at the image centre

    for ntu in (2.0, 5.0):
        g = float(water_optics(world().water, ntu).g[1])
        near, far = signal(1.5, ntu), signal(3.0, ntu)
        assert far < near
        # Attenuation of the target's signal over the extra 1.5 m of range, per metre.
        assert math.log(near / far) / 1.5 == pytest.approx(g, rel=0.15)
    assert signal(2.0, 0.5) > signal(2.0, 5.0) > signal(2.0, 18.0)


def board(letter: str, x: float = 2.0) -> dict[str, Any]:
    return {
        "id": "board",
        "kind": "board",
        "position_m": [x, 0.0],
        "z_m": 1.5,
        "width_m": 1.0,
        "height_m": 1.0,
        "facing_rad": math.pi,
        "letter": letter,
        "color_rgb": [240, 240, 240],
        "letter_rgb": [10, 10, 10],
    }


def letter_box(img: np.ndarray, x: float) -> np.ndarray:
    """The central half of the board's image (where the letter is drawn)."""
    ul = project_point((x, -0.25, 1.25), START, LEVEL, QUIET)
    lr = project_point((x, 0.25, 1.75), START, LEVEL, QUIET)
    assert ul and lr
    return gray(img)[int(ul[1]) : int(lr[1]), int(ul[0]) : int(lr[0])]


def test_board_letter_is_legible_in_clear_water_and_lost_in_turbid() -> None:
    clear = render_view(world(board("L")), START, LEVEL, QUIET)
    box = letter_box(clear, 2.0)
    blank = letter_box(render_view(world(board("")), START, LEVEL, QUIET), 2.0)
    ink = blank - box  # the letter is dark on a light board
    assert ink.max() > 30  # strokes clearly darker than the board
    h, w = ink.shape
    # "L": the vertical stroke is on the left (not mirrored), the foot at the bottom.
    assert ink[:, : w // 2].mean() > 1.5 * ink[:, w // 2 :].mean()
    assert ink[h // 2 :, :].mean() > ink[: h // 2, :].mean()
    murky = RenderParams(width=640, height=480, noise=False, max_render_width=640, turbidity_ntu=18.0)
    ink18 = letter_box(render_view(world(board("")), START, LEVEL, murky), 2.0) - letter_box(
        render_view(world(board("L")), START, LEVEL, murky), 2.0
    )
    assert ink18.max() < 0.25 * ink.max()


def test_buoy_and_wall_render_where_they_are() -> None:
    sc = world(
        {
            "id": "buoy",
            "kind": "buoy",
            "position_m": [3.0, 0.0],
            "z_m": 1.5,
            "radius_m": 0.3,
            "color_rgb": [240, 80, 30],
        },
        {"id": "wall", "kind": "wall", "position_m": [5.0, -3.0], "end_m": [5.0, -1.0]},
    )
    _, rng = render_with_range(sc, START, LEVEL, QUIET)
    assert abs(float(rng[240, 320]) - (3.0 - 0.3 - 0.2)) < 0.02
    u, v = project_point((5.0, -2.0, 1.5), START, LEVEL, QUIET)  # type: ignore[misc]
    assert abs(float(rng[int(v), int(u)]) - math.hypot(4.8, 2.0)) < 0.05


def test_low_light_at_depth_darkens_the_image() -> None:
    sc = load_scenario("case_study")
    p = RenderParams(
        width=320, height=240, noise=False, lamp_power=0.0, min_gain=1.0, max_gain=1.0, max_exposure=1.0
    )
    shallow = render_view(sc, (0.0, 0.0, 0.5), LEVEL, p)
    deep = render_view(sc, (0.0, 0.0, 2.5), LEVEL, p)
    assert gray(deep).mean() < gray(shallow).mean()


def test_bad_params_are_rejected() -> None:
    with pytest.raises(ValueError, match="fov_deg"):
        RenderParams(fov_deg=0.0)
    with pytest.raises(ValueError, match="turbidity_ntu"):
        RenderParams(turbidity_ntu=-5.0)


def test_poses_at_the_edges_of_the_water_still_render() -> None:
    sc = load_scenario("case_study")
    p = RenderParams(width=160, height=120)
    for pos, eul in [
        ((0.0, 0.0, 0.0), (0.0, 0.6, 0.0)),
        ((0.0, 0.0, -0.5), LEVEL),
        ((8.95, 0.0, 1.5), LEVEL),
        ((20.0, -9.0, 5.0), (0.3, -1.5, 7.0)),
        ((0.0, 0.0, 3.0), (0.0, -1.55, 0.0)),
    ]:
        img, rng = render_with_range(sc, pos, eul, p)
        assert img.shape == (120, 160, 3)
        assert np.all(rng >= 0)
    with pytest.raises(ValueError, match="finite"):
        render_view(sc, (math.nan, 0.0, 1.0), LEVEL, p)
    with pytest.raises(ValueError, match="finite"):
        render_view(sc, START, (0.0, math.inf, 0.0), p)


def test_open_water_has_no_walls_but_a_seabed_and_surface() -> None:
    sc = parse_scenario(
        {"name": "open", "tank": {"open_water": True, "floor_depth_m": 10.0}, "objects": [pillar(4.0, 0.0)]}
    )
    img, rng = render_with_range(sc, (0.0, 0.0, 5.0), LEVEL, QUIET)
    assert float(rng[240, 0]) > 1000.0  # a near-horizontal ray off the pillar goes (almost) for ever
    assert abs(float(rng[240, 320]) - (4.0 - 0.25 - 0.2)) < 0.02
    assert np.isfinite(rng[479, 320]) and np.isfinite(rng[0, 320])  # seabed below, surface above
    assert img.shape == (480, 640, 3)


def test_turning_blurs_along_the_image_motion() -> None:
    sc = world(pillar(2.0, 0.0), pillar(3.0, -1.0, rgb=(240, 240, 240)))
    p = RenderParams(width=320, height=240, noise=False)

    def sharpness(img: np.ndarray) -> tuple[float, float]:
        # Gradient energy (blur keeps an edge's total variation but spreads it, lowering the energy).
        g = gray(img)
        return float((np.diff(g, axis=1) ** 2).mean()), float((np.diff(g, axis=0) ** 2).mean())

    still = render_view(sc, START, LEVEL, p, angular_velocity_body_radps=(0.0, 0.0, 0.0))
    assert np.array_equal(still, render_view(sc, START, LEVEL, p))
    yawing = render_view(sc, START, LEVEL, p, angular_velocity_body_radps=(0.0, 0.0, 3.0))
    sx0, sy0 = sharpness(still)
    sx1, sy1 = sharpness(yawing)
    assert sx1 < 0.8 * sx0  # pillar edges smeared sideways
    assert sy1 > 0.9 * sy0  # but not up and down
    # Darker water -> longer exposure -> more blur for the same turn rate.
    dim = parse_scenario(
        {"name": "dim", "water": {"surface_irradiance": 0.05}, "objects": [pillar(2.0, 0.0)]}
    )
    bright = parse_scenario(
        {"name": "bright", "water": {"surface_irradiance": 1.0}, "objects": [pillar(2.0, 0.0)]}
    )
    q = RenderParams(width=320, height=240, noise=False, lamp_power=0.0)
    rates = (0.0, 0.0, 0.5)
    loss = []
    for s in (bright, dim):
        a = sharpness(render_view(s, START, LEVEL, q))[0]
        b = sharpness(render_view(s, START, LEVEL, q, angular_velocity_body_radps=rates))[0]
        loss.append(b / a)
    assert loss[1] < loss[0]


def test_objects_behind_the_camera_are_not_drawn() -> None:
    ahead = world(pillar(3.0, 0.0))
    behind = world(pillar(-2.0, 0.0))
    _, r_ahead = render_with_range(ahead, START, LEVEL, QUIET)
    _, r_behind = render_with_range(behind, START, LEVEL, QUIET)
    _, r_empty = render_with_range(world(), START, LEVEL, QUIET)
    assert float(r_ahead[240, 320]) < 3.0
    assert np.array_equal(r_behind, r_empty)
    _, r_turned = render_with_range(behind, START, (0.0, 0.0, math.pi), QUIET)
    assert abs(float(r_turned[240, 320]) - (2.0 - 0.25 - 0.2)) < 0.02  # camera 0.2 m ahead, now facing south
