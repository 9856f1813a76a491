"""The detection step of the paper (section 4.3): sliding-window heatmaps -> score map -> region centres.

Inputs live on a full-frame :class:`service.grid.Canvas`:

* ``mass``: ``(R, C)``, the sum over all sliding-window patches and over the 8 corners of their
  translated heatmaps (``heatmaps.accumulate_sum`` of the corner-summed maps);
* ``coverage``: ``(R, C)``, how many patch heatmaps cover each cell (:func:`coverage_map`).

**Normalised score.** A patch with no evidence predicts the uniform map ``1 / (h w)`` for each of
the ``K`` corners, so the mass a cell would receive from uninformative patches is
``expected = coverage * K / (h w)``. The score at a cell is the ratio of box sums

    score = sum_box(mass) / sum_box(expected)

over the square box of ``box_cells`` cells centred on the cell (rows ``r - b//2 .. r - b//2 + b - 1``,
the paper's fixed box, here the model's ``region_size_px``), computed with integral images. When all
patches predict uniform maps the score is exactly 1 everywhere; patches on an object concentrate
their mass on its corners, so a box around the object scores above 1 (at most ``h w / b^2`` when
every covering patch puts all its mass inside the box). Cells whose box has no coverage score 0.
For a sliding window with patches on an object predicting its corners inside the box and all
others uniform, ``score - 1 ~ (1 - b^2 / (h w)) * (object area / box area)``, independent of the
stride: with 64x64 heatmaps and a 40-cell box, an object filling 20 % of the box scores ~1.12.
The default threshold 1.08 accepts objects covering roughly 13 % of the box or more.

The score map is smoothed with a Gaussian (``sigma_cells``), restricted to cells inside the frame,
thresholded (``score > threshold``), and split into 8-connected components. Each component gives a
centre: the centre of mass of the component weighted by ``score - threshold``; and a score: the
component's maximum smoothed score (so always ``> threshold``). Results are sorted best first and
suppressed greedily: a centre closer than ``min_separation_cells`` (Chebyshev, default ``box_cells``,
i.e. their boxes would overlap) to a better one is dropped, because one object's corners also lift
boxes that hold only some of them, which can leave side components around a strong detection.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from service.grid import Canvas, HeatmapGrid


@dataclass(frozen=True)
class DetectionConfig:
    """Score-map settings (cells are heatmap cells of ``scale_px`` px).

    Attributes:
        box_cells: side of the summing box in cells.
        threshold: on the smoothed normalised score (1 = no evidence).
        sigma_cells: Gaussian smoothing std in cells (0 disables smoothing).
        max_regions: at most this many centres are returned.
        min_separation_cells: Chebyshev distance under which a weaker centre is suppressed (None: ``box_cells``).
    """

    box_cells: int
    threshold: float = 1.08
    sigma_cells: float = 2.0
    max_regions: int = 1
    min_separation_cells: float | None = None


@dataclass(frozen=True)
class DetectedCentre:
    """A region centre: ``xy`` image point px, ``score`` (peak smoothed score of its component)."""

    xy: tuple[float, float]
    score: float


def coverage_map(placement: NDArray[np.int64], grid: HeatmapGrid, canvas_shape: tuple[int, int]) -> NDArray[np.float64]:
    """Number of patch heatmaps ``(h, w)`` covering each canvas cell -> ``(R, C)``.

    A box filter of the per-placement counts, via an integral image (``placement`` ``(N, 2)`` is each
    heatmap's cell ``(0, 0)`` on the canvas).
    """
    rows, cols = canvas_shape
    pl = np.asarray(placement, dtype=np.int64).reshape(-1, 2)
    counts = np.bincount(pl[:, 0] * cols + pl[:, 1], minlength=rows * cols).reshape(rows, cols)
    ii = np.asarray(cv2.integral(counts.astype(np.float64)), dtype=np.float64)  # (R + 1, C + 1): sum counts[:r, :c]
    r = np.arange(rows)
    c = np.arange(cols)
    r0 = np.clip(r - grid.height + 1, 0, rows)
    c0 = np.clip(c - grid.width + 1, 0, cols)
    r1 = r + 1
    c1 = c + 1
    return ii[r1][:, c1] - ii[r0][:, c1] - ii[r1][:, c0] + ii[r0][:, c0]


def box_sum(values: NDArray[np.floating], box_cells: int) -> NDArray[np.float64]:
    """Sum of ``values`` ``(R, C)`` over the ``b x b`` box centred on each cell (cut at the border) -> ``(R, C)``.

    The box of cell ``(r, c)`` spans rows ``r - b//2 .. r - b//2 + b - 1`` (same for columns).
    """
    if box_cells <= 0:
        raise ValueError(f"box side must be positive, got {box_cells}")
    rows, cols = values.shape
    ii = np.asarray(cv2.integral(np.ascontiguousarray(values, dtype=np.float64)), dtype=np.float64)
    half = box_cells // 2
    r = np.arange(rows)
    c = np.arange(cols)
    r0 = np.clip(r - half, 0, rows)
    r1 = np.clip(r - half + box_cells, 0, rows)
    c0 = np.clip(c - half, 0, cols)
    c1 = np.clip(c - half + box_cells, 0, cols)
    return ii[r1][:, c1] - ii[r0][:, c1] - ii[r1][:, c0] + ii[r0][:, c0]


def score_map(
    mass: NDArray[np.floating], coverage: NDArray[np.floating], num_corners: int, heatmap_cells: int, box_cells: int
) -> NDArray[np.float64]:
    """Normalised score ``(R, C)``: ``box_sum(mass) / box_sum(coverage * K / (h w))`` (0 where uncovered).

    ``heatmap_cells`` is ``h * w`` of one patch heatmap; see the module docstring.
    """
    if mass.shape != coverage.shape:
        raise ValueError(f"mass {mass.shape} and coverage {coverage.shape} differ")
    num = box_sum(mass, box_cells)
    den = box_sum(coverage * (num_corners / heatmap_cells), box_cells)
    out = np.zeros_like(num)
    np.divide(num, den, out=out, where=den > 0)
    return out


def frame_mask(canvas: Canvas, image_wh: tuple[int, int]) -> NDArray[np.bool_]:
    """``(R, C)`` True for canvas cells whose image point lies inside the ``W x H`` frame."""
    rows, cols = canvas.shape
    s = canvas.scale_px
    x = canvas.origin_xy[0] + np.arange(cols) * s
    y = canvas.origin_xy[1] + np.arange(rows) * s
    W, H = image_wh
    return ((y >= 0) & (y < H))[:, None] & ((x >= 0) & (x < W))[None, :]


def find_centres(
    score: NDArray[np.floating],
    valid: NDArray[np.bool_],
    threshold: float,
    sigma_cells: float,
    max_regions: int,
    min_separation_cells: float = 0.0,
) -> list[tuple[tuple[float, float], float]]:
    """Smooth, mask, threshold and split ``score`` ``(R, C)`` into components.

    Returns up to ``max_regions`` ``((row, col), peak)`` pairs, fractional canvas cells of the
    weighted centres of mass and the components' peak smoothed scores, best first, dropping centres
    within ``min_separation_cells`` (Chebyshev) of a better kept one.
    """
    s = np.ascontiguousarray(score, dtype=np.float64)
    if sigma_cells > 0:
        blurred = cv2.GaussianBlur(s, (0, 0), sigmaX=sigma_cells, sigmaY=sigma_cells, borderType=cv2.BORDER_REPLICATE)
        s = np.asarray(blurred, dtype=np.float64)
    s = np.where(valid, s, 0.0)
    above = s > threshold
    if max_regions <= 0 or not above.any():
        return []
    n, labels = cv2.connectedComponents(above.astype(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    lab = np.asarray(labels, dtype=np.int64).ravel()
    weight = np.where(above, s - threshold, 0.0).ravel()
    rows, cols = s.shape
    rr, cc = np.divmod(np.arange(rows * cols), cols)
    wsum = np.bincount(lab, weights=weight, minlength=n)
    r_mean = np.bincount(lab, weights=weight * rr, minlength=n) / np.where(wsum > 0, wsum, 1.0)
    c_mean = np.bincount(lab, weights=weight * cc, minlength=n) / np.where(wsum > 0, wsum, 1.0)
    peak = np.zeros(n)
    np.maximum.at(peak, lab, s.ravel())
    kept: list[tuple[tuple[float, float], float]] = []
    for i in np.argsort(-peak[1:], kind="stable") + 1:  # components, not patches: a handful
        rc = (float(r_mean[i]), float(c_mean[i]))
        if all(max(abs(rc[0] - k[0]), abs(rc[1] - k[1])) >= min_separation_cells for k, _ in kept):
            kept.append((rc, float(peak[i])))
        if len(kept) == max_regions:
            break
    return kept


def detect_centres(
    mass: NDArray[np.floating],
    coverage: NDArray[np.floating],
    canvas: Canvas,
    grid: HeatmapGrid,
    image_wh: tuple[int, int],
    config: DetectionConfig,
    num_corners: int = 8,
) -> list[DetectedCentre]:
    """Region centres, best first, from the accumulated sliding-window ``mass`` and ``coverage`` ``(R, C)``."""
    score = score_map(mass, coverage, num_corners, grid.height * grid.width, config.box_cells)
    sep = config.box_cells if config.min_separation_cells is None else config.min_separation_cells
    found = find_centres(
        score, frame_mask(canvas, image_wh), config.threshold, config.sigma_cells, config.max_regions, sep
    )
    out = []
    for rc, peak in found:
        x, y = canvas.cell_to_image([rc])[0]
        out.append(DetectedCentre(xy=(float(x), float(y)), score=peak))
    return out
