"""An object's parts of one colour: its triangles grouped by their vertex colours (beyond the paper).

The silhouette refinement (:mod:`service.refinement`) can score a pose by more than where the object ends: where
its differently coloured parts meet inside the silhouette (the box's faces, the duck's belly, beak and spots,
the can's label and lid) moves with the rotation much more than the outline does. The palette holds the mesh's
most common vertex colours, each on at least ``min_share`` of the vertices and at least ``merge_distance`` (RGB,
0-255) from the entries before it, so that shades of one paint are one part. A vertex within ``merge_distance``
of an entry belongs to it; the others (a pattern's colours on few vertices: the box's stripes, the duck's eyes)
take the part most of their neighbours on the mesh have, so that a stripe stays on its face. Each triangle
belongs to the part most of its vertices belong to (a triangle across a colour boundary to one side). Lighting
changes the colours an image shows, not which triangles share a paint, so only the grouping is used, never the
colours themselves.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from service.ply import TriangleMesh

MAX_PARTS = 8
"""Palette entries at most (rarer colours join their nearest entry)."""
MERGE_DISTANCE = 48.0
"""Vertex colours nearer than this (RGB distance, 0-255) to a palette entry belong to it."""
MIN_SHARE = 0.04
"""A palette entry's colour is on at least this fraction of the vertices."""


def palette(
    colors: NDArray[np.float64],
    max_parts: int = MAX_PARTS,
    merge_distance: float = MERGE_DISTANCE,
    min_share: float = MIN_SHARE,
) -> NDArray[np.float64]:
    """The palette ``(P, 3)`` of the colours ``(N, 3)``: the distinct colours on at least ``min_share`` of them, by
    count, most common first, each kept if at least ``merge_distance`` from those kept before, at most
    ``max_parts``."""
    if max_parts < 1 or merge_distance <= 0 or not 0 <= min_share <= 1:
        raise ValueError(f"need max_parts >= 1, merge_distance > 0, min_share in [0, 1], got {max_parts}, "
                         f"{merge_distance}, {min_share}")  # fmt: skip
    distinct, counts = np.unique(np.round(colors), axis=0, return_counts=True)
    kept: list[NDArray[np.float64]] = []
    for c, n in zip(distinct[np.argsort(-counts, kind="stable")], np.sort(counts)[::-1], strict=True):
        if len(kept) == max_parts or n < min_share * len(colors):
            break
        if all(np.linalg.norm(c - k) >= merge_distance for k in kept):
            kept.append(c)
    return np.asarray(kept, dtype=np.float64).reshape(-1, 3)


def face_parts(
    mesh: TriangleMesh,
    max_parts: int = MAX_PARTS,
    merge_distance: float = MERGE_DISTANCE,
    min_share: float = MIN_SHARE,
) -> NDArray[np.int64] | None:
    """Per triangle its part ``(M,)`` in ``[1, P]`` (0 is kept for "no object"; module docstring); ``None`` where
    the mesh has no vertex colours or only one part."""
    if mesh.colors is None:
        return None
    colors = np.asarray(mesh.colors, dtype=np.float64)
    entries = palette(colors, max_parts, merge_distance, min_share)
    if len(entries) < 2:
        return None
    distance = np.linalg.norm(colors[:, None, :] - entries[None, :, :], axis=2)
    vertex_part = np.where(distance.min(axis=1) < merge_distance, np.argmin(distance, axis=1) + 1, 0)
    vertex_part = _spread(vertex_part, mesh.faces, len(entries))
    corners = vertex_part[mesh.faces]  # (M, 3)
    first_two_agree = corners[:, 1] == corners[:, 2]
    return np.where(first_two_agree, corners[:, 1], corners[:, 0]).astype(np.int64)


def _spread(vertex_part: NDArray[np.int64], faces: NDArray[np.int64], n_parts: int) -> NDArray[np.int64]:
    """``vertex_part`` (N,) with its zeros replaced, ring by ring, by the part most of their neighbours on the mesh
    (the vertices sharing a triangle) have; vertices no part reaches take part 1."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])  # both directions: (vertex, neighbour)
    part = vertex_part.copy()
    while (part == 0).any():
        votes = np.zeros((len(part), n_parts + 1), dtype=np.int64)
        np.add.at(votes, (edges[:, 0], part[edges[:, 1]]), 1)
        votes[:, 0] = 0
        reached = (part == 0) & (votes.max(axis=1) > 0)
        if not reached.any():
            part[part == 0] = 1
            break
        part[reached] = np.argmax(votes[reached], axis=1)
    return part
