"""Errors of a pose against a ground-truth instance and the matching of poses to instances (training.eval.scoring)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.corner_noise import depth_ranks
from service.geometry import bbox_corners, project, quat_wxyz_to_R
from service.pipeline.types import PoseResult, Region
from tests.onnx_fixture import fixture_metadata
from tests.training.eval.tiny_bop import HALF_TURN_Z, OBJ_ID, K, oracle_model, quiet
from training.bop import BopDataset, GtInstance
from training.eval.run import evaluate_models
from training.eval.scoring import corner_match, match_poses, model_points


def test_symmetric_object_is_scored_with_adi(dataset: BopDataset) -> None:
    # The box centred on its origin maps onto itself under a half turn about z: ADI 0, ADD large.
    half_turn = HALF_TURN_Z[:3, :3]
    sym = fixture_metadata(symmetry="discrete")
    ev_sym = evaluate_models(dataset, [oracle_model(dataset, meta=sym, R_offset=half_turn)], quiet())
    ev_none = evaluate_models(dataset, [oracle_model(dataset, R_offset=half_turn)], quiet())
    s_sym, s_none = ev_sym.metrics["overall"]["summary"], ev_none.metrics["overall"]["summary"]
    assert ev_sym.metrics["objects"]["fixture"]["metric_3d"] == "ADI"
    assert s_sym["add_adi_10pct"] == pytest.approx(1.0)
    assert s_sym["errors"]["adi_mm"]["mean"] == pytest.approx(0.0, abs=1e-6)
    assert s_none["add_adi_10pct"] == pytest.approx(0.0)
    assert s_none["errors"]["add_mm"]["mean"] > 50.0
    assert s_sym["auc_adds_10cm"] == s_none["auc_adds_10cm"] == pytest.approx(1.0)  # ADD-S ignores symmetry flags
    # the paper's AUC ADD(-S) takes ADD for the model without symmetry (every corner 122 mm off: 0) and ADI for
    # the symmetric one (perfect)
    assert s_sym["auc_add_adi_10cm"] == pytest.approx(1.0)
    assert s_none["auc_add_adi_10cm"] == pytest.approx(max(0.0, 1.0 - s_none["errors"]["add_mm"]["mean"] / 100.0))
    assert s_none["auc_add_adi_10cm"] == pytest.approx(0.0)
    # MSSD and MSPD follow the models_info symmetry whatever the model's metadata says
    assert s_sym["ar_mssd"] == s_none["ar_mssd"] == pytest.approx(1.0)
    assert s_sym["ar_mspd"] == s_none["ar_mspd"] == pytest.approx(1.0)
    # 2D, rotation and translation errors are against the closest symmetric ground truth: exact here
    assert s_sym["proj_2d_5px"] == pytest.approx(1.0)
    assert s_sym["errors"]["proj_2d_px"]["mean"] == pytest.approx(0.0, abs=1e-6)
    assert s_sym["errors"]["rot_deg"]["mean"] == pytest.approx(0.0, abs=1e-3)
    assert s_none["proj_2d_5px"] == pytest.approx(0.0)
    assert s_none["errors"]["rot_deg"]["mean"] == pytest.approx(180.0, abs=1e-3)


def test_match_poses_assigns_best_score_first_to_the_closest_instance(dataset: BopDataset) -> None:
    frame = dataset.frames()[0]
    a = frame.instances[0]
    b = type(a)(a.obj_id, a.R_m2c, a.t_m2c + np.array([100.0, 0.0, 0.0]), 1.0, a.bbox_obj, a.bbox_visib)
    reg = Region(0, 0, 10, 10)
    near_b = PoseResult(a.R_m2c, b.t_m2c + np.array([1.0, 0.0, 0.0]), np.zeros((8, 2)), 0.9, 8, reg)
    near_b_too = PoseResult(a.R_m2c, b.t_m2c, np.zeros((8, 2)), 0.5, 8, reg)
    pts = model_points(dataset.model_path(OBJ_ID), 100)
    # the better-scoring pose takes b even though the other is closer to it; the other gets a
    assert match_poses([near_b_too, near_b], [a, b], False, pts) == [near_b_too, near_b]
    assert match_poses([near_b], [a, b], False, pts) == [None, near_b]
    assert match_poses([], [a], False, pts) == [None]


def test_model_points_are_subsampled_deterministically(tmp_path: Path) -> None:
    import trimesh

    path = tmp_path / "sphere.ply"
    trimesh.creation.icosphere(subdivisions=4, radius=50.0).export(str(path))
    a = model_points(path, 500)
    assert a.shape == (500, 3)
    np.testing.assert_array_equal(a, model_points(path, 500))
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 50.0, rtol=1e-4)
    assert len(model_points(path, 10**6)) == 2562
    every = model_points(path)  # the default: every vertex, in file order (the BOP toolkit's model points)
    np.testing.assert_array_equal(every, np.asarray(trimesh.load(str(path), process=False).vertices))
    with pytest.raises(ValueError, match="max_points"):
        model_points(path, 0)


def test_corner_match_measures_against_the_closest_symmetric_ground_truth() -> None:
    corners = bbox_corners((-50.0, -35.0, -20.0), (50.0, 35.0, 20.0))
    pts = np.random.default_rng(0).uniform(-1, 1, (500, 3)) * [50.0, 35.0, 20.0]
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # 180 degrees about z: a symmetry of this box
    symmetries = np.stack([np.eye(4), flip])
    R_gt, t_gt = quat_wxyz_to_R((0.9, 0.2, -0.3, 0.1)), np.array([20.0, -10.0, 700.0])
    inst = GtInstance(OBJ_ID, R_gt, t_gt, 1.0, (0, 0, 1, 1), (0, 0, 1, 1))
    R_est = R_gt @ flip[:3, :3]  # the same box, turned by its symmetry
    uv = project(corners, K, R_est, t_gt) + np.array([3.0, 4.0])
    pose = PoseResult(R_est, t_gt, uv, 0.5, 8, Region(0, 0, 1, 1))
    m = corner_match(pose, inst, corners, pts, K, symmetries)
    np.testing.assert_allclose(m.R_gt, R_est, atol=1e-9)  # not the annotated R_gt
    np.testing.assert_allclose(m.error_px, 5.0, atol=1e-6)
    np.testing.assert_allclose(m.gt_2d, uv - [3.0, 4.0], atol=1e-6)
    np.testing.assert_array_equal(m.ranks, depth_ranks(corners, R_est, t_gt))
    alone = corner_match(pose, inst, corners, pts, K, np.eye(4)[None])
    assert (alone.error_px > 5.5).any()  # without the symmetry, the annotated pose is the only ground truth
