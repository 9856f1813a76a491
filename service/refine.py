"""Silhouette refinement of a pose (beyond the paper): the distance, then the rotation, from the image's colours.

Why: the patch networks' rotations and viewing rays are right, their distances are not: on the bundled
models' unoccluded test renders AD{D|I} < 10 % of the diameter holds for 0.94-0.99 of the poses once
``|t|`` is made true, against 0.11-0.48 as estimated (median ``|t|`` error 3.6-5.9 %, while the threshold
is about 1.5 % of the distance; ``bench/depth_bias.py``). A pose fixes the object's silhouette up to that
distance; the image says where the object's colours end.

How: the estimated pose's silhouette ``S`` (:mod:`service.silhouette`) is scaled by ``k`` about the projection
``c`` of the object's origin and shifted by ``d`` px. Every hypothesis ``(k, d)`` splits the pixels of a fixed
domain ``D`` (the silhouette dilated by a band as wide as ``band_fraction`` of the object's apparent size, so
that the search behaves alike near and far) into inside and outside by their signed distance ``s`` to the
hypothesis' boundary (:func:`signed_distance`, scaled by ``k``): weight ``clip(s - m + 1/2, 0, 1)`` inside and
``clip(-s - m + 1/2, 0, 1)`` outside, so the pixels within about ``m = exclusion_px`` of the boundary count in
neither region and the weights still move continuously with ``(k, d)``. The split's score is its colour
separation: ``sum_{region} sum_{colour} n log(n / N_region)`` over colours quantised to ``colour_levels`` per
channel (after a Gaussian blur of ``blur_sigma_px``), which is ``-N`` times the entropy of the colour given the
region; the best split carries the most information about the colour: the object's colours inside, the
background's outside. The search is a pattern search: rounds of coordinate descent (the scale, then each shift)
over small coarse grids around the best so far until a round moves nothing (at most ``coarse_rounds``), then
``fine_rounds`` over fine grids. Small steps keep the search in the basin it starts in: a far jump of the scale
alone, with the shift still wrong, can prefer a silhouette that fits inside the object. The translation moves to
the viewing ray through ``c + d`` at distance ``|t| / k`` (an object ``k`` times nearer looks ``k`` times larger
about the image of its origin, to first order); the rotation is kept.

Why the boundary is left out: its pixels mix the object's and the background's colours (the camera's blur, the
renderer's anti-aliasing), and rare colours cost less in the smaller region, so counted they pull the boundary
outwards and place the object too near (on the selection renders the median distance came out 1.2-2.0 % short
with them, 0.1-0.7 % long with 0.75 px left out, 0.3-1.5 % long with 1.5 px). The band's width matters for the same
reason: against a band wide for the object the outer region is the larger one; a width proportional to the apparent
size keeps that balance the same at every distance. On the selection renders (540-1120 mm) bands of 0.5-1.0 times
the object's size and a fixed 50 px were level within the noise; 0.7 is the default for being the same at every
distance (docs/benchmark.md).

:func:`refine_rotation` turns the rotation on the same score: the angles about the camera's x and y axes through
the object's origin (those change the silhouette's shape; the bundled models' poses are a median ~6° off about
them, under 1.5° about the viewing ray), a pattern search whose every hypothesis draws the silhouette anew, on the
domain and colours of the pose it starts from. The estimator runs it after the translation and then refines the
translation again (``RefineConfig.rotation``).

Large silhouettes are searched on a reduced image (the window's longer side at most ``max_side_px``) so
that the cost stays bounded; the coverage is fractional, so the scale still resolves below a pixel.
Occluders inside the silhouette count as not the object's colours; the search range (``scale_range``,
``shift_range_px``) bounds what any image can do to a pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import project
from service.ply import TriangleMesh
from service.silhouette import Window, bounding_window, coverage, projected_vertices

MIN_SILHOUETTE_PX = 50.0
"""Silhouettes covering fewer pixels (in the search's resolution) are too small to refine."""


class TooSmallToRefineError(ValueError):
    """The silhouette at the pose covers too few pixels of the image to refine its distance."""


@dataclass(frozen=True)
class RefineConfig:
    """The silhouette search (module docstring).

    Attributes:
        band_px: the domain ``D`` is the silhouette dilated by this many pixels; ``None``: by ``band_fraction``
            of the object's apparent size (:func:`relative_band_px`).
        band_fraction: with ``band_px`` ``None``, the band's width over the square root of the projected area.
        exclusion_px: pixels nearer the hypothesis' boundary than this count in neither region (module docstring).
        colour_levels: quantisation levels per RGB channel (a power of two up to 256).
        blur_sigma_px: Gaussian blur of the image before quantisation (0: none).
        supersample: fill factor of the silhouette (:func:`service.silhouette.coverage`).
        scale_range: ``k`` stays within ``[1 - scale_range, 1 + scale_range]``.
        shift_range_px: each shift stays within ``+-shift_range_px``.
        scale_reach, scale_step, shift_reach_px, shift_step_px: a coarse round's grids around the best so far.
        coarse_rounds: coarse rounds at most (they stop at the first that moves nothing), ``>= 1``.
        fine_scale_range, fine_scale_step, fine_shift_range_px, fine_shift_step_px: a fine round's grids.
        fine_rounds: fine rounds after the coarse ones, ``>= 0``.
        max_side_px: the search runs on the window reduced so that its longer side is at most this.
        rotation: after the translation, also search the rotation about the camera's x and y axes through the
            object's origin (:func:`refine_rotation`), then the translation again.
        rotation_steps_deg: the rotation search's pattern steps, coarse to fine.
        rotation_range_deg: each of the two angles stays within this.
        rotation_supersample: fill factor of the silhouettes the rotation search draws (one per hypothesis).
    """

    band_px: int | None = None
    band_fraction: float = 0.7
    exclusion_px: float = 0.75
    colour_levels: int = 32
    blur_sigma_px: float = 1.0
    supersample: int = 4
    scale_range: float = 0.14
    shift_range_px: float = 8.0
    scale_reach: float = 0.04
    scale_step: float = 0.01
    shift_reach_px: float = 2.0
    shift_step_px: float = 1.0
    coarse_rounds: int = 12
    fine_scale_range: float = 0.0125
    fine_scale_step: float = 0.0025
    fine_shift_range_px: float = 1.0
    fine_shift_step_px: float = 0.5
    fine_rounds: int = 2
    max_side_px: int = 240
    rotation: bool = False
    rotation_steps_deg: tuple[float, ...] = (2.0, 1.0, 0.5)
    rotation_range_deg: float = 8.0
    rotation_supersample: int = 2

    def __post_init__(self) -> None:
        levels = self.colour_levels
        if not 2 <= levels <= 256 or levels & (levels - 1):
            raise ValueError(f"colour_levels must be a power of two in [2, 256], got {levels}")
        positive_counts = (self.coarse_rounds, self.supersample, self.rotation_supersample)
        if (self.band_px is not None and self.band_px < 1) or min(positive_counts) < 1 or self.fine_rounds < 0:
            raise ValueError(f"invalid refine config {self}")
        if self.max_side_px < 16 or self.blur_sigma_px < 0 or self.band_fraction <= 0:
            raise ValueError(f"invalid refine config {self}")
        if not 0.0 < self.scale_range < 1.0 or not self.rotation_steps_deg or self.rotation_range_deg <= 0:
            raise ValueError(f"invalid refine config {self}")
        steps = (self.scale_step, self.shift_step_px, self.fine_scale_step, self.fine_shift_step_px)
        for step in (*steps, *self.rotation_steps_deg):
            if step <= 0:
                raise ValueError(f"grid steps must be > 0, got {self}")


@dataclass(frozen=True)
class Refinement:
    """The refined translation ``t_m2c`` (3,) mm, the apparent scale ``k`` and image shift ``shift_px`` (2,) px
    found, and ``gain``: the score's rise over the unrefined pose's, per domain pixel (nats, ``>= 0``)."""

    t_m2c: NDArray[np.float64]
    scale: float
    shift_px: NDArray[np.float64]
    gain: float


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
    total = 0.0
    for w in (inside, outside):
        h = np.bincount(codes, weights=w, minlength=n_bins)
        n = h.sum()
        h = h[h > 1e-9]
        if n > 0:
            total += float(np.sum(h * np.log(h / n)))
    return total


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


def relative_band_px(uv: NDArray[np.float64], fraction: float) -> int:
    """``fraction`` times the square root of the area of the convex hull of the points ``uv`` (N, 2) px, at least 1."""
    hull = cv2.convexHull(np.asarray(uv, dtype=np.float32))
    return max(1, round(fraction * math.sqrt(float(cv2.contourArea(hull)))))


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


class _Search:
    """The scores of hypotheses on one window (coordinates of the reduced window): warps of the pose's own silhouette
    (:meth:`score`) or silhouettes drawn anew (:meth:`score_cover`), on the fixed domain and colours of the pose."""

    def __init__(
        self, cover: NDArray[np.float32], codes: NDArray[np.int64], domain: NDArray[np.bool_], exclusion_px: float
    ) -> None:
        self.sd = signed_distance(cover)
        used, compact = np.unique(codes[domain], return_inverse=True)
        self.codes = compact.astype(np.int64).reshape(-1)
        self.n_bins = len(used)
        self.domain = domain
        self.exclusion_px = exclusion_px

    def _score_sd(self, sd: NDArray[np.float32]) -> float:
        m = self.exclusion_px
        inside = np.clip(sd - m + 0.5, 0.0, 1.0).astype(np.float32)
        outside = np.clip(-sd - m + 0.5, 0.0, 1.0).astype(np.float32)
        return colour_separation(self.codes, self.n_bins, inside, outside)

    def score(self, A: NDArray[np.float64], k: float) -> float:
        """The pose's silhouette mapped by the affine ``A`` (a scale ``k`` about a point and a shift)."""
        rows, cols = self.sd.shape
        warped = cv2.warpAffine(self.sd, A.astype(np.float32), (cols, rows), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
        return self._score_sd(k * np.asarray(warped)[self.domain])  # distances scale with the silhouette

    def score_cover(self, cover: NDArray[np.float32]) -> float:
        """Another silhouette of the window, drawn anew."""
        return self._score_sd(signed_distance(cover)[self.domain])


@dataclass(frozen=True)
class _Window:
    """What every search on one pose shares: the image window, its reduction ``f`` and the scores."""

    outer: Window
    f: float
    reduced: Window
    search: _Search

    def local(self, uv: NDArray[np.float64]) -> NDArray[np.float64]:
        """Image pixels -> the reduced window's pixels (centres at integers in both)."""
        return reduced_pixels(uv, self.outer, self.f)


def reduced_pixels(uv: NDArray[np.float64], outer: Window, f: float) -> NDArray[np.float64]:
    """Image pixels ``uv`` (N, 2) -> the pixels of the window ``outer`` resized by ``f`` (centres at integers)."""
    return (uv - (outer.x0, outer.y0) + 0.5) * f - 0.5


def _window(
    image_rgb: NDArray[np.uint8], mesh: TriangleMesh, K: NDArray[np.float64], R: ArrayLike, t: NDArray[np.float64],
    config: RefineConfig,
) -> _Window:  # fmt: skip
    """The search window of the pose ``(R, t)``; raises as :func:`refine_translation`."""
    H, W = image_rgb.shape[:2]
    uv = projected_vertices(mesh, K, R, t)
    band_px = relative_band_px(uv, config.band_fraction) if config.band_px is None else config.band_px
    outer = bounding_window(uv, band_px + 2, (H, W))
    if min(outer.shape) < 1:
        raise TooSmallToRefineError("the silhouette lies outside the image")
    f = min(1.0, config.max_side_px / max(outer.shape))
    band = max(1, round(band_px * f))
    reduced = Window(0, 0, max(1, round(outer.shape[1] * f)), max(1, round(outer.shape[0] * f)))
    cover = coverage(mesh, reduced_pixels(uv, outer, f), reduced, config.supersample)
    if cover.sum() < MIN_SILHOUETTE_PX:
        raise TooSmallToRefineError(f"the silhouette covers {cover.sum():.0f} px, under {MIN_SILHOUETTE_PX:.0f}")
    crop = np.ascontiguousarray(image_rgb[outer.y0 : outer.y1, outer.x0 : outer.x1])
    if f < 1.0:
        crop = np.asarray(cv2.resize(crop, (reduced.x1, reduced.y1), interpolation=cv2.INTER_AREA), dtype=np.uint8)
    codes = colour_codes(crop, config.colour_levels, config.blur_sigma_px * f)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1, 2 * band + 1))
    domain = cv2.dilate((cover > 0.5).astype(np.uint8), kernel).astype(bool)
    return _Window(outer, f, reduced, _Search(cover, codes, domain, config.exclusion_px * f))


def _grid(centre: float, half_range: float, step: float) -> NDArray[np.float64]:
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
    config: RefineConfig = RefineConfig(),
) -> Refinement:
    """The pose's translation refined on the image's colours (module docstring); the rotation is kept.

    Raises :class:`service.silhouette.SilhouetteError` where the mesh cannot be drawn at the pose and
    :class:`TooSmallToRefineError` where its silhouette covers under ``MIN_SILHOUETTE_PX`` pixels of the image.
    """
    K = np.asarray(K, dtype=np.float64)
    t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
    win = _window(image_rgb, mesh, K, R_m2c, t, config)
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
        ks = [kk for kk in _grid(k, scale_reach, scale_step) if lo <= kk <= hi]
        k = float(max(ks, key=lambda kk: score(float(kk), d)))
        for axis in (0, 1):
            moves = _grid(0.0, shift_reach * f, shift_step * f)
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


def camera_axes_rotation(angles_deg: ArrayLike) -> NDArray[np.float64]:
    """The rotation ``(3, 3)`` by ``(a_x, a_y)`` degrees about the camera's x and y axes (one axis-angle vector)."""
    a = np.radians(np.asarray(angles_deg, dtype=np.float64).reshape(2))
    R, _ = cv2.Rodrigues(np.array([a[0], a[1], 0.0]))
    return np.asarray(R, dtype=np.float64)


def refine_rotation(
    image_rgb: NDArray[np.uint8],
    mesh: TriangleMesh,
    K: ArrayLike,
    R_m2c: ArrayLike,
    t_m2c: ArrayLike,
    config: RefineConfig = RefineConfig(),
) -> NDArray[np.float64]:
    """The rotation ``(3, 3)`` refined on the image's colours, the translation kept: ``R(a) R_m2c`` for the angles
    ``a`` about the camera's x and y axes through the object's origin (the rotations that change the silhouette's
    shape, not its place) whose silhouette, drawn anew at ``rotation_supersample``, scores best on the pose's
    domain; a pattern search in ``rotation_steps_deg``, each angle within ``rotation_range_deg``. Raises as
    :func:`refine_translation`."""
    K = np.asarray(K, dtype=np.float64)
    t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
    R = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3)
    win = _window(image_rgb, mesh, K, R, t, config)

    def score(a: tuple[float, float]) -> float:
        uv = projected_vertices(mesh, K, camera_axes_rotation(a) @ R, t)
        return win.search.score_cover(coverage(mesh, win.local(uv), win.reduced, config.rotation_supersample))

    best_a, best = (0.0, 0.0), score((0.0, 0.0))
    limit = config.rotation_range_deg + 1e-9
    for step in config.rotation_steps_deg:
        moved = True
        while moved:
            moved = False
            for da, db in ((step, 0.0), (-step, 0.0), (0.0, step), (0.0, -step)):
                a = (best_a[0] + da, best_a[1] + db)
                if max(abs(a[0]), abs(a[1])) > limit:
                    continue
                s = score(a)
                if s > best:
                    best_a, best, moved = a, s, True
    return camera_axes_rotation(best_a) @ R
