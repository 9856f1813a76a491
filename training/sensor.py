"""What a real camera does to an image that the renderer does not: named, seeded sensor effects.

Every effect maps an RGB image ``(H, W, 3)`` uint8 (sRGB-encoded, 0-255) to a new one of the same shape and
dtype and is pure: the same inputs give the same bytes, randomness only through an explicit
``np.random.Generator``. Effects that act on light (white balance, exposure, vignetting, sensor noise) work in
linear light, decoded with the sRGB transfer function (:func:`srgb_to_linear`) and encoded again
(:func:`linear_to_srgb`); the others act on the encoded values.

* :func:`white_balance`: per-channel gains ``(3,)`` (1 is the identity);
* :func:`exposure`: all channels times ``2 ** ev`` (``ev`` in stops, 0 is the identity);
* :func:`gamma`: the encoded values' tone curve ``255 (x / 255) ** g`` (1 is the identity);
* :func:`vignetting`: light falls off as ``1 - strength (r / r_corner) ** 2`` from the image's centre;
* :func:`sensor_noise`: shot and read noise, variance ``shot * x + read ** 2`` of linear light ``x`` in [0, 1];
* :func:`blur`: a Gaussian blur of ``sigma_px``;
* :func:`jpeg`: a JPEG round trip at ``quality`` (OpenCV's encoder, 4:2:0).

:class:`SensorConfig` holds the ranges :func:`sample_params` draws each effect's parameters from, and
:func:`apply_sensor` draws and applies the chosen effects in the order a camera applies them
(:data:`EFFECTS`: optics, then the sensor, then the image processor, then the encoder).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

EFFECTS = ("blur", "vignetting", "exposure", "noise", "white_balance", "gamma", "jpeg")
"""The effects' names, in the order :func:`apply_sensor` applies them."""


class UnknownEffectError(ValueError):
    """A sensor effect's name that is not one of :data:`EFFECTS`."""


def srgb_to_linear(rgb: ArrayLike) -> NDArray[np.float64]:
    """Encoded values (any shape) uint8 -> linear light in [0, 1] float64 (the sRGB transfer function)."""
    v = np.asarray(rgb, dtype=np.float64) / 255.0
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))


def linear_to_srgb(linear: ArrayLike) -> NDArray[np.uint8]:
    """Linear light (any shape, clipped to [0, 1]) -> encoded uint8 values, rounded; inverts :func:`srgb_to_linear`
    exactly on its 256 outputs."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    v = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.rint(v * 255.0).astype(np.uint8)


def _check_image(rgb: NDArray[np.uint8]) -> None:
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"need an (H, W, 3) uint8 image, got {rgb.dtype} {rgb.shape}")


def white_balance(rgb: NDArray[np.uint8], gains: ArrayLike) -> NDArray[np.uint8]:
    """``rgb`` (H, W, 3) uint8 with linear light of channel ``c`` times ``gains[c]`` (``gains`` (3,) > 0),
    clipped at full scale."""
    _check_image(rgb)
    g = np.asarray(gains, dtype=np.float64).reshape(3)
    if not np.all(g > 0):
        raise ValueError(f"white balance gains must be > 0, got {g}")
    return linear_to_srgb(srgb_to_linear(rgb) * g)


def exposure(rgb: NDArray[np.uint8], ev: float) -> NDArray[np.uint8]:
    """``rgb`` (H, W, 3) uint8 with linear light times ``2 ** ev`` (``ev`` in stops), clipped at full scale."""
    _check_image(rgb)
    return linear_to_srgb(srgb_to_linear(rgb) * 2.0**ev)


def gamma(rgb: NDArray[np.uint8], g: float) -> NDArray[np.uint8]:
    """``rgb`` (H, W, 3) uint8 through the tone curve ``255 (x / 255) ** g`` (``g`` > 0; < 1 brightens)."""
    _check_image(rgb)
    if g <= 0:
        raise ValueError(f"gamma must be > 0, got {g}")
    return np.rint(255.0 * np.power(rgb.astype(np.float64) / 255.0, g)).astype(np.uint8)


def vignetting_gain(shape: tuple[int, int], strength: float) -> NDArray[np.float64]:
    """The light's gain ``(H, W)`` of :func:`vignetting`: 1 at the image's centre, ``1 - strength`` at its
    corners (``r``: a pixel centre's distance to the image's centre, ``r_corner``: a corner's)."""
    if not 0.0 <= strength < 1.0:
        raise ValueError(f"vignetting strength must be in [0, 1), got {strength}")
    h, w = shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    cy, cx = (h - 1) / 2.0, (w - 1) / 2.0
    r2 = ((x - cx) ** 2 + (y - cy) ** 2) / max(cx**2 + cy**2, 1e-12)
    return 1.0 - strength * r2


def vignetting(rgb: NDArray[np.uint8], strength: float) -> NDArray[np.uint8]:
    """``rgb`` (H, W, 3) uint8 with linear light times :func:`vignetting_gain` (``strength`` in [0, 1))."""
    _check_image(rgb)
    return linear_to_srgb(srgb_to_linear(rgb) * vignetting_gain(rgb.shape[:2], strength)[..., None])


def sensor_noise(rgb: NDArray[np.uint8], rng: np.random.Generator, shot: float, read: float) -> NDArray[np.uint8]:
    """``rgb`` (H, W, 3) uint8 with Gaussian noise of variance ``shot * x + read ** 2`` added to each channel's
    linear light ``x`` in [0, 1] (``shot``: the signal-dependent part, ``read``: the std of the constant part,
    both >= 0, in units of full scale), independently per pixel and channel, drawn from ``rng``."""
    _check_image(rgb)
    if shot < 0 or read < 0:
        raise ValueError(f"noise levels must be >= 0, got shot {shot}, read {read}")
    x = srgb_to_linear(rgb)
    std = np.sqrt(shot * x + read**2)
    return linear_to_srgb(x + std * rng.standard_normal(x.shape))


def blur(rgb: NDArray[np.uint8], sigma_px: float) -> NDArray[np.uint8]:
    """``rgb`` (H, W, 3) uint8 blurred by a Gaussian of std ``sigma_px`` (px, >= 0; 0 is the identity), borders
    reflected."""
    _check_image(rgb)
    if sigma_px < 0:
        raise ValueError(f"blur sigma must be >= 0, got {sigma_px}")
    if sigma_px == 0:
        return rgb.copy()
    return np.asarray(cv2.GaussianBlur(rgb, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT_101), dtype=np.uint8)


def jpeg(rgb: NDArray[np.uint8], quality: int) -> NDArray[np.uint8]:
    """``rgb`` (H, W, 3) uint8 encoded as a JPEG of ``quality`` (1-100) and decoded again."""
    _check_image(rgb)
    if not 1 <= quality <= 100:
        raise ValueError(f"JPEG quality must be in [1, 100], got {quality}")
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
    if decoded is None:
        raise RuntimeError("OpenCV could not round-trip the image through JPEG")
    return np.asarray(cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB), dtype=np.uint8)


@dataclass(frozen=True)
class SensorConfig:
    """The ranges :func:`sample_params` draws from (uniform in each).

    Attributes:
        white_balance_gain: each channel's gain in ``[1 - this, 1 + this]``, independently.
        exposure_ev: (lo, hi) stops.
        gamma: (lo, hi) exponent of the tone curve.
        vignetting: (lo, hi) strength (the corners' loss of light).
        shot_noise: (lo, hi) the signal-dependent variance factor (full scale).
        read_noise: (lo, hi) std of the constant noise (full scale).
        blur_sigma_px: (lo, hi) px.
        jpeg_quality: (lo, hi) quality, integers inclusive.
    """

    white_balance_gain: float = 0.3
    exposure_ev: tuple[float, float] = (-1.0, 0.7)
    gamma: tuple[float, float] = (0.7, 1.4)
    vignetting: tuple[float, float] = (0.0, 0.5)
    shot_noise: tuple[float, float] = (0.0, 2e-3)
    read_noise: tuple[float, float] = (0.0, 4e-3)
    blur_sigma_px: tuple[float, float] = (0.3, 1.2)
    jpeg_quality: tuple[int, int] = (60, 95)

    def __post_init__(self) -> None:
        if not 0.0 <= self.white_balance_gain < 1.0:
            raise ValueError(f"white_balance_gain must be in [0, 1), got {self.white_balance_gain}")
        ranges = (self.exposure_ev, self.gamma, self.vignetting, self.shot_noise, self.read_noise)
        for lo, hi in (*ranges, self.blur_sigma_px, self.jpeg_quality):
            if lo > hi:
                raise ValueError(f"a range must have lo <= hi, got {self}")
        if self.gamma[0] <= 0 or self.vignetting[0] < 0 or self.vignetting[1] >= 1 or self.blur_sigma_px[0] < 0:
            raise ValueError(f"invalid sensor config {self}")
        quality_ok = 1 <= self.jpeg_quality[0] <= self.jpeg_quality[1] <= 100
        if self.shot_noise[0] < 0 or self.read_noise[0] < 0 or not quality_ok:
            raise ValueError(f"invalid sensor config {self}")


@dataclass(frozen=True)
class SensorParams:
    """One draw of every effect's parameters (:func:`sample_params`); ``noise_seed`` seeds the noise's pixels."""

    white_balance_gains: tuple[float, float, float]
    exposure_ev: float
    gamma: float
    vignetting: float
    shot_noise: float
    read_noise: float
    blur_sigma_px: float
    jpeg_quality: int
    noise_seed: int


def parse_effects(text: str) -> tuple[str, ...]:
    """``"all"`` or comma-separated names of :data:`EFFECTS` -> the names, in :data:`EFFECTS`' order, once each;
    raises :class:`UnknownEffectError` for another name or none."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return EFFECTS
    unknown = sorted(set(names) - set(EFFECTS))
    if unknown or not names:
        choices = ", ".join(EFFECTS)
        raise UnknownEffectError(f"unknown sensor effect(s) {unknown or [text]}: choose from {choices} or all")
    return tuple(e for e in EFFECTS if e in names)


def sample_params(rng: np.random.Generator, cfg: SensorConfig = SensorConfig()) -> SensorParams:
    """Every effect's parameters drawn from ``cfg``'s ranges (always all of them, so that which effects are applied
    does not change the draws of the others)."""
    g = cfg.white_balance_gain
    gains = rng.uniform(1.0 - g, 1.0 + g, 3)
    return SensorParams(
        white_balance_gains=(float(gains[0]), float(gains[1]), float(gains[2])),
        exposure_ev=float(rng.uniform(*cfg.exposure_ev)),
        gamma=float(rng.uniform(*cfg.gamma)),
        vignetting=float(rng.uniform(*cfg.vignetting)),
        shot_noise=float(rng.uniform(*cfg.shot_noise)),
        read_noise=float(rng.uniform(*cfg.read_noise)),
        blur_sigma_px=float(rng.uniform(*cfg.blur_sigma_px)),
        jpeg_quality=int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1)),
        noise_seed=int(rng.integers(0, 2**63 - 1)),
    )


def apply_params(rgb: NDArray[np.uint8], params: SensorParams, effects: Iterable[str] = EFFECTS) -> NDArray[np.uint8]:
    """``rgb`` (H, W, 3) uint8 through the ``effects`` named (any order given; applied in :data:`EFFECTS`' order)
    with ``params``; no effect: a copy."""
    chosen = set(effects)
    unknown = sorted(chosen - set(EFFECTS))
    if unknown:
        raise UnknownEffectError(f"unknown sensor effect(s) {unknown}: choose from {', '.join(EFFECTS)}")
    out = np.array(rgb, dtype=np.uint8, copy=True)
    _check_image(out)
    noise_rng = np.random.default_rng(params.noise_seed)
    steps = {
        "blur": lambda im: blur(im, params.blur_sigma_px),
        "vignetting": lambda im: vignetting(im, params.vignetting),
        "exposure": lambda im: exposure(im, params.exposure_ev),
        "noise": lambda im: sensor_noise(im, noise_rng, params.shot_noise, params.read_noise),
        "white_balance": lambda im: white_balance(im, params.white_balance_gains),
        "gamma": lambda im: gamma(im, params.gamma),
        "jpeg": lambda im: jpeg(im, params.jpeg_quality),
    }
    for name in EFFECTS:
        if name in chosen:
            out = steps[name](out)
    return out


def apply_sensor(
    rgb: NDArray[np.uint8],
    rng: np.random.Generator,
    effects: Sequence[str] = EFFECTS,
    cfg: SensorConfig = SensorConfig(),
) -> NDArray[np.uint8]:
    """``rgb`` (H, W, 3) uint8 through the ``effects`` with parameters drawn from ``cfg`` by ``rng``
    (:func:`sample_params`, :func:`apply_params`)."""
    return apply_params(rgb, sample_params(rng, cfg), effects)
