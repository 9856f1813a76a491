"""The refinement's score: how well a silhouette (and its parts) separates the image's colours.

A hypothesis splits the pixels of a fixed domain ``D`` into inside and outside by their signed distance ``s`` to
its boundary: weight ``clip(s - m + 1/2, 0, 1)`` inside and ``clip(-s - m + 1/2, 0, 1)`` outside, so the pixels
within about ``m = exclusion_px`` of the boundary count in neither region and the weights move continuously with
the hypothesis. The split's score is its colour separation, ``sum_{region} sum_{colour} n log(n / N_region)``
over colours quantised per channel (:func:`colour_codes`): ``-N`` times the entropy of the colour given the
region. The window's colours may first be normalised (:func:`normalise_colours`) so that what a camera does to
them per channel (white balance, exposure, tone curve) changes the bins less. With the mesh's parts of one
colour, the information the part map carries about the colours inside is added, per pixel and times the pose's
silhouette area (:class:`SilhouetteScore`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import cv2
import numpy as np
from numpy.typing import NDArray

DistanceField = Callable[[NDArray[np.float32]], NDArray[np.float32]]
"""A silhouette's coverage ``(H, W)`` -> per pixel its signed distance (px) to the boundary, positive inside."""


def normalise_colours(image_rgb: NDArray[np.uint8], mode: str) -> NDArray[np.uint8]:
    """``image_rgb`` (H, W, 3) uint8 normalised per channel over the whole image (a new array unless ``"none"``).

    ``"none"``: unchanged. ``"grey_world"``: channel ``c`` times ``mean / mean_c`` (``mean``: the mean of the three
    channels' means), so that a per-channel gain cancels up to a common factor (and clipping). ``"rank"``: each
    channel histogram equalised (``cv2.equalizeHist``: a value's output is its rank in the channel), so that any
    increasing per-channel curve cancels (up to ties and clipping).
    """
    if mode == "none":
        return image_rgb
    if mode == "rank":
        return np.stack([cv2.equalizeHist(np.ascontiguousarray(image_rgb[..., c])) for c in range(3)], axis=-1)
    if mode == "grey_world":
        means = image_rgb.reshape(-1, 3).astype(np.float64).mean(axis=0)
        gains = means.mean() / np.maximum(means, 1e-6)
        return np.clip(np.rint(image_rgb * gains), 0, 255).astype(np.uint8)
    raise ValueError(f"unknown colour normalisation {mode!r}")


def colour_codes(image_rgb: NDArray[np.uint8], levels: int, blur_sigma_px: float) -> NDArray[np.int64]:
    """Per pixel of ``image_rgb`` (H, W, 3) uint8 its colour bin ``(H, W)`` in ``[0, levels^3)``."""
    img = np.asarray(cv2.GaussianBlur(image_rgb, (0, 0), blur_sigma_px) if blur_sigma_px > 0 else image_rgb)
    q = np.right_shift(img.astype(np.int64), int(8 - math.log2(levels)))
    return (q[..., 0] * levels + q[..., 1]) * levels + q[..., 2]


def colour_separation(
    codes: NDArray[np.int64], n_bins: int, inside: NDArray[np.float32], outside: NDArray[np.float32]
) -> float:
    """``sum_region sum_bin n log(n / N_region)`` of pixels with bins ``codes`` (N,) in ``[0, n_bins)``, each with
    weight ``inside`` (N,) in the inner region and ``outside`` (N,) in the outer one (module docstring)."""
    h = np.stack([np.bincount(codes, weights=w, minlength=n_bins) for w in (inside, outside)])
    return histogram_separation(np.asarray(h, dtype=np.float64))


def part_separation(
    codes: NDArray[np.int64], n_bins: int, regions: NDArray[np.int64], weights: NDArray[np.float32], n_regions: int
) -> float:
    """:func:`colour_separation` over ``n_regions`` regions: pixel ``i`` (bins ``codes`` (N,)) counts with weight
    ``weights[i]`` in region ``regions[i]`` in ``[0, n_regions)`` (the outside and the object's parts)."""
    h = np.bincount(regions * n_bins + codes, weights=weights, minlength=n_regions * n_bins)
    return histogram_separation(np.asarray(h, dtype=np.float64).reshape(n_regions, n_bins))


def histogram_separation(h: NDArray[np.float64]) -> float:
    """``sum_region sum_bin n log(n / N_region)`` of the weighted histograms ``h`` (regions, bins)."""
    n = h.sum(axis=1, keepdims=True)
    used = h > 1e-9
    return float(np.sum(h[used] * np.log((h / np.maximum(n, 1e-300))[used])))


def signed_distance(cover: NDArray[np.float32]) -> NDArray[np.float32]:
    """Per pixel the distance (px) to the silhouette's boundary, positive inside, from its coverage ``cover`` (H, W);
    pixels the boundary crosses get ``cover - 0.5``."""
    inside = (cover > 0.5).astype(np.uint8)
    d_in = cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d_out = cv2.distanceTransform(1 - inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    sd = np.where(inside > 0, d_in - 0.5, 0.5 - d_out).astype(np.float32)
    edge = (cover > 0.0) & (cover < 1.0)
    sd[edge] = cover[edge] - 0.5
    return sd


def part_interiors(parts: NDArray[np.int64]) -> NDArray[np.bool_]:
    """The pixels of a part map ``(H, W)`` (0 off the object) on a part whose 3 x 3 neighbourhood meets no other
    part: the boundaries between parts mix colours as the silhouette's do, and count in no part (the
    silhouette's own boundary is the signed distance's to leave out)."""
    p = parts.astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    highest = cv2.dilate(p, kernel)
    lowest = cv2.erode(np.where(p > 0, p, 255).astype(np.uint8), kernel)
    return np.asarray((p > 0) & (highest == lowest))


def compact_codes(codes: NDArray[np.int64]) -> tuple[NDArray[np.int64], int]:
    """``codes`` (N,) renumbered ``0..B-1`` in order, and ``B``."""
    used, compact = np.unique(codes, return_inverse=True)
    return compact.astype(np.int64).reshape(-1), len(used)


class SilhouetteScore:
    """The scores of hypotheses on one window (coordinates of the reduced window): warps of the pose's own silhouette
    (:meth:`score`) or silhouettes drawn anew (:meth:`score_cover`), on the fixed domain and colours of the pose;
    with ``parts`` (the pose's part map, :func:`service.silhouette.coverage_and_parts`) each part is a region."""

    def __init__(
        self,
        cover: NDArray[np.float32],
        codes: NDArray[np.int64],
        domain: NDArray[np.bool_],
        exclusion_px: float,
        parts: NDArray[np.int64] | None = None,
        part_codes: NDArray[np.int64] | None = None,
        part_weight: float = 1.0,
        distance_field: DistanceField = signed_distance,
    ) -> None:
        self._cover = cover
        self._distance_field = distance_field
        self.codes, self.n_bins = compact_codes(codes[domain])
        self.domain = domain
        self.exclusion_px = exclusion_px
        self.parts = parts
        self.part_codes = None if part_codes is None else compact_codes(part_codes[domain])
        self.part_weight = part_weight
        self.object_px = float(cover[domain].sum())

    @functools.cached_property
    def sd(self) -> NDArray[np.float32]:
        """The pose's signed distance that :meth:`score` warps (its ``distance_field``), found when first warped:
        the rotation search, which draws its hypotheses, never needs it."""
        return self._distance_field(self._cover)

    def _score_sd(self, sd: NDArray[np.float32], parts: NDArray[np.int64] | None) -> float:
        m = self.exclusion_px
        inside = np.clip(sd - m + 0.5, 0.0, 1.0).astype(np.float32)
        outside = np.clip(-sd - m + 0.5, 0.0, 1.0).astype(np.float32)
        separation = colour_separation(self.codes, self.n_bins, inside, outside)
        if parts is None or self.part_codes is None:
            return separation
        on_part = (inside * part_interiors(parts)[self.domain]).astype(np.float32)
        codes, n_bins = self.part_codes
        split = part_separation(codes, n_bins, parts[self.domain], on_part, int(parts.max(initial=0)) + 1)
        whole = histogram_separation(
            np.asarray(np.bincount(codes, weights=on_part, minlength=n_bins), dtype=np.float64)[None]
        )
        information = (split - whole) / max(float(on_part.sum()), 1.0)  # per pixel: no reward for a larger inside
        return separation + self.part_weight * self.object_px * information

    def score(self, A: NDArray[np.float64], k: float) -> float:
        """The pose's silhouette mapped by the affine ``A`` (a scale ``k`` about a point and a shift)."""
        rows, cols = self.sd.shape
        warped = cv2.warpAffine(self.sd, A.astype(np.float32), (cols, rows), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
        parts = None
        if self.parts is not None:
            moved = cv2.warpAffine(self.parts.astype(np.uint8), A.astype(np.float32), (cols, rows),
                                   flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT)  # fmt: skip
            parts = np.asarray(moved).astype(np.int64)
        return self._score_sd(k * np.asarray(warped)[self.domain], parts)  # distances scale with the silhouette

    def score_cover(self, cover: NDArray[np.float32], parts: NDArray[np.int64] | None = None) -> float:
        """Another silhouette of the window, drawn anew (with its part map where the search has parts)."""
        return self._score_sd(signed_distance(cover)[self.domain], parts)
