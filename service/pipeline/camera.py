"""The camera stage: the image undistorted and resampled into the model's own camera; poses and detections mapped back.

The network was trained at one focal length (the model's ``camera``), without lens distortion: it sees an object
at the apparent size it learnt only through that focal length. :class:`ModelCamera` takes a frame of any camera
``K`` with distortion ``dist`` (OpenCV's ``k1, k2, p1, p2, k3``): it removes the distortion
(:func:`service.undistort.undistort_image`, the same ``K``, the remap cached) and resizes the frame into the
virtual camera of the model's focal length (:func:`service.virtual_camera.virtual_view`, ``K_v = S K``); the
other stages run there. Poses come back with ``R``, ``t`` unchanged (the camera frame is the same: the
undistorted camera's) and their image points, ``corners_2d`` and ``region``, in the caller's pixels: through
``S^-1``, then distorted again (:meth:`Seen.to_caller`). Where ``K``'s focal length is within ``tolerance`` of
the model's the frame is not resized (``S`` the identity): PnP solves with the view's ``K`` either way, so the
tolerance only bounds how far the apparent size may stray from the trained one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.metadata import ModelMetadata
from service.pipeline.timing import stage
from service.pipeline.types import Detection, PoseResult, Region
from service.undistort import distort_points, distortion_or_none, undistort_image, undistort_points
from service.virtual_camera import View, focal_scale, virtual_view
from service.zoom import map_points


@dataclass(frozen=True)
class Seen:
    """A caller's frame as the model's camera sees it: the ``view`` (image, ``K_v``, ``S``) and the caller's
    camera ``K`` (3, 3) with its distortion ``dist`` ((5,), or ``None`` for none)."""

    view: View
    K: NDArray[np.float64]
    dist: NDArray[np.float64] | None

    def to_view(self, xy: ArrayLike) -> NDArray[np.float64]:
        """Caller pixels ``(N, 2)`` -> view pixels ``(N, 2)``."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self.dist is not None:
            p = undistort_points(p, self.K, self.dist)
        return map_points(self.view.S, p)

    def to_caller(self, xy: ArrayLike) -> NDArray[np.float64]:
        """View pixels ``(N, 2)`` -> caller pixels ``(N, 2)``."""
        p = map_points(np.linalg.inv(self.view.S), xy)
        return p if self.dist is None else distort_points(p, self.K, self.dist)

    @property
    def identity(self) -> bool:
        return self.dist is None and not self.view.resampled

    def region_in(self, region: Region) -> Region:
        """The caller's ``region`` in the view's pixels: the box covering its corners' and edges' images."""
        if self.identity:
            return region
        return _covering(self.to_view(_outline(region)))

    def pose_to_caller(self, pose: PoseResult, region: Region | None = None) -> PoseResult:
        """``pose`` found in the view with its ``corners_2d`` and ``region`` in the caller's pixels (``region``,
        when given, replaces the mapped one: the caller's own)."""
        if self.identity:
            return pose if region is None else dataclasses.replace(pose, region=region)
        mapped = region or _covering(self.to_caller(_outline(pose.region)))
        return dataclasses.replace(pose, corners_2d=self.to_caller(pose.corners_2d), region=mapped)

    def detection_to_caller(self, d: Detection) -> Detection:
        """Detection ``d`` found in the view with its ``centre_xy`` and ``region`` in the caller's pixels."""
        if self.identity:
            return d
        (x, y), region = self.to_caller([d.centre_xy])[0], _covering(self.to_caller(_outline(d.region)))
        return dataclasses.replace(d, centre_xy=(float(x), float(y)), region=region)


def _outline(region: Region) -> NDArray[np.float64]:
    """Corners and edge midpoints (8, 2) of the pixel centres ``region`` covers."""
    x0, y0, x1, y1 = region.x, region.y, region.x + region.w - 1, region.y + region.h - 1
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    return np.array([[x0, y0], [xm, y0], [x1, y0], [x1, ym], [x1, y1], [xm, y1], [x0, y1], [x0, ym]], float)


def _covering(xy: NDArray[np.float64]) -> Region:
    """The region covering the pixels ``xy`` (N, 2), rounded to whole pixels."""
    (x0, y0), (x1, y1) = np.rint(xy.min(axis=0)).astype(int), np.rint(xy.max(axis=0)).astype(int)
    return Region(x=int(x0), y=int(y0), w=int(x1 - x0) + 1, h=int(y1 - y0) + 1)


class ModelCamera:
    """The camera stage of one model: its training focal length ``(fx, fy)`` px, and the relative ``tolerance``
    (``>= 0``) within which a camera's focal length counts as the model's own."""

    def __init__(self, meta: ModelMetadata, tolerance: float) -> None:
        if not tolerance >= 0:
            raise ValueError(f"the camera tolerance must be >= 0, got {tolerance}")
        self.focal = (meta.camera.fx, meta.camera.fy)
        self.tolerance = tolerance

    def native(self, K: NDArray[np.float64]) -> bool:
        """Whether ``K`` (3, 3) has the model's focal length within the tolerance (the frame is not resized)."""
        sx, sy = focal_scale(K, self.focal)
        return abs(sx - 1.0) <= self.tolerance and abs(sy - 1.0) <= self.tolerance

    def __call__(self, image_rgb: NDArray[np.uint8], K: NDArray[np.float64], dist: ArrayLike | None = None) -> Seen:
        """``image_rgb`` (H, W, 3) uint8 seen with ``K`` (3, 3) and distortion ``dist`` (``None``: none), as the
        model's camera sees it (timed as ``infer``)."""
        d = distortion_or_none(dist)
        if d is None and self.native(K):
            return Seen(View(image_rgb, K, np.eye(3)), K, None)
        with stage("infer"):
            image = image_rgb if d is None else undistort_image(image_rgb, K, d)
            view = View(image, K, np.eye(3)) if self.native(K) else virtual_view(image, K, self.focal)
        return Seen(view, K, d)
