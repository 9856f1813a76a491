"""Cutting square patches out of an image and normalising them for the network.

A patch of size ``P`` centred at integer pixel ``(u, v)`` covers columns ``u - P//2 .. u - P//2 + P - 1``
and rows ``v - P//2 .. v - P//2 + P - 1``. Pixels outside the image are zero (black).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def extract_patches(image_rgb: NDArray[np.uint8], centres_xy: ArrayLike, size: int) -> NDArray[np.uint8]:
    """Patches ``(N, size, size, 3)`` uint8 centred on integer ``centres_xy`` ``(N, 2)`` of ``image_rgb`` (H, W, 3)."""
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {image_rgb.shape}")
    c = np.asarray(centres_xy, dtype=np.int64).reshape(-1, 2)
    half = size // 2
    padded = np.pad(image_rgb, ((size, size), (size, size), (0, 0)))
    x0 = np.clip(c[:, 0] - half + size, 0, padded.shape[1] - size)
    y0 = np.clip(c[:, 1] - half + size, 0, padded.shape[0] - size)
    offs = np.arange(size)
    rows = (y0[:, None] + offs[None, :])[:, :, None]
    cols = (x0[:, None] + offs[None, :])[:, None, :]
    return padded[rows, cols]


def normalise(patches: NDArray[np.uint8], mean: ArrayLike, std: ArrayLike) -> NDArray[np.float32]:
    """uint8 RGB patches ``(N, P, P, 3)`` -> network input ``(N, 3, P, P)`` float32 ``(x/255 - mean) / std``."""
    m = np.asarray(mean, dtype=np.float32).reshape(1, 3, 1, 1)
    s = np.asarray(std, dtype=np.float32).reshape(1, 3, 1, 1)
    x = patches.astype(np.float32).transpose(0, 3, 1, 2) * np.float32(1.0 / 255.0)
    return np.ascontiguousarray((x - m) / s)
