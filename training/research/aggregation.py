"""Aggregation rules measured against the mean and not adopted (the service runs ``service.heatmaps.MEAN``).

Each is a :class:`service.heatmaps.Aggregation`, registered by name in :data:`AGGREGATIONS` for
``patchpose eval --aggregation`` and ``patchpose calibrate --aggregation``:

* ``"geometric"``: the geometric mean in log space (the paper's "future work"): each patch's map is
  read as a likelihood ratio against the uniform map ``u = 1 / (h w)``, floored at
  ``GEOMETRIC_FLOOR * u`` so one patch can lower a cell by at most ``log(1 / GEOMETRIC_FLOOR)``;
  cells a patch does not cover get ratio 1 from it (no evidence). The canvas is
  ``u * exp(mean_n log(max(h_n, floor) / u))``: where the mean multiplies evidence only where every
  patch agrees a little, the product intersects the patches' broad, position-ambiguous blobs.
* ``"median"``: the per-cell median over the ``N`` patches' values (the mean of the two middle values
  for even ``N``).
* ``"trimmed"``: the per-cell symmetric trimmed mean: the ``t = floor(N * TRIM_FRACTION)`` lowest and
  ``t`` highest of the ``N`` values are dropped and the rest averaged (``t`` is capped so that at least
  one value is kept; ``N = 1`` returns that patch's value).
* ``"proximity"``: a weighted mean in which patch ``n``'s heatmap of corner ``k`` counts with
  ``w[n, k] = exp(-d^2 / (2 PROXIMITY_SIGMA_CELLS^2))``, ``d`` the distance (cells) of that heatmap's own
  maximum from the patch centre cell (:func:`proximity_weights`). A patch locates the corners it sees
  nearby sharply and the far ones with a guessed object size (the least-squares network answers with the
  sizes it saw most, so its far corners land too close to it, the box shrunk and pushed away); the
  weights let each corner be decided by the patches that place it nearby. The weight of a patch is the
  same on every cell, so a uniform map (a patch that sees nothing) still adds only a constant over the
  cells it covers, as under the mean. Each channel is divided by its total weight ``sum_n w[n, k]`` (the canvas
  stays in "probability per cell" units).

The two robust rules read a cell a patch's heatmap does not cover as "no information" from that
patch, i.e. the patch contributes the **uniform value** ``u = 1 / (h w)`` there (the training target
of a patch that sees no corner is the uniform map). For ``"mean"`` this would only add the offset
``u * (N - n_cell) / N`` to a cell covered by ``n_cell`` patches: a fixed pattern over the cells, the same
for every channel, independent of the heatmaps. Order statistics are not linear, though, so they need
a value from every patch at every cell, and which value changes the answer: counting 0 (as ``"mean"``
does) would be a confident "the corner is not here" vote, so wherever fewer than half the patches
reach, the median would be 0, and a rule over only the covering patches would let a cell near the
canvas border, reached by one or two patches, be decided by those alone. With ``u`` a patch that does not
see a cell neither supports nor opposes it, exactly like a patch that sees it and answers uniformly.
Both rules build the filled stack ``(N, K, R, C)`` float32 (``N * K * R * C * 4`` bytes, about 25 MB for
64 patches of 8 corners on a 110 x 110 canvas) and reduce it along the patch axis in place
(``np.median(overwrite_input=True)`` / ``ndarray.partition``). Robustness: if at a cell at most ``t`` patches
(``"trimmed"``), or fewer than half of them (``"median"``), give outlying values, the result there stays
within the range of the other patches' values, however confident the outliers are; under the mean a
single patch whose peak is about ``N - 1`` times the majority's takes the argmax.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from service.heatmaps import MEAN, Aggregation, accumulate_sum, check_placement


class UnknownAggregationError(KeyError):
    """No aggregation rule is registered under the requested name."""


GEOMETRIC_FLOOR = 0.05
"""Floor of a patch's heatmap, as a fraction of the uniform value, in the ``"geometric"`` rule."""


def aggregate_geometric(
    heatmaps: NDArray[np.float32], placement: NDArray[np.int64], canvas_shape: tuple[int, int]
) -> NDArray[np.float32]:
    """The ``"geometric"`` rule: ``u * exp(mean_n log(max(h_n, GEOMETRIC_FLOOR u) / u))``, ``u = 1 / (h w)``.

    Cells outside a patch's heatmap contribute ``log 1 = 0`` for it; ``N >= 1``.
    """
    if len(heatmaps) == 0:
        raise ValueError("the geometric mean of no heatmaps is undefined")
    h, w = heatmaps.shape[-2:]
    uniform = np.float32(1.0 / (h * w))
    log_ratio = np.log(np.maximum(np.asarray(heatmaps, dtype=np.float32), GEOMETRIC_FLOOR * uniform) / uniform)
    out = accumulate_sum(log_ratio, placement, canvas_shape)
    out *= np.float32(1.0 / len(heatmaps))
    np.exp(out, out=out)
    out *= uniform
    return out


TRIM_FRACTION = 0.2
"""Fraction of the ``N`` per-cell values dropped from each side by the ``"trimmed"`` rule (floored count)."""


def uniform_filled_stack(
    heatmaps: NDArray[np.floating], placement: NDArray[np.int64], canvas_shape: tuple[int, int]
) -> NDArray[np.float32]:
    """Every patch's translated heatmaps on the whole canvas, ``u = 1 / (h w)`` where it says nothing.

    Args:
        heatmaps: ``(N, K, h, w)`` per-patch heatmaps, ``N >= 1`` (any float dtype; copied as float32).
        placement: ``(N, 2)`` canvas cell ``(row, col)`` of each heatmap's cell ``(0, 0)``.
        canvas_shape: ``(R, C)`` cells; every heatmap must fit entirely.

    Returns:
        ``(N, K, R, C)`` float32: ``stack[n, k, r_n + i, c_n + j] = heatmaps[n, k, i, j]``, ``u`` elsewhere.
    """
    if heatmaps.ndim != 4:
        raise ValueError(f"expected heatmaps (N, K, h, w), got shape {heatmaps.shape}")
    n, k, h, w = heatmaps.shape
    if n == 0:
        raise ValueError("an order statistic of no heatmaps is undefined")
    pl = np.asarray(placement, dtype=np.int64).reshape(-1, 2)
    if len(pl) != n:
        raise ValueError(f"{n} heatmaps but {len(pl)} placements")
    check_placement((h, w), pl, canvas_shape)
    stack = np.full((n, k, *canvas_shape), 1.0 / (h * w), dtype=np.float32)
    for i, (r, c) in enumerate(pl):
        stack[i, :, r : r + h, c : c + w] = heatmaps[i]
    return stack


def aggregate_median(
    heatmaps: NDArray[np.float32], placement: NDArray[np.int64], canvas_shape: tuple[int, int]
) -> NDArray[np.float32]:
    """The ``"median"`` rule: per-cell median over the ``N >= 1`` patches of :func:`uniform_filled_stack`."""
    stack = uniform_filled_stack(heatmaps, placement, canvas_shape)
    return np.median(stack, axis=0, overwrite_input=True).astype(np.float32, copy=False)


def trim_count(n: int, fraction: float = TRIM_FRACTION) -> int:
    """Values dropped from *each* side of ``n`` by the trimmed mean: ``floor(n fraction)``, capped at ``(n - 1) // 2``.

    The cap keeps at least one value (``n = 1`` gives 0).
    """
    return min(int(np.floor(n * fraction)), (n - 1) // 2)


def aggregate_trimmed(
    heatmaps: NDArray[np.float32], placement: NDArray[np.int64], canvas_shape: tuple[int, int]
) -> NDArray[np.float32]:
    """The ``"trimmed"`` rule: per-cell mean of the middle ``N - 2 t`` values, ``t = trim_count(N)``, ``N >= 1``.

    Values as in :func:`uniform_filled_stack`; ``t = 0`` is the plain mean of the filled stack.
    """
    stack = uniform_filled_stack(heatmaps, placement, canvas_shape)
    n = len(stack)
    t = trim_count(n)
    if t:
        stack.partition([t, n - 1 - t], axis=0)
    return stack[t : n - t].mean(axis=0, dtype=np.float32)


PROXIMITY_SIGMA_CELLS = 10.0
"""Width (heatmap cells) of the ``"proximity"`` rule's weight: 40 px on the bundled models' 4 px cells."""


def proximity_weights(
    heatmaps: NDArray[np.floating], sigma_cells: float = PROXIMITY_SIGMA_CELLS
) -> NDArray[np.float32]:
    """``(N, K)`` weights ``exp(-d^2 / (2 sigma^2))`` of heatmaps ``(N, K, h, w)``, ``d`` the distance in cells of
    each heatmap's maximum (its first, for ties) from the centre cell ``(h // 2, w // 2)``."""
    if heatmaps.ndim != 4:
        raise ValueError(f"expected heatmaps (N, K, h, w), got shape {heatmaps.shape}")
    if not sigma_cells > 0:
        raise ValueError(f"sigma_cells must be positive, got {sigma_cells}")
    n, k, h, w = heatmaps.shape
    flat = np.asarray(heatmaps).reshape(n, k, h * w).argmax(axis=-1)
    d2 = (flat // w - h // 2) ** 2 + (flat % w - w // 2) ** 2
    return np.exp(-d2 / (2.0 * sigma_cells**2)).astype(np.float32)


def aggregate_proximity(
    heatmaps: NDArray[np.float32], placement: NDArray[np.int64], canvas_shape: tuple[int, int]
) -> NDArray[np.float32]:
    """The ``"proximity"`` rule: ``sum_n w[n, k] h_n,k / sum_n w[n, k]`` with :func:`proximity_weights`, ``N >= 1``."""
    if len(heatmaps) == 0:
        raise ValueError("the weighted mean of no heatmaps is undefined")
    weights = proximity_weights(heatmaps)
    out = accumulate_sum(heatmaps * weights[:, :, None, None], placement, canvas_shape)
    out /= np.maximum(weights.sum(axis=0), np.finfo(np.float32).tiny)[:, None, None]
    return out


AGGREGATIONS: Mapping[str, Aggregation] = MappingProxyType(
    {
        "mean": MEAN,
        "geometric": Aggregation("geometric", aggregate_geometric),
        "median": Aggregation("median", aggregate_median),
        "trimmed": Aggregation("trimmed", aggregate_trimmed),
        "proximity": Aggregation("proximity", aggregate_proximity),
    }
)
"""The aggregation rules by name, the service's ``"mean"`` among them (read-only)."""


def get_aggregation(name: str) -> Aggregation:
    """The rule registered as ``name``; raises :class:`UnknownAggregationError` otherwise."""
    try:
        return AGGREGATIONS[name]
    except KeyError:
        raise UnknownAggregationError(f"unknown aggregation rule {name!r}; known: {sorted(AGGREGATIONS)}") from None


def aggregate(
    name: str, heatmaps: NDArray[np.float32], placement: NDArray[np.int64], canvas_shape: tuple[int, int]
) -> NDArray[np.float32]:
    """Aggregate heatmaps ``(N, K, h, w)`` placed at ``placement`` ``(N, 2)`` into ``(K, R, C)`` by rule ``name``."""
    return get_aggregation(name)(heatmaps, placement, canvas_shape)
