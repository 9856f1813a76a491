"""The virtual camera: a frame resized by the focal-length ratio is what a camera of the model's focal length sees."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry import K_from_intrinsics, project, quat_wxyz_to_R
from service.virtual_camera import focal_scale, virtual_view
from service.zoom import map_points


def test_the_views_camera_has_the_target_focal_length_and_sees_the_same_rays() -> None:
    K = K_from_intrinsics(1200.0, 1150.0, 700.0, 380.0)
    image = np.zeros((720, 1280, 3), np.uint8)
    view = virtual_view(image, K, (600.0, 575.0))
    assert view.image.shape == (360, 640, 3)
    assert view.resampled
    np.testing.assert_allclose(np.diag(view.K)[:2], (600.0, 575.0), rtol=1e-9)
    R, t = quat_wxyz_to_R((0.9, 0.1, -0.3, 0.2)), np.array([30.0, -20.0, 900.0])
    pts = np.random.default_rng(0).uniform(-50, 50, (20, 3))
    in_view = project(pts, view.K, R, t)
    np.testing.assert_allclose(map_points(view.S, project(pts, K, R, t)), in_view, atol=1e-9)
    np.testing.assert_allclose(map_points(np.linalg.inv(view.S), in_view), project(pts, K, R, t), atol=1e-9)


@pytest.mark.parametrize("ratio", [0.5, 1.6])
def test_a_dot_lands_where_the_pixel_map_sends_it(ratio: float) -> None:
    image = np.zeros((240, 320, 3), np.uint8)
    image[100:104, 200:204] = 255  # a 4 px dot centred on (201.5, 101.5)
    K = K_from_intrinsics(500.0, 500.0, 160.0, 120.0)
    view = virtual_view(image, K, (500.0 * ratio, 500.0 * ratio))
    mass = view.image[..., 0].astype(np.float64)
    ys, xs = np.mgrid[0 : mass.shape[0], 0 : mass.shape[1]]
    centre = np.array([(xs * mass).sum(), (ys * mass).sum()]) / mass.sum()
    np.testing.assert_allclose(centre, map_points(view.S, [[201.5, 101.5]])[0], atol=0.05)
    assert view.image.shape[:2] == (round(240 * ratio), round(320 * ratio))


def test_focal_scale_and_bad_scales() -> None:
    K = K_from_intrinsics(400.0, 800.0, 0.0, 0.0)
    assert focal_scale(K, (600.0, 400.0)) == (1.5, 0.5)
    with pytest.raises(ValueError, match="resize"):
        virtual_view(np.zeros((4, 4, 3), np.uint8), K, (float("nan"), 1.0))
