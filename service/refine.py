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

With ``RefineConfig.parts`` the inside is looked into as well: the mesh's parts of one colour
(:mod:`service.parts`, from its vertex colours: the box's faces, the duck's belly and spots) are drawn with the
silhouette (:func:`service.silhouette.coverage_and_parts`), and the score adds the information the part map carries
about the colours of the pixels inside, ``sum_part sum_colour n log(n / N_part) - sum_colour n log(n / N_inside)``
over colours at ``part_colour_levels`` per channel, the pixels next to another part left out. That term is taken
per pixel, times the pose's silhouette area (``part_weight`` times it): in total it grows with the inside, rewards a
larger silhouette and put the bundled objects 3-6 % too near. Where parts meet moves with every turn, the one
about the viewing axis included, so the rotation search then turns about all three camera axes; on the held-out
test renders the median rotation error of the box and the duck fell from 4.5-5.2 to 2.4-3.2 degrees and AD{D|I}
rose on every model unoccluded (docs/benchmark.md). Meshes without vertex colours, or of one colour, are refined on
the outline alone.

The translation search does not draw its hypotheses: it warps the pose's signed distance by each ``(k, d)``
(bilinear). The distances of :func:`signed_distance` are the pixel grid's (whole pixels away from the boundary, the
coverage only in the pixels it crosses), and interpolating them blurs the boundary, so every hypothesis but the pose
itself scores a little lower than its silhouette drawn there would: the search is held towards where it starts.
``RefineConfig.warp_subpixel`` > 1 warps :func:`subpixel_signed_distance` instead (resolved on a grid that many times
finer, smooth across the boundary), which scores about as the drawn silhouettes do. It is off by default: selected
with a wider exclusion band it raised AD{D|I} unoccluded on the held-out test renders but lowered the occluded 2D
rates a little (docs/benchmark.md, "Distances warped finer than a pixel").

Large silhouettes are searched on a reduced image (the window's longer side at most ``max_side_px``) so
that the cost stays bounded; the coverage is fractional, so the scale still resolves below a pixel.
Occluders inside the silhouette count as not the object's colours; the search range (``scale_range``,
``shift_range_px``) bounds what any image can do to a pose.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import math
import re
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import project
from service.parts import face_parts
from service.ply import TriangleMesh
from service.silhouette import (
    Window,
    bounding_window,
    coverage,
    coverage_and_parts,
    front_facing,
    projected_vertices,
)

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
        rotation_range_deg: each angle of the rotation search stays within this.
        rotation_supersample: fill factor of the silhouettes the rotation search draws (one per hypothesis).
        rotation_rounds: with ``rotation``, how many times the rotation and then the translation are refined
            after the first translation (each round starts on the pose the last one left), ``>= 1``.
        parts: also score the mesh's parts of one colour inside the silhouette (:mod:`service.parts`, meshes with
            vertex colours; module docstring) and search the rotation about all three camera axes.
        part_colour_levels: quantisation levels per RGB channel of the parts' term.
        part_weight: the parts' term's weight (per pixel, times the pose's silhouette area).
        warp_subpixel: the translation search warps the pose's signed distance resolved this many times finer than
            a pixel (:func:`subpixel_signed_distance`; 1: the pixel's, module docstring), ``>= 1``.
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
    rotation_rounds: int = 1
    parts: bool = False
    part_colour_levels: int = 8
    part_weight: float = 1.0
    warp_subpixel: int = 1

    def __post_init__(self) -> None:
        for levels in (self.colour_levels, self.part_colour_levels):
            if not 2 <= levels <= 256 or levels & (levels - 1):
                raise ValueError(
                    f"colour_levels and part_colour_levels must be powers of two in [2, 256], got {levels}"
                )
        if self.part_weight < 0:
            raise ValueError(f"invalid refine config {self}")
        positive_counts = (
            self.coarse_rounds,
            self.supersample,
            self.rotation_supersample,
            self.rotation_rounds,
            self.warp_subpixel,
        )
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


def config_with(config: RefineConfig, overrides: str) -> RefineConfig:
    """``config`` with the fields ``overrides`` names replaced: ``name=value,...``, each value a Python literal (tuples
    included); ``""`` or ``"default"``: ``config`` itself. ``ValueError`` for an unknown field, a value that is no
    literal, or one the config's own checks refuse (of the wrong kind too)."""
    if overrides.strip() in ("", "default"):
        return config
    fields = {}
    for item in re.split(r",\s*(?=\w+\s*=)", overrides.strip()):  # commas inside a value (a tuple) stay
        name, _, value = item.partition("=")
        try:
            fields[name.strip()] = ast.literal_eval(value.strip())
        except (ValueError, SyntaxError) as exc:
            raise ValueError(f"refine setting {item!r}: the value is no Python literal") from exc
    unknown = sorted(set(fields) - {f.name for f in dataclasses.fields(RefineConfig)})
    if unknown:
        raise ValueError(f"unknown refine settings {unknown}")
    try:
        return dataclasses.replace(config, **fields)
    except TypeError as exc:  # a literal of the wrong kind, e.g. None where the checks compare numbers
        raise ValueError(f"invalid refine config {fields}: {exc}") from exc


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
    h = np.stack([np.bincount(codes, weights=w, minlength=n_bins) for w in (inside, outside)])
    return _separation(np.asarray(h, dtype=np.float64))


def part_separation(
    codes: NDArray[np.int64], n_bins: int, regions: NDArray[np.int64], weights: NDArray[np.float32], n_regions: int
) -> float:
    """:func:`colour_separation` over ``n_regions`` regions: pixel ``i`` (bins ``codes`` (N,)) counts with weight
    ``weights[i]`` in region ``regions[i]`` in ``[0, n_regions)`` (the outside and the object's parts)."""
    h = np.bincount(regions * n_bins + codes, weights=weights, minlength=n_regions * n_bins)
    return _separation(np.asarray(h, dtype=np.float64).reshape(n_regions, n_bins))


def _separation(h: NDArray[np.float64]) -> float:
    """``sum_region sum_bin n log(n / N_region)`` of the weighted histograms ``h`` (regions, bins)."""
    n = h.sum(axis=1, keepdims=True)
    used = h > 1e-9
    return float(np.sum(h[used] * np.log((h / np.maximum(n, 1e-300))[used])))


def subpixel_signed_distance(cover: NDArray[np.float32], factor: int) -> NDArray[np.float32]:
    """:func:`signed_distance` resolved below a pixel: ``cover`` (H, W) resized ``factor`` times larger (bilinear, so
    the boundary passes where the coverage crosses one half), its distances (in pixels of ``cover``) averaged back
    over each pixel's ``factor x factor`` block. Unlike :func:`signed_distance` it is smooth across the boundary, so
    that interpolating it (a warp by a fraction of a pixel) gives about the distances of the warped silhouette;
    ``factor`` 1 is :func:`signed_distance` itself."""
    if factor == 1:
        return signed_distance(cover)
    H, W = cover.shape
    fine = cv2.resize(cover, (W * factor, H * factor), interpolation=cv2.INTER_LINEAR)
    inside = (fine > 0.5).astype(np.uint8)
    d_in = cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d_out = cv2.distanceTransform(1 - inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    sd = np.where(inside > 0, d_in - 0.5, 0.5 - d_out).astype(np.float32) / factor
    return np.asarray(cv2.resize(sd, (W, H), interpolation=cv2.INTER_AREA), dtype=np.float32)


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


def part_interiors(parts: NDArray[np.int64]) -> NDArray[np.bool_]:
    """The pixels of a part map ``(H, W)`` (0 off the object) on a part whose 3 x 3 neighbourhood meets no other
    part: the boundaries between parts mix colours as the silhouette's do, and count in no part (the
    silhouette's own boundary is the signed distance's to leave out)."""
    p = parts.astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    highest = cv2.dilate(p, kernel)
    lowest = cv2.erode(np.where(p > 0, p, 255).astype(np.uint8), kernel)
    return np.asarray((p > 0) & (highest == lowest))


def _compact(codes: NDArray[np.int64]) -> tuple[NDArray[np.int64], int]:
    """``codes`` (N,) renumbered ``0..B-1`` in order, and ``B``."""
    used, compact = np.unique(codes, return_inverse=True)
    return compact.astype(np.int64).reshape(-1), len(used)


class _Search:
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
        subpixel: int = 1,
    ) -> None:
        self._cover = cover
        self._subpixel = subpixel
        self.codes, self.n_bins = _compact(codes[domain])
        self.domain = domain
        self.exclusion_px = exclusion_px
        self.parts = parts
        self.part_codes = None if part_codes is None else _compact(part_codes[domain])
        self.part_weight = part_weight
        self.object_px = float(cover[domain].sum())

    @functools.cached_property
    def sd(self) -> NDArray[np.float32]:
        """The pose's signed distance that :meth:`score` warps (:func:`subpixel_signed_distance` at ``subpixel``),
        found when first warped: the rotation search, which draws its hypotheses, never needs it."""
        return subpixel_signed_distance(self._cover, self._subpixel)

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
        whole = _separation(np.asarray(np.bincount(codes, weights=on_part, minlength=n_bins), dtype=np.float64)[None])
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


@dataclass(frozen=True)
class _Window:
    """What every search on one pose shares: the image window, its reduction ``f`` and the scores."""

    outer: Window
    f: float
    reduced: Window
    search: _Search
    face_labels: NDArray[np.int64] | None

    def draw(
        self, mesh: TriangleMesh, K: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], ss: int
    ) -> tuple[NDArray[np.float32], NDArray[np.int64] | None]:
        """The silhouette of the pose ``(R, t)`` on the reduced window at supersample ``ss``, and its part map where
        the search has parts."""
        uv = self.local(projected_vertices(mesh, K, R, t))
        return _draw(mesh, uv, R, t, self.reduced, self.face_labels, ss)

    def local(self, uv: NDArray[np.float64]) -> NDArray[np.float64]:
        """Image pixels -> the reduced window's pixels (centres at integers in both)."""
        return reduced_pixels(uv, self.outer, self.f)


def reduced_pixels(uv: NDArray[np.float64], outer: Window, f: float) -> NDArray[np.float64]:
    """Image pixels ``uv`` (N, 2) -> the pixels of the window ``outer`` resized by ``f`` (centres at integers)."""
    return (uv - (outer.x0, outer.y0) + 0.5) * f - 0.5


def _draw(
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


def _window(
    image_rgb: NDArray[np.uint8], mesh: TriangleMesh, K: NDArray[np.float64], R: ArrayLike, t: NDArray[np.float64],
    config: RefineConfig, face_labels: NDArray[np.int64] | None,
) -> _Window:  # fmt: skip
    """The search window of the pose ``(R, t)`` (with parts where ``face_labels``); raises as
    :func:`refine_translation`."""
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
    cover, parts = _draw(mesh, reduced_pixels(uv, outer, f), R, t, reduced, face_labels, config.supersample)
    if cover.sum() < MIN_SILHOUETTE_PX:
        raise TooSmallToRefineError(f"the silhouette covers {cover.sum():.0f} px, under {MIN_SILHOUETTE_PX:.0f}")
    crop = np.ascontiguousarray(image_rgb[outer.y0 : outer.y1, outer.x0 : outer.x1])
    if f < 1.0:
        crop = np.asarray(cv2.resize(crop, (reduced.x1, reduced.y1), interpolation=cv2.INTER_AREA), dtype=np.uint8)
    codes = colour_codes(crop, config.colour_levels, config.blur_sigma_px * f)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1, 2 * band + 1))
    domain = cv2.dilate((cover > 0.5).astype(np.uint8), kernel).astype(bool)
    part_codes = None if parts is None else colour_codes(crop, config.part_colour_levels, config.blur_sigma_px * f)
    search = _Search(
        cover, codes, domain, config.exclusion_px * f, parts, part_codes, config.part_weight, config.warp_subpixel
    )
    return _Window(outer, f, reduced, search, face_labels)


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
    face_labels: NDArray[np.int64] | None = None,
) -> Refinement:
    """The pose's translation refined on the image's colours (module docstring); the rotation is kept. With
    ``config.parts`` the mesh's parts (``face_labels``, :func:`service.parts.face_parts` if not given) are regions
    too.

    Raises :class:`service.silhouette.SilhouetteError` where the mesh cannot be drawn at the pose and
    :class:`TooSmallToRefineError` where its silhouette covers under ``MIN_SILHOUETTE_PX`` pixels of the image.
    """
    K = np.asarray(K, dtype=np.float64)
    t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
    win = _window(image_rgb, mesh, K, R_m2c, t, config, _labels(mesh, config, face_labels))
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


def _labels(mesh: TriangleMesh, config: RefineConfig, given: NDArray[np.int64] | None) -> NDArray[np.int64] | None:
    """The face labels a search with ``config`` uses: none without ``config.parts``, else ``given`` or the mesh's."""
    if not config.parts:
        return None
    return given if given is not None else face_parts(mesh)


def camera_axes_rotation(angles_deg: ArrayLike) -> NDArray[np.float64]:
    """The rotation ``(3, 3)`` by ``(a_x, a_y)`` or ``(a_x, a_y, a_z)`` degrees about the camera's axes (one
    axis-angle vector)."""
    a = np.radians(np.asarray(angles_deg, dtype=np.float64).reshape(-1))
    if len(a) not in (2, 3):
        raise ValueError(f"need 2 or 3 angles, got {len(a)}")
    R, _ = cv2.Rodrigues(np.append(a, [0.0] * (3 - len(a))))
    return np.asarray(R, dtype=np.float64)


def refine_rotation(
    image_rgb: NDArray[np.uint8],
    mesh: TriangleMesh,
    K: ArrayLike,
    R_m2c: ArrayLike,
    t_m2c: ArrayLike,
    config: RefineConfig = RefineConfig(),
    face_labels: NDArray[np.int64] | None = None,
) -> NDArray[np.float64]:
    """The rotation ``(3, 3)`` refined on the image's colours, the translation kept: ``R(a) R_m2c`` for the angles
    ``a`` about the camera's x and y axes through the object's origin (the rotations that change the silhouette's
    shape, not its place) whose silhouette, drawn anew at ``rotation_supersample``, scores best on the pose's
    domain; a pattern search in ``rotation_steps_deg``, each angle within ``rotation_range_deg``. With
    ``config.parts`` the parts are regions too (:func:`refine_translation`) and the angle about the camera's z
    axis (the viewing direction, which turns the parts inside the silhouette) is searched as well. Raises as
    :func:`refine_translation`."""
    K = np.asarray(K, dtype=np.float64)
    t = np.asarray(t_m2c, dtype=np.float64).reshape(3)
    R = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3)
    win = _window(image_rgb, mesh, K, R, t, config, _labels(mesh, config, face_labels))

    def score(a: NDArray[np.float64]) -> float:
        return win.search.score_cover(*win.draw(mesh, K, camera_axes_rotation(a) @ R, t, config.rotation_supersample))

    n_axes = 3 if win.face_labels is not None else 2
    best_a = np.zeros(n_axes)
    best = score(best_a)
    limit = config.rotation_range_deg + 1e-9
    for step in config.rotation_steps_deg:
        moved = True
        while moved:
            moved = False
            for move in np.concatenate([np.eye(n_axes), -np.eye(n_axes)], axis=1).reshape(2 * n_axes, n_axes):
                a = best_a + step * move  # +x, -x, +y, -y (, +z, -z)
                if np.abs(a).max() > limit:
                    continue
                s = score(a)
                if s > best:
                    best_a, best, moved = a, s, True
    return camera_axes_rotation(best_a) @ R


def refine_pose(
    image_rgb: NDArray[np.uint8],
    mesh: TriangleMesh,
    K: ArrayLike,
    R_m2c: ArrayLike,
    t_m2c: ArrayLike,
    config: RefineConfig = RefineConfig(),
    face_labels: NDArray[np.int64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The pose ``(R (3, 3), t (3,) mm)`` refined as the estimator does: the translation, and with
    ``config.rotation`` then ``rotation_rounds`` times the rotation and the translation again (``face_labels``: as
    :func:`refine_translation`). Raises as :func:`refine_translation`."""
    labels = _labels(mesh, config, face_labels)
    if labels is None:  # found once: a mesh without parts is refined on its outline in every step
        config = dataclasses.replace(config, parts=False)
    R = np.asarray(R_m2c, dtype=np.float64).reshape(3, 3)
    t = refine_translation(image_rgb, mesh, K, R, t_m2c, config, labels).t_m2c
    for _ in range(config.rotation_rounds if config.rotation else 0):
        R = refine_rotation(image_rgb, mesh, K, R, t, config, labels)
        t = refine_translation(image_rgb, mesh, K, R, t, config, labels).t_m2c
    return R, t
