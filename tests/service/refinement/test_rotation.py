"""The rotation search (service/refinement/rotation.py): out-of-plane turns and, with the parts, turns about the
viewing axis recovered; the search's range; the camera axes' rotation."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry import rotation_angle_deg
from service.refinement.config import RefineConfig
from service.refinement.rotation import camera_axes_rotation, refine_rotation
from tests.service.refinement.scenes import R_TRUE, T_TRUE, H, K, W, cuboid, painted_cuboid, render, render_painted


def test_a_wrong_out_of_plane_rotation_is_recovered() -> None:
    """The silhouette of a box turned 4 degrees about the camera's x axis and -3 about its y axis is not the image's:
    the rotation search turns it back (to within a step of the finest pattern)."""
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    wrong = camera_axes_rotation((4.0, -3.0)) @ R_TRUE
    found = refine_rotation(image, mesh, K, wrong, T_TRUE)
    assert rotation_angle_deg(wrong, R_TRUE) > 4.5
    assert rotation_angle_deg(found, R_TRUE) < 1.0
    np.testing.assert_allclose(found @ found.T, np.eye(3), atol=1e-9)


def test_the_rotation_search_keeps_the_pose_on_a_flat_image_and_within_its_range() -> None:
    flat = np.full((H, W, 3), 128, dtype=np.uint8)
    np.testing.assert_allclose(refine_rotation(flat, cuboid(), K, R_TRUE, T_TRUE), R_TRUE, atol=1e-12)
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    wrong = camera_axes_rotation((6.0, 0.0)) @ R_TRUE
    found = refine_rotation(image, mesh, K, wrong, T_TRUE, RefineConfig(rotation_range_deg=2.0))
    assert rotation_angle_deg(found, wrong) <= 2.0 + 1e-6


def test_camera_axes_rotation_is_the_identity_at_zero_and_turns_about_x_and_y() -> None:
    np.testing.assert_allclose(camera_axes_rotation((0.0, 0.0)), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(camera_axes_rotation((0.0, 0.0, 90.0)) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="angles"):
        camera_axes_rotation((1.0,))
    R = camera_axes_rotation((90.0, 0.0))
    np.testing.assert_allclose(R @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-12)  # y turns into z about x
    assert rotation_angle_deg(camera_axes_rotation((3.0, 4.0)), np.eye(3)) == pytest.approx(5.0)


def test_a_turn_about_the_viewing_axis_is_recovered_from_the_parts() -> None:
    """Turned 4 degrees about the camera's z axis (and 2 about x and y), 4.9 in all: the rotation search with the
    painted sides as regions turns it back to within 2 degrees (about each axis alone the score peaks within half a
    degree of the truth; turns about y and z together change this view little, and the noise decides along them);
    without the parts it searches only x and y and leaves the turn."""
    mesh = painted_cuboid()
    image = render_painted(mesh, R_TRUE, T_TRUE)
    wrong = camera_axes_rotation((2.0, -2.0, 4.0)) @ R_TRUE
    found = refine_rotation(image, mesh, K, wrong, T_TRUE, RefineConfig(parts=True))
    assert rotation_angle_deg(found, R_TRUE) < 2.0
    outline_only = refine_rotation(image, mesh, K, wrong, T_TRUE, RefineConfig(parts=False))
    assert rotation_angle_deg(outline_only, R_TRUE) > 3.5
