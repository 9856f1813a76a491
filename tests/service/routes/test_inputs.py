"""service.routes.inputs: multipart text fields -> validated options -> the engine's query, within the limits."""

from __future__ import annotations

import numpy as np
import pytest

from service.engine import PoseQuery
from service.errors import InvalidFieldError
from service.geometry import K_from_intrinsics
from service.pipeline.types import Region as PipelineRegion
from service.routes.inputs import options_from_form, pose_query, reject_pose_only
from service.schemas import Camera, PoseOptions, Region
from service.settings import Settings


def test_fields_are_parsed() -> None:
    opts = options_from_form(
        {
            "objects": " ape, can ,,",
            "camera": '{"fx": 500, "fy": 501, "cx": 320, "cy": 240}',
            "region": '{"x": 1, "y": 2, "w": 30, "h": 40}',
            "num_patches": "32",
            "seed": "9",
            "max_instances": "2",
        }
    )
    assert opts.objects == ["ape", "can"]
    assert opts.camera == Camera(fx=500, fy=501, cx=320, cy=240)
    assert opts.region == Region(x=1, y=2, w=30, h=40)
    assert (opts.num_patches, opts.seed, opts.max_instances) == (32, 9, 2)


def test_blank_fields_are_absent() -> None:
    opts = options_from_form({"objects": "", "seed": " "})
    assert opts.objects is None
    assert opts.seed is None


@pytest.mark.parametrize(
    "fields",
    [{"camera": "{"}, {"region": "x"}, {"num_patches": "1e3"}, {"unknown": "1"}, {"camera": '{"fx": 1}'}],
)
def test_bad_fields_are_invalid(fields: dict[str, str]) -> None:
    with pytest.raises(InvalidFieldError):
        options_from_form(fields)


def test_pose_query_checks_the_limits() -> None:
    s = Settings(default_num_patches=8, max_num_patches=10, max_instances_limit=2)
    pose_query(PoseOptions(num_patches=10, max_instances=2), s)
    with pytest.raises(InvalidFieldError, match="num_patches must be at most 10"):
        pose_query(PoseOptions(num_patches=11), s)
    with pytest.raises(InvalidFieldError, match="max_instances must be at most 2"):
        pose_query(PoseOptions(max_instances=3), s)


def test_pose_query_is_the_engines_query_of_the_options() -> None:
    s = Settings()
    assert pose_query(PoseOptions(), s) == PoseQuery()
    q = pose_query(
        PoseOptions(
            objects=["ape"],
            camera=Camera(fx=500, fy=501, cx=320, cy=240),
            region=Region(x=-10, y=-10, w=20, h=20),
            num_patches=32,
            seed=9,
            max_instances=2,
        ),
        s,
    )
    assert q.objects == ["ape"]
    assert q.K is not None
    np.testing.assert_array_equal(q.K, K_from_intrinsics(500, 501, 320, 240))
    assert q.region == PipelineRegion(-10, -10, 20, 20)  # as given: the engine checks it against the image
    assert (q.num_patches, q.seed, q.max_instances) == (32, 9, 2)
    assert pose_query(PoseOptions(seed=1), s).region is None


def test_detect_refuses_the_options_only_pose_takes() -> None:
    reject_pose_only(PoseOptions(objects=["ape"], max_instances=2))
    for given in ({"seed": 1}, {"num_patches": 4}, {"region": Region(x=0, y=0, w=1, h=1)}):
        with pytest.raises(InvalidFieldError, match="/detect does not take"):
            reject_pose_only(PoseOptions(**given))  # type: ignore[arg-type]
