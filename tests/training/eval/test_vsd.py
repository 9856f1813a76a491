"""VSD through ``patchpose eval`` (:mod:`training.eval.vsd`): depth renders of the model against the split's depth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.onnx_fixture import FIXTURE_R_m2c, FIXTURE_t_m2c
from tests.training.eval.tiny_bop import (
    OBJ_ID,
    OCCLUDER_DEPTH_MM,
    H,
    K,
    W,
    oracle_model,
    quiet,
    render_box_depth,
    write_tiny_bop,
)
from training import bop19
from training.bop import BopDataset
from training.eval.run import evaluate_models
from training.eval.vsd import NO_POSE_VSD, DepthRenderer, has_depth


@pytest.fixture
def deep(tmp_path: Path) -> BopDataset:
    return write_tiny_bop(tmp_path / "deep", with_depth=True)


def test_the_model_is_rendered_as_the_split_depth_shows_it(deep: BopDataset) -> None:
    renderer = DepthRenderer(deep)
    try:
        frame = deep.frames()[0]
        inst = frame.instances[0]
        depth = renderer.depth_mm(OBJ_ID, frame.K, inst.R_m2c, inst.t_m2c, (H, W))
        np.testing.assert_allclose(depth, render_box_depth(inst.R_m2c, inst.t_m2c), atol=1e-3)
        test = deep.depth_mm(frame)
        on = (test > 0) & (depth > 0)
        assert on.sum() > 0.95 * (depth > 0).sum()
        assert np.abs(test[on] - depth[on]).max() <= 0.05 + 1e-6  # the PNG's 0.1 mm steps
        behind = renderer.depth_mm(OBJ_ID, frame.K, inst.R_m2c, np.array([0.0, 0.0, -500.0]), (H, W))
        assert not behind.any()
    finally:
        renderer.release()


def test_vsd_of_poses_in_a_split_with_depth(deep: BopDataset) -> None:
    renderer = DepthRenderer(deep)
    try:
        frame = deep.frames()[2]  # partly occluded: the occluder's columns are left out of both surfaces
        inst = frame.instances[0]
        errors = renderer.frame_errors(frame, OBJ_ID, deep.models_info[OBJ_ID].diameter_mm)
        assert errors is not None
        assert errors(inst.R_m2c, inst.t_m2c, inst) == pytest.approx([0.0] * 10, abs=1e-9)
        far = errors(inst.R_m2c, inst.t_m2c + np.array([0.0, 0.0, 200.0]), inst)  # nothing matches
        assert far[-1] == pytest.approx(1.0, abs=0.02)
        near = errors(inst.R_m2c, inst.t_m2c + np.array([0.0, 0.0, 20.0]), inst)  # 20 mm = 0.15 x diameter
        assert near[0] > 0.9  # off by more than tau = 0.05 x diameter almost everywhere
        assert near[-1] < 0.1  # within 0.5 x diameter almost everywhere
    finally:
        renderer.release()


def test_perfect_poses_are_right_and_a_missing_pose_misses_every_threshold(deep: BopDataset) -> None:
    ev = evaluate_models(deep, [oracle_model(deep, missing={1})], quiet())
    s = ev.metrics["overall"]["summary"]
    assert (s["ar_vsd"], s["ar_mssd"], s["ar_mspd"]) == (pytest.approx(0.75), pytest.approx(0.75), pytest.approx(0.75))
    assert s["ar"] == pytest.approx(0.75)
    missed = next(r for r in ev.results if r.im_id == 1)
    assert (missed.vsd, missed.mssd_mm, missed.mspd_px) == (NO_POSE_VSD, np.inf, np.inf)
    assert all(r.vsd == pytest.approx([0.0] * 10, abs=1e-9) for r in ev.results if r.im_id != 1)
    assert ev.metrics["notes"]["ar_vsd"].startswith("VSD < theta")
    np.testing.assert_allclose(ev.curves["overall"]["bop19"]["vsd"]["recall"], np.full((10, 10), 0.75))
    occluded = ev.metrics["overall"]["by_occlusion"]["0 %"]
    assert occluded["ar"] == pytest.approx(0.5)  # the two unoccluded frames: one posed, one missed


def test_without_depth_or_with_vsd_skipped_vsd_and_ar_are_null_with_a_note(deep: BopDataset, tmp_path: Path) -> None:
    flat = write_tiny_bop(tmp_path / "flat")
    assert not has_depth(flat, flat.frames()[0])
    ev = evaluate_models(flat, [oracle_model(flat)], quiet())
    s = ev.metrics["overall"]["summary"]
    assert s["ar_vsd"] is None
    assert s["ar"] is None
    assert s["ar_mssd"] == s["ar_mspd"] == pytest.approx(1.0)
    assert ev.metrics["notes"]["ar_vsd"].startswith("null: the frames of 4 of 4 instances have no depth image")
    assert ev.curves["overall"]["bop19"]["vsd"] is None
    skipped = evaluate_models(deep, [oracle_model(deep)], quiet(vsd=False))
    assert skipped.metrics["overall"]["summary"]["ar"] is None
    assert skipped.metrics["notes"]["ar_vsd"].startswith("null: VSD skipped")
    assert skipped.metrics["config"]["vsd"] is False


def test_symmetric_estimates_are_judged_by_their_looks_and_by_the_symmetries(deep: BopDataset) -> None:
    # the box maps onto itself under a half turn about z (models_info declares it): VSD sees the same surface,
    # MSSD and MSPD take the symmetry, and so does ADD-S, but not ADD
    half_turn = np.diag([-1.0, -1.0, 1.0])
    ev = evaluate_models(deep, [oracle_model(deep, R_offset=half_turn)], quiet())
    s = ev.metrics["overall"]["summary"]
    assert s["ar"] == pytest.approx(1.0)
    assert s["errors"]["mssd_mm"]["mean"] == pytest.approx(0.0, abs=1e-6)
    assert s["errors"]["add_mm"]["mean"] > 50.0
    assert s["auc_adds_10cm"] == pytest.approx(1.0)
    assert s["auc_add_adi_10cm"] < 0.5  # a model without the symmetry in its metadata is judged by ADD


def test_the_depth_of_an_occluder_hides_the_box(deep: BopDataset) -> None:
    frame = deep.frames()[3]
    test = deep.depth_mm(frame)
    assert np.isclose(test, OCCLUDER_DEPTH_MM).any()
    box = render_box_depth(FIXTURE_R_m2c, FIXTURE_t_m2c + np.array([45.0, 0.0, 0.0]))
    visible = bop19.visible_mask(bop19.distance_image(test, K), bop19.distance_image(box, K), bop19.VSD_DELTA_MM)
    assert 0 < visible.sum() < (box > 0).sum()
    assert frame.instances[0].visib_fract < 0.65
