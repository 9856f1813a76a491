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
import time
from collections.abc import Callable

import httpx

from service.client_core import (
    DEFAULT_URL,
    BadRequestError,
    Call,
    ClientCore,
    Exchange,
    M,
    NotFoundError,
    P,
    PayloadTooLargeError,
    PoseServiceError,
    RetryPolicy,
    ServiceUnavailableError,
    Sleep,
    T,
    error_for,
    parse,
)
from service.client_forms import CameraInput, ImageInput, RegionInput, camera_of, encode_image, pose_form

__all__ = [
    "DEFAULT_URL",
    "AsyncPoseClient",
    "BadRequestError",
    "CameraInput",
    "ImageInput",
    "M",
    "NotFoundError",
    "PayloadTooLargeError",
    "PoseClient",
    "PoseServiceError",
    "RegionInput",
    "RetryPolicy",
    "ServiceUnavailableError",
    "camera_of",
    "encode_image",
    "error_for",
    "parse",
    "pose_form",
]


class PoseClient(ClientCore[httpx.Client, httpx.BaseTransport]):
    """Synchronous client. ``timeout_s`` bounds each HTTP call; ``transport`` is for tests (e.g. ASGI).

    Methods (from :class:`~service.client_core.ClientCore`): ``pose``, ``overlay``, ``detect``, ``models``,
    ``ready``, ``live``.
    """

    _http_type = httpx.Client

    def __enter__(self) -> PoseClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _run(self, build: Callable[P, Call[T]], /, *args: P.args, **kwargs: P.kwargs) -> T:
        """The call's result: each try sent with ``httpx.Client.send``, each pause waited with ``time.sleep``."""
        exchange = Exchange(build(*args, **kwargs), self.retry, self._http)
        for step in exchange:
            if isinstance(step, Sleep):
                time.sleep(step.seconds)
                continue
            try:
                step.outcome = self._http.send(step.request)
            except httpx.TransportError as error:
                step.outcome = error
        return exchange.result()


class AsyncPoseClient(ClientCore[httpx.AsyncClient, httpx.AsyncBaseTransport]):
    """Asynchronous client with the same methods as :class:`PoseClient` (``await client.pose(...)``)."""

    _http_type = httpx.AsyncClient

    async def __aenter__(self) -> AsyncPoseClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _run(self, build: Callable[P, Call[T]], /, *args: P.args, **kwargs: P.kwargs) -> T:
        """The call's result: each try awaited with ``httpx.AsyncClient.send``, each pause with ``asyncio.sleep``."""
        exchange = Exchange(build(*args, **kwargs), self.retry, self._http)
        for step in exchange:
            if isinstance(step, Sleep):
                await asyncio.sleep(step.seconds)
                continue
            try:
                step.outcome = await self._http.send(step.request)
            except httpx.TransportError as error:
                step.outcome = error
        return exchange.result()
