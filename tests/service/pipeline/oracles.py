"""Oracle networks for the pipeline's tests: ideal target heatmaps for a known pose, read off the patch itself.

:func:`coordinate_image` encodes each pixel's own coordinates in its colour, so an oracle can tell from a
normalised patch where it was cut (:func:`patch_centres`) and answer with the training targets a perfect
network would give there (:func:`target_heatmaps`).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from service.geometry import bbox_corners, diameter, project, quat_wxyz_to_R, rotation_angle_deg
from service.grid import HeatmapGrid
from service.metadata import ModelMetadata
from service.pipeline.types import PoseResult, Region
from service.ply import TriangleMesh
from service.sampling import random_centres
from service.silhouette import Window, coverage, projected_vertices
from service.undistort import distort_points, undistort_points
from tests.onnx_fixture import BOX_FACES, fixture_metadata

W, H = 640, 480
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)


def linemod_meta() -> ModelMetadata:
    """A LineMOD-like model: 120 x 90 x 80 mm box, 64x64 heatmaps at 4 px per cell, 32 px patches."""
    corners = bbox_corners((-60.0, -45.0, -40.0), (60.0, 45.0, 40.0))
    return fixture_metadata(
        "box",
        architecture="oracle",
        mean=MEAN,
        std=STD,
        sigma_px=4.0,
        corners_3d_mm=tuple((float(a), float(b), float(c)) for a, b, c in corners),
        diameter_mm=diameter(corners),
    )


def true_pose() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The pose most of the oracle tests look for."""
    return quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33)), np.array([40.0, -25.0, 800.0])


def coordinate_image() -> NDArray[np.uint8]:
    """An image whose pixel values encode their own coordinates, so the oracle can locate a patch."""
    y, x = np.mgrid[0:H, 0:W]
    return np.stack([x & 255, y & 255, (x >> 8) + 16 * (y >> 8)], axis=-1).astype(np.uint8)


def patch_centres(patches: NDArray[np.float32], meta: ModelMetadata) -> NDArray[np.int64]:
    """Decode the centre pixel ``(x, y)`` of normalised patches ``(N, 3, P, P)`` of :func:`coordinate_image`."""
    c = meta.patch_size // 2
    px = patches[:, :, c, c] * np.asarray(STD, np.float32) + np.asarray(MEAN, np.float32)
    v = np.rint(px * 255.0).astype(np.int64)
    return np.stack([v[:, 0] + 256 * (v[:, 2] % 16), v[:, 1] + 256 * (v[:, 2] // 16)], axis=1)


def target_heatmaps(centres: NDArray[np.int64], corners_xy: NDArray[np.float64], meta: ModelMetadata) -> NDArray:
    """Ideal targets ``(N, 8, h, w)``: unit-mass Gaussians (std ``sigma_px``) at each corner's offset."""
    return offset_targets(corners_xy[None, :, :] - centres[:, None, :].astype(np.float64), meta)


def offset_targets(off: NDArray[np.float64], meta: ModelMetadata) -> NDArray:
    """Ideal targets ``(N, 8, h, w)`` for the corner offsets ``off`` (N, 8, 2) px from each patch centre."""
    grid = HeatmapGrid(meta.heatmap_height, meta.heatmap_width, meta.heatmap_scale_px)
    sigma = meta.sigma_px / meta.heatmap_scale_px
    n = len(off)
    rc = grid.offset_to_cell(off.reshape(-1, 2)).reshape(n, 8, 2)
    gr = np.exp(-0.5 * ((np.arange(grid.height)[None, None, :] - rc[:, :, 0:1]) / sigma) ** 2)
    gc = np.exp(-0.5 * ((np.arange(grid.width)[None, None, :] - rc[:, :, 1:2]) / sigma) ** 2)
    return (gr[:, :, :, None] * gc[:, :, None, :] / (2.0 * np.pi * sigma**2)).astype(np.float32)


class Oracle:
    """A perfect network for one known pose.

    With ``uniform_fraction=None`` patches centred on the object (the hull of the projected corners)
    get the ideal targets and all others uniform maps; with a fraction, that fraction of all patches
    (chosen by a hash of the centre) gets uniform maps and the rest the ideal targets.
    """

    def __init__(self, meta: ModelMetadata, R: NDArray, t: NDArray, uniform_fraction: float | None = None) -> None:
        self.meta = meta
        self.corners_xy = project(meta.corners_3d(), meta.camera.K(), R, t)
        self.hull = cv2.convexHull(self.corners_xy.astype(np.float32))
        self.uniform_fraction = uniform_fraction
        self.calls: list[int] = []

    def on_object(self, centres: NDArray[np.int64]) -> NDArray[np.bool_]:
        return np.array([cv2.pointPolygonTest(self.hull, (float(x), float(y)), False) >= 0 for x, y in centres])

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        self.calls.append(len(patches))
        m = self.meta
        centres = patch_centres(patches, m)
        out = target_heatmaps(centres, self.corners_xy, m)
        if self.uniform_fraction is None:
            informative = self.on_object(centres)
        else:  # deterministic in the centre, so the same patch always gets the same answer
            informative = (
                (centres[:, 0] * 73856093) ^ (centres[:, 1] * 19349663)
            ) % 1000 >= 1000 * self.uniform_fraction
        out[~informative] = 1.0 / (m.heatmap_height * m.heatmap_width)
        return out


class OccludedOracle(Oracle):
    """The oracle where a fraction of the patches (by a hash of the centre, like ``uniform_fraction``) sit on an
    object-like occluder: for the corners in ``decoyed`` they put an overconfident target (``gain`` x) at a
    wrong place ``shift_px`` away, each corner in another direction, so the wrong modes are inconsistent."""

    def __init__(
        self, meta: ModelMetadata, R: NDArray, t: NDArray, decoyed: list[int], fraction: float, gain: float
    ) -> None:
        super().__init__(meta, R, t, uniform_fraction=0.0)
        angles = 2 * np.pi * np.arange(len(decoyed)) / len(decoyed) + 0.4
        self.decoys = self.corners_xy.copy()
        self.decoys[decoyed] += 40.0 * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        self.decoyed, self.fraction, self.gain = decoyed, fraction, gain

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        out = super().__call__(patches)
        centres = patch_centres(patches, self.meta)
        occluder = ((centres[:, 0] * 83492791) ^ (centres[:, 1] * 2654435761)) % 1000 < 1000 * self.fraction
        wrong = self.gain * target_heatmaps(centres[occluder], self.decoys, self.meta)
        out[np.ix_(occluder, np.asarray(self.decoyed))] = wrong[:, self.decoyed]
        return out


class CentresOracle(Oracle):
    """:class:`Oracle` for patches cut at known ``centres``, in that order (any image: nothing is decoded)."""

    def __init__(self, meta: ModelMetadata, R: NDArray, t: NDArray, centres: NDArray[np.int64]) -> None:
        super().__init__(meta, R, t)
        self.centres = centres

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        assert len(patches) == len(self.centres)
        out = target_heatmaps(self.centres, self.corners_xy, self.meta)
        out[~self.on_object(self.centres)] = 1.0 / (self.meta.heatmap_height * self.meta.heatmap_width)
        return out


def uniform_predict(patches: NDArray[np.float32]) -> NDArray[np.float32]:
    return np.full((len(patches), 8, 64, 64), 1.0 / 4096, dtype=np.float32)


def centred_region(meta: ModelMetadata, R: NDArray, t: NDArray) -> Region:
    cx, cy = project(np.zeros((1, 3)), meta.camera.K(), R, t)[0]
    s = meta.region_size_px
    return Region(x=round(cx - s / 2), y=round(cy - s / 2), w=s, h=s)


def assert_pose_close(result: PoseResult, R: NDArray, t: NDArray) -> None:
    assert rotation_angle_deg(result.R_m2c, R) < 2.0
    assert np.linalg.norm(result.t_m2c - t) < 0.01 * np.linalg.norm(t)


def box_mesh(meta: ModelMetadata) -> TriangleMesh:
    return TriangleMesh(vertices=meta.corners_3d(), faces=np.array(BOX_FACES))


def image_with_object(meta: ModelMetadata, R: NDArray, t: NDArray) -> NDArray[np.uint8]:
    """A noisy reddish box at ``(R, t)`` on a noisy greenish background."""
    mesh = box_mesh(meta)
    rng = np.random.default_rng(0)
    cover = coverage(mesh, projected_vertices(mesh, meta.camera.K(), R, t), Window(0, 0, W, H), supersample=8)
    bg = np.array([70.0, 140.0, 90.0]) + rng.normal(0.0, 12.0, (H, W, 3))
    obj = np.array([200.0, 60.0, 50.0]) + rng.normal(0.0, 12.0, (H, W, 3))
    return np.clip(cover[..., None] * obj + (1.0 - cover[..., None]) * bg, 0, 255).astype(np.uint8)


def object_scene(meta: ModelMetadata, R: NDArray, t: NDArray) -> tuple[NDArray[np.uint8], Region, NDArray[np.int64]]:
    """:func:`image_with_object` at ``(R, t)``, the region centred on it and 64 patch centres in that region."""
    region = centred_region(meta, R, t)
    box = (region.x, region.y, region.w, region.h)
    centres = random_centres(box, (W, H), 64, HeatmapGrid(64, 64, 4), np.random.default_rng(0))
    return image_with_object(meta, R, t), region, centres


RAY_GAIN = 100.0
"""Levels per unit of normalised image coordinate in :func:`ray_image` (128 on the optical axis)."""


def ray_image(
    meta: ModelMetadata,
    R: NDArray,
    t: NDArray,
    K: NDArray,
    size: tuple[int, int],
    dist: NDArray | None = None,
) -> NDArray[np.uint8]:
    """The scene of the object at ``(R, t)`` through the camera ``K`` (3, 3) with distortion ``dist`` at ``size``
    ``(W, H)``: each pixel encodes the ray it sees, ``128 + RAY_GAIN * (x/z, y/z)`` in red and green (dithered),
    and blue says whether it sees the object (200) or not (40). The encoding is linear in the ray, so it survives
    any resampling that keeps the rays: a resize, a crop, an undistortion."""
    W, H = size
    v, u = np.mgrid[0:H, 0:W]
    px = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    if dist is not None:
        px = undistort_points(px, K, dist)
    rays = np.column_stack([px, np.ones(len(px))]) @ np.linalg.inv(K).T
    rng = np.random.default_rng(0)
    rg = 128.0 + RAY_GAIN * rays[:, :2] + rng.uniform(-0.5, 0.5, (len(px), 2))
    corners = project(meta.corners_3d(), K, R, t)
    if dist is not None:
        corners = distort_points(corners, K, dist)
    mask = np.zeros((H, W), np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(np.rint(corners).astype(np.int32)), 1)
    blue = np.where(mask.ravel() > 0, 200.0, 40.0)
    out = np.column_stack([rg, blue]).reshape(H, W, 3)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


class RayOracle:
    """A perfect network of the model's own camera on :func:`ray_image` scenes: from a patch it reads the ray of
    its centre (a plane fitted to the red and green ramps) and answers with the ideal targets of the corners of
    the object at ``(R, t)`` as the model's camera (focal ``meta.camera``) sees them from that ray. Like a trained
    network it knows one focal length: a frame of another camera, not resampled, gets offsets of the wrong scale.
    Patches off the object (blue) get uniform maps."""

    def __init__(self, meta: ModelMetadata, R: NDArray, t: NDArray) -> None:
        self.meta = meta
        X = meta.corners_3d() @ np.asarray(R).T + np.asarray(t)
        self.corner_rays = X[:, :2] / X[:, 2:3]  # (8, 2)

    def __call__(self, patches: NDArray[np.float32]) -> NDArray[np.float32]:
        m = self.meta
        P = m.patch_size
        px = (
            patches * np.asarray(STD, np.float32).reshape(1, 3, 1, 1) + np.asarray(MEAN, np.float32).reshape(1, 3, 1, 1)
        ) * 255.0
        offs = np.arange(P, dtype=np.float64) - P // 2
        dv, du = np.meshgrid(offs, offs, indexing="ij")
        design = np.stack([np.ones(P * P), du.ravel(), dv.ravel()], axis=1)
        valid = px[:, 2].reshape(len(px), -1) > 20  # padding outside the frame is black
        rays = np.empty((len(px), 2))
        for i in range(len(px)):
            A = design[valid[i]]
            for ch in range(2):
                coef, *_ = np.linalg.lstsq(A, px[i, ch].reshape(-1)[valid[i]], rcond=None)
                rays[i, ch] = (coef[0] - 128.0) / RAY_GAIN
        focal = np.array([m.camera.fx, m.camera.fy])
        off = (self.corner_rays[None, :, :] - rays[:, None, :]) * focal  # (N, 8, 2) px in the model's camera
        out = offset_targets(off, m)
        on_object = px[:, 2, P // 2, P // 2] > 120
        out[~on_object] = 1.0 / (m.heatmap_height * m.heatmap_width)
        return out
