"""``bench/cameras.py``: its cameras are synth's, its rates scale the 2D threshold, its table compares to native."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from service.pipeline.types import PoseResult, Region
from tests.bench.scripts import load_script
from training import synth
from training.eval.scoring import InstanceResult
from training.scenes import LINEMOD_INTRINSICS

INF = float("inf")


def result(im_id: int, proj_px: float, add_mm: float, t_mm: float | None) -> InstanceResult:
    pose = None
    if t_mm is not None:
        pose = PoseResult(np.eye(3), np.array([0.0, 0.0, t_mm]), np.zeros((8, 2)), 0.5, 8, Region(0, 0, 9, 9))
    return InstanceResult(
        model="box",
        scene_id=0,
        im_id=im_id,
        obj_id=1,
        visib_fract=1.0,
        diameter_mm=100.0,
        symmetric=False,
        pose=pose,
        detected=pose is not None,
        proj_2d_px=proj_px,
        add_mm=add_mm,
        adi_mm=add_mm,
        rot_deg=INF,
        trans_mm=INF,
        time_s=None if pose is None else 0.5,
        timings=None,
    )


def test_the_native_camera_is_the_training_camera_and_every_camera_is_a_synth_camera() -> None:
    bench = load_script("cameras")
    native = bench.CAMERAS[0]
    assert (native.fx, native.fy, native.cx, native.cy) == LINEMOD_INTRINSICS
    assert len(bench.CAMERAS) >= 6
    for camera in bench.CAMERAS:
        args = synth.build_parser().parse_args(
            ["--mesh", "box", "--out", "x", "--num-images", "1", *camera.synth_args()]
        )
        np.testing.assert_allclose(
            (args.fx, args.fy, args.cx, args.cy), (camera.fx, camera.fy, camera.cx, camera.cy), atol=1e-4
        )
        assert (args.width, args.height) == (camera.width, camera.height)


def test_the_2d_threshold_scales_with_the_focal_length_and_the_table_compares_to_native() -> None:
    bench = load_script("cameras")
    native, x2 = bench.CAMERAS[0], next(c for c in bench.CAMERAS if c.name == "focal x2")
    truth = SimpleNamespace(
        frames=lambda: [
            SimpleNamespace(scene_id=0, im_id=i, instances=[SimpleNamespace(obj_id=1, t_m2c=np.array([0, 0, 1000.0]))])
            for i in range(3)
        ]
    )
    results = [result(0, 4.0, 5.0, 1010.0), result(1, 8.0, 20.0, 980.0), result(2, INF, INF, None)]
    at_native = bench.summarise(native, results, truth)
    at_x2 = bench.summarise(x2, results, truth)
    assert (at_native.n, at_native.proj_2d, at_native.add_adi) == (3, pytest.approx(1 / 3), pytest.approx(1 / 3))
    assert at_x2.proj_2d == pytest.approx(2 / 3)  # 8 px through twice the focal length is 4 px through the native one
    assert at_native.median_distance == pytest.approx(-0.005)
    assert at_native.time_s == pytest.approx(0.5)
    lines = bench.table({"box": [at_native, at_x2]}).splitlines()
    assert len(lines) == 4
    assert "| box | focal x2 | 3 | 0.67 | +33 | 0.33 | +0 | -0.5 % |" in lines[3]


def test_the_native_camera_must_come_first(tmp_path: Path) -> None:
    bench = load_script("cameras")
    with pytest.raises(SystemExit):
        bench.main(["--models", "m", "--objects", "box", "--data", str(tmp_path), "--cameras", "focal x2"])
