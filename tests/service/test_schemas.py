"""service.schemas: the API's request and response models validate what they document."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from service.schemas import Camera, PoseInstance, PoseJSONRequest, PoseOptions, PoseResponse, Region, Timings


def instance(**overrides: object) -> dict[str, object]:
    fields: dict[str, object] = {
        "object": "ape",
        "score": 0.8,
        "R": np.eye(3).tolist(),
        "t_mm": [1.0, 2.0, 700.0],
        "quaternion_wxyz": [1.0, 0.0, 0.0, 0.0],
        "corners_2d": [[float(i), float(i)] for i in range(8)],
        "region": {"x": 0, "y": 0, "w": 160, "h": 160},
        "inliers": 8,
    }
    fields.update(overrides)
    return fields


def test_pose_response_json_round_trip() -> None:
    res = PoseResponse(image_width=640, image_height=480, instances=[PoseInstance(**instance())], timings_ms=Timings())
    assert PoseResponse.model_validate_json(res.model_dump_json()) == res


@pytest.mark.parametrize(
    "bad",
    [
        {"R": [[1, 0, 0], [0, 1, 0]]},
        {"t_mm": [1, 2]},
        {"quaternion_wxyz": [1, 0, 0]},
        {"corners_2d": [[0, 0]] * 7},
        {"corners_2d": [[0, 0, 0]] * 8},
        {"inliers": 9},
    ],
)
def test_instance_shapes_are_enforced(bad: dict[str, object]) -> None:
    with pytest.raises(ValidationError):
        PoseInstance(**instance(**bad))


def test_camera_and_region_validation() -> None:
    assert Camera(fx=1, fy=2, cx=3, cy=4).fy == 2
    for bad in (
        {"fx": 0, "fy": 1, "cx": 0, "cy": 0},
        {"fx": 1, "fy": 1, "cx": 0},
        {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "k4": 0},  # only OpenCV's k1, k2, p1, p2, k3
        {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "k1": float("nan")},
        {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "p2": 1e4},
    ):
        with pytest.raises(ValidationError):
            Camera.model_validate(bad)
    distorted = Camera.model_validate({"fx": 1, "fy": 1, "cx": 0, "cy": 0, "k1": -0.2, "p1": 1e-3})
    assert (distorted.k1, distorted.k2, distorted.p1, distorted.p2, distorted.k3) == (-0.2, 0.0, 1e-3, 0.0, 0.0)
    assert Region(x=-5, y=-5, w=10, h=10).x == -5
    with pytest.raises(ValidationError):
        Region(x=0, y=0, w=0, h=1)


def test_options_and_json_request() -> None:
    opts = PoseOptions.model_validate({"objects": ["ape"], "num_patches": "32", "seed": 0})
    assert (opts.num_patches, opts.seed) == (32, 0)
    with pytest.raises(ValidationError):
        PoseOptions.model_validate({"seed": -1})
    with pytest.raises(ValidationError):
        PoseOptions.model_validate({"typo": 1})
    req = PoseJSONRequest.model_validate({"image_base64": "aGk=", "region": {"x": 1, "y": 2, "w": 3, "h": 4}})
    assert req.region == Region(x=1, y=2, w=3, h=4)
    with pytest.raises(ValidationError):
        PoseJSONRequest.model_validate({"objects": ["ape"]})
