"""Patch sampling rules measured against uniform sampling and not adopted, and the mask oracle.

**Guided sampling** (the paper's future work and supplementary Fig. 2(a), sampling on the object
without an oracle mask): a first pass of :func:`service.sampling.random_centres` is scored by
:func:`patch_objectness` (how far each patch's heatmaps are from the uniform map a patch off the object is
trained to predict), and :func:`guided_centres` draws the second pass near the first-pass patches with the
most evidence (:class:`GuidedSampler`: two ``predict`` calls per region; when no first-pass patch carries
evidence, or no lattice point is left near those that do, there is nothing to be guided by and the second
pass is drawn uniformly too: by definition, not as an error recovery).

**Mask sampling** (an oracle): :func:`mask_centres` draws the centres on the lattice points of the instance's
ground-truth visible mask (the paper's supplementary Fig. 2(a)); :class:`GivenCentres` hands such centres to
the pipeline's first pass.

Both are :class:`service.pipeline.propose.PatchSampler` implementations for ``patchpose eval --sampling``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from service.grid import HeatmapGrid
from service.pipeline.propose import PatchSource
from service.pipeline.types import Region
from service.sampling import NoLatticePointError, lattice_range, random_centres


class NoEvidenceError(ValueError):
    """No first-pass patch has heatmaps above uniform: there is nothing to guide the sampling."""


NO_EVIDENCE_OBJECTNESS = 1.0 + 1e-6
"""Objectness at or below which a patch counts as predicting the uniform map (no evidence)."""

DEFAULT_RADIUS_CELLS = 4
"""Default radius of :func:`guided_centres` in lattice cells: 16 px, half the 32 px patch of the
project's networks at their 4 px heatmap scale."""


def mask_centres(mask: NDArray[np.bool_], num: int, grid: HeatmapGrid, rng: np.random.Generator) -> NDArray[np.int64]:
    """``num`` random lattice centres ``(num, 2)`` ``(x, y)`` px on the true pixels of ``mask`` (H, W).

    Centres are drawn uniformly among the lattice points ``(x, y)`` with ``mask[y, x]``, without
    replacement while there are enough of them (with replacement otherwise). With the ground-truth
    visible mask this is the oracle "sampling patches within the object mask" of the paper's
    supplementary Fig. 2(a). Raises :class:`NoLatticePointError` when no lattice point lies on the mask.
    """
    if num <= 0:
        raise ValueError(f"need a positive number of patches, got {num}")
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"expected an (H, W) mask, got shape {m.shape}")
    s = grid.scale_px
    ys, xs = np.nonzero(m[::s, ::s])
    if len(xs) == 0:
        raise NoLatticePointError(f"the mask holds no {s}px lattice point")
    pick = rng.choice(len(xs), size=num, replace=num > len(xs))
    return np.stack([xs[pick] * s, ys[pick] * s], axis=1).astype(np.int64)


def patch_objectness(heatmaps: NDArray[np.floating]) -> NDArray[np.float64]:
    """Per-patch evidence ``(N,)`` that the patch lies on the object, from its heatmaps ``(N, K, h, w)``.

    Each channel is clipped at 0 (the network's output is linear and can be slightly negative) and
    normalised to a distribution ``p_k`` over the ``h w`` cells; the score is

        objectness = exp(mean_k KL(p_k || u)),    KL(p || u) = sum p log(p h w),

    the geometric mean over the ``K`` corners of ``h w / exp(H(p_k))``: how many times fewer cells
    than the uniform map ``u = 1 / (h w)`` each map effectively covers. It is 1 for uniform maps
    (a patch off the object or on an occluder), ``h w / m`` for maps uniform on ``m`` cells, about
    ``h w / (2 pi e sigma^2)`` for a Gaussian of ``sigma`` cells, at most ``h w``. A channel with no
    positive value carries no evidence and counts as uniform (KL 0).

    Why this and not ``max(p_k) h w``: both are scale-free (the output's unit, probability per cell
    or scaled by ``h w``, does not matter), but the maximum is set by one cell, so it grows at first
    order with noise on a uniform map and ranks a spurious one-cell spike of 100 ``u`` (2 % of the
    mass) above a map with 10 % of its mass in a Gaussian; the divergence weighs every cell by its
    mass and is second order in small noise around uniform (64 x 64 maps, white noise of std ``u``:
    1.45 against 4.3 for the maximum). Raises ``ValueError`` on other shapes or non-finite values.
    """
    hm = np.asarray(heatmaps)
    if hm.ndim != 4 or 0 in hm.shape[1:]:
        raise ValueError(f"expected heatmaps of shape (N, K >= 1, h >= 1, w >= 1), got {hm.shape}")
    if not np.isfinite(hm).all():
        raise ValueError("heatmaps hold non-finite values")
    cells = hm.shape[2] * hm.shape[3]
    p = np.clip(hm.astype(np.float64), 0.0, None).reshape(*hm.shape[:2], cells)
    mass = p.sum(axis=2, keepdims=True)
    p = np.divide(p, mass, out=np.full_like(p, 1.0 / cells), where=mass > 0)
    kl = (p * np.log(np.where(p > 0, p * cells, 1.0))).sum(axis=2)
    return np.asarray(np.exp(kl.mean(axis=1)), dtype=np.float64)


def guided_centres(
    first_centres: NDArray[np.int64],
    objectness: NDArray[np.floating],
    box_xywh: tuple[int, int, int, int],
    image_wh: tuple[int, int],
    num: int,
    grid: HeatmapGrid,
    rng: np.random.Generator,
    keep_fraction: float = 0.5,
    radius_px: int | None = None,
    min_objectness: float = NO_EVIDENCE_OBJECTNESS,
) -> NDArray[np.int64]:
    """``num`` second-pass lattice centres ``(num, 2)`` ``(x, y)`` px near the first-pass patches with evidence.

    Args:
        first_centres: ``(N1, 2)`` ``(x, y)`` px, the first pass's centres.
        objectness: ``(N1,)`` their :func:`patch_objectness`.
        box_xywh, image_wh: the region ``[x, x + w) x [y, y + h)`` and the ``W x H`` image, as in
            :func:`random_centres`.
        num: centres to draw (``> 0``).
        keep_fraction: in ``(0, 1]``; the ``ceil(keep_fraction * N1)`` first-pass patches of highest
            objectness (ties: the earlier one) are kept, less those at or below ``min_objectness``.
        radius_px: ``>= 0``; candidates lie within this Chebyshev distance (a square of half-side
            ``radius_px``) of a kept centre. ``None``: ``DEFAULT_RADIUS_CELLS * grid.scale_px``. Pass
            half the patch size: a patch with Gaussian targets overlaps the object by at least a tenth
            of its area (``training/patches.py``), so the object lies inside its own footprint, the
            square of half-side ``P / 2`` around its centre.
        min_objectness: the "no evidence" level (default: uniform up to rounding).

    The candidates are the lattice points of ``box ∩ image`` within ``radius_px`` of a kept centre
    that are not a first-pass centre (their heatmaps are known already); the union of the squares is
    a mask estimate dilated by the radius. Centres are drawn uniformly among them, without
    replacement while there are enough (with replacement otherwise). Raises :class:`NoEvidenceError`
    when no first-pass patch is above ``min_objectness`` (the caller decides what to do then),
    :class:`NoLatticePointError` when no candidate remains, ``ValueError`` on bad arguments.
    """
    if num <= 0:
        raise ValueError(f"need a positive number of patches, got {num}")
    if not 0.0 < keep_fraction <= 1.0:
        raise ValueError(f"keep_fraction must lie in (0, 1], got {keep_fraction}")
    c = np.asarray(first_centres)
    obj = np.asarray(objectness, dtype=np.float64)
    if c.ndim != 2 or c.shape[1] != 2 or len(c) == 0 or not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"expected integer first-pass centres of shape (N1 >= 1, 2), got {c.shape} {c.dtype}")
    if obj.shape != (len(c),):
        raise ValueError(f"expected objectness of shape ({len(c)},), got {obj.shape}")
    if not np.isfinite(obj).all():
        raise ValueError("objectness holds non-finite values")
    s = grid.scale_px
    r = DEFAULT_RADIUS_CELLS * s if radius_px is None else radius_px
    if r < 0:
        raise ValueError(f"radius must be non-negative, got {r}px")
    order = np.argsort(-obj, kind="stable")[: int(np.ceil(keep_fraction * len(c)))]
    kept = c[order[obj[order] > min_objectness]].astype(np.int64)
    if len(kept) == 0:
        raise NoEvidenceError(f"no first-pass patch has objectness above {min_objectness}")
    x, y, w, h = box_xywh
    W, H = image_wh
    xs = lattice_range(max(x, 0), min(x + w, W), s)
    ys = lattice_range(max(y, 0), min(y + h, H), s)
    if len(xs) == 0 or len(ys) == 0:
        raise NoLatticePointError(f"region {box_xywh} holds no {s}px lattice point inside the {W}x{H} image")
    near_x = np.abs(xs[None, :] - kept[:, :1]) <= r  # (kept, nx)
    near_y = np.abs(ys[None, :] - kept[:, 1:]) <= r  # (kept, ny)
    near = (near_y[:, :, None] & near_x[:, None, :]).any(axis=0)  # (ny, nx)
    jx = (c[:, 0] - xs[0]) // s
    jy = (c[:, 1] - ys[0]) // s
    seen = ~(c % s).any(axis=1) & (jx >= 0) & (jx < len(xs)) & (jy >= 0) & (jy < len(ys))
    near[jy[seen], jx[seen]] = False
    iy, ix = np.nonzero(near)
    if len(ix) == 0:
        raise NoLatticePointError(
            f"no {s}px lattice point of region {box_xywh} in the {W}x{H} image lies within {r}px of a kept "
            "first-pass centre (first-pass centres excluded)"
        )
    pick = rng.choice(len(ix), size=num, replace=num > len(ix))
    return grid.snap(np.stack([xs[ix[pick]], ys[iy[pick]]], axis=1))


@dataclass(frozen=True)
class GuidedSampler:
    """Guided sampling (module docstring) as a :class:`service.pipeline.propose.PatchSampler`: ``ceil(n / 2)``
    centres uniform in the region, the other ``n - ceil(n / 2)`` near the best ``keep_fraction`` of them (within
    half a patch); uniform alone for ``n < 2``."""

    keep_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 < self.keep_fraction <= 1.0:
            raise ValueError(f"guided_keep_fraction must lie in (0, 1], got {self.keep_fraction}")

    def __call__(
        self, source: PatchSource, region: Region, n: int, rng: np.random.Generator
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        box = (region.x, region.y, region.w, region.h)
        if n < 2:
            c = random_centres(box, source.image_wh, n, source.grid, rng)
            return c, source.heatmaps(c)
        n1 = (n + 1) // 2
        c1 = random_centres(box, source.image_wh, n1, source.grid, rng)
        hm1 = source.heatmaps(c1)
        try:
            c2 = guided_centres(
                c1,
                patch_objectness(hm1),
                box,
                source.image_wh,
                n - n1,
                source.grid,
                rng,
                keep_fraction=self.keep_fraction,
                radius_px=source.patch_size // 2,
            )
        except (NoEvidenceError, NoLatticePointError):
            c2 = random_centres(box, source.image_wh, n - n1, source.grid, rng)
        return np.concatenate([c1, c2]), np.concatenate([hm1, source.heatmaps(c2)])


@dataclass(frozen=True)
class GivenCentres:
    """A :class:`service.pipeline.propose.PatchSampler` that hands the pipeline fixed ``centres`` ``(N >= 1, 2)``
    px (e.g. :func:`mask_centres` of an instance's visible mask), whatever ``n`` is asked; ``ValueError`` unless
    they are lattice points inside the image."""

    centres: NDArray[np.int64]

    def __call__(
        self, source: PatchSource, region: Region, n: int, rng: np.random.Generator
    ) -> tuple[NDArray[np.int64], NDArray[np.float32]]:
        c = np.asarray(self.centres)
        if c.ndim != 2 or c.shape[1] != 2 or len(c) == 0:
            raise ValueError(f"expected patch centres of shape (N >= 1, 2), got {c.shape}")
        W, H = source.image_wh
        if not np.array_equal(source.grid.snap(c), c):
            raise ValueError(f"patch centres must be multiples of the heatmap scale {source.grid.scale_px}px")
        if (c < 0).any() or (c[:, 0] >= W).any() or (c[:, 1] >= H).any():
            raise ValueError(f"patch centres must lie inside the {W}x{H} image")
        centres = c.astype(np.int64)
        return centres, source.heatmaps(centres)
