"""An object's silhouette at a pose, drawn with OpenCV: the fraction of each pixel the projected mesh covers.

The mesh's triangles are projected with the pinhole camera ``K`` (OpenCV convention: pixel ``(u, v)`` has
its centre at integer coordinates and covers ``[u - 0.5, u + 0.5)``), filled one by one at ``supersample`` times
the resolution and averaged back (``cv2.INTER_AREA``), so that an edge through a pixel leaves it partly covered.
One by one: a single ``cv2.fillPoly`` of many overlapping triangles leaves holes where they overlap (6 % of the
box's silhouette at one pose), so its union is not the silhouette. ``cv2.fillConvexPoly`` fills every fine
pixel whose centre rounds into the triangle, edges included, which grows a shape by about half a fine pixel on
each side: the silhouette is ``1 / (2 supersample)`` px too large all round (0.125 px at the default 4), instead
of half a pixel without supersampling.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import project
from service.ply import TriangleMesh

FILL_SHIFT_BITS = 4
"""Fractional bits of the vertex coordinates handed to ``cv2.fillPoly``."""


class SilhouetteError(ValueError):
    """The mesh cannot be drawn at this pose (a vertex at or behind the camera)."""


@dataclass(frozen=True)
class Window:
    """A rectangle of image pixels: columns ``x0 <= u < x1``, rows ``y0 <= v < y1``."""

    x0: int
    y0: int
    x1: int
    y1: int

    @property
    def shape(self) -> tuple[int, int]:
        """``(rows, columns)``."""
        return self.y1 - self.y0, self.x1 - self.x0


def projected_vertices(mesh: TriangleMesh, K: ArrayLike, R_m2c: ArrayLike, t_m2c: ArrayLike) -> NDArray[np.float64]:
    """The mesh's vertices projected to pixels, ``(N, 2)``; :class:`SilhouetteError` if one is not in front (a vertex
    just in front projects far out, and :func:`coverage` refuses it)."""
    try:
        return project(mesh.vertices, K, R_m2c, t_m2c)
    except ValueError as exc:
        raise SilhouetteError(f"part of the object is at or behind the camera: {exc}") from exc


def bounding_window(uv: NDArray[np.float64], margin_px: int, image_hw: tuple[int, int]) -> Window:
    """The pixels within ``margin_px`` of the points ``uv`` (N, 2), clipped to an image of ``image_hw``."""
    H, W = image_hw
    lo = np.floor(uv.min(axis=0)).astype(int) - margin_px
    hi = np.ceil(uv.max(axis=0)).astype(int) + margin_px + 1
    return Window(max(int(lo[0]), 0), max(int(lo[1]), 0), min(int(hi[0]), W), min(int(hi[1]), H))


def coverage(mesh: TriangleMesh, uv: NDArray[np.float64], window: Window, supersample: int) -> NDArray[np.float32]:
    """Per pixel of ``window`` the covered fraction in ``[0, 1]`` ``(rows, columns)`` float32 of the triangles
    ``mesh.faces`` with vertices at ``uv`` (N, 2) px (:func:`projected_vertices`)."""
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    rows, cols = window.shape
    if rows <= 0 or cols <= 0:
        return np.zeros((max(rows, 0), max(cols, 0)), dtype=np.float32)
    s = supersample
    local = (uv - (window.x0, window.y0) + 0.5) * s - 0.5  # fine-pixel centres at integers, as the coarse ones
    fixed = np.round(local * (1 << FILL_SHIFT_BITS)).astype(np.int64)
    limit = (1 << 31) - 1
    if np.abs(fixed).max(initial=0) >= limit:
        raise SilhouetteError("projected vertices too far outside the image to draw")
    fine = np.zeros((rows * s, cols * s), dtype=np.uint8)
    for tri in fixed[mesh.faces].astype(np.int32):  # one call per triangle: a single fillPoly of many overlapping
        cv2.fillConvexPoly(fine, tri, 255, lineType=cv2.LINE_8, shift=FILL_SHIFT_BITS)  # ones leaves holes
    if s == 1:
        return (fine > 0).astype(np.float32)
    coarse = cv2.resize(fine, (cols, rows), interpolation=cv2.INTER_AREA)
    return coarse.astype(np.float32) / 255.0
