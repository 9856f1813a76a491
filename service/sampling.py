"""Patch centres on the heatmap lattice: random in a region, or a sliding window over a frame.

Every centre returned here is a lattice point (a multiple of ``HeatmapGrid.scale_px``, via
``HeatmapGrid.snap``), so its heatmap translates by whole cells (see :mod:`service.grid`), and lies
inside the image, so a patch's centre pixel is never padding.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from service.grid import HeatmapGrid


class NoLatticePointError(ValueError):
    """The area to sample holds no lattice point."""


def lattice_range(lo: float, hi: float, scale: int) -> NDArray[np.int64]:
    """Lattice points ``k * scale`` with ``lo <= k * scale < hi``."""
    first = int(np.ceil(lo / scale))
    last = int(np.ceil(hi / scale)) - 1
    return np.arange(first, last + 1, dtype=np.int64) * scale


def random_centres(
    box_xywh: tuple[int, int, int, int],
    image_wh: tuple[int, int],
    num: int,
    grid: HeatmapGrid,
    rng: np.random.Generator,
) -> NDArray[np.int64]:
    """``num`` random lattice centres ``(num, 2)`` ``(x, y)`` px in ``box ∩ image``.

    Centres are drawn uniformly among the lattice points of the intersection of the box
    ``[x, x + w) x [y, y + h)`` with the image ``[0, W) x [0, H)``, without replacement while there are
    enough of them (with replacement otherwise). Raises ``ValueError`` when the intersection holds no
    lattice point.
    """
    if num <= 0:
        raise ValueError(f"need a positive number of patches, got {num}")
    x, y, w, h = box_xywh
    W, H = image_wh
    s = grid.scale_px
    xs = lattice_range(max(x, 0), min(x + w, W), s)
    ys = lattice_range(max(y, 0), min(y + h, H), s)
    if len(xs) == 0 or len(ys) == 0:
        raise ValueError(f"region {box_xywh} holds no {s}px lattice point inside the {W}x{H} image")
    total = len(xs) * len(ys)
    pick = rng.choice(total, size=num, replace=num > total)
    iy, ix = np.divmod(pick, len(xs))
    return grid.snap(np.stack([xs[ix], ys[iy]], axis=1))


def sliding_window_centres(image_wh: tuple[int, int], stride_px: int, grid: HeatmapGrid) -> NDArray[np.int64]:
    """Sliding-window centres ``(N, 2)`` ``(x, y)`` covering a ``W x H`` frame, row-major (x fastest).

    Centres are ``start + i * stride_px`` per axis with ``start`` the lattice point nearest to
    ``stride_px / 2`` (half a step in from the border), up to the last one inside the frame.
    ``stride_px`` must be a positive multiple of the heatmap scale.
    """
    s = grid.scale_px
    if stride_px <= 0 or stride_px % s:
        raise ValueError(f"stride {stride_px}px is not a positive multiple of the heatmap scale {s}px")
    W, H = image_wh
    if W <= 0 or H <= 0:
        raise ValueError(f"invalid frame size {image_wh}")
    start = int(grid.snap([[stride_px / 2, 0]])[0, 0])
    start = min(start, (min(W, H) - 1) // s * s)
    xs = np.arange(start, W, stride_px, dtype=np.int64)
    ys = np.arange(start, H, stride_px, dtype=np.int64)
    gx, gy = np.meshgrid(xs, ys)
    return grid.snap(np.stack([gx.ravel(), gy.ravel()], axis=1))
