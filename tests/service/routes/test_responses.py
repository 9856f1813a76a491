"""service.routes.responses: the engine's answers as API schemas."""

from __future__ import annotations

import numpy as np

from service import schemas
from service.engine import Answer, Found
from service.geometry import R_to_quat_wxyz
from service.pipeline.timing import Timings
from service.pipeline.types import Detection, PoseResult, Region
from service.routes.responses import (
    detect_response,
    detection_schema,
    pose_instance,
    pose_response,
    region_schema,
    timings_schema,
)
from tests.onnx_fixture import FIXTURE_R_m2c, fixture_metadata


def pose(score: float = 0.75, **flags: bool) -> PoseResult:
    return PoseResult(
        R_m2c=FIXTURE_R_m2c,
        t_m2c=np.array([0.0, 0.0, 700.0]),
        corners_2d=np.arange(16, dtype=np.float64).reshape(8, 2),
        score=score,
        inliers=7,
        region=Region(1, 2, 160, 160),
        **flags,
    )


def answer(poses: list[Found], detections: list[tuple[str, Detection]]) -> Answer:
    timings = Timings(detect_ms=1.0, infer_ms=2.0, accumulate_ms=3.0, pnp_ms=4.0, refine_ms=5.0)
    return Answer(np.zeros((48, 64, 3), np.uint8), poses, detections, timings, 0.5, 20.0, ["ape", "can"])


def test_pose_instance_carries_the_pose() -> None:
    inst = pose_instance("ape", pose())
    assert inst.object == "ape"
    np.testing.assert_allclose(inst.R, FIXTURE_R_m2c)
    np.testing.assert_allclose(inst.quaternion_wxyz, R_to_quat_wxyz(FIXTURE_R_m2c))
    assert inst.t_mm == [0.0, 0.0, 700.0]
    assert inst.corners_2d[7] == [14.0, 15.0]
    assert (inst.region, inst.inliers, inst.score) == (schemas.Region(x=1, y=2, w=160, h=160), 7, 0.75)
    assert (inst.rescaled, inst.refined) == (False, False)
    both = pose_instance("ape", pose(rescaled=True, refined=True))
    assert (both.rescaled, both.refined) == (True, True)


def test_detection_schema() -> None:
    d = detection_schema("can", Detection(region=Region(0, 0, 160, 160), centre_xy=(80.5, 79.0), score=1.3))
    assert (d.object, d.centre_xy, d.score, d.region.w) == ("can", [80.5, 79.0], 1.3, 160)
    assert region_schema(Region(-3, 4, 5, 6)) == schemas.Region(x=-3, y=4, w=5, h=6)


def test_timings_are_the_stages_with_the_decoding_and_the_whole_call() -> None:
    t = timings_schema(answer([], []))
    assert t == schemas.Timings(
        decode_ms=0.5, detect_ms=1.0, infer_ms=2.0, accumulate_ms=3.0, pnp_ms=4.0, refine_ms=5.0, total_ms=20.0
    )


def test_pose_and_detect_responses_keep_the_answers_order_and_the_image_size() -> None:
    meta = fixture_metadata("ape")
    found = [Found(n, pose(s), meta.camera.K(), meta.corners_3d()) for n, s in (("can", 0.9), ("ape", 0.4))]
    res = pose_response(answer(found, []))
    assert (res.image_width, res.image_height) == (64, 48)
    assert [(i.object, i.score) for i in res.instances] == [("can", 0.9), ("ape", 0.4)]
    assert res.timings_ms.total_ms == 20.0
    dets = [
        ("ape", Detection(Region(0, 0, 16, 16), (8.0, 8.0), 2.0)),
        ("can", Detection(Region(4, 4, 16, 16), (12.0, 12.0), 1.5)),
    ]
    d = detect_response(answer([], dets))
    assert (d.image_width, d.image_height) == (64, 48)
    assert [(x.object, x.score, x.centre_xy) for x in d.detections] == [
        ("ape", 2.0, [8.0, 8.0]),
        ("can", 1.5, [12.0, 12.0]),
    ]
    assert d.timings_ms.detect_ms == 1.0
