"""Patch-level augmentation: HSV jitter and small affine perturbations about the patch centre, and (off by
default) a frame's crop through the camera effects of :mod:`training.sensor` first (:func:`sensor_crop`).

An affine perturbation ``M`` (2, 2) (rotation by a small angle times a scale close to 1) warps the
image about the patch centre ``c``: the output patch shows the source point ``c + M^-1 d`` at offset
``d`` from its centre. The corners move the same way, ``p' - c = M (p - c)``, so targets stay exact
(:func:`warp_offsets`). With ``M = I`` :func:`warp_patches` equals ``service.patches.extract_patches``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from training.sensor import EFFECTS, SensorConfig, apply_sensor


@dataclass(frozen=True)
class AugmentConfig:
    """Ranges of the random perturbations (uniform in each range).

    Attributes:
        hue_shift_deg: hue shifted by up to ± this (degrees of the 360° hue circle).
        saturation_scale: saturation multiplied by a factor in this range.
        value_scale: brightness multiplied by a factor in this range.
        rotation_deg: in-plane rotation about the patch centre up to ± this.
        scale_range: isotropic scale about the patch centre in this range.
        noise_std: std of additive Gaussian pixel noise (0-255 units), drawn per patch in [0, noise_std].
        sensor_probability: chance that a training frame's crop goes through every camera effect of
            :mod:`training.sensor` (parameters drawn from ``sensor``) before its patches are cut (:func:`sensor_crop`);
            0 draws nothing, so a run without it draws the same batches as before the option existed.
        sensor: the camera effects' ranges.
    """

    hue_shift_deg: float = 10.0
    saturation_scale: tuple[float, float] = (0.7, 1.3)
    value_scale: tuple[float, float] = (0.7, 1.3)
    rotation_deg: float = 10.0
    scale_range: tuple[float, float] = (0.9, 1.1)
    noise_std: float = 4.0
    sensor_probability: float = 0.0
    sensor: SensorConfig = field(default_factory=SensorConfig)

    def __post_init__(self) -> None:
        if not 0.0 <= self.sensor_probability <= 1.0:
            raise ValueError(f"sensor_probability must be in [0, 1], got {self.sensor_probability}")


NO_AUGMENTATION = AugmentConfig(
    hue_shift_deg=0.0,
    saturation_scale=(1.0, 1.0),
    value_scale=(1.0, 1.0),
    rotation_deg=0.0,
    scale_range=(1.0, 1.0),
    noise_std=0.0,
)


def sensor_crop(rgb: NDArray[np.uint8], rng: np.random.Generator, cfg: AugmentConfig) -> NDArray[np.uint8]:
    """A frame's crop ``(h, w, 3)`` uint8 through the camera effects (:func:`training.sensor.apply_sensor`) with
    chance ``cfg.sensor_probability``; the crop's centre stands for the image's centre (vignetting). With
    probability 0 the crop itself, and ``rng`` is not drawn from."""
    if cfg.sensor_probability <= 0.0 or rng.random() >= cfg.sensor_probability:
        return rgb
    return apply_sensor(rgb, rng, EFFECTS, cfg.sensor)


def random_affines(n: int, rng: np.random.Generator, cfg: AugmentConfig) -> NDArray[np.float64]:
    """Random rotation-scale matrices ``(n, 2, 2)`` acting on pixel offsets ``(dx, dy)``."""
    a = np.radians(rng.uniform(-cfg.rotation_deg, cfg.rotation_deg, n))
    s = rng.uniform(cfg.scale_range[0], cfg.scale_range[1], n)
    cos, sin = np.cos(a) * s, np.sin(a) * s
    return np.stack([np.stack([cos, -sin], axis=1), np.stack([sin, cos], axis=1)], axis=1)


def warp_offsets(offsets_xy: ArrayLike, M: NDArray[np.float64]) -> NDArray[np.float64]:
    """Offsets ``(N, K, 2)`` px from the patch centres, transformed by ``M`` ``(N, 2, 2)``."""
    off = np.asarray(offsets_xy, dtype=np.float64)
    return np.einsum("nij,nkj->nki", M, off)


def warp_patches(
    image_rgb: NDArray[np.uint8], centres_xy: ArrayLike, M: NDArray[np.float64], size: int
) -> NDArray[np.uint8]:
    """Patches ``(N, size, size, 3)`` of ``image_rgb`` (H, W, 3) at integer ``centres_xy`` (N, 2), warped by ``M``.

    Bilinear sampling, zeros outside the image (as ``service.patches.extract_patches``).
    """
    c = np.asarray(centres_xy, dtype=np.float64).reshape(-1, 2)
    out = np.empty((len(c), size, size, 3), dtype=np.uint8)
    half = size // 2
    for i in range(len(c)):
        A = np.empty((2, 3), dtype=np.float64)
        A[:, :2] = M[i]
        A[:, 2] = half - M[i] @ c[i]
        out[i] = cv2.warpAffine(
            image_rgb, A, (size, size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0
        )
    return out


def hsv_jitter(patches: NDArray[np.uint8], rng: np.random.Generator, cfg: AugmentConfig) -> NDArray[np.uint8]:
    """Per-patch random hue shift, saturation and value scaling of RGB patches ``(N, P, P, 3)`` uint8."""
    n, p = patches.shape[0], patches.shape[1]
    if n == 0:
        return patches.copy()
    hsv = cv2.cvtColor(np.ascontiguousarray(patches.reshape(n * p, p, 3)), cv2.COLOR_RGB2HSV).astype(np.float32)
    hsv = hsv.reshape(n, p, p, 3)
    dh = (
        np.asarray(rng.uniform(-cfg.hue_shift_deg, cfg.hue_shift_deg, n), dtype=np.float32) / 2.0
    )  # OpenCV hue is 0..180
    ds = np.asarray(rng.uniform(*cfg.saturation_scale, n), dtype=np.float32)
    dv = np.asarray(rng.uniform(*cfg.value_scale, n), dtype=np.float32)
    hsv[..., 0] = np.mod(hsv[..., 0] + dh[:, None, None], 180.0)
    hsv[..., 1] = np.clip(hsv[..., 1] * ds[:, None, None], 0.0, 255.0)
    hsv[..., 2] = np.clip(hsv[..., 2] * dv[:, None, None], 0.0, 255.0)
    rgb = cv2.cvtColor(hsv.reshape(n * p, p, 3).astype(np.uint8), cv2.COLOR_HSV2RGB).reshape(n, p, p, 3)
    if cfg.noise_std > 0:
        std = np.asarray(rng.uniform(0.0, cfg.noise_std, n), dtype=np.float32)
        noisy = rgb.astype(np.float32) + rng.standard_normal(rgb.shape, dtype=np.float32) * std[:, None, None, None]
        rgb = np.clip(noisy, 0.0, 255.0).astype(np.uint8)
    return np.asarray(rgb, dtype=np.uint8)
