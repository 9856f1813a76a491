"""The translation search (service/refinement/translation.py): synthetic round trips (pose -> rendered silhouette
-> perturbed distance -> refined), what it refuses, its geometry."""

from __future__ import annotations

import numpy as np
import pytest

from service.refinement.config import RefineConfig, TooSmallToRefineError
from service.refinement.translation import refine_translation, scaled_about, translation_on_ray
from service.silhouette import SilhouetteError
from tests.service.refinement.scenes import R_TRUE, T_TRUE, H, K, W, centre_px, cuboid, render


@pytest.mark.parametrize(("distance_factor", "shift_px"), [(1.06, (2.0, -3.0)), (0.95, (-1.0, 1.5)), (1.0, (0, 0))])
def test_a_wrong_distance_and_image_position_are_recovered(distance_factor: float, shift_px: tuple) -> None:
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    c = centre_px(T_TRUE) + np.asarray(shift_px)
    t_est = translation_on_ray(K, c, distance_factor * float(np.linalg.norm(T_TRUE)))
    found = refine_translation(image, mesh, K, R_TRUE, t_est)
    # within 2 %: the criterion keeps a bias of a fraction of a pixel at the boundary (the module docstring)
    assert np.linalg.norm(found.t_m2c) / np.linalg.norm(T_TRUE) == pytest.approx(1.0, abs=0.02)
    assert np.linalg.norm(centre_px(found.t_m2c) - centre_px(T_TRUE)) < 0.5
    assert found.scale == pytest.approx(distance_factor, abs=0.025)
    assert found.gain >= 0.0


def test_a_near_object_is_refined_on_the_reduced_window() -> None:
    """The silhouette spans ~330 px, more than ``max_side_px``: the search runs on a reduced image."""
    mesh = cuboid()
    t_true = np.array([10.0, 5.0, 260.0])
    image = render(mesh, R_TRUE, t_true, seed=1)
    t_est = t_true * 1.05
    found = refine_translation(image, mesh, K, R_TRUE, t_est, RefineConfig(max_side_px=160))
    assert np.linalg.norm(found.t_m2c) / np.linalg.norm(t_true) == pytest.approx(1.0, abs=0.006)


def test_an_image_without_contrast_leaves_the_pose_where_it_is() -> None:
    """Every hypothesis scores alike on a flat image: the search keeps the nearest, the pose itself."""
    image = np.full((H, W, 3), 128, dtype=np.uint8)
    found = refine_translation(image, cuboid(), K, R_TRUE, T_TRUE)
    np.testing.assert_allclose(found.t_m2c, T_TRUE, atol=1e-9)
    assert found.scale == 1.0
    assert found.gain == 0.0


def test_the_search_range_bounds_the_distance_change() -> None:
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    cfg = RefineConfig(scale_range=0.03)
    found = refine_translation(image, mesh, K, R_TRUE, T_TRUE * 1.2, cfg)
    assert 1.2 / 1.03 - 1e-6 <= np.linalg.norm(found.t_m2c) / np.linalg.norm(T_TRUE) <= 1.2 / 0.97 + 1e-6


def test_silhouettes_too_small_or_behind_the_camera_are_refused() -> None:
    image = np.zeros((H, W, 3), dtype=np.uint8)
    with pytest.raises(TooSmallToRefineError):
        refine_translation(image, cuboid(), K, R_TRUE, np.array([0.0, 0.0, 20000.0]))
    with pytest.raises(SilhouetteError):
        refine_translation(image, cuboid(), K, R_TRUE, np.array([0.0, 0.0, 30.0]))
    for off_image in ([5000.0, 0.0, 700.0], [0.0, -4000.0, 700.0], [5000.0, -4000.0, 700.0]):  # wholly off the frame
        with pytest.raises(TooSmallToRefineError):
            refine_translation(image, cuboid(), K, R_TRUE, np.array(off_image))


def test_a_five_percent_distance_error_shrinks_near_and_far() -> None:
    """The band scales with the object, so the search works at 500 and 1100 mm alike (what is left is the
    criterion's bias of a fraction of a pixel at the boundary, relatively larger for the smaller silhouette)."""
    mesh = cuboid()
    for t_true, tolerance in ((np.array([20.0, -10.0, 500.0]), 0.02), (np.array([20.0, -10.0, 1100.0]), 0.03)):
        image = render(mesh, R_TRUE, t_true, seed=2)
        found = refine_translation(image, mesh, K, R_TRUE, 1.05 * t_true)
        assert abs(np.linalg.norm(found.t_m2c) / np.linalg.norm(t_true) - 1.0) < tolerance


def test_scaled_about_keeps_its_centre_and_translation_on_ray_sits_on_the_ray() -> None:
    A = scaled_about(1.1, np.array([100.0, 50.0]), np.array([2.0, -1.0]))
    np.testing.assert_allclose(A @ [100.0, 50.0, 1.0], [102.0, 49.0])
    np.testing.assert_allclose(A @ [110.0, 50.0, 1.0], [113.0, 49.0])
    t = translation_on_ray(K, (400.0, 120.0), 900.0)
    assert np.linalg.norm(t) == pytest.approx(900.0)
    np.testing.assert_allclose(centre_px(t), [400.0, 120.0], atol=1e-9)
