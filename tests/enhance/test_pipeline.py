"""Enhancement stages: the guided filter against a brute-force reference, each stage's effect, config checks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.enhance import pipeline
from services.enhance.pipeline import PipelineParams, enhance, guided_filter
from shared.config import ConfigError
from tools.enhance_compare import clean_scene, degrade

P = PipelineParams()


def ref_guided_filter(guide: np.ndarray, src: np.ndarray, r: int, eps: float) -> np.ndarray:
    """He et al. with explicit (2r+1)^2 windows over a reflected border (no box filter)."""
    h, w = guide.shape
    pad = lambda x: np.pad(x.astype(np.float64), r, mode="symmetric")  # noqa: E731
    gi, gp = pad(guide), pad(src)

    def win_mean(x: np.ndarray) -> np.ndarray:
        out = np.zeros((h, w))
        for i in range(h):
            for j in range(w):
                out[i, j] = x[i : i + 2 * r + 1, j : j + 2 * r + 1].mean()
        return out

    mi, mp = win_mean(gi), win_mean(gp)
    a = (win_mean(gi * gp) - mi * mp) / (win_mean(gi * gi) - mi * mi + eps)
    b = mp - a * mi
    return win_mean(pad(a)) * guide + win_mean(pad(b))


def test_guided_filter_matches_brute_force() -> None:
    rng = np.random.default_rng(5)
    guide = rng.random((14, 17)).astype(np.float32)
    src = (0.5 * guide + 0.2 * rng.random((14, 17))).astype(np.float32)
    got = guided_filter(guide, src, 2, 1e-2)
    want = ref_guided_filter(guide, src, 2, 1e-2)
    assert np.abs(got - want).max() < 1e-4


def test_guided_filter_keeps_edges_of_its_guide() -> None:
    guide = np.zeros((40, 40), np.float32)
    guide[:, 20:] = 1.0
    out = guided_filter(guide, guide.copy(), 4, 1e-4)
    assert np.abs(out - guide).max() < 0.02  # a box blur of the same size would smear the step by 0.5


def hazy_frame(ntu: float = 5.0) -> np.ndarray:
    j, d, _ = clean_scene(160, 120, 0.3, 0.5)
    return degrade(j, d, ntu)


@pytest.mark.parametrize("stage", pipeline.STAGES)
def test_every_stage_keeps_shape_and_type(stage: str) -> None:
    img = hazy_frame()
    out = enhance(img, (stage,), P)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert not np.array_equal(out, img)


def test_off_returns_an_equal_copy() -> None:
    img = hazy_frame()
    out = enhance(img, (), P)
    assert np.array_equal(out, img) and out is not img
    assert pipeline.pipeline_name(()) == "off"
    assert pipeline.pipeline_name(("color", "udcp")) == "color+udcp"


def test_gray_world_equalises_channel_means() -> None:
    img = hazy_frame()
    out = pipeline.gray_world(img, 4.0)
    means = out.reshape(-1, 3).mean(axis=0)
    assert means.max() - means.min() < 2.0
    assert np.ptp(img.reshape(-1, 3).mean(axis=0)) > 20.0


def test_red_compensation_raises_weak_red_only() -> None:
    img = hazy_frame()
    out = pipeline.red_compensate(img, 1.0)
    assert out[:, :, 2].mean() > img[:, :, 2].mean() + 5
    assert np.array_equal(out[:, :, :2], img[:, :, :2])
    reddish = np.ascontiguousarray(img[:, :, [0, 2, 1]])  # red and green swapped: red is the strong one
    assert np.array_equal(pipeline.red_compensate(reddish, 1.0), reddish)


def test_udcp_removes_veil_and_raises_contrast() -> None:
    img = hazy_frame(5.0)
    out = pipeline.udcp(img, P)
    assert out.astype(float).std() > 1.5 * img.astype(float).std()
    full = pipeline.udcp(img, PipelineParams(udcp_scale=1.0))  # same method at full resolution
    assert out.astype(float).std() == pytest.approx(full.astype(float).std(), rel=0.3)


def test_gamma_and_unsharp() -> None:
    img = hazy_frame()
    assert pipeline.gamma_lut(img, PipelineParams(gamma=0.5)).mean() > img.mean()
    sharp = pipeline.unsharp(img, P)
    assert (
        np.abs(np.diff(sharp.astype(float), axis=1)).mean()
        > np.abs(np.diff(img.astype(float), axis=1)).mean()
    )


def test_stages_survive_constant_and_tiny_images() -> None:
    for img in (
        np.zeros((8, 8, 3), np.uint8),
        np.full((3, 2, 3), 255, np.uint8),
        np.full((1, 1, 3), 90, np.uint8),
    ):
        for stage in pipeline.STAGES:
            out = enhance(img, (stage,), P)
            assert out.shape == img.shape


def test_bad_parameters_and_stages_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="udcp_omega"):
        PipelineParams(udcp_omega=1.5)
    with pytest.raises(ConfigError, match="bogus"):
        pipeline.validate_stages(("color", "bogus"))


def test_stretch_maps_the_quantiles_to_full_range_with_one_curve() -> None:
    img = hazy_frame()
    out = pipeline.stretch(img, P)
    flat = out.reshape(-1)
    assert np.quantile(flat, 0.002) <= 3 and np.quantile(flat, 0.998) >= 252
    # One curve for all channels: equal inputs stay equal, order between channels is kept.
    grayish = np.repeat(img[:, :, 1:2], 3, axis=2)
    g_out = pipeline.stretch(grayish, P)
    assert np.array_equal(g_out[:, :, 0], g_out[:, :, 2])
    per = pipeline.stretch(img, PipelineParams(stretch_per_channel=True, stretch_max_gain=100.0))
    for c in range(3):
        assert np.quantile(per[:, :, c], 0.998) >= 250


def test_stretch_gain_is_capped_on_nearly_flat_frames() -> None:
    rng = np.random.default_rng(1)
    img = np.clip(100 + rng.normal(0, 1.0, (60, 80, 3)), 0, 255).astype(np.uint8)
    out = pipeline.stretch(img, PipelineParams(stretch_max_gain=4.0))
    assert out.astype(float).std() <= 4.0 * img.astype(float).std() + 1.0
    assert abs(out.mean() - 127.5) < 10  # centred, not pinned to black


def test_udcp_leaves_light_limited_frames_alone() -> None:
    dark = (hazy_frame() // 12).astype(np.uint8)  # background light ~ 10 DN: noise, not haze
    assert np.array_equal(pipeline.udcp(dark, P), dark)
    assert not np.array_equal(pipeline.udcp(dark, PipelineParams(udcp_min_veil=0.0)), dark)


def test_udcp_background_light_ignores_clipped_lamp_lit_pixels() -> None:
    img = hazy_frame().copy()
    img[40:70, 60:90] = 255  # a saturated lamp-lit patch brighter than the veil
    small = img.astype(np.float32) / 255.0
    a, _ = pipeline.udcp_transmission(small, P, 1.0)
    veil = img[:10].reshape(-1, 3).mean(axis=0) / 255.0  # the top rows are open water
    assert np.abs(a - veil).max() < 0.1


def test_laplacian_pyramid_collapses_to_its_image() -> None:
    img = hazy_frame().astype(np.float32) / 255.0
    pyr = pipeline._lap_pyr(img, 4)
    assert [p.shape[:2] for p in pyr] == [(120, 160), (60, 80), (30, 40), (15, 20)]
    assert np.abs(pipeline._collapse(pyr) - img).max() < 1e-5


def test_fusion_of_a_balanced_image_keeps_its_mean_colour() -> None:
    img = hazy_frame()
    balanced = pipeline.color_balance(img, P)
    out = pipeline.fusion(img, P)
    # The fused image lies between the gamma-corrected (darker) and the sharpened input of the balanced one.
    assert out.mean() < balanced.mean() + 5
    assert np.abs(out.reshape(-1, 3).mean(axis=0) - out.mean()).max() < 15  # still colour-balanced


def _water_and_object(w: int = 160, h: int = 120) -> tuple[np.ndarray, np.ndarray]:
    """A frame of blue-green water, and one whose left three quarters a yellow surface fills."""
    water = np.zeros((h, w, 3), np.uint8)
    water[:] = (150, 130, 60)  # BGR
    near = water.copy()
    near[:, : 3 * w // 4] = (40, 200, 220)
    return water, near


def test_white_balance_follows_the_water_not_the_object_that_fills_the_view() -> None:
    water, near = _water_and_object()
    per_frame = pipeline.color_balance(near, P)
    wb = pipeline.WhiteBalance(3.0)
    pipeline.color_balance(water, P, wb, 0.0)
    followed = pipeline.color_balance(near, P, wb, 1.0)
    b, g, r = (float(v) for v in followed[:, :80].reshape(-1, 3).mean(axis=0))
    assert r - b > 100.0  # still yellow: blue well below red
    b0, _, r0 = (float(v) for v in per_frame[:, :80].reshape(-1, 3).mean(axis=0))
    assert r0 - b0 < r - b - 50.0  # balanced on its own means, the surface is pulled towards grey
    # The means move towards the new view with the time constant, and all the way after long enough.
    assert wb.means is not None and 60.0 < wb.means[0] < 150.0
    pipeline.color_balance(near, P, wb, 60.0)
    assert np.allclose(wb.means, cv2.mean(pipeline.red_compensate(near, P.red_alpha))[:3], atol=0.5)


def test_white_balance_starts_over_when_frame_time_goes_back() -> None:
    water, near = _water_and_object()
    wb = pipeline.WhiteBalance(3.0)
    wb.follow(cv2.mean(water)[:3], 10.0)
    assert wb.follow(cv2.mean(near)[:3], 2.0) == pytest.approx(cv2.mean(near)[:3])
    with pytest.raises(ConfigError, match="wb_time_constant_s"):
        PipelineParams(wb_time_constant_s=-1.0)
