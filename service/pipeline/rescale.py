"""The rescale stage: each pose estimated again with the object shown at the model's calibrated distance.

A 32-px patch sees too little of the object to tell its scale well: the network's distance error depends
mostly on the object's apparent size. After a first pose with ``|t| = d`` the window of the image around the
object is resized by ``s = d / distance_mm`` times the model's focal length over ``K``'s
(:func:`service.zoom.zoomed_view`; a pinhole camera ``K`` seeing a cropped and resized image is the camera
``S K``), so the object looks as it would at about ``distance_mm`` in the model's camera, and
the pose solved with ``S K`` is directly the pose in the original camera frame. There the network's remaining
bias is one number, the calibrated ``depth_bias`` (``patchpose calibrate``), divided out of the translation.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from service.geometry import project
from service.metadata import RescaleCalibration
from service.pipeline.propose import Proposer
from service.pipeline.timing import stage
from service.pipeline.types import PoseResult, square_region
from service.zoom import debiased_translation, map_points, zoom_factor, zoomed_view


class Rescaler:
    """The rescale stage of one model: its calibration ``cal`` and the ``propose`` stage it runs again."""

    def __init__(self, cal: RescaleCalibration, propose: Proposer) -> None:
        self.cal = cal
        self.propose = propose

    def __call__(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64],
        first: PoseResult,
        n: int,
        rng: np.random.Generator,
        level: float = 1.0,
    ) -> PoseResult:
        """``first`` re-estimated ``cal.passes`` times (``n`` patches each), with the calibrated bias divided out.
        ``level`` is the detection pyramid's scale that found the object (it widens the zoom's range,
        :func:`service.zoom.zoom_factor`).

        Each pass resizes the window of the image around the last pose's projected origin (clipped to the first
        region) by that pose's zoom factor, samples ``n`` patches in the region of the model's ``region_size_px``
        around the origin's image there, and solves with the window's camera. ``corners_2d`` are mapped back to
        ``image_rgb``'s pixels, ``region`` is the first pass's. When a pass finds no pose (PnP fails) the first
        pose stands, with ``rescaled`` false: the client sees which pass answered.
        """
        meta = self.propose.meta
        pose, S = first, np.eye(3)
        r = first.region
        H, W = image_rgb.shape[:2]
        lo = (max(r.x, 0), max(r.y, 0))
        hi = (min(r.x + r.w, W) - 1, min(r.y + r.h, H) - 1)
        side = meta.region_size_px
        focal_ratio = float(np.sqrt(meta.camera.fx * meta.camera.fy / (K[0, 0] * K[1, 1])))
        for _ in range(self.cal.passes):
            with stage("infer"):
                zoom = zoom_factor(pose.t_m2c, self.cal.distance_mm, self.cal.max_zoom, focal_ratio, level)
                centre = np.clip(project(np.zeros((1, 3)), K, pose.R_m2c, pose.t_m2c)[0], lo, hi)
                view, K_view, S = zoomed_view(image_rgb, K, zoom, centre, (side + meta.patch_size) // 2)
            found = self.propose(view, K_view, square_region(map_points(S, centre)[0], side), n, rng)
            if found is None:
                return first
            pose = found
        return dataclasses.replace(
            pose,
            t_m2c=debiased_translation(pose.t_m2c, self.cal.depth_bias),
            corners_2d=map_points(np.linalg.inv(S), pose.corners_2d),
            region=first.region,
            rescaled=True,
        )
