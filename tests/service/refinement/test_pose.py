"""A whole pose's refinement (service/refinement/pose.py): the translation, then rounds of the rotation and the
translation again; a mesh without parts refined on its outline."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

import service.refinement.translation as translation_module
from service.geometry import rotation_angle_deg
from service.ply import TriangleMesh
from service.refinement.config import RefineConfig
from service.refinement.pose import refine_pose
from service.refinement.rotation import camera_axes_rotation
from tests.service.refinement.scenes import R_TRUE, T_TRUE, K, cuboid, painted_cuboid, render, render_painted


def test_refine_pose_recovers_the_distance_and_the_rotation_together() -> None:
    """5 % too far and 4.1 degrees off: the distance comes back to within 1 %, the rotation nearer (the search
    starts on the wrong distance's window; the view's nearly flat direction, above, keeps it from the truth)."""
    mesh = painted_cuboid()
    image = render_painted(mesh, R_TRUE, T_TRUE, seed=3)
    wrong = camera_axes_rotation((3.0, 2.0, -2.0)) @ R_TRUE
    R, t = refine_pose(image, mesh, K, wrong, 1.05 * T_TRUE, RefineConfig(rotation=True, parts=True))
    assert rotation_angle_deg(R, R_TRUE) < 0.7 * rotation_angle_deg(wrong, R_TRUE)  # 4.1 degrees at the start
    assert np.linalg.norm(t) / np.linalg.norm(T_TRUE) == pytest.approx(1.0, abs=0.01)
    R2, t2 = refine_pose(
        image, mesh, K, wrong, 1.05 * T_TRUE, RefineConfig(rotation=True, parts=True, rotation_rounds=2)
    )
    assert rotation_angle_deg(R2, R) > 0.0  # the second round starts where the first stopped and moves on
    assert rotation_angle_deg(R2, R_TRUE) < 0.7 * rotation_angle_deg(wrong, R_TRUE)
    assert np.linalg.norm(t2) / np.linalg.norm(T_TRUE) == pytest.approx(1.0, abs=0.01)
    R_t, t_t = refine_pose(image, mesh, K, wrong, 1.05 * T_TRUE, RefineConfig(rotation=False, parts=True))
    np.testing.assert_array_equal(R_t, wrong)  # the translation alone keeps the rotation
    assert abs(np.linalg.norm(t_t) / np.linalg.norm(T_TRUE) - 1.0) < 0.03


def test_a_mesh_of_one_colour_is_refined_on_its_outline_its_parts_looked_for_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    box = cuboid()
    one_colour = TriangleMesh(vertices=box.vertices, faces=box.faces, colors=np.full((8, 3), 200, np.uint8))
    image = render(box, R_TRUE, T_TRUE)
    calls: list[TriangleMesh] = []
    real = translation_module.face_parts

    def counted(mesh: TriangleMesh) -> NDArray[np.int64] | None:
        calls.append(mesh)
        return real(mesh)

    monkeypatch.setattr(translation_module, "face_parts", counted)
    wrong = camera_axes_rotation((2.0, -1.0)) @ R_TRUE
    R, t = refine_pose(image, one_colour, K, wrong, 1.04 * T_TRUE, RefineConfig(rotation=True, parts=True))
    assert len(calls) == 1  # once per refine_pose, not once per step
    assert calls[0] is one_colour
    R_outline, t_outline = refine_pose(image, box, K, wrong, 1.04 * T_TRUE, RefineConfig(rotation=True))
    np.testing.assert_array_equal(R, R_outline)
    np.testing.assert_array_equal(t, t_outline)
