"""service.routes.results: request checks, per-object fan-out, estimator results as API schemas."""

from __future__ import annotations

import threading
from types import SimpleNamespace
from typing import Any, cast

import anyio
import cv2
import numpy as np
import pytest

from service import estimator as est
from service import schemas
from service.errors import InvalidFieldError, OverloadedError
from service.geometry import R_to_quat_wxyz
from service.routes.results import (
    Found,
    check_limits,
    detection_schema,
    overlay_png,
    per_object,
    pose_instance,
    region_in_image,
)
from service.settings import Settings
from tests.onnx_fixture import FIXTURE_R_m2c, FIXTURE_t_m2c, fixture_metadata


def pose(t_mm: tuple[float, float, float] = (0.0, 0.0, 700.0)) -> est.PoseResult:
    return est.PoseResult(
        R_m2c=FIXTURE_R_m2c,
        t_m2c=np.asarray(t_mm, dtype=np.float64),
        corners_2d=np.arange(16, dtype=np.float64).reshape(8, 2),
        score=0.75,
        inliers=7,
        region=est.Region(1, 2, 160, 160),
    )


def served(name: str) -> Any:
    """A stand-in for ServedModel: what the result functions read of it."""
    return SimpleNamespace(name=name, model=SimpleNamespace(meta=fixture_metadata(name)))


def test_pose_instance_carries_the_pose() -> None:
    inst = pose_instance("ape", pose())
    assert inst.object == "ape"
    np.testing.assert_allclose(inst.R, FIXTURE_R_m2c)
    np.testing.assert_allclose(inst.quaternion_wxyz, R_to_quat_wxyz(FIXTURE_R_m2c))
    assert inst.t_mm == [0.0, 0.0, 700.0]
    assert inst.corners_2d[7] == [14.0, 15.0]
    assert (inst.region, inst.inliers, inst.score) == (schemas.Region(x=1, y=2, w=160, h=160), 7, 0.75)


def test_detection_schema() -> None:
    d = detection_schema("can", est.Detection(region=est.Region(0, 0, 160, 160), centre_xy=(80.5, 79.0), score=1.3))
    assert (d.object, d.centre_xy, d.score, d.region.w) == ("can", [80.5, 79.0], 1.3, 160)


def test_region_must_overlap_the_image_by_a_cell() -> None:
    r = region_in_image(schemas.Region(x=-10, y=-10, w=20, h=20), 100, 50, 4)
    assert r == est.Region(-10, -10, 20, 20)
    assert region_in_image(None, 100, 50, 4) is None
    for bad in (schemas.Region(x=97, y=0, w=50, h=50), schemas.Region(x=0, y=-10, w=10, h=12)):
        with pytest.raises(InvalidFieldError):
            region_in_image(bad, 100, 50, 4)


def test_check_limits() -> None:
    s = Settings(default_num_patches=8, max_num_patches=10, max_instances_limit=2)
    check_limits(schemas.PoseOptions(num_patches=10, max_instances=2), s)
    with pytest.raises(InvalidFieldError, match="num_patches"):
        check_limits(schemas.PoseOptions(num_patches=11), s)
    with pytest.raises(InvalidFieldError, match="max_instances"):
        check_limits(schemas.PoseOptions(max_instances=3), s)


def test_per_object_runs_concurrently_and_keeps_the_order() -> None:
    models = [served(n) for n in ("a", "b", "c")]
    barrier = threading.Barrier(3, timeout=30)

    def run(m: Any) -> str:
        barrier.wait()  # only passes if all three run at the same time
        return cast(str, m.name)

    assert anyio.run(per_object, models, run) == ["a", "b", "c"]


def test_per_object_raises_the_failure_itself() -> None:
    def run(m: Any) -> str:
        if m.name == "b":
            raise OverloadedError("busy", retry_after_s=1)
        return cast(str, m.name)

    with pytest.raises(OverloadedError):
        anyio.run(per_object, [served("a"), served("b")], run)


def test_overlay_draws_the_projected_box_and_skips_boxes_behind_the_camera() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    meta = fixture_metadata("ape")
    m = served("ape")
    found = [Found(m, pose(tuple(FIXTURE_t_m2c)), meta.camera.K())]
    drawn = cv2.imdecode(np.frombuffer(overlay_png(image, found, ["ape"]), np.uint8), cv2.IMREAD_COLOR)
    assert drawn.shape == image.shape
    ys, xs = np.nonzero(drawn.max(axis=2))
    # the box of ~100 x 70 x 45 mm at 700 mm sits around the principal point (325, 242)
    assert abs(np.median(xs) - meta.camera.cx) < 60
    assert abs(np.median(ys) - meta.camera.cy) < 60
    behind = [Found(m, pose((0.0, 0.0, -700.0)), meta.camera.K())]
    blank = cv2.imdecode(np.frombuffer(overlay_png(image, behind, ["ape"]), np.uint8), cv2.IMREAD_COLOR)
    assert blank.max() == 0
