"""The translation search: the distance and the image position that best separate the silhouette's colours.

The estimated pose's silhouette ``S`` is scaled by ``k`` about the projection ``c`` of the object's origin and
shifted by ``d`` px; each hypothesis ``(k, d)`` warps the pose's signed distance (bilinear, scaled by ``k``) and
is scored on the pose's domain (:mod:`service.refinement.score`). The search is a pattern search: rounds of
coordinate descent (the scale, then each shift) over small coarse grids around the best so far until a round
moves nothing (at most ``coarse_rounds``), then ``fine_rounds`` over fine grids; small steps keep it in the basin
it starts in. The translation moves to the viewing ray through ``c + d`` at distance ``|t| / k`` (an object ``k``
times nearer looks ``k`` times larger about the image of its origin, to first order); the rotation is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import project
from service.parts import face_parts
from service.ply import TriangleMesh
from service.refinement.config import DEFAULT_REFINE, RefineConfig
from service.refinement.score import DistanceField, signed_distance
from service.refinement.window import search_window


@dataclass(frozen=True)
class Refinement:
    """The refined translation ``t_m2c`` (3,) mm, the apparent scale ``k`` and image shift ``shift_px`` (2,) px
    found, and ``gain``: the score's rise over the unrefined pose's, per domain pixel (nats, ``>= 0``)."""

    t_m2c: NDArray[np.float64]
    scale: float
    shift_px: NDArray[np.float64]
    gain: float


def scaled_about(k: float, centre_xy: NDArray[np.float64], shift_xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """The affine map ``(2, 3)`` of ``x -> centre + k (x - centre) + shift``."""
    c = np.asarray(centre_xy, dtype=np.float64)
    offset = (1.0 - k) * c + np.asarray(shift_xy, dtype=np.float64)
    return np.array([[k, 0.0, offset[0]], [0.0, k, offset[1]]])


def translation_on_ray(K: ArrayLike, image_xy: ArrayLike, distance_mm: float) -> NDArray[np.float64]:
    """The point ``(3,)`` mm at ``distance_mm`` from the camera centre on the viewing ray of pixel ``image_xy``."""
    x, y = (float(v) for v in np.asarray(image_xy, dtype=np.float64).reshape(2))
    ray = np.linalg.solve(np.asarray(K, dtype=np.float64), np.array([x, y, 1.0]))
    return distance_mm * ray / np.linalg.norm(ray)


def pattern_grid(centre: float, half_range: float, step: float) -> NDArray[np.float64]:
    """``centre + i step`` for ``|i step| <= half_range``, nearest ``centre`` first (``max`` keeps the first of
    equal scores, so a flat score leaves the pose where it is)."""
    n = round(half_range / step)
    i = np.arange(-n, n + 1, dtype=np.float64)
    return centre + step * i[np.argsort(np.abs(i), kind="stable")]


def refine_translation(
    image_rgb: NDArray[np.uint8],
    mesh: TriangleMesh,
    K: ArrayLike,
    R_m2c: ArrayLike,
    t_m2c: ArrayLike,
    config: RefineConfig = DEFAULT_REFINE,
    face_labels: NDArray[np.int64] | None = None,
    distance_field: DistanceField = signed_distance,
) -> Refinement:
    """The pose's translation refined on the image's colours (module docstring); the rotation is kept. With
    ``config.parts`` the mesh's parts (``face_labels``, :func:`service.parts.face_parts` if not given) are regions
    too.

    Raises :class:`service.silhouette.SilhouetteError` where the mesh cannot be drawn at the pose and
    :class:`TooSmallToRefineError` where its silhouette covers under ``MIN_SILHOUETTE_PX`` pixels of the image.
    """
    K = np.asarray(K, dtype=np.float64)
    t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
    labels = face_labels_for(mesh, config, face_labels)
    win = search_window(image_rgb, mesh, K, R_m2c, t, config, labels, distance_field)
    search, f = win.search, win.f

    c_img = project(np.zeros((1, 3)), K, np.eye(3), t)[0]
    c = win.local(c_img[None])[0]
    scores: dict[tuple[float, float, float], float] = {}  # each round revisits the best so far

    def score(k: float, d: NDArray[np.float64]) -> float:
        key = (round(k, 9), round(float(d[0]), 9), round(float(d[1]), 9))
        if key not in scores:
            scores[key] = search.score(scaled_about(k, c, d), k)
        return scores[key]

    lo, hi = 1.0 - config.scale_range - 1e-9, 1.0 + config.scale_range + 1e-9
    shift_limit = config.shift_range_px * f + 1e-9

    def descend(
        k: float, d: NDArray[np.float64], scale_reach: float, scale_step: float, shift_reach: float, shift_step: float
    ) -> tuple[float, NDArray[np.float64]]:
        """One round: the best scale within ``scale_reach`` of ``k``, then each shift within ``shift_reach``."""
        ks = [kk for kk in pattern_grid(k, scale_reach, scale_step) if lo <= kk <= hi]
        k = float(max(ks, key=lambda kk: score(float(kk), d)))
        for axis in (0, 1):
            moves = pattern_grid(0.0, shift_reach * f, shift_step * f)
            candidates = [d + np.eye(2)[axis] * m for m in moves if abs(d[axis] + m) <= shift_limit]
            d = max(candidates, key=lambda dd: score(k, dd))
        return k, d

    k, d = 1.0, np.zeros(2)
    base = score(k, d)
    for _ in range(config.coarse_rounds):
        k_new, d_new = descend(k, d, config.scale_reach, config.scale_step, config.shift_reach_px, config.shift_step_px)
        moved = k_new != k or not np.array_equal(d_new, d)
        k, d = k_new, d_new
        if not moved:
            break
    for _ in range(config.fine_rounds):
        k, d = descend(
            k, d, config.fine_scale_range, config.fine_scale_step, config.fine_shift_range_px, config.fine_shift_step_px
        )
    best = score(k, d)
    shift_img = d / f
    t_new = translation_on_ray(K, c_img + shift_img, float(np.linalg.norm(t)) / k)
    n_domain = float(search.domain.sum())
    return Refinement(t_m2c=t_new, scale=k, shift_px=shift_img, gain=max(0.0, best - base) / n_domain)


def face_labels_for(
    mesh: TriangleMesh, config: RefineConfig, given: NDArray[np.int64] | None
) -> NDArray[np.int64] | None:
    """The face labels a search with ``config`` uses: none without ``config.parts``, else ``given`` or the mesh's."""
    if not config.parts:
        return None
    return given if given is not None else face_parts(mesh)
