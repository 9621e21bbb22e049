"""Underwater enhancement stages on 8-bit BGR images: pure functions, no I/O.

Stages (names used in config):
- `color`: red-channel compensation (Ancuti et al. 2018) then gray-world white balance (cv2 has no
  xphoto in the headless wheel, so gray-world is written here).
- `stretch`: global levels (low/high quantiles to 0/255, gain capped); one curve for all channels by default.
- `clahe`: CLAHE on the L channel of Lab.
- `udcp`: underwater dark channel prior (Drews et al. 2013): dark channel on G and B only, transmission
  refined by a guided filter (no ximgproc in the headless wheel: `guided_filter` below). The transmission
  is estimated on a downscaled copy (`udcp_scale`) and upsampled; the recovery runs at full resolution.
- `gamma`: a lookup-table gamma curve.
- `unsharp`: unsharp masking.
- `fusion`: Ancuti et al. 2018 colour balance + multi-scale fusion (the stronger, slower option).
An empty stage list (`off`) passes frames through.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import cv2
import numpy as np

from shared.config import ConfigError

STAGES = ("color", "stretch", "clahe", "udcp", "gamma", "unsharp", "fusion")
# Chosen to meet >= 150 fps at 640x480 on one core (bench/bench_enhance.py) while raising UCIQE, UIQM and the
# pillar detection rate at 0.5-18 NTU (tools/enhance_compare.py): dehaze first (the veil estimate is best on
# the raw frame), then colour balance, global levels and sharpening. CLAHE (two full-size Lab conversions)
# and fusion stay options.
DEFAULT_STAGES = ("udcp", "color", "stretch", "unsharp")


@dataclasses.dataclass(frozen=True, kw_only=True)
class PipelineParams:
    """Parameters of every stage (only the stages in use read theirs)."""

    red_alpha: float = 1.0  # Ancuti's alpha for red compensation; 0 disables it
    wb_max_gain: float = 4.0  # gray-world gain limit, so a near-monochrome frame is not blown up
    # The enhance service's gray-world means follow the water with this time constant of frame time
    # (WhiteBalance); 0: each frame balanced on its own means (as `enhance` without a WhiteBalance).
    wb_time_constant_s: float = 3.0
    stretch_low: float = 0.005  # per-channel levels: these quantiles map to 0 and 255
    stretch_high: float = 0.995
    stretch_max_gain: float = 6.0  # so a nearly flat frame's noise is not blown up
    stretch_per_channel: bool = False  # True: levels per channel (also white-balances, shifts hue)
    clahe_clip: float = 2.0
    clahe_tiles: int = 8
    udcp_patch_px: int = 15  # dark-channel window at full resolution
    udcp_omega: float = 0.95  # keep a little haze so far objects still look far
    udcp_t_min: float = 0.1
    # Background light below this (fraction of full scale, brightest channel): the frame is light-limited,
    # not haze-limited, and dehazing would only amplify noise and clip it to black, so udcp leaves it.
    udcp_min_veil: float = 0.1
    udcp_scale: float = 0.25  # transmission computed at this fraction of the resolution
    udcp_gf_radius_px: int = 30  # guided-filter window at full resolution
    udcp_gf_eps: float = 1e-3
    gamma: float = 0.8  # < 1 brightens
    unsharp_sigma_px: float = 2.0
    unsharp_amount: float = 0.6
    fusion_gamma: float = 2.0
    fusion_levels: int = 5

    def __post_init__(self) -> None:
        checks = {
            "red_alpha": 0.0 <= self.red_alpha <= 4.0,
            "wb_max_gain": self.wb_max_gain >= 1.0,
            "wb_time_constant_s": 0.0 <= self.wb_time_constant_s <= 3600.0,
            "stretch_low": 0.0 <= self.stretch_low < self.stretch_high,
            "stretch_high": self.stretch_low < self.stretch_high <= 1.0,
            "stretch_max_gain": self.stretch_max_gain >= 1.0,
            "clahe_clip": self.clahe_clip > 0.0,
            "clahe_tiles": 1 <= self.clahe_tiles <= 64,
            "udcp_patch_px": self.udcp_patch_px >= 1,
            "udcp_omega": 0.0 < self.udcp_omega <= 1.0,
            "udcp_t_min": 0.01 <= self.udcp_t_min <= 1.0,
            "udcp_min_veil": 0.0 <= self.udcp_min_veil < 1.0,
            "udcp_scale": 0.05 <= self.udcp_scale <= 1.0,
            "udcp_gf_radius_px": self.udcp_gf_radius_px >= 1,
            "udcp_gf_eps": self.udcp_gf_eps > 0.0,
            "gamma": 0.05 <= self.gamma <= 10.0,
            "unsharp_sigma_px": self.unsharp_sigma_px > 0.0,
            "unsharp_amount": 0.0 <= self.unsharp_amount <= 10.0,
            "fusion_gamma": 0.05 <= self.fusion_gamma <= 10.0,
            "fusion_levels": 1 <= self.fusion_levels <= 10,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ConfigError(
                f"{bad[0]}: out of range" + (f" (also {', '.join(bad[1:])})" if bad[1:] else "")
            )


def _f32(bgr: np.ndarray) -> np.ndarray:
    return bgr.astype(np.float32) * np.float32(1.0 / 255.0)


def _u8(img: np.ndarray) -> np.ndarray:
    return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


def guided_filter(guide: np.ndarray, src: np.ndarray, radius_px: int, eps: float) -> np.ndarray:
    """He et al.'s guided filter (gray guide), float32 in and out, with box means of side 2r+1."""
    ksize = (2 * radius_px + 1, 2 * radius_px + 1)

    def mean(x: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(x, cv2.CV_32F, ksize, borderType=cv2.BORDER_REFLECT)

    mean_i, mean_p = mean(guide), mean(src)
    cov_ip = mean(guide * src) - mean_i * mean_p
    var_i = mean(guide * guide) - mean_i * mean_i
    a = cov_ip / (var_i + np.float32(eps))
    b = mean_p - a * mean_i
    return mean(a) * guide + mean(b)


def red_compensate(bgr: np.ndarray, alpha: float) -> np.ndarray:
    """I_rc = I_r + alpha (mean_g - mean_r)(1 - I_r) I_g (values in [0, 1]); only when red is the weak one."""
    b, g, r = cv2.split(bgr)
    k = alpha * (cv2.mean(g)[0] - cv2.mean(r)[0]) / 255.0
    if k <= 0.0:
        return bgr
    # In 8-bit units: r + k (255 - r) g / 255, with OpenCV's saturating, rounding arithmetic.
    term = cv2.multiply(cv2.bitwise_not(r), g, scale=k / 255.0, dtype=cv2.CV_8U)  # not(r) = 255 - r
    return cv2.merge((b, g, cv2.add(r, term)))


def gray_world(bgr: np.ndarray, max_gain: float, means: Sequence[float] | None = None) -> np.ndarray:
    """Scale each channel so its mean equals the mean over channels (gains limited to [1/max, max]);
    `means`: the channel means to balance on instead of this frame's (WhiteBalance)."""
    means = cv2.mean(bgr)[:3] if means is None else means
    gray = sum(means) / 3.0
    if gray <= 0.0:
        return bgr
    gains = np.array([min(max(gray / max(m, 1e-6), 1.0 / max_gain), max_gain) for m in means])
    # One per-channel lookup table: much cheaper than a per-pixel multiply.
    lut = np.clip(np.arange(256)[:, None] * gains[None, :] + 0.5, 0, 255).astype(np.uint8).reshape(256, 1, 3)
    return cv2.LUT(bgr, lut)


@dataclasses.dataclass
class WhiteBalance:
    """Gray-world channel means that follow the water with a time constant, as a camera's auto white
    balance does. Balanced on its own means, a frame that an object fills comes out grey: a yellow
    pillar 0.4 m ahead in murky water turned into white lamp glow and read as a pillar 1.6 m away.
    The water's cast changes slowly; what fills the view can change within a second."""

    time_constant_s: float
    means: tuple[float, float, float] | None = None
    stamp_s: float = 0.0

    def follow(self, means: Sequence[float], stamp_s: float) -> tuple[float, float, float]:
        """The means to balance this frame on, after taking in its own (`stamp_s`: frame time)."""
        new = (float(means[0]), float(means[1]), float(means[2]))
        dt = stamp_s - self.stamp_s
        if self.means is None or self.time_constant_s <= 0.0 or not 0.0 <= dt < 1e6:
            self.means = new  # the first frame, or time went back (a restart): start from this one
        else:
            a = 1.0 - math.exp(-dt / self.time_constant_s)
            self.means = (
                self.means[0] + a * (new[0] - self.means[0]),
                self.means[1] + a * (new[1] - self.means[1]),
                self.means[2] + a * (new[2] - self.means[2]),
            )
        self.stamp_s = stamp_s
        return self.means


def color_balance(
    bgr: np.ndarray, p: PipelineParams, wb: WhiteBalance | None = None, stamp_s: float = 0.0
) -> np.ndarray:
    out = red_compensate(bgr, p.red_alpha) if p.red_alpha > 0.0 else bgr
    return gray_world(out, p.wb_max_gain, None if wb is None else wb.follow(cv2.mean(out)[:3], stamp_s))


def _levels(counts: np.ndarray, n: int, p: PipelineParams) -> np.ndarray:
    """Levels LUT from a histogram: the low/high quantiles map to 0 and 255 (gain capped)."""
    cdf = np.cumsum(counts)
    lo = float(np.searchsorted(cdf, p.stretch_low * n))
    hi = float(np.searchsorted(cdf, p.stretch_high * n))
    gain = min(255.0 / max(hi - lo, 1.0), p.stretch_max_gain)
    # With a capped gain, stretch about the middle of the range instead of pinning the low end to 0.
    base = 0.0 if gain * (hi - lo) >= 254.0 else 127.5 - gain * (hi - lo) / 2.0
    return np.clip(base + (np.arange(256) - lo) * gain + 0.5, 0, 255).astype(np.uint8)


def stretch(bgr: np.ndarray, p: PipelineParams) -> np.ndarray:
    """Global levels from a 1-in-16 pixel sample: one curve for all channels (keeps hue) or one per channel."""
    sample = bgr[::4, ::4].reshape(-1, 3)
    if p.stretch_per_channel:
        luts = [_levels(np.bincount(sample[:, c], minlength=256), sample.shape[0], p) for c in range(3)]
        return cv2.LUT(bgr, np.stack(luts, axis=1).reshape(256, 1, 3))
    return cv2.LUT(bgr, _levels(np.bincount(sample.reshape(-1), minlength=256), sample.size, p))


def clahe_l(bgr: np.ndarray, p: PipelineParams) -> np.ndarray:
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB)
    clahe = cv2.createCLAHE(clipLimit=p.clahe_clip, tileGridSize=(p.clahe_tiles, p.clahe_tiles))
    lab[:, :, 0] = clahe.apply(np.ascontiguousarray(lab[:, :, 0]))
    return cv2.cvtColor(lab, cv2.COLOR_LAB2BGR)


def udcp_transmission(small: np.ndarray, p: PipelineParams, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Background light A (BGR, [0,1]) and refined transmission of a float32 BGR image in [0, 1]."""
    patch = max(1, round(p.udcp_patch_px * scale))
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (patch, patch))
    gb_min = np.minimum(small[:, :, 0], small[:, :, 1])
    dark = cv2.erode(gb_min, kernel)
    # A: mean colour of the brightest 0.1 % of the dark channel (the most haze-opaque pixels). Clipped pixels
    # are left out: they are a lamp-lit object, not veil (the veil never saturates under auto exposure).
    clipped = cv2.dilate(small.max(axis=2), kernel) >= 0.98
    flat = np.where(clipped, -1.0, dark).reshape(-1) if not clipped.all() else dark.reshape(-1)
    n = max(1, flat.size // 1000)
    idx = np.argpartition(flat, flat.size - n)[flat.size - n :]
    a = small.reshape(-1, 3)[idx].mean(axis=0)
    a = np.maximum(a, 1e-3).astype(np.float32)
    norm_min = np.minimum(small[:, :, 0] / a[0], small[:, :, 1] / a[1])
    t = 1.0 - p.udcp_omega * cv2.erode(norm_min, kernel)
    guide = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
    radius = max(1, round(p.udcp_gf_radius_px * scale))
    t = guided_filter(guide, t.astype(np.float32), radius, p.udcp_gf_eps)
    return a, np.clip(t, p.udcp_t_min, 1.0).astype(np.float32)


def udcp(bgr: np.ndarray, p: PipelineParams) -> np.ndarray:
    h, w = bgr.shape[:2]
    sw, sh = max(1, round(w * p.udcp_scale)), max(1, round(h * p.udcp_scale))
    resized = (sw, sh) != (w, h)
    small = _f32(cv2.resize(bgr, (sw, sh), interpolation=cv2.INTER_AREA) if resized else bgr)
    a, t = udcp_transmission(small, p, sw / w)
    if float(a.max()) < p.udcp_min_veil:
        return bgr
    # J = (I - A)/t + A = I/t + A(1 - 1/t): gain and offset maps built at low resolution, upsampled together.
    inv_t = 1.0 / t
    a255 = a * np.float32(255.0)
    gain = cv2.merge((inv_t, inv_t, inv_t))
    offset = cv2.merge([a255[c] * (1.0 - inv_t) for c in range(3)])
    if resized:  # 3-channel float resizes are vectorised in OpenCV (6-channel ones are not)
        gain = cv2.resize(gain, (w, h), interpolation=cv2.INTER_LINEAR)
        offset = cv2.resize(offset, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.add(cv2.multiply(bgr, gain, dtype=cv2.CV_32F), offset, dtype=cv2.CV_8U)


def gamma_lut(bgr: np.ndarray, p: PipelineParams) -> np.ndarray:
    lut = np.clip(((np.arange(256) / 255.0) ** p.gamma) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return cv2.LUT(bgr, lut)


def unsharp(bgr: np.ndarray, p: PipelineParams) -> np.ndarray:
    blur = cv2.GaussianBlur(bgr, (0, 0), p.unsharp_sigma_px)
    return cv2.addWeighted(bgr, 1.0 + p.unsharp_amount, blur, -p.unsharp_amount, 0.0)


def _stretch(img: np.ndarray) -> np.ndarray:
    lo, hi = float(img.min()), float(img.max())
    return (img - lo) / (hi - lo) if hi > lo else np.zeros_like(img)


def _fusion_weight(img: np.ndarray) -> np.ndarray:
    """Ancuti's aggregated weight: Laplacian contrast + saliency + saturation (float32 BGR in [0,1])."""
    lum = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    w_lap = np.abs(cv2.Laplacian(lum, cv2.CV_32F))
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2LAB)
    blur = cv2.GaussianBlur(lab, (5, 5), 0)
    mean = lab.reshape(-1, 3).mean(axis=0)
    w_sal = np.sqrt(((blur - mean) ** 2).sum(axis=2)) / 100.0  # Achanta saliency, Lab scaled to ~[0,1]
    w_sat = np.sqrt(((img - lum[:, :, None]) ** 2).mean(axis=2))
    return (w_lap + w_sal + w_sat).astype(np.float32)


def _gauss_pyr(img: np.ndarray, levels: int) -> list[np.ndarray]:
    out = [img]
    for _ in range(levels - 1):
        out.append(cv2.pyrDown(out[-1]))
    return out


def _lap_pyr(img: np.ndarray, levels: int) -> list[np.ndarray]:
    g = _gauss_pyr(img, levels)
    out = []
    for i in range(levels - 1):
        up = cv2.pyrUp(g[i + 1], dstsize=(g[i].shape[1], g[i].shape[0]))
        out.append(g[i] - up)
    out.append(g[-1])
    return out


def _collapse(pyr: list[np.ndarray]) -> np.ndarray:
    """Inverse of `_lap_pyr`."""
    out = pyr[-1]
    for i in range(len(pyr) - 2, -1, -1):
        out = cv2.pyrUp(out, dstsize=(pyr[i].shape[1], pyr[i].shape[0])) + pyr[i]
    return out


def fusion(bgr: np.ndarray, p: PipelineParams) -> np.ndarray:
    """Ancuti et al. 2018: fuse a gamma-corrected and a sharpened version of the white-balanced image."""
    wb = _f32(color_balance(bgr, p))
    in1 = np.power(wb, np.float32(p.fusion_gamma))
    blur = cv2.GaussianBlur(wb, (0, 0), 2.0)
    in2 = np.clip((wb + _stretch(wb - blur)) / 2.0, 0.0, 1.0).astype(np.float32)  # normalised unsharp mask
    w1, w2 = _fusion_weight(in1), _fusion_weight(in2)
    delta = np.float32(0.1)
    total = w1 + w2 + 2 * delta
    w1, w2 = (w1 + delta) / total, (w2 + delta) / total
    h, w = bgr.shape[:2]
    levels = max(1, min(p.fusion_levels, int(np.log2(max(1, min(h, w)))) - 2))
    gw1, gw2 = _gauss_pyr(w1, levels), _gauss_pyr(w2, levels)
    l1, l2 = _lap_pyr(in1, levels), _lap_pyr(in2, levels)
    fused = [l1[i] * gw1[i][:, :, None] + l2[i] * gw2[i][:, :, None] for i in range(levels)]
    return _u8(_collapse(fused))


STAGE_FNS: dict[str, Callable[[np.ndarray, PipelineParams], np.ndarray]] = {
    "color": color_balance,
    "stretch": stretch,
    "clahe": clahe_l,
    "udcp": udcp,
    "gamma": gamma_lut,
    "unsharp": unsharp,
    "fusion": fusion,
}


def validate_stages(stages: Sequence[str]) -> tuple[str, ...]:
    unknown = [s for s in stages if s not in STAGE_FNS]
    if unknown:
        raise ConfigError(f"unknown stage(s) {unknown}; known: {', '.join(STAGES)} (empty list = off)")
    return tuple(stages)


def pipeline_name(stages: Sequence[str]) -> str:
    return "+".join(stages) if stages else "off"


def enhance(
    bgr: np.ndarray,
    stages: Sequence[str],
    params: PipelineParams,
    wb: WhiteBalance | None = None,
    stamp_s: float = 0.0,
) -> np.ndarray:
    """Run the stages in order on an HxWx3 uint8 BGR image; returns a new uint8 BGR image. `wb`: the
    colour stage balances on its followed means (a frame stream's state) instead of the frame's own."""
    out = bgr
    for name in stages:
        out = (
            color_balance(out, params, wb, stamp_s)
            if name == "color" and wb is not None
            else STAGE_FNS[name](out, params)
        )
    return out if out is not bgr else bgr.copy()
