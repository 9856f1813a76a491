"""``POST /pose`` and ``POST /detect`` through the ASGI app: results, overlay, every error status."""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.typing import NDArray

from service.schemas import DetectResponse, PoseResponse
from tests.onnx_fixture import SMALL_CAMERA, FIXTURE_t_m2c
from tests.service.conftest import SQUARE, jpeg_bytes, png_bytes, synthetic_image

REGION = {"x": 100, "y": 60, "w": 120, "h": 120}


def post_pose(client: TestClient, data: bytes, params: dict[str, str] | None = None, **fields: Any) -> Any:
    form = {k: (json.dumps(v) if isinstance(v, dict) else str(v)) for k, v in fields.items()}
    return client.post("/pose", files={"image": ("x.png", data, "image/png")}, data=form, params=params)


def assert_error(response: Any, status: int, code: str) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/json")
    body: dict[str, Any] = response.json()
    assert body["code"] == code
    assert isinstance(body["error"], str)
    assert body["error"]
    return body


def test_pose_multipart_finds_the_object_at_the_fixture_depth(client: TestClient, image_png: bytes) -> None:
    r = post_pose(client, image_png, objects="ape", region=REGION, seed=3)
    assert r.status_code == 200, r.text
    res = PoseResponse.model_validate(r.json())
    assert (res.image_width, res.image_height) == (320, 240)
    assert len(res.instances) == 1
    inst = res.instances[0]
    assert inst.object == "ape"
    assert inst.region.model_dump() == REGION
    R = np.asarray(inst.R)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    # the fixture network votes for the box as seen at 700 mm with the model's (LineMOD) camera
    assert abs(inst.t_mm[2] - FIXTURE_t_m2c[2]) < 0.1 * FIXTURE_t_m2c[2]
    assert np.linalg.norm(inst.quaternion_wxyz) == pytest.approx(1.0)
    assert inst.quaternion_wxyz[0] >= 0
    assert 0 < inst.inliers <= 8
    assert 0.0 <= inst.score <= 1.0
    t = res.timings_ms
    assert t.total_ms >= t.decode_ms >= 0
    assert t.infer_ms > 0
    assert t.detect_ms == 0


def test_base64_json_body_gives_the_same_answer_as_multipart(client: TestClient, image_png: bytes) -> None:
    multipart = post_pose(client, image_png, objects="ape", region=REGION, seed=5, num_patches=32).json()
    body = {
        "image_base64": base64.b64encode(image_png).decode(),
        "objects": ["ape"],
        "region": REGION,
        "seed": 5,
        "num_patches": 32,
    }
    r = client.post("/pose", json=body)
    assert r.status_code == 200, r.text
    as_json = r.json()
    assert [i["object"] for i in as_json["instances"]] == ["ape"]
    np.testing.assert_allclose(as_json["instances"][0]["R"], multipart["instances"][0]["R"], atol=1e-9)
    np.testing.assert_allclose(as_json["instances"][0]["t_mm"], multipart["instances"][0]["t_mm"], atol=1e-6)
    data_url = {**body, "image_base64": "data:image/png;base64," + body["image_base64"]}
    assert client.post("/pose", json=data_url).json()["instances"][0]["t_mm"] == as_json["instances"][0]["t_mm"]


def test_same_seed_same_pose_other_seed_other_sampling(client: TestClient, image_png: bytes) -> None:
    a = post_pose(client, image_png, objects="ape", region=REGION, seed=11, num_patches=16).json()
    b = post_pose(client, image_png, objects="ape", region=REGION, seed=11, num_patches=16).json()
    c = post_pose(client, image_png, objects="ape", region=REGION, seed=12, num_patches=16).json()
    assert a["instances"] == b["instances"]
    assert a["instances"][0]["corners_2d"] != c["instances"][0]["corners_2d"]


def test_the_same_scene_through_twice_the_focal_length_gives_the_same_pose_in_the_callers_pixels(
    client: TestClient, image_png: bytes
) -> None:
    """The frame enlarged 2x is the scene through a camera of twice the focal length (``K' = S K``): the service
    sees it in the model's camera, so the pose is the native one and the corners and region come back in the
    enlarged frame's pixels. Without the camera such a frame is refused (it is not the training camera's)."""
    cam = SMALL_CAMERA
    native = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy}
    big = png_bytes(cv2.resize(synthetic_image(), (640, 480), interpolation=cv2.INTER_LINEAR))
    doubled = {"fx": 2 * cam.fx, "fy": 2 * cam.fy, "cx": 2 * cam.cx + 0.5, "cy": 2 * cam.cy + 0.5}
    region2 = {k: 2 * v for k, v in REGION.items()}
    a = post_pose(client, image_png, objects="ape", region=REGION, seed=1, camera=native).json()["instances"][0]
    r = post_pose(client, big, objects="ape", region=region2, seed=1, camera=doubled)
    assert r.status_code == 200, r.text
    b = r.json()["instances"][0]
    default = post_pose(client, image_png, objects="ape", region=REGION, seed=1).json()["instances"][0]
    assert default["t_mm"] == pytest.approx(a["t_mm"])  # no camera: the model's, for an image of its size
    assert np.linalg.norm(np.subtract(b["t_mm"], a["t_mm"])) < 0.01 * np.linalg.norm(a["t_mm"])
    np.testing.assert_allclose(b["corners_2d"], 2 * np.asarray(a["corners_2d"]) + 0.5, atol=2.0)
    assert b["region"] == region2
    assert_error(post_pose(client, big, objects="ape", region=region2, seed=1), 422, "invalid_field")


def test_pose_with_detection_on_every_model(client: TestClient, image_png: bytes) -> None:
    r = post_pose(client, image_png, seed=0)
    assert r.status_code == 200, r.text
    res = PoseResponse.model_validate(r.json())
    assert sorted(i.object for i in res.instances) == ["ape", "can"]
    x, y, w, h = SQUARE
    for inst in res.instances:
        cx, cy = inst.region.x + inst.region.w / 2, inst.region.y + inst.region.h / 2
        assert abs(cx - (x + w / 2)) < w
        assert abs(cy - (y + h / 2)) < h
    assert res.timings_ms.detect_ms > 0
    assert [i.score for i in res.instances] == sorted((i.score for i in res.instances), reverse=True)


def test_jpeg_upload(client: TestClient, image: NDArray[np.uint8]) -> None:
    r = client.post(
        "/pose",
        files={"image": ("x.jpg", jpeg_bytes(image), "image/jpeg")},
        data={"objects": "can", "region": json.dumps(REGION), "seed": "0"},
    )
    assert r.status_code == 200, r.text
    assert [i["object"] for i in r.json()["instances"]] == ["can"]


def test_nothing_found_is_an_empty_list(client: TestClient) -> None:
    black = png_bytes(np.zeros((240, 320, 3), np.uint8))
    r = post_pose(client, black)
    assert r.status_code == 200, r.text
    assert r.json()["instances"] == []
    d = client.post("/detect", files={"image": ("x.png", black, "image/png")})
    assert d.status_code == 200
    assert d.json()["detections"] == []


def test_detect_finds_the_square(client: TestClient, image_png: bytes) -> None:
    r = client.post("/detect", files={"image": ("x.png", image_png, "image/png")}, data={"objects": "ape"})
    assert r.status_code == 200, r.text
    res = DetectResponse.model_validate(r.json())
    assert [d.object for d in res.detections] == ["ape"]
    det = res.detections[0]
    x, y, w, h = SQUARE
    assert x <= det.centre_xy[0] <= x + w
    assert y <= det.centre_xy[1] <= y + h
    assert det.region.w == det.region.h == 160  # the model's region_size_px
    assert res.timings_ms.infer_ms > 0


def test_detect_through_twice_the_focal_length_finds_the_square_in_the_callers_pixels(
    client: TestClient, image_png: bytes
) -> None:
    """The enlarged frame of the test above, detected in the model's camera: centre and region come back in the
    enlarged frame's pixels (twice the native ones); without the camera such a frame is refused."""
    cam = SMALL_CAMERA
    big = png_bytes(cv2.resize(synthetic_image(), (640, 480), interpolation=cv2.INTER_LINEAR))
    doubled = json.dumps({"fx": 2 * cam.fx, "fy": 2 * cam.fy, "cx": 2 * cam.cx + 0.5, "cy": 2 * cam.cy + 0.5})
    native = client.post("/detect", files={"image": ("x.png", image_png, "image/png")}, data={"objects": "ape"})
    files = {"image": ("x.png", big, "image/png")}
    r = client.post("/detect", files=files, data={"objects": "ape", "camera": doubled})
    assert r.status_code == 200, r.text
    (a,), (b,) = (DetectResponse.model_validate(x.json()).detections for x in (native, r))
    np.testing.assert_allclose(b.centre_xy, 2 * np.asarray(a.centre_xy) + 0.5, atol=1.0)
    assert abs(b.region.w - 2 * a.region.w) <= 2
    assert abs(b.region.x - (2 * a.region.x + 0.5)) <= 2
    assert_error(client.post("/detect", files=files, data={"objects": "ape"}), 422, "invalid_field")


def test_overlay_is_a_png_of_the_input_with_boxes(
    client: TestClient, image_png: bytes, image: NDArray[np.uint8]
) -> None:
    r = post_pose(client, image_png, params={"overlay": "true"}, objects="ape", region=REGION, seed=0)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/png"
    drawn = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert drawn.shape == image.shape
    changed = np.any(drawn != image, axis=2)
    assert changed.sum() > 100  # edges of a box (and its label) were drawn
    green = (drawn[:, :, 1] > 200) & (drawn[:, :, 0] < 80) & (drawn[:, :, 2] < 80)
    assert green.sum() > 50  # in the first object's palette colour


# ---- errors -----------------------------------------------------------------------------------------


def test_not_an_image_is_400(client: TestClient) -> None:
    assert_error(post_pose(client, b"this is text"), 400, "not_an_image")


def test_truncated_png_is_400(client: TestClient, image_png: bytes) -> None:
    assert_error(post_pose(client, image_png[: len(image_png) // 2]), 400, "truncated_image")


def test_empty_image_is_400(client: TestClient) -> None:
    assert_error(post_pose(client, b""), 400, "empty_image")


def test_gif_is_415(client: TestClient) -> None:
    assert_error(post_pose(client, b"GIF89a" + b"\x00" * 32), 415, "unsupported_media_type")


def test_plain_text_body_is_415(client: TestClient) -> None:
    r = client.post("/pose", content=b"hello", headers={"content-type": "text/plain"})
    assert_error(r, 415, "unsupported_media_type")


def test_malformed_multipart_is_400(client: TestClient) -> None:
    r = client.post("/pose", content=b"--x\r\nnope", headers={"content-type": "multipart/form-data"})
    assert_error(r, 400, "bad_input")


def test_unknown_object_is_404(client: TestClient, image_png: bytes) -> None:
    body = assert_error(post_pose(client, image_png, objects="ape,duck"), 404, "unknown_object")
    assert body["unknown"] == ["duck"]
    assert body["known"] == ["ape", "can"]


@pytest.mark.parametrize(
    ("fields", "field"),
    [
        ({"camera": "{not json"}, "camera"),
        ({"camera": json.dumps({"fx": 500, "fy": 500, "cx": 1})}, "camera.cy"),
        ({"camera": json.dumps({"fx": -1, "fy": 500, "cx": 1, "cy": 1})}, "camera.fx"),
        ({"region": json.dumps({"x": 0, "y": 0, "w": 0, "h": 10})}, "region.w"),
        ({"region": "[1, 2, 3, 4]"}, "region"),
        ({"num_patches": "many"}, "num_patches"),
        ({"num_patches": "0"}, "num_patches"),
        ({"seed": "-1"}, "seed"),
        ({"max_instances": "1.5"}, "max_instances"),
        ({"colour": "red"}, None),
    ],
)
def test_wrong_fields_are_422(client: TestClient, image_png: bytes, fields: dict[str, str], field: str | None) -> None:
    r = client.post("/pose", files={"image": ("x.png", image_png, "image/png")}, data=fields)
    body = assert_error(r, 422, "invalid_field")
    reported = [body.get("field")] + [p["field"] for p in body.get("problems", [])]
    assert field in reported


def test_limits_are_422(client: TestClient, image_png: bytes) -> None:
    assert_error(post_pose(client, image_png, num_patches=100_000), 422, "invalid_field")
    assert_error(post_pose(client, image_png, max_instances=1000), 422, "invalid_field")


def test_region_outside_the_image_is_422(client: TestClient, image_png: bytes) -> None:
    body = assert_error(post_pose(client, image_png, region={"x": 400, "y": 0, "w": 50, "h": 50}), 422, "invalid_field")
    assert body["field"] == "region"


def test_missing_image_is_422(client: TestClient) -> None:
    r = client.post("/pose", data={"objects": "ape"}, files={"other": ("x.png", b"123", "image/png")})
    assert_error(r, 422, "invalid_field")
    r = client.post("/pose", data={"image": "not a file"}, files={"x": ("x", b"", "text/plain")})
    assert_error(r, 422, "invalid_field")


@pytest.mark.parametrize(
    "body",
    [
        {"objects": ["ape"]},
        {"image_base64": "!!!not base64!!!"},
        {"image_base64": "aGVsbG8=", "num_patches": "x"},
        {"image_base64": "aGVsbG8=", "unexpected": 1},
    ],
)
def test_bad_json_bodies_are_422(client: TestClient, body: dict[str, Any]) -> None:
    assert_error(client.post("/pose", json=body), 422, "invalid_field")


def test_malformed_json_is_422(client: TestClient) -> None:
    r = client.post("/pose", content=b"{", headers={"content-type": "application/json"})
    assert_error(r, 422, "invalid_field")


def test_base64_of_text_is_400(client: TestClient) -> None:
    assert_error(client.post("/pose", json={"image_base64": "aGVsbG8="}), 400, "not_an_image")


def test_detect_rejects_pose_only_fields(client: TestClient, image_png: bytes) -> None:
    r = client.post("/detect", files={"image": ("x.png", image_png, "image/png")}, data={"seed": "1"})
    assert_error(r, 422, "invalid_field")


def test_too_large_image_is_413(models_dir: Path, image_png: bytes) -> None:
    from service.app import create_app
    from tests.service.conftest import make_settings, registry

    app = create_app(make_settings(models_dir, max_image_bytes=len(image_png) - 1))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(60)
        body = assert_error(post_pose(c, image_png), 413, "too_large")
        assert body["max_bytes"] == len(image_png) - 1
        huge = {"image_base64": base64.b64encode(b"\x89PNG" + b"\x00" * 4 * len(image_png)).decode()}
        assert_error(c.post("/pose", json=huge), 413, "too_large")


def test_too_many_pixels_is_413(models_dir: Path, image_png: bytes) -> None:
    from service.app import create_app
    from tests.service.conftest import make_settings, registry

    app = create_app(make_settings(models_dir, max_image_pixels=320 * 240 - 1))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(60)
        assert_error(post_pose(c, image_png), 413, "too_large")


def test_unknown_path_and_method_are_json_errors(client: TestClient) -> None:
    assert_error(client.get("/nope"), 404, "not_found")
    assert_error(client.get("/pose"), 405, "method_not_allowed")


def test_bad_input_never_counts_as_a_server_error(client: TestClient) -> None:
    text = client.get("/metrics").text
    assert 'status="500"' not in text
    assert 'patchpose_request_failures_total{code="not_an_image",endpoint="/pose"}' in text
