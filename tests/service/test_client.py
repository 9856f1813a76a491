"""service.client: image encoding, form fields, retries on 503 with Retry-After, typed errors."""

from __future__ import annotations

import asyncio
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from service.client import (
    AsyncPoseClient,
    BadRequestError,
    NotFoundError,
    PayloadTooLargeError,
    PoseClient,
    RetryPolicy,
    ServiceUnavailableError,
    encode_image,
    pose_form,
)
from service.schemas import Camera, Region

POSE_BODY = {"image_width": 4, "image_height": 3, "instances": [], "timings_ms": {}}
FAST = RetryPolicy(attempts=3, backoff_s=0.0, max_backoff_s=0.0)


def test_encode_array_path_and_bytes(tmp_path: Path) -> None:
    rgb = np.zeros((3, 4, 3), np.uint8)
    rgb[..., 0] = 255
    name, data, kind = encode_image(rgb)
    assert (name, kind) == ("image.png", "image/png")
    np.testing.assert_array_equal(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1], rgb)
    path = tmp_path / "a.jpg"
    path.write_bytes(b"\xff\xd8\xff123")
    assert encode_image(path) == ("a.jpg", b"\xff\xd8\xff123", "image/jpeg")
    assert encode_image(str(path))[1] == b"\xff\xd8\xff123"
    assert encode_image(data)[2] == "image/png"
    with pytest.raises(ValueError, match="uint8"):
        encode_image(np.zeros((3, 4), np.float32))  # type: ignore[arg-type]


def test_pose_form_fields() -> None:
    fields = pose_form(["ape", "can"], {"fx": 1, "fy": 2, "cx": 3, "cy": 4}, (1, 2, 3, 4), 32, 7, 2)
    assert fields["objects"] == "ape,can"
    assert Camera.model_validate_json(fields["camera"]) == Camera(fx=1, fy=2, cx=3, cy=4)
    assert Region.model_validate_json(fields["region"]) == Region(x=1, y=2, w=3, h=4)
    assert (fields["num_patches"], fields["seed"], fields["max_instances"]) == ("32", "7", "2")
    assert pose_form() == {}
    assert pose_form("ape", region=Region(x=0, y=0, w=5, h=5))["region"] == '{"x":0,"y":0,"w":5,"h":5}'


def test_retry_delay_honours_retry_after_and_caps() -> None:
    policy = RetryPolicy(attempts=5, backoff_s=0.5, max_backoff_s=3.0)
    assert policy.delay_s(0, httpx.Response(503, headers={"Retry-After": "2"})) == 2.0
    assert policy.delay_s(0, httpx.Response(503, headers={"Retry-After": "60"})) == 3.0
    assert [policy.delay_s(k, None) for k in range(4)] == [0.5, 1.0, 2.0, 3.0]


def test_503_is_retried_then_succeeds() -> None:
    calls: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        if len(calls) < 3:
            return httpx.Response(503, json={"error": "busy", "code": "overloaded"}, headers={"Retry-After": "0"})
        return httpx.Response(200, json=POSE_BODY)

    with PoseClient("http://x", retry=FAST, transport=httpx.MockTransport(handler)) as client:
        res = client.pose(b"\x89PNG...", objects="ape", seed=1)
    assert (res.image_width, res.instances) == (4, [])
    assert len(calls) == 3
    body = calls[-1].content
    assert b'name="image"' in body
    assert b'name="objects"' in body
    assert b"ape" in body


def test_503_after_every_attempt_raises_service_unavailable() -> None:
    transport = httpx.MockTransport(lambda r: httpx.Response(503, json={"error": "loading", "code": "not_ready"}))
    with (
        PoseClient("http://x", retry=FAST, transport=transport) as client,
        pytest.raises(ServiceUnavailableError) as info,
    ):
        client.models()
    assert (info.value.status, info.value.code, info.value.message) == (503, "not_ready", "loading")


@pytest.mark.parametrize(
    ("status", "cls"),
    [
        (400, BadRequestError),
        (415, BadRequestError),
        (422, BadRequestError),
        (404, NotFoundError),
        (413, PayloadTooLargeError),
    ],
)
def test_error_statuses_raise_typed_errors_without_retry(status: int, cls: type[Exception]) -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        return httpx.Response(status, json={"error": "server says no", "code": "some_code", "field": "x"})

    with (
        PoseClient("http://x", retry=FAST, transport=httpx.MockTransport(handler)) as client,
        pytest.raises(cls) as info,
    ):
        client.pose(b"\x89PNG")
    assert "server says no" in str(info.value)
    assert info.value.body["field"] == "x"  # type: ignore[attr-defined]
    assert len(calls) == 1


def test_refused_connection_is_retried() -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        if len(calls) == 1:
            raise httpx.ConnectError("refused", request=request)
        return httpx.Response(200, json={"models": []})

    with PoseClient("http://x", retry=FAST, transport=httpx.MockTransport(handler)) as client:
        assert client.models() == []
    assert len(calls) == 2


def test_ready_and_live() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(200 if request.url.path == "/health/live" else 503, json={})

    with PoseClient("http://x", transport=httpx.MockTransport(handler)) as client:
        assert client.live()
        assert not client.ready()


def test_overlay_returns_png_bytes_and_sends_the_query() -> None:
    seen = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request.url.params.get("overlay"))
        return httpx.Response(200, content=b"\x89PNGdata", headers={"content-type": "image/png"})

    with PoseClient("http://x", transport=httpx.MockTransport(handler)) as client:
        assert client.overlay(b"\x89PNG") == b"\x89PNGdata"
    assert seen == ["true"]


def test_async_client_retries_and_parses() -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        if len(calls) == 1:
            return httpx.Response(503, json={"error": "busy", "code": "overloaded"}, headers={"Retry-After": "0"})
        if request.url.path == "/detect":
            return httpx.Response(200, json={"image_width": 1, "image_height": 1, "detections": [], "timings_ms": {}})
        return httpx.Response(200, json=POSE_BODY)

    async def run() -> None:
        async with AsyncPoseClient("http://x", retry=FAST, transport=httpx.MockTransport(handler)) as client:
            assert (await client.pose(b"\x89PNG", region={"x": 0, "y": 0, "w": 2, "h": 2})).image_height == 3
            assert (await client.detect(b"\x89PNG", objects=["ape"])).detections == []
            with pytest.raises(ValueError, match="uint8"):
                await client.pose(np.zeros((2, 2), np.uint8))

    asyncio.run(run())
    assert len(calls) == 3
