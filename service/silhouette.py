"""An object's silhouette at a pose, drawn with OpenCV: the fraction of each pixel the projected mesh covers.

The mesh's triangles are projected with the pinhole camera ``K`` (OpenCV convention: pixel ``(u, v)`` has
its centre at integer coordinates and covers ``[u - 0.5, u + 0.5)``), filled one by one at ``supersample`` times
the resolution and averaged back (``cv2.INTER_AREA``), so that an edge through a pixel leaves it partly covered.
One by one: a single ``cv2.fillPoly`` of many overlapping triangles leaves holes where they overlap, so its
union is not the silhouette. ``cv2.fillConvexPoly`` fills every fine
pixel whose centre rounds into the triangle, edges included, which grows a shape by about half a fine pixel on
each side: the silhouette is ``1 / (2 supersample)`` px too large all round (0.125 px at the default 4), instead
of half a pixel without supersampling. :func:`coverage_and_parts` also draws which of the mesh's parts
(:mod:`service.parts`) each pixel shows, the triangles in the painter's order; :func:`front_facing` selects the
triangles a closed mesh shows, half of them, which is all either drawing needs.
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


def _fixed_point(uv: NDArray[np.float64], window: Window, s: int) -> NDArray[np.int64]:
    """``uv`` (N, 2) image px -> the fixed-point coordinates ``cv2.fillPoly`` takes on ``window`` at ``s`` x."""
    local = (uv - (window.x0, window.y0) + 0.5) * s - 0.5  # fine-pixel centres at integers, as the coarse ones
    fixed = np.round(local * (1 << FILL_SHIFT_BITS)).astype(np.int64)
    if np.abs(fixed).max(initial=0) >= (1 << 31) - 1:
        raise SilhouetteError("projected vertices too far outside the image to draw")
    return fixed


def front_facing(mesh: TriangleMesh, R_m2c: ArrayLike, t_m2c: ArrayLike) -> NDArray[np.bool_]:
    """Per triangle ``(M,)`` whether it faces the camera at the pose (its counter-clockwise normal points towards the
    camera centre); for a ``closed_outward`` mesh these alone make the silhouette and the visible surface."""
    P = mesh.vertices @ np.asarray(R_m2c, dtype=np.float64).reshape(3, 3).T + np.asarray(t_m2c, dtype=np.float64)
    p0, p1, p2 = (P[mesh.faces[:, i]] for i in range(3))
    return np.asarray(np.einsum("ij,ij->i", np.cross(p1 - p0, p2 - p0), p0) < 0.0)


def coverage(
    mesh: TriangleMesh,
    uv: NDArray[np.float64],
    window: Window,
    supersample: int,
    drawn: NDArray[np.bool_] | None = None,
) -> NDArray[np.float32]:
    """Per pixel of ``window`` the covered fraction in ``[0, 1]`` ``(rows, columns)`` float32 of the triangles
    ``mesh.faces`` (those where ``drawn`` (M,), all without it) with vertices at ``uv`` (N, 2) px
    (:func:`projected_vertices`)."""
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    rows, cols = window.shape
    if rows <= 0 or cols <= 0:
        return np.zeros((max(rows, 0), max(cols, 0)), dtype=np.float32)
    s = supersample
    fixed = _fixed_point(uv, window, s)
    fine = np.zeros((rows * s, cols * s), dtype=np.uint8)
    faces = mesh.faces if drawn is None else mesh.faces[drawn]
    for tri in fixed[faces].astype(np.int32):  # one call per triangle: a single fillPoly of many overlapping
        cv2.fillConvexPoly(fine, tri, 255, lineType=cv2.LINE_8, shift=FILL_SHIFT_BITS)  # ones leaves holes
    return _covered_fraction(fine, s)


def _covered_fraction(fine: NDArray[np.uint8], s: int) -> NDArray[np.float32]:
    """The fraction of each ``s x s`` block of ``fine`` that is drawn (non-zero), ``(rows, columns)`` float32."""
    drawn = (fine > 0).astype(np.uint8)
    if s == 1:
        return drawn.astype(np.float32)
    coarse = cv2.resize(drawn * 255, (fine.shape[1] // s, fine.shape[0] // s), interpolation=cv2.INTER_AREA)
    return coarse.astype(np.float32) / 255.0


def coverage_and_parts(
    mesh: TriangleMesh,
    uv: NDArray[np.float64],
    depth_mm: NDArray[np.float64],
    face_parts: NDArray[np.int64],
    window: Window,
    supersample: int,
    drawn: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """:func:`coverage` and per pixel the part ``(rows, columns)`` (``face_parts`` (M,) in ``[1, 255]``, 0 off the
    object) most of the pixel shows, of the triangles nearest the camera: the triangles are filled far to near by
    their vertices' mean depth ``depth_mm`` (N,) (the painter's order, exact for the convex parts of a mesh), so the
    nearer overwrite the farther, and each pixel takes the commonest label of its ``supersample^2`` fine pixels
    (ties to the lower label, 0 first). ``drawn``: as :func:`coverage`."""
    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    if face_parts.min(initial=1) < 1 or face_parts.max(initial=1) > 255:
        raise ValueError("face parts must lie in [1, 255]")
    rows, cols = window.shape
    if rows <= 0 or cols <= 0:
        empty = (max(rows, 0), max(cols, 0))
        return np.zeros(empty, dtype=np.float32), np.zeros(empty, dtype=np.int64)
    s = supersample
    fixed = _fixed_point(uv, window, s)
    fine = np.zeros((rows * s, cols * s), dtype=np.uint8)
    faces, labels = (mesh.faces, face_parts) if drawn is None else (mesh.faces[drawn], face_parts[drawn])
    order = np.argsort(-depth_mm[faces].mean(axis=1), kind="stable")
    tris = fixed[faces[order]].astype(np.int32)
    for tri, part in zip(tris, labels[order].tolist(), strict=True):
        cv2.fillConvexPoly(fine, tri, part, lineType=cv2.LINE_8, shift=FILL_SHIFT_BITS)
    return _covered_fraction(fine, s), _block_mode(fine, s)


def _block_mode(fine: NDArray[np.uint8], s: int) -> NDArray[np.int64]:
    """The commonest value ``(rows, columns)`` of each ``s x s`` block of ``fine`` (ties to the lower value)."""
    rows, cols = fine.shape[0] // s, fine.shape[1] // s
    if s == 1:
        return fine.astype(np.int64)
    if s == 2:
        return _mode_of_four(fine)
    n_values = int(fine.max(initial=0)) + 1
    blocks = fine.reshape(rows, s, cols, s).transpose(0, 2, 1, 3).reshape(rows * cols, s * s)
    index = np.arange(rows * cols, dtype=np.int64)[:, None] * n_values + blocks
    counts = np.bincount(index.reshape(-1), minlength=rows * cols * n_values).reshape(rows * cols, n_values)
    return np.argmax(counts, axis=1).reshape(rows, cols).astype(np.int64)


def _mode_of_four(fine: NDArray[np.uint8]) -> NDArray[np.int64]:
    """:func:`_block_mode` of ``2 x 2`` blocks by comparisons: each of a block's four values counted among them."""
    quarters = [fine[i::2, j::2] for i in (0, 1) for j in (0, 1)]
    best = quarters[0]
    best_count = sum((q == best).astype(np.int8) for q in quarters)
    for candidate in quarters[1:]:
        count = sum((q == candidate).astype(np.int8) for q in quarters)
        better = (count > best_count) | ((count == best_count) & (candidate < best))
        best = np.where(better, candidate, best)
        best_count = np.where(better, count, best_count)
    return best.astype(np.int64)
