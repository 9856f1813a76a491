"""The refine stage: each final pose refined on the image's colours around its silhouette (Refiner)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

import service.pipeline.refine as refine_stage
from service.geometry import rotation_angle_deg
from service.pipeline.config import PipelineConfig
from service.pipeline.estimator import PoseEstimator
from service.pipeline.refine import Refiner, refiner_for
from service.pipeline.timing import recording
from service.ply import TriangleMesh
from service.refinement.config import RefineConfig
from service.refinement.rotation import camera_axes_rotation
from service.refinement.score import signed_distance
from tests.onnx_fixture import BOX_FACES
from tests.service.pipeline.oracles import (
    CentresOracle,
    Oracle,
    box_mesh,
    centred_region,
    coordinate_image,
    linemod_meta,
    object_scene,
    true_pose,
    uniform_predict,
)
from training.research.sampling import GivenCentres


@pytest.fixture
def pose() -> tuple[NDArray, NDArray]:
    return true_pose()


def test_refinement_needs_a_mesh_and_for_model_keeps_it_only_for_models_that_name_one() -> None:
    meta = linemod_meta()
    with pytest.raises(ValueError, match="mesh"):
        PoseEstimator(meta, uniform_predict, PipelineConfig(refine=True))
    assert PipelineConfig(refine=True).for_model(meta).refine is False
    assert PipelineConfig(refine=True).for_model(meta.model_copy(update={"mesh_file": "m.ply"})).refine is True
    assert PipelineConfig().refine is False
    assert refiner_for("box", False, RefineConfig(), None, signed_distance) is None
    with pytest.raises(ValueError, match=r"'box'.*mesh"):
        refiner_for("box", True, RefineConfig(), None, signed_distance)


def test_refinement_corrects_a_wrong_distance_end_to_end(pose: tuple[NDArray, NDArray]) -> None:
    """The network's corners say 6 % too far; the image's silhouette says where the object is."""
    meta = linemod_meta()
    R, t = pose
    image, region, centres = object_scene(meta, R, t)
    oracle = CentresOracle(meta, R, 1.06 * t, centres)
    given = GivenCentres(centres)
    plain, _ = PoseEstimator(meta, oracle).estimate(image, region=region, sampler=given)
    refined, timings = PoseEstimator(meta, oracle, PipelineConfig(refine=True), box_mesh(meta)).estimate(
        image, region=region, sampler=given
    )
    assert np.linalg.norm(plain[0].t_m2c) / np.linalg.norm(t) == pytest.approx(1.06, abs=0.01)
    assert not plain[0].refined
    assert refined[0].refined
    assert np.linalg.norm(refined[0].t_m2c) / np.linalg.norm(t) == pytest.approx(1.0, abs=0.02)
    np.testing.assert_array_equal(refined[0].R_m2c, plain[0].R_m2c)
    np.testing.assert_array_equal(refined[0].corners_2d, plain[0].corners_2d)
    assert refined[0].score == plain[0].score
    assert timings.refine_ms > 0.0


def test_the_rotation_search_turns_an_out_of_plane_error_back_end_to_end(pose: tuple[NDArray, NDArray]) -> None:
    """The network's corners say the box is turned 4 degrees about the camera's x axis; with
    ``RefineConfig.rotation`` the silhouette turns it back, without it the rotation is the network's."""
    meta = linemod_meta()
    R, t = pose
    image, region, centres = object_scene(meta, R, t)
    oracle = CentresOracle(meta, camera_axes_rotation((4.0, 0.0)) @ R, t, centres)
    results = {}
    for rotation in (False, True):
        config = PipelineConfig(refine=True, refine_config=RefineConfig(rotation=rotation))
        (results[rotation],), _ = PoseEstimator(meta, oracle, config, box_mesh(meta)).estimate(
            image, region=region, sampler=GivenCentres(centres)
        )
    assert rotation_angle_deg(results[False].R_m2c, R) > 3.5
    assert rotation_angle_deg(results[True].R_m2c, R) < 1.5
    assert results[True].refined


def test_a_silhouette_too_small_to_refine_leaves_the_pose_unrefined(pose: tuple[NDArray, NDArray]) -> None:
    meta = linemod_meta()
    R, t = pose
    tiny = TriangleMesh(vertices=meta.corners_3d() * 0.01, faces=np.array(BOX_FACES))
    oracle = Oracle(meta, R, t)
    region = centred_region(meta, R, t)
    plain, _ = PoseEstimator(meta, oracle).estimate(coordinate_image(), region=region, seed=3)
    kept, timings = PoseEstimator(meta, oracle, PipelineConfig(refine=True), tiny).estimate(
        coordinate_image(), region=region, seed=3
    )
    assert not kept[0].refined
    np.testing.assert_array_equal(kept[0].t_m2c, plain[0].t_m2c)
    assert timings.refine_ms > 0.0  # the attempt is timed too


def test_a_refiner_refines_one_pose_and_finds_the_parts_once(
    pose: tuple[NDArray, NDArray], monkeypatch: pytest.MonkeyPatch
) -> None:
    meta = linemod_meta()
    R, t = pose
    image, region, centres = object_scene(meta, R, t)
    (far,), _ = PoseEstimator(meta, CentresOracle(meta, R, 1.06 * t, centres)).estimate(
        image, region=region, sampler=GivenCentres(centres)
    )
    calls: list[TriangleMesh] = []
    real = refine_stage.face_parts

    def counted(mesh: TriangleMesh) -> NDArray[np.int64] | None:
        calls.append(mesh)
        return real(mesh)

    monkeypatch.setattr(refine_stage, "face_parts", counted)
    mesh = box_mesh(meta)
    assert Refiner.of(mesh, RefineConfig()).face_labels is None
    assert calls == []  # no parts asked for: none looked for
    refiner = Refiner.of(mesh, RefineConfig(parts=True))
    assert calls == [mesh]
    assert refiner.distance_field is signed_distance
    with recording() as timings:
        got = refiner(far, image, meta.camera.K())
    assert got.refined
    assert got.corners_2d is far.corners_2d  # the points the pose was solved with, and its score, stay
    assert (got.score, got.inliers, got.region, got.rescaled) == (far.score, far.inliers, far.region, False)
    assert np.linalg.norm(got.t_m2c) / np.linalg.norm(t) == pytest.approx(1.0, abs=0.02)
    assert timings.refine_ms > 0.0
    assert len(calls) == 1  # Refiner.of's look; refining a pose asks the stage for none
