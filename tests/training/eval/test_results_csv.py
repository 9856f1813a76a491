"""The BOP results file (:mod:`training.eval.results_csv`): the exact bytes written for known rows, and an
evaluation of two objects and two instances in one image read back under the BOP toolkit's conventions."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray

from service.pipeline.timing import Timings
from service.pipeline.types import PoseResult, Region
from tests.onnx_fixture import BOX_HALF_EXTENTS_MM, FIXTURE_R_m2c, fixture_metadata, write_box_ply
from tests.training.eval.tiny_bop import H, K, W, box_silhouette, quiet
from training.bop import BopDataset, BopWriter, Frame, FrameAnnotation, GtInstance, ObjectInfo, instance_from_masks
from training.eval.estimators import EvalModel
from training.eval.report import write_evaluation
from training.eval.results_csv import (
    RESULTS_FILE,
    RESULTS_HEADER,
    ResultRow,
    check_consistent_timings,
    read_results_csv,
    write_results_csv,
)
from training.eval.run import evaluate_models


def test_rows_are_written_in_the_bop_results_format(tmp_path: Path) -> None:
    quarter_turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    rows = [
        ResultRow(1, 2, 3, 0.123456789, quarter_turn, np.array([1.5, -2.25, 700.0]), 0.0421),
        ResultRow(1, 3, 3, 1.0, np.eye(3), np.zeros(3), -1.0),  # time unknown
    ]
    path = tmp_path / RESULTS_FILE
    write_results_csv(rows, path)
    R_quarter = " ".join(f"{v:.8f}" for v in (0, -1, 0, 1, 0, 0, 0, 0, 1))
    R_identity = " ".join(f"{v:.8f}" for v in (1, 0, 0, 0, 1, 0, 0, 0, 1))
    assert path.read_bytes().decode().split("\n") == [
        "scene_id,im_id,obj_id,score,R,t,time",
        f"1,2,3,0.123457,{R_quarter},1.500000 -2.250000 700.000000,0.042100",
        f"1,3,3,1.000000,{R_identity},0.000000 0.000000 0.000000,-1",
        "",
    ]
    assert RESULTS_HEADER == ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")
    back = read_results_csv(path)
    np.testing.assert_array_equal(back[0].R_m2c, quarter_turn)  # row-major: R[0] = (0, -1, 0)
    assert [(r.scene_id, r.im_id, r.obj_id, r.time_s) for r in back] == [(1, 2, 3, 0.0421), (1, 3, 3, -1.0)]


def test_the_toolkit_refuses_two_times_for_one_image_and_so_does_the_writer(tmp_path: Path) -> None:
    a = ResultRow(0, 5, 1, 0.9, np.eye(3), np.zeros(3), 0.5)
    assert check_consistent_timings([a, ResultRow(0, 5, 2, 0.8, np.eye(3), np.zeros(3), 0.5009)]) == (True, "OK")
    bad = [a, ResultRow(0, 5, 2, 0.8, np.eye(3), np.zeros(3), 0.502)]
    ok, why = check_consistent_timings(bad)
    assert not ok
    assert "scene 0 and image 5" in why
    assert check_consistent_timings([a, ResultRow(0, 6, 1, 0.8, np.eye(3), np.zeros(3), 0.2)])[0]  # other image
    with pytest.raises(ValueError, match="not the same"):
        write_results_csv(bad, tmp_path / RESULTS_FILE)


def test_reading_refuses_a_line_without_seven_fields(tmp_path: Path) -> None:
    path = tmp_path / RESULTS_FILE
    path.write_text("scene_id,im_id,obj_id,score,R,t,time\n0,1,2,0.5,1 0 0 0 1 0 0 0 1,0 0 700\n")
    with pytest.raises(ValueError, match="7 comma-separated"):
        read_results_csv(path)


# ------------------------------------------------------------------ two objects, two instances in one image

OBJ_A, OBJ_B = 1, 2
SHIFTS = {OBJ_A: (-60.0, 60.0), OBJ_B: (0.0,)}
"""Image 0: two instances of object 1 and one of object 2, side by side; image 1: one instance of object 1."""


def write_two_objects(root: Path) -> BopDataset:
    half = np.asarray(BOX_HALF_EXTENTS_MM)
    writer = BopWriter(root, "test")
    infos = {obj: ObjectInfo(obj, float(np.linalg.norm(2 * half)), -half, 2 * half) for obj in (OBJ_A, OBJ_B)}
    writer.write_models_info(infos)
    for obj in infos:
        write_box_ply(writer.model_path(obj), fixture_metadata())
    layouts = [[(OBJ_A, -60.0), (OBJ_A, 60.0), (OBJ_B, 0.0)], [(OBJ_A, 0.0)]]
    annotations = []
    for im_id, layout in enumerate(layouts):
        instances, masks, n_all, n_vis = [], [], [], []
        for obj, dx in layout:
            t = np.array([dx, 0.0, 900.0])
            mask = box_silhouette(FIXTURE_R_m2c, t)
            inst, a, v = instance_from_masks(obj, FIXTURE_R_m2c, t, mask, mask)
            instances.append(inst)
            masks.append(mask)
            n_all.append(a)
            n_vis.append(v)
        rgb = np.full((H, W, 3), 10 * (im_id + 1), np.uint8)  # the image tells the fake estimator its frame
        writer.write_images(0, im_id, rgb, masks, masks)
        annotations.append(FrameAnnotation(Frame(0, im_id, K, tuple(instances)), tuple(n_all), tuple(n_vis)))
    writer.write_scene(0, annotations)
    return BopDataset(root, "test")


@dataclass
class SlowOracle:
    """Every instance of its object (the one in the region, when given), after ``sleep_s`` per call."""

    obj_id: int
    frames: dict[int, Frame]
    sleep_s: float
    calls: list[float] = field(default_factory=list)

    def estimate(
        self,
        image_rgb: NDArray[np.uint8],
        K: NDArray[np.float64] | None = None,
        region: Region | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> tuple[list[PoseResult], Timings]:
        start = time.perf_counter()
        time.sleep(self.sleep_s)
        frame = self.frames[int(image_rgb[0, 0, 0]) // 10 - 1]
        mine: list[GtInstance] = [i for i in frame.instances if i.obj_id == self.obj_id]
        if region is not None:
            mine = [i for i in mine if region.x <= i.bbox_visib[0] + i.bbox_visib[2] / 2 < region.x + region.w]
        reg = region or Region(0, 0, W, H)
        poses = [PoseResult(i.R_m2c, i.t_m2c, np.zeros((8, 2)), 0.9 - 0.1 * k, 8, reg) for k, i in enumerate(mine)]
        self.calls.append(time.perf_counter() - start)
        return poses[:max_instances], Timings(infer_ms=1.0)


@pytest.mark.parametrize("gt_region", [False, True])
def test_two_objects_and_two_instances_in_one_image_carry_one_time(tmp_path: Path, gt_region: bool) -> None:
    ds = write_two_objects(tmp_path / "bop")
    frames = {f.im_id: f for f in ds.frames()}
    oracles = {obj: SlowOracle(obj, frames, sleep_s) for obj, sleep_s in ((OBJ_A, 0.02), (OBJ_B, 0.05))}
    models = [
        EvalModel(fixture_metadata(name, obj_id=obj, region_size_px=64), oracles[obj])
        for name, obj in (("a", OBJ_A), ("b", OBJ_B))
    ]
    ev = evaluate_models(ds, models, quiet(gt_region=gt_region))
    write_evaluation(ev, tmp_path / "out")
    path = tmp_path / "out" / RESULTS_FILE
    assert path.read_text().splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    rows = read_results_csv(path)
    assert check_consistent_timings(rows) == (True, "OK")
    assert sorted((r.im_id, r.obj_id) for r in rows) == [(0, OBJ_A), (0, OBJ_A), (0, OBJ_B), (1, OBJ_A)]
    # each image's time: every call on it, both objects (gt_region: one call per instance of object 1)
    calls_0 = (2 if gt_region else 1) * [OBJ_A] + [OBJ_B]
    times = {r.im_id: r.time_s for r in rows}
    assert times[0] >= sum({OBJ_A: 0.02, OBJ_B: 0.05}[o] for o in calls_0)
    assert times[0] == pytest.approx(sum(oracles[OBJ_A].calls[: len(calls_0) - 1]) + oracles[OBJ_B].calls[0], abs=0.01)
    assert 0.02 <= times[1] < times[0]
    # poses in mm, R row-major: what was estimated, the ground truth here
    for r in rows:
        gt = [i for i in frames[r.im_id].instances if i.obj_id == r.obj_id]
        assert any(np.allclose(r.t_m2c, i.t_m2c, atol=1e-6) for i in gt)
        np.testing.assert_allclose(r.R_m2c, FIXTURE_R_m2c, atol=1e-7)
    assert np.any(np.abs(FIXTURE_R_m2c - FIXTURE_R_m2c.T) > 0.1)  # a transposed R would not pass
    assert {float(r.t_m2c[2]) for r in rows} == {900.0}
    # the instance results keep their own call's time
    per_call = {r.time_s for r in ev.results if r.im_id == 0}
    assert len(per_call) == len(calls_0)
