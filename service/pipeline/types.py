"""The values that flow between the pipeline's stages: regions, detections, poses, the network's signature.

Frames and units: image points are ``(x, y)`` px with pixel centres on integers (OpenCV's convention);
poses map model to camera coordinates in the OpenCV camera frame, ``X_c = R_m2c X_m + t_m2c``, ``t_m2c``
in mm; quaternions are scalar first ``(w, x, y, z)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.geometry import R_to_quat_wxyz

if TYPE_CHECKING:
    from service.pipeline.timing import Timings

Predict = Callable[[NDArray[np.float32]], NDArray[np.float32]]
"""The network: normalised patches ``(N, 3, P, P)`` float32 -> heatmaps ``(N, 8, H, W)`` float32."""


class PredictOutputError(ValueError):
    """``predict`` returned heatmaps of the wrong shape or with non-finite values."""


@dataclass(frozen=True)
class Region:
    """An image region in pixels: top-left corner ``(x, y)`` and size ``w x h``."""

    x: int
    y: int
    w: int
    h: int


def square_region(centre_xy: ArrayLike, side_px: int) -> Region:
    """The square region of side ``side_px`` centred on (the rounding of) ``centre_xy`` ``(x, y)`` px."""
    cx, cy = (float(v) for v in np.asarray(centre_xy, dtype=np.float64).reshape(2))
    return Region(x=round(cx - side_px / 2), y=round(cy - side_px / 2), w=side_px, h=side_px)


@dataclass(frozen=True)
class Detection:
    """A detected object: the square region centred on it, its centre ``(x, y)`` px and score, and the
    detection pyramid's ``scale`` it was found at (:mod:`service.pipeline.detect`; the region's side is the
    model's ``region_size_px / scale``)."""

    region: Region
    centre_xy: tuple[float, float]
    score: float
    scale: float = 1.0


@dataclass(frozen=True)
class PoseResult:
    """One object pose: ``R_m2c`` (3, 3), ``t_m2c`` (3,) mm, the 8 points ``corners_2d`` (8, 2) px solved with.

    ``score`` in ``[0, 1]`` ranks poses (:mod:`service.pipeline.propose`); ``inliers`` counts the corners PnP
    kept; ``region`` is where the first pass sampled its patches.
    """

    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]
    corners_2d: NDArray[np.float64]
    score: float
    inliers: int
    region: Region
    rescaled: bool = False
    """Whether the pose is the rescaled pass's (:mod:`service.pipeline.rescale`)."""
    refined: bool = False
    """Whether the pose is the silhouette refinement's (:mod:`service.pipeline.refine`)."""

    @property
    def quat_wxyz(self) -> NDArray[np.float64]:
        """Rotation as a unit quaternion ``(w, x, y, z)``, ``w >= 0``."""
        return R_to_quat_wxyz(self.R_m2c)


class Estimator(Protocol):
    """Pose estimation on one image (:class:`service.pipeline.estimator.PoseEstimator`, the baselines' runtime).

    Poses in ``image_rgb`` (H, W, 3) uint8 RGB with intrinsics ``K`` (default: the model's camera), in
    ``region`` or, without one, in up to ``max_instances`` detected regions; ``seed`` makes sampling and
    RANSAC reproducible; ``num_patches`` overrides the configured patch count (where patches apply).
    """

    def estimate(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64] | None = None,
        region: Region | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> tuple[list[PoseResult], Timings]: ...


def request_K(K: ArrayLike | None, default: NDArray[np.float64]) -> NDArray[np.float64]:
    """A request's intrinsics ``K`` as a (3, 3) float64 array, or ``default`` (the model's camera) without one."""
    return default if K is None else np.asarray(K, dtype=np.float64).reshape(3, 3)


def check_image(image_rgb: NDArray[np.uint8]) -> None:
    """Reject anything but an ``(H, W, 3)`` uint8 RGB image (``ValueError``)."""
    if image_rgb.ndim != 3 or image_rgb.shape[2] != 3 or image_rgb.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {image_rgb.shape} {image_rgb.dtype}")
