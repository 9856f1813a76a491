"""BOP write -> read round trips, the real-dataset layout (several instances, jpg), and typed errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.geometry import bbox_corners, quat_wxyz_to_R
from training.bop import (
    BopDataset,
    BopFormatError,
    BopWriter,
    Frame,
    FrameAnnotation,
    ObjectInfo,
    bbox_of_mask,
    instance_from_masks,
)

H, W = 24, 32


def _info(obj_id: int) -> ObjectInfo:
    S = np.eye(4)
    S[:3, :3] = quat_wxyz_to_R([0.0, 0.0, 0.0, 1.0])
    return ObjectInfo(
        obj_id=obj_id,
        diameter_mm=120.5 + obj_id,
        min_xyz=np.array([-50.0, -35.0, -22.5]),
        size_xyz=np.array([100.0, 70.0, 45.0]),
        symmetries_discrete=(S,) if obj_id == 1 else (),
        symmetries_continuous=({"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 5.0]},) if obj_id == 2 else (),
    )


def _rect(x0: int, y0: int, x1: int, y1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[y0:y1, x0:x1] = True
    return m


def _write_dataset(root: Path, rgb_ext: str = ".png") -> tuple[list[FrameAnnotation], dict[tuple[int, int], list]]:
    rng = np.random.default_rng(0)
    writer = BopWriter(root, "test", rgb_ext=rgb_ext)
    writer.write_models_info({1: _info(1), 2: _info(2)})
    K = np.array([[500.0, 0.0, 16.0], [0.0, 501.0, 12.0], [0.0, 0.0, 1.0]])
    anns, pixels = [], {}
    for scene_id in (1, 3):
        scene_anns = []
        for im_id in (0, 1, 5):
            rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
            masks = [_rect(2, 3, 12, 15), _rect(8, 10, 30, 20)]
            visib = [masks[0] & ~masks[1], masks[1]]
            insts, n_all, n_vis = [], [], []
            for k, obj_id in enumerate((1, 2)):
                R = quat_wxyz_to_R(rng.normal(size=4))
                inst, a, v = instance_from_masks(obj_id, R, rng.uniform(-100, 900, 3), masks[k], visib[k])
                insts.append(inst)
                n_all.append(a)
                n_vis.append(v)
            writer.write_images(scene_id, im_id, rgb, masks, visib)
            ann = FrameAnnotation(Frame(scene_id, im_id, K, tuple(insts)), tuple(n_all), tuple(n_vis))
            scene_anns.append(ann)
            pixels[(scene_id, im_id)] = [rgb, masks, visib]
        writer.write_scene(scene_id, scene_anns)
        anns += scene_anns
    return anns, pixels


def test_round_trip(tmp_path: Path) -> None:
    anns, pixels = _write_dataset(tmp_path)
    ds = BopDataset(tmp_path, "test")
    frames = ds.frames()
    assert [(f.scene_id, f.im_id) for f in frames] == [(a.frame.scene_id, a.frame.im_id) for a in anns]
    for f, ann in zip(frames, anns, strict=True):
        np.testing.assert_allclose(f.K, ann.frame.K)
        assert len(f.instances) == 2
        for got, want in zip(f.instances, ann.frame.instances, strict=True):
            assert got.obj_id == want.obj_id
            np.testing.assert_allclose(got.R_m2c, want.R_m2c, atol=1e-12)
            np.testing.assert_allclose(got.t_m2c, want.t_m2c, atol=1e-12)
            assert got.visib_fract == pytest.approx(want.visib_fract)
            assert got.bbox_obj == want.bbox_obj
            assert got.bbox_visib == want.bbox_visib
        rgb, masks, visib = pixels[(f.scene_id, f.im_id)]
        np.testing.assert_array_equal(ds.rgb(f), rgb)
        for k in range(2):
            np.testing.assert_array_equal(ds.mask(f, k), masks[k])
            np.testing.assert_array_equal(ds.mask_visib(f, k), visib[k])
    assert frames[0].instances[0].visib_fract == pytest.approx(1.0 - 4 * 5 / (10 * 12))
    assert frames[0].instances[1].visib_fract == 1.0


def test_models_info_round_trip_and_merge(tmp_path: Path) -> None:
    _write_dataset(tmp_path)
    BopWriter(tmp_path, "test").write_models_info({5: _info(5)})
    ds = BopDataset(tmp_path, "test")
    assert sorted(ds.models_info) == [1, 2, 5]
    info = ds.models_info[1]
    assert info.diameter_mm == pytest.approx(121.5)
    np.testing.assert_allclose(info.corners_3d(), bbox_corners([-50, -35, -22.5], [50, 35, 22.5]))
    np.testing.assert_allclose(info.symmetries_discrete[0], _info(1).symmetries_discrete[0], atol=1e-12)
    assert ds.models_info[2].symmetries_continuous == ({"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 5.0]},)
    assert ds.model_path(2) == tmp_path / "models" / "obj_000002.ply"


def test_jpg_images_are_found(tmp_path: Path) -> None:
    _write_dataset(tmp_path, rgb_ext=".jpg")
    ds = BopDataset(tmp_path, "test")
    f = ds.frames()[0]
    assert ds.rgb_path(f).suffix == ".jpg"
    assert ds.rgb(f).shape == (H, W, 3)


def test_reads_bop_toolkit_style_files(tmp_path: Path) -> None:
    """A hand-written scene as the BOP toolkit writes it (ints, no depth, extra keys)."""
    (tmp_path / "models").mkdir()
    info = {
        "1": {
            "diameter": 102.09,
            "min_x": -37.9,
            "min_y": -38.7,
            "min_z": -45.9,
            "size_x": 75.9,
            "size_y": 77.6,
            "size_z": 91.8,
        }
    }
    (tmp_path / "models" / "models_info.json").write_text(json.dumps(info))
    sdir = tmp_path / "test" / "000002"
    (sdir / "rgb").mkdir(parents=True)
    cam = {"3": {"cam_K": [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0], "depth_scale": 1.0}}
    gt = {
        "3": [
            {"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [10, 20, 800], "obj_id": 1},
            {"cam_R_m2c": [1, 0, 0, 0, -1, 0, 0, 0, -1], "cam_t_m2c": [-10, 0, 700], "obj_id": 1},
        ]
    }
    gi = {
        "3": [
            {
                "bbox_obj": [1, 2, 3, 4],
                "bbox_visib": [1, 2, 3, 3],
                "px_count_all": 12,
                "px_count_valid": 12,
                "px_count_visib": 9,
                "visib_fract": 0.75,
            },
            {
                "bbox_obj": [-1, -1, -1, -1],
                "bbox_visib": [-1, -1, -1, -1],
                "px_count_all": 0,
                "px_count_valid": 0,
                "px_count_visib": 0,
                "visib_fract": 0.0,
            },
        ]
    }
    for name, data in (("scene_camera", cam), ("scene_gt", gt), ("scene_gt_info", gi)):
        (sdir / f"{name}.json").write_text(json.dumps(data))
    ds = BopDataset(tmp_path, "test")
    (f,) = ds.frames()
    assert (f.scene_id, f.im_id, len(f.instances)) == (2, 3, 2)
    np.testing.assert_allclose(f.instances[1].R_m2c, np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(f.instances[0].t_m2c, [10.0, 20.0, 800.0])
    assert f.instances[1].bbox_obj == (-1, -1, -1, -1)
    with pytest.raises(BopFormatError):
        ds.rgb(f)


def test_missing_files_are_typed_errors(tmp_path: Path) -> None:
    with pytest.raises(BopFormatError):
        BopDataset(tmp_path, "test")
    _write_dataset(tmp_path)
    (tmp_path / "test" / "000003" / "scene_gt_info.json").unlink()
    with pytest.raises(BopFormatError):
        BopDataset(tmp_path, "test").frames()


def test_bbox_of_mask() -> None:
    assert bbox_of_mask(_rect(2, 3, 12, 15)) == (2, 3, 10, 12)
    assert bbox_of_mask(np.zeros((H, W), bool)) == (-1, -1, -1, -1)
