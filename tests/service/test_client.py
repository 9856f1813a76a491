"""service.client: image encoding, form fields, retries on 503 with Retry-After, typed errors, for both clients."""

from __future__ import annotations

import asyncio
import inspect
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from pydantic import ValidationError

from service.client import (
    AsyncPoseClient,
    BadRequestError,
    NotFoundError,
    PayloadTooLargeError,
    PoseClient,
    RetryPolicy,
    ServiceUnavailableError,
    camera_of,
    encode_image,
    pose_form,
)
from service.schemas import Camera, Region

Handler = Callable[[httpx.Request], httpx.Response]

POSE_BODY = {"image_width": 4, "image_height": 3, "instances": [], "timings_ms": {}}
DETECT_BODY = {"image_width": 1, "image_height": 1, "detections": [], "timings_ms": {}}
FAST = RetryPolicy(attempts=3, backoff_s=0.0, max_backoff_s=0.0)
SLOW = RetryPolicy(attempts=3, backoff_s=0.5, max_backoff_s=10.0)
KINDS = ["sync", "async"]


def call(kind: str, handler: Handler, method: str, *args: Any, retry: RetryPolicy = FAST, **kwargs: Any) -> Any:
    """``method(*args, **kwargs)`` of a fresh ``kind`` ("sync" or "async") client served by ``handler``."""
    transport = httpx.MockTransport(handler)
    if kind == "sync":
        with PoseClient("http://x", retry=retry, transport=transport) as client:
            return getattr(client, method)(*args, **kwargs)

    async def run() -> Any:
        async with AsyncPoseClient("http://x", retry=retry, transport=transport) as client:
            return await getattr(client, method)(*args, **kwargs)

    return asyncio.run(run())


@pytest.fixture
def sleeps(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """The waits (s) either client asks for, recorded instead of slept."""
    waited: list[float] = []

    async def async_sleep(seconds: float) -> None:
        waited.append(seconds)

    monkeypatch.setattr(time, "sleep", waited.append)
    monkeypatch.setattr(asyncio, "sleep", async_sleep)
    return waited


def test_encode_array_path_and_bytes(tmp_path: Path) -> None:
    rgb = np.zeros((3, 4, 3), np.uint8)
    rgb[..., 0] = 255
    name, data, kind = encode_image(rgb)
    assert (name, kind) == ("image.png", "image/png")
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None
    np.testing.assert_array_equal(decoded[..., ::-1], rgb)
    path = tmp_path / "a.jpg"
    path.write_bytes(b"\xff\xd8\xff123")
    assert encode_image(path) == ("a.jpg", b"\xff\xd8\xff123", "image/jpeg")
    assert encode_image(str(path))[1] == b"\xff\xd8\xff123"
    assert encode_image(data)[2] == "image/png"
    with pytest.raises(ValueError, match="uint8"):
        encode_image(np.zeros((3, 4), np.float32))


def test_camera_takes_a_matrix_with_optional_distortion_or_the_intrinsics() -> None:
    K = np.array([[600.0, 0.0, 330.0], [0.0, 610.0, 250.0], [0.0, 0.0, 1.0]])
    plain = Camera(fx=600, fy=610, cx=330, cy=250)
    assert camera_of(K) == plain
    assert camera_of(K.tolist()) == plain
    assert camera_of({"fx": 600, "fy": 610, "cx": 330, "cy": 250}) == plain
    assert camera_of(plain) is plain
    distorted = camera_of((K, [-0.2, 0.05, 0.001, 0.002]))
    assert (distorted.k1, distorted.k2, distorted.p1, distorted.p2, distorted.k3) == (-0.2, 0.05, 0.001, 0.002, 0.0)
    assert camera_of((K.tolist(), np.array([-0.2, 0, 0, 0, 0.01]))).k3 == 0.01
    assert Camera.model_validate_json(pose_form(camera=(K, [-0.2, 0, 0, 0]))["camera"]).k1 == -0.2
    with pytest.raises(ValueError, match="no skew"):
        camera_of([[600.0, 1.0, 330.0], [0.0, 610.0, 250.0], [0.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match="no skew"):
        camera_of(np.eye(4))
    with pytest.raises(ValueError, match="4 or 5"):
        camera_of((K, [0.1, 0.2]))


def test_pose_form_fields() -> None:
    camera = {"fx": 1, "fy": 2, "cx": 3, "cy": 4}
    fields = pose_form(["ape", "can"], camera=camera, region=(1, 2, 3, 4), num_patches=32, seed=7, max_instances=2)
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


def test_retry_decision() -> None:
    policy = RetryPolicy(attempts=3, backoff_s=0.5)
    request = httpx.Request("GET", "http://x/models")
    assert policy.retry_delay_s(0, httpx.Response(503, headers={"Retry-After": "2"})) == 2.0
    assert policy.retry_delay_s(1, httpx.ConnectError("refused", request=request)) == 1.0
    assert policy.retry_delay_s(2, httpx.Response(503)) is None  # the last try is final
    assert policy.retry_delay_s(0, httpx.Response(500)) is None
    assert policy.retry_delay_s(0, httpx.Response(200)) is None
    assert policy.retry_delay_s(0, httpx.ReadTimeout("slow", request=request)) is None
    with pytest.raises(ValueError, match="attempts"):
        RetryPolicy(attempts=0)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(("headers", "waits"), [({"Retry-After": "2"}, [2.0, 2.0]), ({}, [0.5, 1.0])])
def test_503_is_retried_honouring_retry_after(
    kind: str, headers: dict[str, str], waits: list[float], sleeps: list[float]
) -> None:
    calls: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        if len(calls) < 3:
            return httpx.Response(503, json={"error": "busy", "code": "overloaded"}, headers=headers)
        return httpx.Response(200, json=POSE_BODY)

    res = call(kind, handler, "pose", b"\x89PNG...", objects="ape", seed=1, retry=SLOW)
    assert (res.image_width, res.instances) == (4, [])
    assert len(calls) == 3
    assert sleeps == waits
    body = calls[-1].content
    assert b'name="image"' in body
    assert b'name="objects"' in body
    assert b"ape" in body


@pytest.mark.parametrize("kind", KINDS)
def test_503_after_every_attempt_raises_service_unavailable(kind: str, sleeps: list[float]) -> None:
    calls: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        return httpx.Response(503, json={"error": "loading", "code": "not_ready"}, headers={"Retry-After": "1"})

    with pytest.raises(ServiceUnavailableError) as info:
        call(kind, handler, "models", retry=SLOW)
    assert (info.value.status, info.value.code, info.value.message) == (503, "not_ready", "loading")
    assert len(calls) == 3
    assert sleeps == [1.0, 1.0]


@pytest.mark.parametrize("kind", KINDS)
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
def test_error_statuses_raise_typed_errors_without_retry(
    kind: str, status: int, cls: type[Exception], sleeps: list[float]
) -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        return httpx.Response(status, json={"error": "server says no", "code": "some_code", "field": "x"})

    with pytest.raises(cls) as info:
        call(kind, handler, "pose", b"\x89PNG")
    assert "server says no" in str(info.value)
    assert info.value.body["field"] == "x"  # type: ignore[attr-defined]
    assert (info.value.status, info.value.code) == (status, "some_code")  # type: ignore[attr-defined]
    assert len(calls) == 1
    assert sleeps == []


@pytest.mark.parametrize("kind", KINDS)
def test_refused_connection_is_retried(kind: str, sleeps: list[float]) -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        if len(calls) == 1:
            raise httpx.ConnectError("refused", request=request)
        return httpx.Response(200, json={"models": []})

    assert call(kind, handler, "models", retry=SLOW) == []
    assert len(calls) == 2
    assert sleeps == [0.5]


@pytest.mark.parametrize("kind", KINDS)
def test_refused_every_time_raises_the_connect_error(kind: str, sleeps: list[float]) -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        raise httpx.ConnectError("refused", request=request)

    with pytest.raises(httpx.ConnectError, match="refused"):
        call(kind, handler, "detect", b"\x89PNG", retry=SLOW)
    assert len(calls) == 3
    assert sleeps == [0.5, 1.0]


@pytest.mark.parametrize("kind", KINDS)
def test_other_transport_errors_are_not_retried(kind: str, sleeps: list[float]) -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        raise httpx.ReadTimeout("slow", request=request)

    with pytest.raises(httpx.ReadTimeout):
        call(kind, handler, "models", retry=SLOW)
    assert len(calls) == 1
    assert sleeps == []


@pytest.mark.parametrize("kind", KINDS)
def test_ready_and_live_take_one_try(kind: str, sleeps: list[float]) -> None:
    calls: list[str] = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request.url.path)
        return httpx.Response(200 if request.url.path == "/health/live" else 503, json={})

    def refused(request: httpx.Request) -> httpx.Response:
        calls.append(request.url.path)
        raise httpx.ConnectError("refused", request=request)

    assert call(kind, handler, "live", retry=SLOW)
    assert not call(kind, handler, "ready", retry=SLOW)
    assert not call(kind, refused, "live", retry=SLOW)
    assert not call(kind, refused, "ready", retry=SLOW)
    assert calls == ["/health/live", "/health/ready"] * 2
    assert sleeps == []


@pytest.mark.parametrize("kind", KINDS)
def test_overlay_returns_png_bytes_and_sends_the_query(kind: str) -> None:
    seen = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append((request.url.path, request.url.params.get("overlay")))
        return httpx.Response(200, content=b"\x89PNGdata", headers={"content-type": "image/png"})

    assert call(kind, handler, "overlay", b"\x89PNG") == b"\x89PNGdata"
    assert seen == [("/pose", "true")]


def served(request: httpx.Request) -> httpx.Response:
    """A 200 answer for each endpoint (under any base path)."""
    if request.url.params.get("overlay") == "true":
        return httpx.Response(200, content=b"\x89PNGdata", headers={"content-type": "image/png"})
    bodies: dict[str, Any] = {"pose": POSE_BODY, "detect": DETECT_BODY, "models": {"models": []}}
    return httpx.Response(200, json=bodies.get(request.url.path.rpartition("/")[2], {}))


def snapshot(request: httpx.Request) -> tuple[str, str, list[tuple[str, str]], bytes]:
    """Method, URL, headers and body of ``request``, its random multipart boundary replaced by ``BOUNDARY``."""
    boundary = request.headers.get("content-type", "").partition("boundary=")[2]
    if not boundary:
        return request.method, str(request.url), list(request.headers.items()), request.content
    headers = [(key, value.replace(boundary, "BOUNDARY")) for key, value in request.headers.items()]
    return request.method, str(request.url), headers, request.content.replace(boundary.encode(), b"BOUNDARY")


def test_both_clients_send_identical_requests(tmp_path: Path) -> None:
    path = tmp_path / "a.jpg"
    path.write_bytes(b"\xff\xd8\xff123")
    rgb = np.full((3, 4, 3), 7, np.uint8)
    camera = {"fx": 1.0, "fy": 2.0, "cx": 3.0, "cy": 4.0}
    script: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = [
        ("pose", (rgb,), {"objects": ["ape", "can"], "camera": camera, "region": (1, 2, 3, 4), "seed": 7}),
        ("pose", (path,), {"num_patches": 32, "max_instances": 2}),
        ("overlay", (b"\x89PNG",), {"objects": "ape", "region": {"x": 0, "y": 0, "w": 2, "h": 2}}),
        ("detect", (str(path),), {"objects": ["ape"], "max_instances": 1, "camera": camera}),
        ("models", (), {}),
        ("ready", (), {}),
        ("live", (), {}),
    ]
    sent: dict[str, list[tuple[str, str, list[tuple[str, str]], bytes]]] = {"sync": [], "async": []}
    results: dict[str, list[Any]] = {}

    def recorder(kind: str) -> Handler:
        def handler(request: httpx.Request) -> httpx.Response:
            sent[kind].append(snapshot(request))
            return served(request)

        return handler

    headers = {"x-api-key": "k"}
    with PoseClient("http://x/api", transport=httpx.MockTransport(recorder("sync")), headers=headers) as client:
        results["sync"] = [getattr(client, name)(*args, **kwargs) for name, args, kwargs in script]

    async def run() -> list[Any]:
        transport = httpx.MockTransport(recorder("async"))
        async with AsyncPoseClient("http://x/api", transport=transport, headers=headers) as client:
            return [await getattr(client, name)(*args, **kwargs) for name, args, kwargs in script]

    results["async"] = asyncio.run(run())
    assert sent["sync"] == sent["async"]
    assert results["sync"] == results["async"]
    assert [(method, url) for method, url, _, _ in sent["sync"]] == [
        ("POST", "http://x/api/pose"),
        ("POST", "http://x/api/pose"),
        ("POST", "http://x/api/pose?overlay=true"),
        ("POST", "http://x/api/detect"),
        ("GET", "http://x/api/models"),
        ("GET", "http://x/api/health/ready"),
        ("GET", "http://x/api/health/live"),
    ]
    assert all(("x-api-key", "k") in request_headers for _, _, request_headers, _ in sent["sync"])
    first = sent["sync"][0][3]
    assert b'name="objects"\r\n\r\nape,can\r\n' in first
    assert b'name="seed"\r\n\r\n7\r\n' in first
    assert b'filename="image.png"' in first
    assert b'name="num_patches"\r\n\r\n32\r\n' in sent["sync"][1][3]
    assert b'filename="a.jpg"' in sent["sync"][3][3]
    assert b'name="camera"' in sent["sync"][3][3]


def test_public_methods_keep_their_signatures_and_docs() -> None:
    transport = httpx.MockTransport(served)
    client = PoseClient("http://x", transport=transport)
    aclient = AsyncPoseClient("http://x", transport=transport)
    params = ["image", "objects", "camera", "region", "num_patches", "seed", "max_instances", "quality"]
    for name, expected in [
        ("pose", params),
        ("overlay", params),
        ("detect", ["image", "objects", "max_instances", "camera"]),
    ]:
        for method in (getattr(client, name), getattr(aclient, name)):
            assert list(inspect.signature(method).parameters) == expected
            assert method.__name__ == name
            assert method.__doc__
    assert inspect.iscoroutinefunction(aclient.pose)
    assert not inspect.iscoroutinefunction(client.pose)
    assert PoseClient.models(client) == []  # called on the class, with the client first
    client.close()
    asyncio.run(aclient.aclose())


def test_async_client_retries_and_parses() -> None:
    calls = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append(request)
        if len(calls) == 1:
            return httpx.Response(503, json={"error": "busy", "code": "overloaded"}, headers={"Retry-After": "0"})
        return served(request)

    async def run() -> None:
        async with AsyncPoseClient("http://x", retry=FAST, transport=httpx.MockTransport(handler)) as client:
            assert (await client.pose(b"\x89PNG", region={"x": 0, "y": 0, "w": 2, "h": 2})).image_height == 3
            assert (await client.detect(b"\x89PNG", objects=["ape"])).detections == []
            pending = client.pose(np.zeros((2, 2), np.uint8))  # the image is encoded when awaited
            with pytest.raises(ValueError, match="uint8"):
                await pending

    asyncio.run(run())
    assert len(calls) == 3


def test_quality_is_sent_as_a_form_field_and_checked_before_sending() -> None:
    assert pose_form(quality="fast") == {"quality": "fast"}
    assert "quality" not in pose_form()
    with pytest.raises(ValidationError):
        pose_form(quality="best")  # type: ignore[arg-type]
