"""Translating per-patch heatmaps into a canvas, aggregating them, and finding the corner peaks.

Each patch ``n`` predicts heatmaps ``(8, h, w)`` relative to its lattice-snapped centre; its cell
``(0, 0)`` lands on canvas cell ``placement[n] = Canvas.placement(centres, grid)[n]``, so translating
is an integer shift of cells (see :mod:`service.grid`). The heatmaps are then combined cell by cell
by an :class:`Aggregation`: the service runs :data:`MEAN`, the sum over patches divided by the number of
patches ``N`` (cells a patch's heatmap does not cover count as 0 for it). Same argmax as the paper's sum
(section 4.2); the division keeps the canvas in "probability per cell" units whatever ``N``. A rule
receives the whole stack ``(N, 8, h, w)`` and the placements, not running sums, so that rules needing every
contribution of a cell fit the same seam (``training.research.aggregation`` holds the ones measured and not
adopted).

Peaks (:func:`find_peaks`) are the per-corner global maxima of the aggregated canvas, refined to
sub-cell precision by a 2D quadratic least-squares fit to the logarithm of the 3x3 neighbourhood
(exact for a sampled Gaussian peak, the shape of the training targets; :func:`refine_subcell`).
Values are floored at ``1e-6`` of the peak before the logarithm so the fit exists for non-positive
network outputs. Where the fit cannot be made the peak stays at the cell centre along that axis and the
corner is reported with ``refined = False`` (never silently):

* the peak lies on the canvas border (no neighbour on one side): that axis is not refined, the
  other one is refined with the 1D fit along the peak's row or column when it has both neighbours;
* the fitted quadratic is not a maximum (Hessian not negative definite, e.g. a plateau): the 1D
  fits per axis are used where their curvature is negative, else no refinement on that axis;
* the peak value is not positive (no evidence at all): no refinement.

Sub-cell offsets are clipped to ``[-0.5, 0.5]`` cells (the argmax cell is the nearest cell to the
maximum of a unimodal peak).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.grid import Canvas

AggregationRule = Callable[[NDArray[np.float32], NDArray[np.int64], tuple[int, int]], NDArray[np.float32]]
"""``rule(heatmaps (N, K, h, w), placement (N, 2) (row, col), canvas_shape (R, C)) -> canvas (K, R, C)``."""

LOG_FLOOR = 1e-6
"""Values below ``LOG_FLOOR * peak`` are raised to it before the logarithm of the sub-cell fit."""


@dataclass(frozen=True)
class Aggregation:
    """A named :data:`AggregationRule`; a model's calibrations record the ``name`` they were measured with."""

    name: str
    rule: AggregationRule

    def __call__(
        self, heatmaps: NDArray[np.float32], placement: NDArray[np.int64], canvas_shape: tuple[int, int]
    ) -> NDArray[np.float32]:
        return self.rule(heatmaps, placement, canvas_shape)


def check_placement(shape_hw: tuple[int, int], placement: NDArray[np.int64], canvas_shape: tuple[int, int]) -> None:
    """``ValueError`` unless heatmaps of ``shape_hw`` at ``placement`` (N, 2) fit the canvas ``canvas_shape``."""
    h, w = shape_hw
    rows, cols = canvas_shape
    if len(placement) and (
        placement[:, 0].min() < 0
        or placement[:, 1].min() < 0
        or placement[:, 0].max() + h > rows
        or placement[:, 1].max() + w > cols
    ):
        raise ValueError(f"patch heatmaps ({h}x{w}) at the given placements do not fit the canvas {canvas_shape}")


def accumulate_sum(
    heatmaps: NDArray[np.floating], placement: NDArray[np.int64], canvas_shape: tuple[int, int]
) -> NDArray[np.float32]:
    """Sum of translated heatmaps: ``canvas[k, r_n + i, c_n + j] += heatmaps[n, k, i, j]``.

    Args:
        heatmaps: ``(N, K, h, w)`` per-patch heatmaps (any float dtype; summed in float32).
        placement: ``(N, 2)`` canvas cell ``(row, col)`` of each heatmap's cell ``(0, 0)``.
        canvas_shape: ``(R, C)`` cells; every heatmap must fit entirely.

    Returns:
        ``(K, R, C)`` float32. One vectorised scatter-add (``np.add.at``) per channel over flattened
        indices; no loop over patches.
    """
    if heatmaps.ndim != 4:
        raise ValueError(f"expected heatmaps (N, K, h, w), got shape {heatmaps.shape}")
    n, k, h, w = heatmaps.shape
    pl = np.asarray(placement, dtype=np.int64).reshape(-1, 2)
    if len(pl) != n:
        raise ValueError(f"{n} heatmaps but {len(pl)} placements")
    check_placement((h, w), pl, canvas_shape)
    rows, cols = canvas_shape
    out = np.zeros((k, rows * cols), dtype=np.float32)
    if n == 0:
        return out.reshape(k, rows, cols)
    local = (np.arange(h, dtype=np.int64)[:, None] * cols + np.arange(w, dtype=np.int64)[None, :]).ravel()
    idx = ((pl[:, 0] * cols + pl[:, 1])[:, None] + local[None, :]).ravel()
    values = np.ascontiguousarray(heatmaps, dtype=np.float32).reshape(n, k, h * w)
    for channel in range(k):
        np.add.at(out[channel], idx, values[:, channel].ravel())
    return out.reshape(k, rows, cols)


def aggregate_mean(
    heatmaps: NDArray[np.float32], placement: NDArray[np.int64], canvas_shape: tuple[int, int]
) -> NDArray[np.float32]:
    """The ``"mean"`` rule: :func:`accumulate_sum` divided by the number of patches ``N`` (``N >= 1``)."""
    if len(heatmaps) == 0:
        raise ValueError("the mean of no heatmaps is undefined")
    out = accumulate_sum(heatmaps, placement, canvas_shape)
    out *= np.float32(1.0 / len(heatmaps))
    return out


MEAN = Aggregation("mean", aggregate_mean)
"""The service's aggregation (module docstring)."""


@dataclass(frozen=True)
class Peaks:
    """Per-corner maxima of an aggregated canvas.

    Attributes:
        xy: ``(K, 2)`` image points ``(x, y)`` px of the refined maxima (via ``Canvas.cell_to_image``).
        rc: ``(K, 2)`` fractional canvas cells ``(row, col)`` of the refined maxima.
        cell: ``(K, 2)`` integer canvas cell ``(row, col)`` of the argmax.
        value: ``(K,)`` canvas value at the argmax cell (not interpolated).
        refined: ``(K,)`` True where both axes got the sub-cell fit (see the module docstring).
    """

    xy: NDArray[np.float64]
    rc: NDArray[np.float64]
    cell: NDArray[np.int64]
    value: NDArray[np.float64]
    refined: NDArray[np.bool_]


def _axis_fit_1d(
    minus: NDArray[np.float64], centre: NDArray[np.float64], plus: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """1D parabola through three samples ``(K,)`` each: ``(offset, ok)``, ok where the curvature is negative."""
    curv = minus - 2.0 * centre + plus
    ok = curv < 0
    offset = np.where(ok, 0.5 * (minus - plus) / np.where(ok, curv, -1.0), 0.0)
    return offset, ok


def find_peaks(canvas_values: NDArray[np.floating], canvas: Canvas) -> Peaks:
    """Global maximum of each channel with sub-cell refinement (rules in the module docstring).

    Args:
        canvas_values: ``(K, R, C)`` aggregated heatmaps.
        canvas: the canvas geometry they live on (``shape == (R, C)``).

    Returns:
        :class:`Peaks` for the ``K`` channels.
    """
    v = np.asarray(canvas_values)
    if v.ndim != 3 or tuple(v.shape[1:]) != tuple(canvas.shape):
        raise ValueError(f"canvas values {v.shape} do not match the canvas shape {canvas.shape}")
    k, _, cols = v.shape
    flat = v.reshape(k, -1).argmax(axis=1)
    r, c = np.divmod(flat, cols)
    ch = np.arange(k)
    cell = np.stack([r, c], axis=1).astype(np.int64)
    rc, refined = refine_subcell(v, ch, cell)
    peak = v[ch, r, c].astype(np.float64)
    return Peaks(xy=canvas.cell_to_image(rc), rc=rc, cell=cell, value=peak, refined=refined)


def refine_subcell(
    canvas_values: NDArray[np.floating], channel: NDArray[np.int64], cell: NDArray[np.int64]
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Sub-cell maxima of ``M`` peaks, each by the fit and the rules of the module docstring.

    Args:
        canvas_values: ``(K, R, C)`` aggregated heatmaps.
        channel: ``(M,)`` channel of each peak.
        cell: ``(M, 2)`` integer canvas cell ``(row, col)`` of each peak, a maximum of its 3x3
            neighbourhood (the logarithm is floored relative to the value at ``cell``).

    Returns:
        ``rc`` ``(M, 2)`` fractional canvas cells ``(row, col)`` and ``refined`` ``(M,)``, True where
        both axes got the fit. :func:`find_peaks` is this fit at each channel's argmax cell.
    """
    v = np.asarray(canvas_values)
    _, rows, cols = v.shape
    ch = np.asarray(channel, dtype=np.int64).reshape(-1)
    r, c = np.asarray(cell, dtype=np.int64).reshape(-1, 2).T
    peak = v[ch, r, c].astype(np.float64)
    rr = np.clip(r[:, None] + np.arange(-1, 2)[None, :], 0, rows - 1)
    cc = np.clip(c[:, None] + np.arange(-1, 2)[None, :], 0, cols - 1)
    nb = v[ch[:, None, None], rr[:, :, None], cc[:, None, :]].astype(np.float64)  # (M, 3, 3)
    positive = peak > 0
    floor = np.where(positive, peak * LOG_FLOOR, 1.0)[:, None, None]
    L = np.log(np.maximum(nb, floor))
    inner_r = (r > 0) & (r < rows - 1) & positive
    inner_c = (c > 0) & (c < cols - 1) & positive

    # 2D least-squares quadratic on the 3x3 log neighbourhood (x = col, y = row offsets in -1..1).
    col_s = L.sum(axis=1)  # (M, 3) sums over rows, per column offset
    row_s = L.sum(axis=2)  # (M, 3) sums over columns, per row offset
    gx = (col_s[:, 2] - col_s[:, 0]) / 6.0
    gy = (row_s[:, 2] - row_s[:, 0]) / 6.0
    hxx = (col_s[:, 0] - 2.0 * col_s[:, 1] + col_s[:, 2]) / 3.0
    hyy = (row_s[:, 0] - 2.0 * row_s[:, 1] + row_s[:, 2]) / 3.0
    hxy = (L[:, 2, 2] - L[:, 2, 0] - L[:, 0, 2] + L[:, 0, 0]) / 4.0
    det = hxx * hyy - hxy * hxy
    full = inner_r & inner_c & (hxx < 0) & (det > 0)
    safe_det = np.where(full, det, 1.0)
    dx2 = -(hyy * gx - hxy * gy) / safe_det
    dy2 = -(hxx * gy - hxy * gx) / safe_det

    dx1, okx = _axis_fit_1d(L[:, 1, 0], L[:, 1, 1], L[:, 1, 2])
    dy1, oky = _axis_fit_1d(L[:, 0, 1], L[:, 1, 1], L[:, 2, 1])
    okx &= inner_c
    oky &= inner_r
    dx = np.where(full, dx2, np.where(okx, dx1, 0.0))
    dy = np.where(full, dy2, np.where(oky, dy1, 0.0))
    dx = np.clip(dx, -0.5, 0.5)
    dy = np.clip(dy, -0.5, 0.5)
    rc = np.stack([r + dy, c + dx], axis=1).astype(np.float64)
    return rc, full | (okx & oky)


def gaussian_window_mass(sigma_cells: float, radius_cells: int, extent_cells: int) -> float:
    """Mass of a unit-mass sampled isotropic Gaussian inside its centred ``(2r+1)^2`` window.

    The Gaussian (std ``sigma_cells``) is centred on a cell and normalised over a ``(2E+1)^2`` grid with
    ``E = extent_cells``, as a training target of "probability per cell" would be.
    """
    if sigma_cells <= 0 or radius_cells < 0:
        raise ValueError("sigma must be positive and the radius non-negative")
    x = np.arange(-extent_cells, extent_cells + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma_cells) ** 2)
    inside = g[np.abs(x) <= radius_cells].sum() / g.sum()
    return float(inside * inside)


def peak_mass(canvas_values: NDArray[np.floating], peaks: Peaks, radius_cells: int) -> NDArray[np.float64]:
    """Sum of each channel ``(K, R, C)`` over the ``(2r+1)^2`` window around its argmax cell -> ``(K,)``.

    The window is cut at the canvas border.
    """
    v = np.asarray(canvas_values)
    k, rows, cols = v.shape
    r, c = peaks.cell[:, 0], peaks.cell[:, 1]
    offs = np.arange(-radius_cells, radius_cells + 1)
    rr = r[:, None] + offs[None, :]
    cc = c[:, None] + offs[None, :]
    valid = ((rr >= 0) & (rr < rows))[:, :, None] & ((cc >= 0) & (cc < cols))[:, None, :]
    vals = v[np.arange(k)[:, None, None], np.clip(rr, 0, rows - 1)[:, :, None], np.clip(cc, 0, cols - 1)[:, None, :]]
    return np.where(valid, vals, 0.0).sum(axis=(1, 2)).astype(np.float64)
