"""The window of the image one pose's refinement searches in, reduced so that its cost stays bounded.

The window is the pose's silhouette dilated by a band as wide as ``band_fraction`` of the object's apparent
size (so that the search behaves alike near and far), reduced so that its longer side is at most
``max_side_px`` (the coverage is fractional, so the scale still resolves below a pixel). Coordinates inside it
are the reduced window's pixels, centres at integers (:func:`reduced_pixels`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.ply import TriangleMesh
from service.refinement.config import MIN_SILHOUETTE_PX, RefineConfig, TooSmallToRefineError
from service.refinement.score import (
    DistanceField,
    SilhouetteScore,
    colour_codes,
    normalise_colours,
    signed_distance,
)
from service.silhouette import Window, bounding_window, coverage, coverage_and_parts, front_facing, projected_vertices


def relative_band_px(uv: NDArray[np.float64], fraction: float) -> int:
    """``fraction`` times the square root of the area of the convex hull of the points ``uv`` (N, 2) px, at least 1."""
    hull = cv2.convexHull(np.asarray(uv, dtype=np.float32))
    return max(1, round(fraction * math.sqrt(float(cv2.contourArea(hull)))))


@dataclass(frozen=True)
class SearchWindow:
    """What every search on one pose shares: the image window, its reduction ``f`` and the scores."""

    outer: Window
    f: float
    reduced: Window
    search: SilhouetteScore
    face_labels: NDArray[np.int64] | None

    def draw(
        self, mesh: TriangleMesh, K: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], ss: int
    ) -> tuple[NDArray[np.float32], NDArray[np.int64] | None]:
        """The silhouette of the pose ``(R, t)`` on the reduced window at supersample ``ss``, and its part map where
        the search has parts."""
        uv = self.local(projected_vertices(mesh, K, R, t))
        return draw_silhouette(mesh, uv, R, t, self.reduced, self.face_labels, ss)

    def local(self, uv: NDArray[np.float64]) -> NDArray[np.float64]:
        """Image pixels -> the reduced window's pixels (centres at integers in both)."""
        return reduced_pixels(uv, self.outer, self.f)


def reduced_pixels(uv: NDArray[np.float64], outer: Window, f: float) -> NDArray[np.float64]:
    """Image pixels ``uv`` (N, 2) -> the pixels of the window ``outer`` resized by ``f`` (centres at integers)."""
    return (uv - (outer.x0, outer.y0) + 0.5) * f - 0.5


def draw_silhouette(
    mesh: TriangleMesh, uv: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], window: Window,
    face_labels: NDArray[np.int64] | None, supersample: int,
) -> tuple[NDArray[np.float32], NDArray[np.int64] | None]:  # fmt: skip
    """The silhouette of the mesh with vertices at ``uv`` (N, 2) px of ``window`` at the pose ``(R, t)``, and its
    part map where ``face_labels`` (:func:`service.parts.face_parts`); a ``closed_outward`` mesh's back faces are
    not drawn (they change neither)."""
    drawn = front_facing(mesh, R, t) if mesh.closed_outward else None
    if face_labels is None:
        return coverage(mesh, uv, window, supersample, drawn), None
    return coverage_and_parts(mesh, uv, mesh.vertices @ R[2] + t[2], face_labels, window, supersample, drawn)


def search_window(
    image_rgb: NDArray[np.uint8], mesh: TriangleMesh, K: NDArray[np.float64], R: ArrayLike, t: NDArray[np.float64],
    config: RefineConfig, face_labels: NDArray[np.int64] | None, distance_field: DistanceField = signed_distance,
) -> SearchWindow:  # fmt: skip
    """The search window of the pose ``(R, t)`` (with parts where ``face_labels``; translations warp the pose's
    ``distance_field``). Raises :class:`TooSmallToRefineError` where the silhouette lies outside the image or
    covers under ``MIN_SILHOUETTE_PX`` pixels, :class:`service.silhouette.SilhouetteError` where the mesh cannot be
    drawn at the pose."""
    H, W = image_rgb.shape[:2]
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    uv = projected_vertices(mesh, K, R, t)
    band_px = relative_band_px(uv, config.band_fraction) if config.band_px is None else config.band_px
    outer = bounding_window(uv, band_px + 2, (H, W))
    if min(outer.shape) < 1:
        raise TooSmallToRefineError("the silhouette lies outside the image")
    f = min(1.0, config.max_side_px / max(outer.shape))
    band = max(1, round(band_px * f))
    reduced = Window(0, 0, max(1, round(outer.shape[1] * f)), max(1, round(outer.shape[0] * f)))
    cover, parts = draw_silhouette(mesh, reduced_pixels(uv, outer, f), R, t, reduced, face_labels, config.supersample)
    if cover.sum() < MIN_SILHOUETTE_PX:
        raise TooSmallToRefineError(f"the silhouette covers {cover.sum():.0f} px, under {MIN_SILHOUETTE_PX:.0f}")
    crop = np.ascontiguousarray(image_rgb[outer.y0 : outer.y1, outer.x0 : outer.x1])
    if f < 1.0:
        crop = np.asarray(cv2.resize(crop, (reduced.x1, reduced.y1), interpolation=cv2.INTER_AREA), dtype=np.uint8)
    crop = normalise_colours(crop, config.colour_normalisation)
    codes = colour_codes(crop, config.colour_levels, config.blur_sigma_px * f)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1, 2 * band + 1))
    domain = cv2.dilate((cover > 0.5).astype(np.uint8), kernel).astype(bool)
    part_codes = None if parts is None else colour_codes(crop, config.part_colour_levels, config.blur_sigma_px * f)
    search = SilhouetteScore(
        cover, codes, domain, config.exclusion_px * f, parts, part_codes, config.part_weight, distance_field
    )
    return SearchWindow(outer, f, reduced, search, face_labels)
