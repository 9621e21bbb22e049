"""UIQM and UCIQE pinned on fixed images against straightforward reference implementations written here.

The references recompute every term the slow, obvious way (sorting, Python loops over blocks, an explicit
sRGB -> XYZ -> CIELab conversion, a hand-written Sobel), so a change in services/enhance/metrics.py that
alters a value fails these tests. Constant images have hand-derived values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.enhance import metrics

# ---------- independent references ----------


def ref_trimmed_mean(x: np.ndarray, alpha: float = 0.1) -> float:
    s = sorted(x.reshape(-1).tolist())
    k = len(s)
    lo, hi = math.ceil(alpha * k), k - math.floor(alpha * k)
    kept = s[lo:hi]
    return sum(kept) / len(kept)


def ref_uicm(rgb: np.ndarray) -> float:
    r, g, b = (rgb[:, :, i].astype(float) for i in range(3))
    rg, yb = r - g, (r + g) / 2 - b
    mrg, myb = ref_trimmed_mean(rg), ref_trimmed_mean(yb)
    vrg = sum((v - mrg) ** 2 for v in rg.reshape(-1)) / rg.size
    vyb = sum((v - myb) ** 2 for v in yb.reshape(-1)) / yb.size
    return -0.0268 * math.sqrt(mrg**2 + myb**2) + 0.1586 * math.sqrt(vrg + vyb)


def ref_sobel(x: np.ndarray) -> np.ndarray:
    p = np.pad(x.astype(float), 1, mode="symmetric")  # reflect borders, edge pixel repeated (OpenCV REFLECT)
    h, w = x.shape
    out = np.zeros((h, w))
    for i in range(h):
        for j in range(w):
            win = p[i : i + 3, j : j + 3]
            gx = (win[:, 2] - win[:, 0]) @ np.array([1, 2, 1])
            gy = (win[2, :] - win[0, :]) @ np.array([1, 2, 1])
            out[i, j] = math.hypot(gx, gy)
    return out


def ref_blocks(x: np.ndarray, bs: int = 8) -> list[tuple[float, float]]:
    out = []
    for i in range(x.shape[0] // bs):
        for j in range(x.shape[1] // bs):
            blk = x[i * bs : (i + 1) * bs, j * bs : (j + 1) * bs]
            out.append((float(blk.max()), float(blk.min())))
    return out


def ref_eme(x: np.ndarray) -> float:
    blocks = ref_blocks(x)
    total = sum(math.log(mx / mn) for mx, mn in blocks if mx > 0 and mn > 0)
    return 2.0 / len(blocks) * total


def ref_uism(rgb: np.ndarray) -> float:
    return sum(
        lam * ref_eme(ref_sobel(rgb[:, :, c]) * rgb[:, :, c].astype(float))
        for c, lam in enumerate((0.299, 0.587, 0.114))
    )


def ref_gray(rgb: np.ndarray) -> np.ndarray:
    g = 0.299 * rgb[:, :, 0] + 0.587 * rgb[:, :, 1] + 0.114 * rgb[:, :, 2]
    return np.floor(g + 0.5)  # OpenCV's 8-bit gray is rounded


def ref_uiconm(gray: np.ndarray) -> float:
    blocks = ref_blocks(gray)
    total = 0.0
    for mx, mn in blocks:
        top, bot = mx - mn, mx + mn
        if top > 0 and bot > 0:
            total += (top / bot) * math.log(top / bot)
    return -total / len(blocks)


def ref_uiqm(bgr: np.ndarray) -> float:
    rgb = bgr[:, :, ::-1]
    return 0.0282 * ref_uicm(rgb) + 0.2953 * ref_uism(rgb) + 3.5753 * ref_uiconm(ref_gray(rgb))


def ref_lab(bgr: np.ndarray) -> np.ndarray:
    """sRGB (D65) -> CIELab by the textbook formulas."""
    rgb = bgr[:, :, ::-1].astype(float) / 255.0
    lin = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    m = np.array(
        [[0.412453, 0.357580, 0.180423], [0.212671, 0.715160, 0.072169], [0.019334, 0.119193, 0.950227]]
    )
    xyz = lin @ m.T / np.array([0.950456, 1.0, 1.088754])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16.0 / 116.0)
    lum = np.where(xyz[:, :, 1] > 0.008856, 116.0 * f[:, :, 1] - 16.0, 903.3 * xyz[:, :, 1])
    return np.stack([lum, 500.0 * (f[:, :, 0] - f[:, :, 1]), 200.0 * (f[:, :, 1] - f[:, :, 2])], axis=2)


def ref_uciqe(bgr: np.ndarray) -> float:
    lab = ref_lab(bgr) / 100.0
    lum, a, b = lab[:, :, 0].reshape(-1), lab[:, :, 1].reshape(-1), lab[:, :, 2].reshape(-1)
    chroma = np.hypot(a, b)
    s = sorted(lum.tolist())
    n = len(s)
    con = s[int(0.99 * (n - 1))] - s[int(0.01 * (n - 1))]
    sat = [c / math.hypot(c, v) if math.hypot(c, v) > 0 else 0.0 for c, v in zip(chroma, lum, strict=True)]
    return 0.4680 * float(np.std(chroma)) + 0.2745 * con + 0.2576 * (sum(sat) / len(sat))


# ---------- fixed test images ----------


def noise_image(seed: int, h: int = 24, w: int = 32) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


def gradient_image(h: int = 24, w: int = 40) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([(x * 6) % 256, (y * 10 + 20) % 256, ((x + y) * 4 + 5) % 256], axis=2)
    return img.astype(np.uint8)


def hazy_image() -> np.ndarray:
    rng = np.random.default_rng(3)
    base = np.array([120, 140, 60], dtype=float)
    return np.clip(base + rng.normal(0, 6, (24, 32, 3)), 0, 255).astype(np.uint8)


IMAGES = {
    "noise1": noise_image(1),
    "noise2": noise_image(2, 17, 29),
    "gradient": gradient_image(),
    "hazy": hazy_image(),
}


@pytest.mark.parametrize("name", sorted(IMAGES))
def test_uicm_matches_reference(name: str) -> None:
    rgb = np.ascontiguousarray(IMAGES[name][:, :, ::-1])
    assert metrics.uicm(rgb) == pytest.approx(ref_uicm(rgb), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("name", sorted(IMAGES))
def test_uism_matches_reference(name: str) -> None:
    rgb = np.ascontiguousarray(IMAGES[name][:, :, ::-1])
    assert metrics.uism(rgb) == pytest.approx(ref_uism(rgb), rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("name", sorted(IMAGES))
def test_uiqm_and_uiconm_match_reference(name: str) -> None:
    bgr = IMAGES[name]
    gray = ref_gray(bgr[:, :, ::-1])
    assert metrics.uiconm(gray) == pytest.approx(ref_uiconm(gray), rel=1e-9, abs=1e-12)
    assert metrics.uiqm(bgr) == pytest.approx(ref_uiqm(bgr), rel=1e-6)


@pytest.mark.parametrize("name", sorted(IMAGES))
def test_uciqe_matches_reference(name: str) -> None:
    # OpenCV's float Lab uses slightly different constants and a tabulated gamma: agree to ~1e-3.
    assert metrics.uciqe(IMAGES[name]) == pytest.approx(ref_uciqe(IMAGES[name]), abs=2e-3)


def test_trimmed_mean_drops_the_tails() -> None:
    x = np.array([1000.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, -1000.0])  # K = 10: drop 1 at each end
    assert metrics.trimmed_mean(x) == pytest.approx(4.5)
    assert metrics.trimmed_mean(np.arange(101.0)) == pytest.approx(ref_trimmed_mean(np.arange(101.0)))


def test_constant_images_have_hand_derived_values() -> None:
    gray = np.full((16, 16, 3), 128, np.uint8)
    assert metrics.uiqm(gray) == 0.0  # RG = YB = 0, no edges, no block contrast
    assert metrics.uciqe(gray) == pytest.approx(0.0, abs=1e-4)  # no chroma, no luminance spread
    red = np.zeros((16, 16, 3), np.uint8)
    red[:, :, 2] = 255
    # UIQM: only UICM's mean term: RG = 255, YB = 127.5.
    assert metrics.uiqm(red) == pytest.approx(0.0282 * -0.0268 * math.hypot(255.0, 127.5), rel=1e-9)
    # UCIQE: only saturation; sRGB red is L* 53.24, a* 80.09, b* 67.20.
    c = math.hypot(80.09, 67.20)
    assert metrics.uciqe(red) == pytest.approx(0.2576 * c / math.hypot(c, 53.24), abs=1e-3)
    black = np.zeros((16, 16, 3), np.uint8)
    assert metrics.uiqm(black) == 0.0 and metrics.uciqe(black) == 0.0


@pytest.mark.parametrize("shape", [(1, 1, 3), (3, 5, 3), (7, 9, 3), (0, 0, 3)])
def test_tiny_and_empty_images_give_finite_values(shape: tuple[int, int, int]) -> None:
    img = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    assert math.isfinite(metrics.uiqm(img)) and math.isfinite(metrics.uciqe(img))


def test_metrics_rank_a_clear_image_above_a_hazy_one() -> None:
    clear = gradient_image(48, 64)
    veil = np.array([140, 150, 70], dtype=float)
    hazy = np.clip(0.2 * clear + 0.8 * veil, 0, 255).astype(np.uint8)
    assert metrics.uiqm(clear) > metrics.uiqm(hazy)
    assert metrics.uciqe(clear) > metrics.uciqe(hazy)


def test_downscale_keeps_aspect_and_small_images() -> None:
    img = np.zeros((480, 640, 3), np.uint8)
    assert metrics.downscale(img, 320).shape == (240, 320, 3)
    assert metrics.downscale(img, 0) is img
    assert metrics.downscale(img[:100, :200], 320).shape == (100, 200, 3)
