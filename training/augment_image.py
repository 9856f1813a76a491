"""Photometric augmentation of a composed image: HSV jitter, Gaussian noise and blur."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges the augmentation samples from (uniform).

    Attributes:
        hue_shift_deg: max absolute hue shift in degrees.
        saturation_scale, value_scale: (lo, hi) multiplicative factors.
        noise_sigma: (lo, hi) std of additive Gaussian noise, in 0-255 grey levels.
        blur_probability: chance of a Gaussian blur.
        blur_sigma: (lo, hi) blur std in px.
    """

    hue_shift_deg: float = 8.0
    saturation_scale: tuple[float, float] = (0.75, 1.25)
    value_scale: tuple[float, float] = (0.75, 1.2)
    noise_sigma: tuple[float, float] = (0.0, 6.0)
    blur_probability: float = 0.4
    blur_sigma: tuple[float, float] = (0.3, 1.2)


NO_AUGMENT = AugmentConfig(0.0, (1.0, 1.0), (1.0, 1.0), (0.0, 0.0), 0.0, (0.0, 0.0))


def hsv_jitter(
    rgb: NDArray[np.uint8], hue_shift_deg: float, saturation_scale: float, value_scale: float
) -> NDArray[np.uint8]:
    """Shift hue by ``hue_shift_deg`` and scale saturation and value of ``rgb`` (H, W, 3) uint8."""
    hsv = cv2.cvtColor(rgb.astype(np.float32) / 255.0, cv2.COLOR_RGB2HSV)  # float: H in degrees, S, V in [0, 1]
    hsv[..., 0] = np.mod(hsv[..., 0] + hue_shift_deg, 360.0)
    hsv[..., 1] = np.clip(hsv[..., 1] * saturation_scale, 0.0, 1.0)
    hsv[..., 2] = np.clip(hsv[..., 2] * value_scale, 0.0, 1.0)
    out = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)


def augment(rng: np.random.Generator, rgb: NDArray[np.uint8], cfg: AugmentConfig) -> NDArray[np.uint8]:
    """HSV jitter, then optional blur, then Gaussian noise on ``rgb`` (H, W, 3) uint8; returns a new image."""
    out = hsv_jitter(
        rgb,
        rng.uniform(-cfg.hue_shift_deg, cfg.hue_shift_deg),
        rng.uniform(*cfg.saturation_scale),
        rng.uniform(*cfg.value_scale),
    )
    if rng.random() < cfg.blur_probability:
        out = np.asarray(cv2.GaussianBlur(out, (0, 0), rng.uniform(*cfg.blur_sigma)), dtype=np.uint8)
    sigma = rng.uniform(*cfg.noise_sigma)
    if sigma > 0:
        noise = rng.normal(0.0, sigma, out.shape).astype(np.float32)
        out = np.clip(out.astype(np.float32) + noise, 0, 255).astype(np.uint8)
    return np.asarray(out)
