"""Heatmap targets of the training patches (paper section 4.1).

For a patch centred at integer pixel ``(u, v)`` and the projected box corners ``p_j`` (px), the
target of corner ``j`` lives on the patch's heatmap grid (:class:`service.grid.HeatmapGrid`, the same
heatmap-to-image transform the runtime uses):

* the patch overlaps the object's *visible* mask: a Gaussian of standard deviation ``sigma_px`` at
  ``p_j - (u, v)``, normalised over the plane and sampled at the cell centres, in probability per cell:
  ``s^2 / (2 pi sigma^2) * exp(-|x_cell - (p_j - (u, v))|^2 / (2 sigma^2))`` with ``s`` the cell size (px).
  Summed over the unbounded lattice it is 1 (to < 1e-6 for ``sigma >= s``); the map is truncated at its
  border, so a corner outside the heatmap's reach keeps only the mass that falls inside (nothing,
  far outside): that patch says nothing about that corner, other patches do;
* otherwise (background, occluder, background photograph): the uniform map ``1 / (H * W)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import project
from service.grid import HeatmapGrid


def projected_corners(corners_3d: ArrayLike, K: ArrayLike, R_m2c: ArrayLike, t_m2c: ArrayLike) -> NDArray[np.float64]:
    """Box corners (8, 3) mm projected to pixels (8, 2) with ``K`` and the pose (``service.geometry.project``)."""
    return project(corners_3d, K, R_m2c, t_m2c)


def gaussian_heatmaps(offsets_xy: ArrayLike, grid: HeatmapGrid, sigma_px: float) -> NDArray[np.float32]:
    """Plane-normalised Gaussians ``(N, K, H, W)`` float32 (probability per cell) at pixel offsets.

    Args:
        offsets_xy: ``(N, K, 2)`` corner positions relative to each patch centre, ``(dx, dy)`` px.
        grid: the heatmap geometry.
        sigma_px: standard deviation in px.
    """
    off = np.asarray(offsets_xy, dtype=np.float64)
    if off.ndim != 3 or off.shape[2] != 2:
        raise ValueError(f"expected offsets of shape (N, K, 2), got {off.shape}")
    n, k, _ = off.shape
    rc = grid.offset_to_cell(off.reshape(-1, 2)).reshape(n, k, 2)
    sigma_cells = sigma_px / grid.scale_px
    rows = np.arange(grid.height, dtype=np.float64)
    cols = np.arange(grid.width, dtype=np.float64)
    g_r = np.exp(-((rows[None, None, :] - rc[:, :, 0:1]) ** 2) / (2.0 * sigma_cells**2))
    g_c = np.exp(-((cols[None, None, :] - rc[:, :, 1:2]) ** 2) / (2.0 * sigma_cells**2))
    norm = 1.0 / (2.0 * np.pi * sigma_cells**2)
    out = (g_r.astype(np.float32) * np.float32(norm))[:, :, :, None] * g_c.astype(np.float32)[:, :, None, :]
    return out


def uniform_heatmaps(n: int, num_corners: int, grid: HeatmapGrid) -> NDArray[np.float32]:
    """The uniform maps ``(n, num_corners, H, W)`` of value ``1 / (H * W)``: no information."""
    return np.full((n, num_corners, grid.height, grid.width), 1.0 / (grid.height * grid.width), dtype=np.float32)


def patch_targets(
    centres_xy: ArrayLike,
    corners_2d: ArrayLike,
    on_object: ArrayLike,
    grid: HeatmapGrid,
    sigma_px: float,
) -> NDArray[np.float32]:
    """Targets ``(N, K, H, W)`` of patches at ``centres_xy`` (N, 2) px.

    Args:
        centres_xy: ``(N, 2)`` patch centres ``(u, v)`` px.
        corners_2d: ``(N, K, 2)`` projected corners px per patch (patches may come from different images),
            or ``(K, 2)`` shared by all patches.
        on_object: ``(N,)`` bool, whether the patch overlaps the object's visible mask.
        grid: the heatmap geometry.
        sigma_px: Gaussian standard deviation px.
    """
    c = np.asarray(centres_xy, dtype=np.float64).reshape(-1, 2)
    p = np.asarray(corners_2d, dtype=np.float64)
    if p.ndim == 2:
        p = np.broadcast_to(p[None], (len(c), *p.shape))
    on = np.asarray(on_object, dtype=bool).reshape(-1)
    if len(p) != len(c) or len(on) != len(c):
        raise ValueError(f"{len(c)} centres, {len(p)} corner sets and {len(on)} flags do not match")
    k = p.shape[1]
    out = uniform_heatmaps(len(c), k, grid)
    if on.any():
        out[on] = gaussian_heatmaps(p[on] - c[on][:, None, :], grid, sigma_px)
    return out


def mask_overlap_fraction(mask: NDArray[np.bool_], centres_xy: ArrayLike, patch_size: int) -> NDArray[np.float64]:
    """Fraction ``(N,)`` of each patch's pixels (``service.patches`` footprint) that are in ``mask`` (H, W).

    Pixels outside the image count as not in the mask.
    """
    c = np.asarray(centres_xy, dtype=np.int64).reshape(-1, 2)
    h, w = mask.shape
    integral = np.zeros((h + 1, w + 1), dtype=np.int64)
    integral[1:, 1:] = np.cumsum(np.cumsum(mask.astype(np.int64), axis=0), axis=1)
    half = patch_size // 2
    x0 = np.clip(c[:, 0] - half, 0, w)
    y0 = np.clip(c[:, 1] - half, 0, h)
    x1 = np.clip(c[:, 0] - half + patch_size, 0, w)
    y1 = np.clip(c[:, 1] - half + patch_size, 0, h)
    inside = integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]
    return inside / float(patch_size * patch_size)
