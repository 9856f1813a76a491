"""Python SDK of the patchpose service: :class:`PoseClient` (sync) and :class:`AsyncPoseClient` (async), on httpx.

Results are the server's own pydantic models (:mod:`service.schemas`). An image is a file path,
encoded JPEG/PNG bytes, or an ``(H, W, 3)`` uint8 RGB array (sent as PNG). A 503 (not ready or
overloaded) and a refused connection are retried with exponential backoff, honouring the server's
``Retry-After``; every other error status raises a :class:`PoseServiceError` subclass carrying the
server's status, message and code.

    with PoseClient("http://127.0.0.1:8000") as client:
        result = client.pose("models/ape/samples/000000.png", objects=["ape"], seed=0)
        for inst in result.instances:
            print(inst.object, inst.t_mm, inst.quaternion_wxyz)
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import cv2
import httpx
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel

from service.schemas import Camera, DetectResponse, ModelInfo, ModelsResponse, PoseResponse, Region

ImageInput = str | os.PathLike[str] | bytes | NDArray[np.uint8]
CameraInput = Camera | Mapping[str, float]
RegionInput = Region | Mapping[str, int] | tuple[int, int, int, int]
M = TypeVar("M", bound=BaseModel)

DEFAULT_URL = "http://127.0.0.1:8000"


class PoseServiceError(Exception):
    """The server answered with an error: ``status``, its ``message`` and ``code``, the whole ``body``."""

    def __init__(self, status: int, message: str, code: str | None = None, body: Any = None) -> None:
        super().__init__(f"{status} {code or 'error'}: {message}")
        self.status = status
        self.message = message
        self.code = code
        self.body = body


class BadRequestError(PoseServiceError):
    """400, 415 or 422: the request (image or a field) is invalid."""


class NotFoundError(PoseServiceError):
    """404: an unknown object name (or path)."""


class PayloadTooLargeError(PoseServiceError):
    """413: the image exceeds the server's limits."""


class ServiceUnavailableError(PoseServiceError):
    """503 after every retry: the server is not ready or overloaded."""


def error_for(response: httpx.Response) -> PoseServiceError:
    """The typed exception of an error ``response``."""
    try:
        body = response.json()
    except ValueError:
        body = response.text
    message = body.get("error", response.text) if isinstance(body, dict) else str(body)
    code = body.get("code") if isinstance(body, dict) else None
    status = response.status_code
    cls: type[PoseServiceError] = PoseServiceError
    if status in (400, 415, 422):
        cls = BadRequestError
    elif status == 404:
        cls = NotFoundError
    elif status == 413:
        cls = PayloadTooLargeError
    elif status == 503:
        cls = ServiceUnavailableError
    return cls(status, str(message), code, body)


@dataclass(frozen=True)
class RetryPolicy:
    """Retry a 503 or a refused connection up to ``attempts`` tries in all, waiting ``Retry-After`` when given,
    else ``backoff_s * 2**k`` (at most ``max_backoff_s``)."""

    attempts: int = 4
    backoff_s: float = 0.25
    max_backoff_s: float = 10.0

    def delay_s(self, attempt: int, response: httpx.Response | None) -> float:
        """Wait before try ``attempt + 1`` (``attempt`` counts from 0)."""
        header = response.headers.get("retry-after") if response is not None else None
        if header is not None and header.strip().isdigit():
            return min(float(header), self.max_backoff_s)
        return min(self.backoff_s * 2**attempt, self.max_backoff_s)


def encode_image(image: ImageInput) -> tuple[str, bytes, str]:
    """``(filename, bytes, content type)`` of a path, encoded bytes or an (H, W, 3) uint8 RGB array (as PNG)."""
    if isinstance(image, np.ndarray):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB array, got {image.shape} {image.dtype}")
        ok, buf = cv2.imencode(".png", np.ascontiguousarray(image[:, :, ::-1]))
        if not ok:
            raise ValueError("cannot encode the array as PNG")
        return "image.png", buf.tobytes(), "image/png"
    if isinstance(image, bytes):
        kind = "image/png" if image.startswith(b"\x89PNG") else "image/jpeg"
        return ("image.png" if kind == "image/png" else "image.jpg"), image, kind
    path = Path(image)
    kind = "image/png" if path.suffix.lower() == ".png" else "image/jpeg"
    return path.name, path.read_bytes(), kind


def pose_form(
    objects: list[str] | str | None = None,
    camera: CameraInput | None = None,
    region: RegionInput | None = None,
    num_patches: int | None = None,
    seed: int | None = None,
    max_instances: int | None = None,
) -> dict[str, str]:
    """The multipart text fields of a request (validated here with the server's schemas)."""
    fields: dict[str, str] = {}
    if objects is not None:
        fields["objects"] = objects if isinstance(objects, str) else ",".join(objects)
    if camera is not None:
        fields["camera"] = (
            camera if isinstance(camera, Camera) else Camera.model_validate(dict(camera))
        ).model_dump_json()
    if region is not None:
        if isinstance(region, tuple):
            r = Region(x=region[0], y=region[1], w=region[2], h=region[3])
        else:
            r = region if isinstance(region, Region) else Region.model_validate(dict(region))
        fields["region"] = r.model_dump_json()
    for key, value in (("num_patches", num_patches), ("seed", seed), ("max_instances", max_instances)):
        if value is not None:
            fields[key] = str(int(value))
    return fields


def parse(response: httpx.Response, model: type[M]) -> M:
    if response.status_code >= 400:
        raise error_for(response)
    return model.model_validate_json(response.content)


class PoseClient:
    """Synchronous client. ``timeout_s`` bounds each HTTP call; ``transport`` is for tests (e.g. ASGI)."""

    def __init__(
        self,
        base_url: str = DEFAULT_URL,
        timeout_s: float = 30.0,
        retry: RetryPolicy | None = None,
        transport: httpx.BaseTransport | None = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        self.retry = retry or RetryPolicy()
        self._http = httpx.Client(base_url=base_url, timeout=timeout_s, transport=transport, headers=headers)

    def __enter__(self) -> PoseClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _send(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        for attempt in range(self.retry.attempts):
            last = attempt == self.retry.attempts - 1
            try:
                response = self._http.request(method, path, **kwargs)
            except httpx.ConnectError:
                if last:
                    raise
                time.sleep(self.retry.delay_s(attempt, None))
                continue
            if response.status_code != 503 or last:
                return response
            time.sleep(self.retry.delay_s(attempt, response))
        raise AssertionError("unreachable: the last attempt returns or raises")

    def _post_image(
        self, path: str, image: ImageInput, fields: dict[str, str], params: dict[str, str] | None = None
    ) -> httpx.Response:
        return self._send("POST", path, files={"image": encode_image(image)}, data=fields, params=params)

    def pose(
        self,
        image: ImageInput,
        objects: list[str] | str | None = None,
        camera: CameraInput | None = None,
        region: RegionInput | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> PoseResponse:
        """Poses of the objects in ``image`` (``objects``: default all the server has)."""
        fields = pose_form(objects, camera, region, num_patches, seed, max_instances)
        return parse(self._post_image("/pose", image, fields), PoseResponse)

    def overlay(
        self,
        image: ImageInput,
        objects: list[str] | str | None = None,
        camera: CameraInput | None = None,
        region: RegionInput | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> bytes:
        """PNG bytes of ``image`` with each estimated 3D box drawn."""
        fields = pose_form(objects, camera, region, num_patches, seed, max_instances)
        response = self._post_image("/pose", image, fields, params={"overlay": "true"})
        if response.status_code >= 400:
            raise error_for(response)
        return response.content

    def detect(
        self, image: ImageInput, objects: list[str] | str | None = None, max_instances: int | None = None
    ) -> DetectResponse:
        """Regions where each object is found."""
        fields = pose_form(objects, max_instances=max_instances)
        return parse(self._post_image("/detect", image, fields), DetectResponse)

    def models(self) -> list[ModelInfo]:
        """The server's models and their metadata."""
        return parse(self._send("GET", "/models"), ModelsResponse).models

    def ready(self) -> bool:
        """Whether every model is loaded and warm (one try, no retry)."""
        try:
            return self._http.get("/health/ready").status_code == 200
        except httpx.TransportError:
            return False

    def live(self) -> bool:
        """Whether the server answers at all (one try, no retry)."""
        try:
            return self._http.get("/health/live").status_code == 200
        except httpx.TransportError:
            return False


class AsyncPoseClient:
    """Asynchronous client with the same methods as :class:`PoseClient` (``await client.pose(...)``)."""

    def __init__(
        self,
        base_url: str = DEFAULT_URL,
        timeout_s: float = 30.0,
        retry: RetryPolicy | None = None,
        transport: httpx.AsyncBaseTransport | None = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        self.retry = retry or RetryPolicy()
        self._http = httpx.AsyncClient(base_url=base_url, timeout=timeout_s, transport=transport, headers=headers)

    async def __aenter__(self) -> AsyncPoseClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _send(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        for attempt in range(self.retry.attempts):
            last = attempt == self.retry.attempts - 1
            try:
                response = await self._http.request(method, path, **kwargs)
            except httpx.ConnectError:
                if last:
                    raise
                await asyncio.sleep(self.retry.delay_s(attempt, None))
                continue
            if response.status_code != 503 or last:
                return response
            await asyncio.sleep(self.retry.delay_s(attempt, response))
        raise AssertionError("unreachable: the last attempt returns or raises")

    async def _post_image(
        self, path: str, image: ImageInput, fields: dict[str, str], params: dict[str, str] | None = None
    ) -> httpx.Response:
        return await self._send("POST", path, files={"image": encode_image(image)}, data=fields, params=params)

    async def pose(
        self,
        image: ImageInput,
        objects: list[str] | str | None = None,
        camera: CameraInput | None = None,
        region: RegionInput | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> PoseResponse:
        fields = pose_form(objects, camera, region, num_patches, seed, max_instances)
        return parse(await self._post_image("/pose", image, fields), PoseResponse)

    async def overlay(
        self,
        image: ImageInput,
        objects: list[str] | str | None = None,
        camera: CameraInput | None = None,
        region: RegionInput | None = None,
        num_patches: int | None = None,
        seed: int | None = None,
        max_instances: int | None = None,
    ) -> bytes:
        fields = pose_form(objects, camera, region, num_patches, seed, max_instances)
        response = await self._post_image("/pose", image, fields, params={"overlay": "true"})
        if response.status_code >= 400:
            raise error_for(response)
        return response.content

    async def detect(
        self, image: ImageInput, objects: list[str] | str | None = None, max_instances: int | None = None
    ) -> DetectResponse:
        fields = pose_form(objects, max_instances=max_instances)
        return parse(await self._post_image("/detect", image, fields), DetectResponse)

    async def models(self) -> list[ModelInfo]:
        return parse(await self._send("GET", "/models"), ModelsResponse).models

    async def ready(self) -> bool:
        try:
            return (await self._http.get("/health/ready")).status_code == 200
        except httpx.TransportError:
            return False

    async def live(self) -> bool:
        try:
            return (await self._http.get("/health/live")).status_code == 200
        except httpx.TransportError:
            return False
