"""Pose from the best local maxima of the corner heatmaps, not only the global ones (the paper's section 6).

Under partial occlusion a corner's aggregated heatmap is often multimodal: patches on an occluder or on a
similar-looking part of the object vote for a wrong place that can outweigh the right one, which then
survives only as a lower local maximum. The ``"multi"`` pose rule (:class:`MultiHypotheses`, a
:class:`service.pipeline.propose.PoseRule`; measured and not adopted) keeps several hypotheses per corner and lets
geometry choose:

1. :func:`local_maxima`: per channel, up to ``max_per_corner`` local maxima, best first. A cell is a
   local maximum when its value is ``>=`` every value in the ``(2r+1) x (2r+1)`` window around it
   (``r = nms_radius_cells``, Chebyshev distance, the window cut at the canvas border) and ``>= min_ratio``
   times the channel's global maximum. On plateaus (equal values within ``r`` cells) the first cell in
   row-major order is kept and the others within ``r`` cells of a kept one dropped, so hypotheses of a
   channel are more than ``r`` cells apart. Each is refined to sub-cell precision by
   :func:`service.heatmaps.refine_subcell`, so a channel's first hypothesis is exactly
   :func:`service.heatmaps.find_peaks`' peak. The global maximum is always kept, also where the channel's
   maximum is not positive (then it is the only hypothesis: the ratio test is meaningless there).
2. :func:`pose_from_hypotheses`: candidate poses, with the RANSAC settings of one ``PnPConfig``:

   * ``"global"``: :func:`service.pnp.solve_pnp` on the 8 global maxima, today's pose;
   * ``"multi"``: one ``cv2.solvePnPRansac`` over *all* hypotheses, each 3D corner repeated once per
     hypothesis (a many-to-one correspondence set: RANSAC's consensus picks, per corner, the hypothesis
     the pose agrees with). Its minimal sets are AP3P's 4 points rather than solve_pnp's EPnP 5: with
     ``M`` correspondences of which ``w`` are right, a sample is clean with probability
     ``C(w, s) / C(M, s)``, so the smaller ``s`` keeps ``PnPConfig.iterations`` enough for ``M`` up to
     ~3 ``K`` (measured: 60 of 60 synthetic occluded canvases at 200 iterations, against 52 with EPnP).
     OpenCV's outputs, the consensus size, the LM refinement and the depth and finiteness checks are
     solve_pnp's own (:func:`service.pnp.checked_correspondences`, :func:`service.pnp.ransac_pose`);
     the inliers must cover at least ``PnPConfig.min_inliers`` *distinct* corners. Skipped when every
     corner has one hypothesis (it would be the global solve).

   A candidate that raises a :class:`service.pnp.PnPError` is left out; the others still compete (a failed
   multi solve with a working global one is a legitimate candidate set of one, and vice versa). Only when
   every candidate fails does :class:`NoCandidatePoseError` (a ``PnPError``) carry each failure.
3. The winner is the candidate with the highest mean :func:`heatmap_support` over the corners: how much
   each corner's heatmap agrees with where the pose projects that corner. Candidates within
   :data:`SUPPORT_TIE` of the best are tied (typically the same pose found twice, when RANSAC already
   rejected the wrong global maxima) and the one with more inlier corners wins, then ``"global"``.

A candidate is reported on the ``K`` corners (:class:`HypothesisPose`): ``corners_2d[k]`` is the 2D point
corner ``k`` was solved with. For ``"global"`` that is the global maximum and ``inliers`` solve_pnp's
RANSAC set. For ``"multi"`` it is, among corner ``k``'s hypotheses in RANSAC's consensus set, the one nearest
the pose's projection of the corner (inlier); for a corner with none in the set, its hypothesis nearest the
projection (outlier). ``reprojection_error_px`` is then the mean distance, under the refined pose, from the
projections of the inlier corners to their chosen hypotheses.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.confidence import corner_consistency
from service.geometry import project
from service.grid import Canvas
from service.heatmaps import refine_subcell
from service.metadata import CornerNoise
from service.pipeline.propose import Evidence, PoseRule, PoseRuleFactory
from service.pipeline.timing import stage
from service.pipeline.types import PoseResult
from service.pnp import (
    PnPConfig,
    PnPError,
    PnPResult,
    checked_correspondences,
    ransac_pose,
    solve_pnp,
)

SUPPORT_TIE = 1e-3
"""Mean supports closer than this to the best are a tie, broken by the number of inlier corners."""


class NoCandidatePoseError(PnPError):
    """Every candidate pose (global maxima, all hypotheses) failed; the message lists each failure."""


@dataclass(frozen=True)
class CornerHypotheses:
    """Local maxima of ``K`` corner channels, flattened to ``M`` rows grouped by corner, best first in each.

    Attributes:
        corner: ``(M,)`` channel (corner index) of each hypothesis, non-decreasing.
        rank: ``(M,)`` position within its channel, 0 for the channel's global maximum.
        xy: ``(M, 2)`` image points ``(x, y)`` px of the refined maxima (via ``Canvas.cell_to_image``).
        rc: ``(M, 2)`` fractional canvas cells ``(row, col)`` of the refined maxima.
        cell: ``(M, 2)`` integer canvas cell ``(row, col)`` of each local maximum.
        value: ``(M,)`` canvas value at ``cell`` (not interpolated).
        refined: ``(M,)`` True where both axes got the sub-cell fit (``service.heatmaps`` rules).
        num_corners: ``K``; every channel has at least one hypothesis.
    """

    corner: NDArray[np.int64]
    rank: NDArray[np.int64]
    xy: NDArray[np.float64]
    rc: NDArray[np.float64]
    cell: NDArray[np.int64]
    value: NDArray[np.float64]
    refined: NDArray[np.bool_]
    num_corners: int

    @property
    def best(self) -> NDArray[np.int64]:
        """``(K,)`` row of each channel's first hypothesis (its global maximum)."""
        return np.flatnonzero(self.rank == 0).astype(np.int64)

    @property
    def counts(self) -> NDArray[np.int64]:
        """``(K,)`` number of hypotheses per channel (each ``>= 1``)."""
        return np.bincount(self.corner, minlength=self.num_corners).astype(np.int64)


@dataclass(frozen=True)
class HypothesisPose:
    """The chosen candidate pose, on the ``K`` corners (see the module docstring).

    Attributes:
        result: the pose; ``inliers`` ``(K,)`` per corner, ``reprojection_error_px`` over the inlier corners.
        corners_2d: ``(K, 2)`` px, the 2D point each corner was solved with.
        support: ``(K,)`` :func:`heatmap_support` of the pose's projected corners.
        candidate: ``"global"`` or ``"multi"``, the candidate that won.
        mean_support: mean support of every candidate that produced a pose, by name.
    """

    result: PnPResult
    corners_2d: NDArray[np.float64]
    support: NDArray[np.float64]
    candidate: str
    mean_support: Mapping[str, float]


def check_hypothesis_params(max_per_corner: int, min_ratio: float, nms_radius_cells: int) -> None:
    """Reject ``max_per_corner < 1``, ``min_ratio`` outside ``[0, 1]`` or ``nms_radius_cells < 1`` (``ValueError``)."""
    if max_per_corner < 1:
        raise ValueError(f"max_per_corner must be >= 1, got {max_per_corner}")
    if not 0.0 <= min_ratio <= 1.0:
        raise ValueError(f"min_ratio must lie in [0, 1], got {min_ratio}")
    if nms_radius_cells < 1:
        raise ValueError(f"nms_radius_cells must be >= 1, got {nms_radius_cells}")


def _canvas_array(canvas_values: NDArray[np.floating], canvas: Canvas) -> NDArray[np.floating]:
    v = np.asarray(canvas_values)
    if v.ndim != 3 or tuple(v.shape[1:]) != tuple(canvas.shape):
        raise ValueError(f"canvas values {v.shape} do not match the canvas shape {canvas.shape}")
    if not np.isfinite(v).all():
        raise ValueError("canvas values must be finite")
    return v


def _channel_maxima(
    channel: NDArray[np.float64], max_per_corner: int, min_ratio: float, radius: int
) -> NDArray[np.int64]:
    """Flat indices of one channel ``(R, C)``'s kept local maxima, best first (rules in the module docstring)."""
    cols = channel.shape[1]
    top = int(channel.argmax())
    peak = channel.flat[top]
    if peak <= 0:
        return np.array([top], dtype=np.int64)
    kernel = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    window_max = cv2.dilate(channel, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=-np.inf)
    flat = channel.reshape(-1)
    cand = np.flatnonzero((flat >= window_max.reshape(-1)) & (flat >= min_ratio * peak))
    cand = cand[np.argsort(-flat[cand], kind="stable")]  # best first; ties in row-major order, as argmax
    r, c = np.divmod(cand, cols)
    alive = np.ones(len(cand), dtype=bool)
    kept: list[int] = []
    while len(kept) < max_per_corner and alive.any():
        i = int(alive.argmax())
        kept.append(int(cand[i]))
        alive &= (np.abs(r - r[i]) > radius) | (np.abs(c - c[i]) > radius)
    return np.asarray(kept, dtype=np.int64)


def local_maxima(
    canvas_values: NDArray[np.floating],
    canvas: Canvas,
    max_per_corner: int,
    min_ratio: float,
    nms_radius_cells: int,
) -> CornerHypotheses:
    """Up to ``max_per_corner`` refined local maxima per channel of ``canvas_values`` ``(K, R, C)``, best first.

    A maximum dominates the ``(2 nms_radius_cells + 1)^2`` window around it and reaches ``min_ratio`` of its
    channel's global maximum (details in the module docstring). ``ValueError`` on bad parameters, a shape
    that does not match ``canvas`` or non-finite values.
    """
    check_hypothesis_params(max_per_corner, min_ratio, nms_radius_cells)
    v = _canvas_array(canvas_values, canvas)
    k, _, cols = v.shape
    as64 = np.ascontiguousarray(v, dtype=np.float64)
    per_channel = [_channel_maxima(as64[ch], max_per_corner, min_ratio, nms_radius_cells) for ch in range(k)]
    corner = np.repeat(np.arange(k, dtype=np.int64), [len(p) for p in per_channel])
    rank = np.concatenate([np.arange(len(p), dtype=np.int64) for p in per_channel])
    r, c = np.divmod(np.concatenate(per_channel), cols)
    cell = np.stack([r, c], axis=1).astype(np.int64)
    rc, refined = refine_subcell(v, corner, cell)
    return CornerHypotheses(
        corner=corner,
        rank=rank,
        xy=canvas.cell_to_image(rc),
        rc=rc,
        cell=cell,
        value=v[corner, r, c].astype(np.float64),
        refined=refined,
        num_corners=k,
    )


def heatmap_support(canvas_values: NDArray[np.floating], canvas: Canvas, corners_2d: ArrayLike) -> NDArray[np.float64]:
    """How much each channel's evidence agrees with a pose's projection: ``(K,)`` in ``[0, 1]``.

    Args:
        canvas_values: ``(K, R, C)`` aggregated heatmaps.
        canvas: their geometry.
        corners_2d: ``(K, 2)`` px, the projected corners ``(x, y)`` (corner ``k`` is read in channel ``k``).

    Returns:
        The bilinear canvas value at each point divided by its channel's maximum, clipped to ``[0, 1]``;
        0 for a point outside the canvas (beyond its outermost cell centres) or a channel whose maximum is
        not positive. ``ValueError`` on non-finite points or mismatched shapes.
    """
    v = _canvas_array(canvas_values, canvas)
    k, rows, cols = v.shape
    pts = np.asarray(corners_2d, dtype=np.float64)
    if pts.shape != (k, 2):
        raise ValueError(f"expected corners_2d of shape ({k}, 2), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("corners_2d must be finite")
    rc = canvas.image_to_cell(pts)
    inside = (rc[:, 0] >= 0) & (rc[:, 0] <= rows - 1) & (rc[:, 1] >= 0) & (rc[:, 1] <= cols - 1)
    r0 = np.clip(np.floor(rc[:, 0]), 0, max(rows - 2, 0)).astype(np.int64)
    c0 = np.clip(np.floor(rc[:, 1]), 0, max(cols - 2, 0)).astype(np.int64)
    r1 = np.minimum(r0 + 1, rows - 1)
    c1 = np.minimum(c0 + 1, cols - 1)
    fr = np.clip(rc[:, 0] - r0, 0.0, 1.0)
    fc = np.clip(rc[:, 1] - c0, 0.0, 1.0)
    ch = np.arange(k)
    val = (
        (1 - fr) * (1 - fc) * v[ch, r0, c0]
        + (1 - fr) * fc * v[ch, r0, c1]
        + fr * (1 - fc) * v[ch, r1, c0]
        + fr * fc * v[ch, r1, c1]
    )
    peak = v.reshape(k, -1).max(axis=1).astype(np.float64)
    ok = inside & (peak > 0)
    return np.where(ok, np.clip(val / np.where(ok, peak, 1.0), 0.0, 1.0), 0.0)


def _multi_candidate(
    corners_3d: NDArray[np.float64],
    hyps: CornerHypotheses,
    K: NDArray[np.float64],
    pnp: PnPConfig,
    seed: int,
) -> tuple[PnPResult, NDArray[np.float64]]:
    """RANSAC over all hypotheses (many-to-one), reported on the corners (module docstring)."""
    obj, img, Km = checked_correspondences(corners_3d[hyps.corner], hyps.xy, K, pnp)
    res = ransac_pose(obj, img, Km, pnp, cv2.SOLVEPNP_AP3P, seed, point_ids=hyps.corner)
    proj = project(corners_3d, K, res.R_m2c, res.t_m2c)
    dist = np.linalg.norm(hyps.xy - proj[hyps.corner], axis=1)
    # per corner: inliers before outliers, then nearest to the projection
    order = np.lexsort((dist, ~res.inliers, hyps.corner))
    first = np.ones(len(order), dtype=bool)
    first[1:] = hyps.corner[order][1:] != hyps.corner[order][:-1]
    chosen = order[first]
    inliers = res.inliers[chosen]
    result = PnPResult(
        R_m2c=res.R_m2c,
        t_m2c=res.t_m2c,
        inliers=inliers,
        reprojection_error_px=float(dist[chosen][inliers].mean()),
    )
    return result, hyps.xy[chosen]


def pose_from_hypotheses(
    corners_3d: ArrayLike,
    hyps: CornerHypotheses,
    canvas_values: NDArray[np.floating],
    canvas: Canvas,
    K: ArrayLike,
    pnp: PnPConfig,
    seed: int = 0,
) -> HypothesisPose:
    """The best-supported pose among the global-maxima and the all-hypotheses PnP solves (module docstring).

    Args:
        corners_3d: ``(K, 3)`` mm, the box corners in the channels' order.
        hyps: the channels' local maxima (:func:`local_maxima` of ``canvas_values``).
        canvas_values: ``(K, R, C)`` aggregated heatmaps, for :func:`heatmap_support`.
        canvas: their geometry.
        K: ``(3, 3)`` intrinsics.
        pnp: RANSAC and validity settings, shared by every candidate.
        seed: OpenCV's RNG seed for each RANSAC (reproducible).

    Raises:
        NoCandidatePoseError: no candidate produced a pose. ``ValueError`` on mismatched shapes.
    """
    obj = np.asarray(corners_3d, dtype=np.float64).reshape(-1, 3)
    Km = np.asarray(K, dtype=np.float64).reshape(3, 3)
    if len(obj) != hyps.num_corners:
        raise ValueError(f"{len(obj)} 3D corners but hypotheses for {hyps.num_corners} channels")
    candidates: list[tuple[str, PnPResult, NDArray[np.float64]]] = []
    failures: list[str] = []
    best_xy = hyps.xy[hyps.best]
    try:
        candidates.append(("global", solve_pnp(obj, best_xy, Km, pnp, seed=seed), best_xy))
    except PnPError as e:
        failures.append(f"global: {e}")
    if (hyps.counts > 1).any():
        try:
            candidates.append(("multi", *_multi_candidate(obj, hyps, Km, pnp, seed)))
        except PnPError as e:
            failures.append(f"multi: {e}")
    if not candidates:
        raise NoCandidatePoseError("no candidate pose: " + "; ".join(failures))
    supports = [heatmap_support(canvas_values, canvas, project(obj, Km, r.R_m2c, r.t_m2c)) for _, r, _ in candidates]
    means = [float(s.mean()) for s in supports]
    tied = [j for j, m in enumerate(means) if m >= max(means) - SUPPORT_TIE]
    i = max(tied, key=lambda j: int(candidates[j][1].inliers.sum()))  # first of the most inliers: "global"
    name, result, xy = candidates[i]
    return HypothesisPose(
        result=result,
        corners_2d=xy,
        support=supports[i],
        candidate=name,
        mean_support={n: m for (n, _, _), m in zip(candidates, means, strict=True)},
    )


@dataclass(frozen=True)
class MultiHypotheses:
    """The ``"multi"`` pose rule (module docstring): up to ``max_hypotheses`` local maxima per corner (at least
    ``min_ratio`` of the corner's global maximum, more than ``nms_cells`` apart), the better supported of the
    global-maxima pose and one RANSAC over all hypotheses. ``corners_2d`` of its poses are the points the
    chosen candidate was solved with; the corners are weighted alike (no corner noise model)."""

    corners_3d: NDArray[np.float64]
    pnp: PnPConfig
    max_hypotheses: int = 3
    min_ratio: float = 0.3
    nms_cells: int = 2

    @classmethod
    def factory(cls, max_hypotheses: int = 3, min_ratio: float = 0.3, nms_cells: int = 2) -> PoseRuleFactory:
        """The :data:`service.pipeline.propose.PoseRuleFactory` of this rule with these settings (checked)."""
        check_hypothesis_params(max_hypotheses, min_ratio, nms_cells)

        def make(corners_3d: NDArray[np.float64], pnp: PnPConfig, noise: CornerNoise | None) -> PoseRule:
            return cls(corners_3d, pnp, max_hypotheses, min_ratio, nms_cells)

        return make

    def __call__(self, evidence: Evidence, K: NDArray[np.float64], rng: np.random.Generator) -> PoseResult | None:
        e = evidence
        with stage("accumulate"):
            hyps = local_maxima(e.maps, e.canvas, self.max_hypotheses, self.min_ratio, self.nms_cells)
        with stage("pnp"):
            seed = int(rng.integers(0, 2**31 - 1))
            try:
                chosen = pose_from_hypotheses(self.corners_3d, hyps, e.maps, e.canvas, K, self.pnp, seed=seed)
            except PnPError:
                return None
        R, t = chosen.result.R_m2c, chosen.result.t_m2c
        return PoseResult(
            R_m2c=R,
            t_m2c=t,
            corners_2d=chosen.corners_2d,
            score=e.score * corner_consistency(self.corners_3d, chosen.corners_2d, K, R, t),
            inliers=int(chosen.result.inliers.sum()),
            region=e.region,
        )
