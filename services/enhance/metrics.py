"""No-reference underwater image quality: UIQM (Panetta et al. 2016) and UCIQE (Yang & Sowmya 2015).

Implementations are not interchangeable across published code; this is the one the project pins
(tests/enhance/test_metrics.py), so compare values only within it. Choices made:

UIQM = 0.0282 UICM + 0.2953 UISM + 3.5753 UIConM on RGB in [0, 255]:
- UICM = -0.0268 sqrt(mu_RG^2 + mu_YB^2) + 0.1586 sqrt(s2_RG + s2_YB), RG = R - G, YB = (R + G)/2 - B,
  mu the asymmetric alpha-trimmed mean (alpha_L = alpha_R = 0.1: drop ceil(0.1 K) lowest and
  floor(0.1 K) highest), s2 = mean((x - mu)^2) over all K pixels.
- UISM = sum_c lambda_c EME(|Sobel(c)| * c), lambda = (0.299, 0.587, 0.114) for R, G, B;
  EME = 2/(k1 k2) sum log(max/min) over 8x8 blocks (natural log); a block with min or max 0 adds 0.
- UIConM = logAMEE of the gray intensity over 8x8 blocks: -1/(k1 k2) sum m log m with the block
  Michelson contrast m = (max - min)/(max + min), a block with m = 0 adding 0. This is the form used by
  the widely copied reference code (xueleichen/PSNR-SSIM-UCIQE-UIQM-Python, FUnIE-GAN); the paper writes
  the sums with PLIP operators, which this version does not use.
The image is cropped to a multiple of 8 pixels for the block measures.

UCIQE = 0.4680 sigma_c + 0.2745 con_l + 0.2576 mu_s in CIELab (D65, sRGB) scaled by 1/100
(L in [0, 1]): sigma_c = std of chroma sqrt(a^2 + b^2), con_l = L at the 99th minus the 1st
percentile (nearest rank), mu_s = mean of chroma / sqrt(chroma^2 + L^2) (0 where both are 0).
Every function returns a finite float for any non-empty uint8 BGR image, constant ones included.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

UIQM_C = (0.0282, 0.2953, 3.5753)
UCIQE_C = (0.4680, 0.2745, 0.2576)
LAMBDA_RGB = (0.299, 0.587, 0.114)
BLOCK = 8


def _finite(x: float) -> float:
    return float(x) if math.isfinite(x) else 0.0


def trimmed_mean(x: np.ndarray, alpha_l: float = 0.1, alpha_r: float = 0.1) -> float:
    flat = x.reshape(-1).astype(np.float64)
    k = flat.size
    lo, hi = math.ceil(alpha_l * k), k - math.floor(alpha_r * k)
    if hi <= lo:
        return float(np.mean(flat))
    # Partitioning at both cut points leaves exactly the kept order statistics in [lo, hi).
    part = np.partition(flat, (lo, hi - 1))
    return float(part[lo:hi].mean())


def uicm(rgb: np.ndarray) -> float:
    r, g, b = (rgb[:, :, i].astype(np.float64) for i in range(3))
    rg = r - g
    yb = (r + g) / 2.0 - b
    mu_rg, mu_yb = trimmed_mean(rg), trimmed_mean(yb)
    s2_rg = float(np.mean((rg - mu_rg) ** 2))
    s2_yb = float(np.mean((yb - mu_yb) ** 2))
    return -0.0268 * math.sqrt(mu_rg**2 + mu_yb**2) + 0.1586 * math.sqrt(s2_rg + s2_yb)


def _blocks(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Max and min of each BLOCK x BLOCK block (image cropped to whole blocks)."""
    k1, k2 = x.shape[0] // BLOCK, x.shape[1] // BLOCK
    if k1 == 0 or k2 == 0:
        return np.zeros((0, 0)), np.zeros((0, 0))
    # A max/min filter anchored at the window's top-left corner, sampled every BLOCK pixels (exact, and
    # several times faster than numpy's strided block reduction).
    crop = np.ascontiguousarray(x[: k1 * BLOCK, : k2 * BLOCK], dtype=np.float64)
    kernel = np.ones((BLOCK, BLOCK), np.uint8)
    bmax = cv2.dilate(crop, kernel, anchor=(0, 0))[::BLOCK, ::BLOCK]
    bmin = cv2.erode(crop, kernel, anchor=(0, 0))[::BLOCK, ::BLOCK]
    return bmax, bmin


def eme(x: np.ndarray) -> float:
    bmax, bmin = _blocks(x)
    if bmax.size == 0:
        return 0.0
    ok = (bmin > 0) & (bmax > 0)
    total = float(np.log(bmax[ok] / bmin[ok]).sum())
    return 2.0 / bmax.size * total


def sobel_mag(x: np.ndarray) -> np.ndarray:
    dx = cv2.Sobel(x, cv2.CV_64F, 1, 0, ksize=3, borderType=cv2.BORDER_REFLECT)
    dy = cv2.Sobel(x, cv2.CV_64F, 0, 1, ksize=3, borderType=cv2.BORDER_REFLECT)
    return np.sqrt(dx * dx + dy * dy)


def uism(rgb: np.ndarray) -> float:
    total = 0.0
    for c, lam in enumerate(LAMBDA_RGB):
        ch = rgb[:, :, c].astype(np.float64)
        total += lam * eme(sobel_mag(ch) * ch)
    return total


def uiconm(gray: np.ndarray) -> float:
    bmax, bmin = _blocks(gray.astype(np.float64))
    if bmax.size == 0:
        return 0.0
    top, bot = bmax - bmin, bmax + bmin
    ok = (top > 0) & (bot > 0)
    m = top[ok] / bot[ok]
    return float(-(m * np.log(m)).sum() / bmax.size)


def uiqm(bgr: np.ndarray) -> float:
    if bgr.size == 0:
        return 0.0
    rgb = np.ascontiguousarray(bgr[:, :, ::-1])
    gray = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    c1, c2, c3 = UIQM_C
    return _finite(c1 * uicm(rgb) + c2 * uism(rgb) + c3 * uiconm(gray))


def lab_scaled(bgr: np.ndarray) -> np.ndarray:
    """CIELab (D65) of an 8-bit sRGB image, every channel divided by 100."""
    lab = cv2.cvtColor(bgr.astype(np.float32) * np.float32(1.0 / 255.0), cv2.COLOR_BGR2LAB)
    return lab.astype(np.float64) / 100.0


def uciqe(bgr: np.ndarray) -> float:
    if bgr.size == 0:
        return 0.0
    lab = lab_scaled(bgr)
    lum, a, b = lab[:, :, 0].reshape(-1), lab[:, :, 1].reshape(-1), lab[:, :, 2].reshape(-1)
    chroma = np.sqrt(a * a + b * b)
    sigma_c = float(np.std(chroma))
    n = lum.size
    lo_i, hi_i = int(0.01 * (n - 1)), int(0.99 * (n - 1))
    part = np.partition(lum, (lo_i, hi_i))
    con_l = float(part[hi_i] - part[lo_i])
    den = np.sqrt(chroma * chroma + lum * lum)
    sat = np.divide(chroma, den, out=np.zeros_like(chroma), where=den > 0)
    c1, c2, c3 = UCIQE_C
    return _finite(c1 * sigma_c + c2 * con_l + c3 * float(sat.mean()))


def downscale(bgr: np.ndarray, max_width_px: int) -> np.ndarray:
    """The copy the metrics run on (area-averaged); metric values depend on it, so it is configured."""
    h, w = bgr.shape[:2]
    if max_width_px <= 0 or w <= max_width_px:
        return bgr
    nh = max(1, round(h * max_width_px / w))
    return cv2.resize(bgr, (max_width_px, nh), interpolation=cv2.INTER_AREA)
