"""Appearance pools: real photographs bundled with scikit-image (offline) and procedural textures.

A pool is what one split may see: backgrounds and occluder textures of the ``"train"`` pool never
appear in the ``"test"`` pool, so a test set can hold backgrounds and occluders never seen in training.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import skimage.data
from numpy.typing import NDArray

PoolName = Literal["train", "test"]

PHOTO_POOLS: dict[str, tuple[str, ...]] = {
    "train": ("astronaut", "coffee", "chelsea", "rocket", "immunohistochemistry", "camera", "brick", "grass"),
    "test": ("hubble_deep_field", "retina", "motorcycle_left", "gravel", "moon", "coins", "page", "clock"),
}
TEXTURE_POOLS: dict[str, tuple[str, ...]] = {
    "train": ("noise", "stripes", "gradient"),
    "test": ("checkers", "dots", "waves"),
}
PHOTO_PROBABILITY = 0.6


class PoolError(KeyError):
    """An unknown pool, photo or texture family."""


def load_photo(name: str) -> NDArray[np.uint8]:
    """One scikit-image bundled photograph (H, W, 3) uint8 RGB (grey ones replicated to 3 channels)."""
    if name == "motorcycle_left":
        im = np.asarray(skimage.data.stereo_motorcycle()[0])
    else:
        loader: Callable[[], NDArray[np.uint8]] | None = getattr(skimage.data, name, None)
        if loader is None:
            raise PoolError(f"scikit-image has no bundled image {name!r}")
        im = np.asarray(loader())
    if im.ndim == 2:
        im = np.repeat(im[:, :, None], 3, axis=2)
    return np.ascontiguousarray(im[:, :, :3].astype(np.uint8))


def _random_colour(rng: np.random.Generator) -> NDArray[np.float64]:
    return rng.uniform(0.0, 255.0, 3)


def _coords(rng: np.random.Generator, width: int, height: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixel coordinates (H, W) rotated by a random angle: (along, across)."""
    theta = rng.uniform(0, np.pi)
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    return xs * np.cos(theta) + ys * np.sin(theta), -xs * np.sin(theta) + ys * np.cos(theta)


def _lerp(t: NDArray[np.float64], c0: NDArray[np.float64], c1: NDArray[np.float64]) -> NDArray[np.uint8]:
    out = c0[None, None, :] * (1.0 - t[:, :, None]) + c1[None, None, :] * t[:, :, None]
    return np.clip(out, 0, 255).astype(np.uint8)


def _noise(rng: np.random.Generator, width: int, height: int) -> NDArray[np.uint8]:
    acc = np.zeros((height, width), np.float32)
    cells = int(rng.integers(3, 8))
    amp, total = 1.0, 0.0
    for _ in range(4):
        grid = rng.random((cells, max(2, cells * width // height))).astype(np.float32)
        acc += amp * cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
        cells *= 2
    t = np.clip(acc / total, 0, 1).astype(np.float64)
    return _lerp(t, _random_colour(rng), _random_colour(rng))


def _stripes(rng: np.random.Generator, width: int, height: int) -> NDArray[np.uint8]:
    along, _ = _coords(rng, width, height)
    period = rng.uniform(6, 60)
    t = (np.mod(along / period, 1.0) < rng.uniform(0.3, 0.7)).astype(np.float64)
    return _lerp(t, _random_colour(rng), _random_colour(rng))


def _gradient(rng: np.random.Generator, width: int, height: int) -> NDArray[np.uint8]:
    along, _ = _coords(rng, width, height)
    t = (along - along.min()) / max(float(np.ptp(along)), 1.0)
    return _lerp(t, _random_colour(rng), _random_colour(rng))


def _checkers(rng: np.random.Generator, width: int, height: int) -> NDArray[np.uint8]:
    along, across = _coords(rng, width, height)
    period = rng.uniform(8, 80)
    t = ((np.floor(along / period) + np.floor(across / period)) % 2).astype(np.float64)
    return _lerp(t, _random_colour(rng), _random_colour(rng))


def _dots(rng: np.random.Generator, width: int, height: int) -> NDArray[np.uint8]:
    along, across = _coords(rng, width, height)
    period = rng.uniform(10, 60)
    fa, fc = np.mod(along / period, 1.0) - 0.5, np.mod(across / period, 1.0) - 0.5
    t = (fa**2 + fc**2 < rng.uniform(0.04, 0.2)).astype(np.float64)
    return _lerp(t, _random_colour(rng), _random_colour(rng))


def _waves(rng: np.random.Generator, width: int, height: int) -> NDArray[np.uint8]:
    along, across = _coords(rng, width, height)
    period = rng.uniform(15, 80)
    wobble = rng.uniform(5, 30) * np.sin(across / rng.uniform(20, 120))
    t = 0.5 + 0.5 * np.sin(2 * np.pi * (along + wobble) / period)
    return _lerp(t, _random_colour(rng), _random_colour(rng))


TEXTURES: dict[str, Callable[[np.random.Generator, int, int], NDArray[np.uint8]]] = {
    "noise": _noise,
    "stripes": _stripes,
    "gradient": _gradient,
    "checkers": _checkers,
    "dots": _dots,
    "waves": _waves,
}


def procedural_texture(rng: np.random.Generator, kind: str, width: int, height: int) -> NDArray[np.uint8]:
    """A procedural texture (height, width, 3) uint8 RGB of family ``kind`` (see ``TEXTURES``)."""
    if kind not in TEXTURES:
        raise PoolError(f"unknown texture family {kind!r}; known: {sorted(TEXTURES)}")
    return TEXTURES[kind](rng, width, height)


def photo_crop(rng: np.random.Generator, photo: NDArray[np.uint8], width: int, height: int) -> NDArray[np.uint8]:
    """Random crop (height, width, 3) of ``photo`` at a random scale (1-2x the covering scale), random flips;
    grey photos get a random colour tint."""
    ph, pw = photo.shape[:2]
    scale = max(width / pw, height / ph) * rng.uniform(1.0, 2.0)
    cw, ch = min(pw, int(np.ceil(width / scale))), min(ph, int(np.ceil(height / scale)))
    x0, y0 = int(rng.integers(0, pw - cw + 1)), int(rng.integers(0, ph - ch + 1))
    crop = cv2.resize(photo[y0 : y0 + ch, x0 : x0 + cw], (width, height), interpolation=cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    if rng.random() < 0.5:
        crop = crop[::-1]
    grey = bool(np.all(photo[..., 0] == photo[..., 1]) and np.all(photo[..., 1] == photo[..., 2]))
    if grey:
        tint = rng.uniform(0.6, 1.0, 3)
        crop = np.clip(crop.astype(np.float32) * tint.astype(np.float32), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(crop)


@dataclass(frozen=True)
class AppearancePool:
    """Photos and procedural texture families one split may use.

    Attributes:
        name: ``"train"`` or ``"test"``.
        photos: bundled photographs (H, W, 3) uint8.
        texture_kinds: procedural texture families.
    """

    name: str
    photos: tuple[NDArray[np.uint8], ...]
    texture_kinds: tuple[str, ...]

    @staticmethod
    def load(name: str) -> AppearancePool:
        """The ``train`` or ``test`` pool (photos load from scikit-image's package data, no network)."""
        if name not in PHOTO_POOLS:
            raise PoolError(f"unknown pool {name!r}; known: {sorted(PHOTO_POOLS)}")
        return AppearancePool(name, tuple(load_photo(n) for n in PHOTO_POOLS[name]), TEXTURE_POOLS[name])

    def image(self, rng: np.random.Generator, width: int, height: int) -> NDArray[np.uint8]:
        """A random photo crop or procedural texture (height, width, 3) uint8 from this pool."""
        if rng.random() < PHOTO_PROBABILITY:
            photo = self.photos[int(rng.integers(len(self.photos)))]
            return photo_crop(rng, photo, width, height)
        kind = self.texture_kinds[int(rng.integers(len(self.texture_kinds)))]
        return procedural_texture(rng, kind, width, height)
