"""Every input validated, through the ASGI app: the inputs that answered 500 before (one regression test each),
numbers finite and in range, integers strict, JSON nesting bounded, the deadline header, the cost of one request."""

from __future__ import annotations

import base64
import json
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

REGION = '{"x": 100, "y": 60, "w": 120, "h": 120}'
CAMERA = {"fx": 500.0, "fy": 500.0, "cx": 160.0, "cy": 120.0}


def form(client: TestClient, image_png: bytes, path: str = "/pose", **fields: str) -> Any:
    return client.post(path, files={"image": ("x.png", image_png, "image/png")}, data=fields)


def as_json(client: TestClient, image_png: bytes, **fields: Any) -> Any:
    return client.post("/pose", json={"image_base64": base64.b64encode(image_png).decode(), **fields})


def invalid(r: Any, field: str) -> None:
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == "invalid_field"
    named = {body.get("field")} | {p["field"].split(".")[0] for p in body.get("problems", [])}
    assert field in named, body


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("camera", "[" * 5000 + "]" * 5000),  # was a RecursionError: 500
        ("region", '{"x":' * 3000 + "1" + "}" * 3000),  # the same in the region
        ("camera", '{"fx": [[[1]]], "fy": 1, "cx": 1, "cy": 1}'),  # nested but shallow: a type error
    ],
)
def test_deeply_nested_json_in_a_multipart_field_is_refused(
    client: TestClient, image_png: bytes, field: str, value: str
) -> None:
    invalid(form(client, image_png, objects="ape", **{field: value}), field)


@pytest.mark.parametrize("objects", [",", " , ", ",,,"])
def test_objects_naming_no_object_is_refused(client: TestClient, image_png: bytes, objects: str) -> None:
    invalid(form(client, image_png, objects=objects), "objects")  # was max() of an empty list: 500


def test_an_empty_objects_list_in_json_is_refused(client: TestClient, image_png: bytes) -> None:
    invalid(as_json(client, image_png, objects=[]), "objects")  # was max() of an empty list: 500


@pytest.mark.parametrize(
    "camera",
    [
        '{"fx": Infinity, "fy": 500, "cx": 160, "cy": 120}',
        '{"fx": 500, "fy": 500, "cx": NaN, "cy": 120}',
        '{"fx": 1e308, "fy": 500, "cx": 160, "cy": 120}',
        '{"fx": 1e999, "fy": 500, "cx": 160, "cy": 120}',
        '{"fx": -Infinity, "fy": 500, "cx": 160, "cy": 120}',
        '{"fx": 0.5, "fy": 500, "cx": 160, "cy": 120}',
        '{"fx": true, "fy": 500, "cx": 160, "cy": 120}',
        '{"fx": "500", "fy": 500, "cx": 160, "cy": 120}',
    ],
)
def test_camera_numbers_are_finite_in_range_and_numbers(client: TestClient, image_png: bytes, camera: str) -> None:
    invalid(form(client, image_png, objects="ape", camera=camera), "camera")


@pytest.mark.parametrize(
    ("camera", "field"),
    [
        ('{"fx": 500, "fy": 500, "cx": 160, "cy": 120, "k1": 1e999}', "camera.k1"),
        ('{"fx": 500, "fy": 500, "cx": 160, "cy": 120, "p1": "0.1"}', "camera.p1"),
        ('{"fx": 500, "fy": 500, "cx": 160, "cy": 120, "k3": 1e9}', "camera.k3"),
        ('{"fx": 500, "fy": 500, "cx": 160, "cy": 120, "k4": 0.1}', "camera.k4"),
        ('{"fx": 500, "fy": 500, "cx": 961, "cy": 120}', "camera.cx"),  # more than the image's width off it
        ('{"fx": 500, "fy": 500, "cx": 160, "cy": -240.5}', "camera.cy"),
        ('{"fx": 1, "fy": 1, "cx": 160, "cy": 120}', "camera.fx"),  # a view of 330 000 x 250 000 px: refused
    ],
)
def test_distortion_and_a_principal_point_far_off_the_image_are_422_naming_the_field(
    client: TestClient, image_png: bytes, camera: str, field: str
) -> None:
    r = form(client, image_png, objects="ape", camera=camera)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == "invalid_field"
    assert field in {body.get("field")} | {p["field"] for p in body.get("problems", [])}, body
    edge = '{"fx": 500, "fy": 500, "cx": 640, "cy": -240, "k1": -0.2, "p2": 0.001}'  # within one image size
    assert form(client, image_png, objects="ape", camera=edge, region=REGION).status_code == 200


def test_a_region_too_small_in_the_models_camera_is_422(client: TestClient, image_png: bytes) -> None:
    """A focal length 20x the model's shrinks a 40 px region to 2 px in the model's camera: refused, not a 500."""
    camera = json.dumps({"fx": 20 * 572.4, "fy": 20 * 573.6, "cx": 160, "cy": 120})
    r = form(client, image_png, objects="ape", camera=camera, region='{"x": 140, "y": 100, "w": 40, "h": 40}')
    invalid(r, "region")
    assert "model 'ape'" in r.json()["error"]


def test_an_image_of_another_size_than_the_training_camera_needs_a_camera(client: TestClient) -> None:
    """The default camera applies only to an image of its size: anything else is a 422 that says what to send."""
    ok, buf = cv2.imencode(".png", np.zeros((480, 640, 3), np.uint8))
    assert ok
    r = form(client, buf.tobytes(), objects="ape", region=REGION)
    invalid(r, "camera")
    assert "640x480" in r.json()["error"]
    assert "send camera" in r.json()["error"]
    camera = json.dumps({"fx": 572.4, "fy": 573.6, "cx": 319.5, "cy": 239.5})
    assert form(client, buf.tobytes(), objects="ape", region=REGION, camera=camera).status_code == 200


@pytest.mark.parametrize(
    "camera",
    [
        {"fx": float("inf"), "fy": 500, "cx": 160, "cy": 120},
        {"fx": 1e308, "fy": 500, "cx": 160, "cy": 120},
        {"fx": True, "fy": 500, "cx": 160, "cy": 120},
    ],
)
def test_camera_numbers_in_json_too(client: TestClient, image_png: bytes, camera: dict[str, Any]) -> None:
    body = {"image_base64": base64.b64encode(image_png).decode(), "camera": camera}
    r = client.post("/pose", content=json.dumps(body, allow_nan=True), headers={"Content-Type": "application/json"})
    invalid(r, "camera")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("seed", "true"),
        ("num_patches", "2.0"),
        ("num_patches", "1e3"),
        ("max_instances", "0x10"),
        ("seed", "-1"),
        ("seed", str(2**63)),
        ("region", '{"x": 0, "y": 0, "w": true, "h": 10}'),
        ("region", '{"x": 1' + "0" * 5000 + ', "y": 0, "w": 10, "h": 10}'),
        ("region", '{"x": 0.5, "y": 0, "w": 10, "h": 10}'),
        ("region", '{"x": 0, "y": 0, "w": 10000000, "h": 10}'),
        ("region", "[1, 2, 3, 4]"),
    ],
)
def test_integers_are_strict_in_form_fields(client: TestClient, image_png: bytes, field: str, value: str) -> None:
    invalid(form(client, image_png, objects="ape", **{field: value}), field)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("seed", True),
        ("num_patches", 2.0),
        ("max_instances", False),
        ("region", {"x": 0, "y": 0, "w": True, "h": 10}),
        ("objects", "ape"),
        ("objects", ["a" * 65]),
        ("objects", ["ape"] * 33),
        ("camera", {"fx": [[[[[[[[[[1]]]]]]]]]]}),
    ],
)
def test_booleans_are_not_numbers_in_json(client: TestClient, image_png: bytes, field: str, value: Any) -> None:
    invalid(as_json(client, image_png, **{field: value}), field)


def test_valid_inputs_still_pass(client: TestClient, image_png: bytes) -> None:
    r = form(client, image_png, objects=" ape ,", camera=json.dumps(CAMERA), region=REGION, seed="3", num_patches="16")
    assert r.status_code == 200, r.text
    j = as_json(client, image_png, objects=["ape"], camera={"fx": 500, "fy": 500, "cx": 160, "cy": 120}, seed=3)
    assert j.status_code == 200, j.text
    assert j.json()["timings_ms"]["queue_ms"] >= 0.0


@pytest.mark.parametrize("value", ["abc", "0", "-1", "1e3", "NaN", "", "inf"])
def test_the_deadline_header_is_a_positive_number_of_seconds(client: TestClient, image_png: bytes, value: str) -> None:
    r = client.post(
        "/pose", files={"image": ("x.png", image_png)}, data={"objects": "ape"}, headers={"X-Request-Timeout": value}
    )
    invalid(r, "X-Request-Timeout")


def test_a_deadline_too_short_for_the_work_is_refused_not_failed(client: TestClient, image_png: bytes) -> None:
    files, tiny = {"image": ("x.png", image_png)}, {"X-Request-Timeout": "0.000001"}
    r = client.post("/pose", files=files, data={"objects": "ape"}, headers=tiny)
    assert r.status_code in (408, 503), r.text
    assert r.json()["code"] in ("request_timeout", "deadline_exceeded", "overloaded")
    ok = client.post(
        "/pose", files={"image": ("x.png", image_png)}, data={"objects": "ape"}, headers={"X-Request-Timeout": "60"}
    )
    assert ok.status_code == 200


def test_a_huge_frame_is_refused_for_detection_but_served_with_a_region(client: TestClient) -> None:
    """A black 4096 x 4096 PNG cost ~43 s of detection per object; now 413 ``too_costly`` before any decoding."""
    ok, buf = cv2.imencode(".png", np.zeros((4096, 4096, 3), np.uint8))
    assert ok
    big = buf.tobytes()
    camera = json.dumps({"fx": 572.4, "fy": 573.6, "cx": 2047.5, "cy": 2047.5})
    r = form(client, big, objects="ape", camera=camera)
    assert (r.status_code, r.json()["code"]) == (413, "too_costly")
    assert r.json()["cost"] > r.json()["max_cost"]
    d = form(client, big, path="/detect", objects="ape,can", camera=camera)
    assert (d.status_code, d.json()["code"]) == (413, "too_costly")
    assert form(client, big, path="/detect", objects="ape").json()["code"] == "invalid_field"  # not its camera's size
    assert form(client, big, objects="ape", region=REGION, camera=camera).status_code == 200
