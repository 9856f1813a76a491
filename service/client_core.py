"""The core that :class:`service.client.PoseClient` and :class:`service.client.AsyncPoseClient` share.

Everything but sending and sleeping lives here once: the typed errors, the retry policy (the inputs' encoding is
:mod:`service.client_forms`), the request of each endpoint and how its response is read
(:class:`Call`), and the retry loop (:class:`Exchange`), whose steps a client's driver carries out:
:class:`Send` one request, :class:`Sleep` so many seconds. :class:`ClientCore` holds the construction
and the public methods; a client subclass gives only ``_http_type`` and its driver ``_run``.
"""

from __future__ import annotations

import functools
import inspect
import itertools
from abc import ABC, abstractmethod
from collections.abc import Callable, Coroutine, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Generic, ParamSpec, TypeVar, overload

import httpx
from pydantic import BaseModel

from service.client_forms import CameraInput, ImageInput, RegionInput, encode_image, pose_form
from service.schemas import DetectResponse, ModelInfo, ModelsResponse, PoseResponse, Quality

M = TypeVar("M", bound=BaseModel)
T = TypeVar("T")
P = ParamSpec("P")
HttpT = TypeVar("HttpT", httpx.Client, httpx.AsyncClient)
TransportT = TypeVar("TransportT", httpx.BaseTransport, httpx.AsyncBaseTransport)
Outcome = httpx.Response | httpx.TransportError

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
    else ``backoff_s * 2**k`` (at most ``max_backoff_s``). Raises ValueError when ``attempts < 1``."""

    attempts: int = 4
    backoff_s: float = 0.25
    max_backoff_s: float = 10.0

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ValueError(f"attempts must be at least 1, got {self.attempts}")

    def delay_s(self, attempt: int, response: httpx.Response | None) -> float:
        """Wait before try ``attempt + 1`` (``attempt`` counts from 0)."""
        header = response.headers.get("retry-after") if response is not None else None
        if header is not None and header.strip().isdigit():
            return min(float(header), self.max_backoff_s)
        return min(self.backoff_s * 2**attempt, self.max_backoff_s)

    def retry_delay_s(self, attempt: int, outcome: Outcome) -> float | None:
        """Seconds to wait before the next try after ``outcome`` of try ``attempt`` (from 0); None: it is final.

        Retried while tries are left: a 503 response and an :class:`httpx.ConnectError` (a refused connection).
        """
        if attempt >= self.attempts - 1:
            return None
        if isinstance(outcome, httpx.ConnectError):
            return self.delay_s(attempt, None)
        if isinstance(outcome, httpx.Response) and outcome.status_code == 503:
            return self.delay_s(attempt, outcome)
        return None


ONE_TRY = RetryPolicy(attempts=1)


def checked(response: httpx.Response) -> httpx.Response:
    """``response`` itself; raises its :func:`error_for` when its status is 400 or more."""
    if response.status_code >= 400:
        raise error_for(response)
    return response


def png_bytes(response: httpx.Response) -> bytes:
    """``response``'s body (an image); raises its :func:`error_for` when its status is 400 or more."""
    return checked(response).content


def parse(response: httpx.Response, model: type[M]) -> M:
    """``response``'s JSON body as a ``model``; raises its :func:`error_for` when its status is 400 or more."""
    return model.model_validate_json(checked(response).content)


@dataclass(frozen=True)
class Call(Generic[T]):
    """A request plan: what to send, whether to retry it by the client's policy (else one try), how to read the
    final response (``read``, which raises the typed errors) and, when ``unreachable`` is given, what a
    transport error means instead of raising it."""

    method: str
    path: str
    read: Callable[[httpx.Response], T]
    params: Mapping[str, str] | None = None
    data: Mapping[str, str] | None = None
    files: Mapping[str, tuple[str, bytes, str]] | None = None
    retry: bool = True
    unreachable: Callable[[httpx.TransportError], T] | None = None

    def build(self, http: httpx.Client | httpx.AsyncClient) -> httpx.Request:
        """The request of one try, with ``http``'s base URL, headers and timeout."""
        return http.build_request(self.method, self.path, params=self.params, data=self.data, files=self.files)


@dataclass
class Send:
    """A step: send ``request`` once, then store in ``outcome`` its response or the transport error it raised."""

    request: httpx.Request
    outcome: Outcome | None = None


@dataclass(frozen=True)
class Sleep:
    """A step: wait ``seconds`` before the next try."""

    seconds: float


class Exchange(Generic[T]):
    """The tries of one ``call`` under ``policy``: iterate its steps and carry out each (answer every
    :class:`Send` before asking for the next step), then take :meth:`result`."""

    def __init__(self, call: Call[T], policy: RetryPolicy, http: httpx.Client | httpx.AsyncClient) -> None:
        self.call = call
        self.policy = policy if call.retry else ONE_TRY
        self._http = http
        self._final: Outcome | None = None

    def __iter__(self) -> Iterator[Send | Sleep]:
        for attempt in itertools.count():
            send = Send(self.call.build(self._http))
            yield send
            if send.outcome is None:
                raise RuntimeError("the driver asked for the next step without answering the Send step")
            delay = self.policy.retry_delay_s(attempt, send.outcome)
            if delay is None:
                self._final = send.outcome
                return
            yield Sleep(delay)

    def result(self) -> T:
        """``call.read`` of the final response, or ``call.unreachable`` of the final transport error.

        Raises: the typed errors of ``read``; the final transport error when ``unreachable`` is None;
        RuntimeError when the steps were not run to their end.
        """
        final = self._final
        if final is None:
            raise RuntimeError("the exchange's steps were not run to their end")
        if isinstance(final, httpx.Response):
            return self.call.read(final)
        if self.call.unreachable is None:
            raise final
        return self.call.unreachable(final)


def pose_call(
    image: ImageInput,
    objects: list[str] | str | None = None,
    camera: CameraInput | None = None,
    region: RegionInput | None = None,
    num_patches: int | None = None,
    seed: int | None = None,
    max_instances: int | None = None,
    quality: Quality | None = None,
) -> Call[PoseResponse]:
    """Poses of the objects in ``image`` (``objects``: default all the server has) taken by ``camera`` (any
    :data:`CameraInput`; default: each model's training camera, which the server applies only to an image of its
    size); ``quality="fast"`` asks for the paper's single pass."""
    fields = pose_form(
        objects,
        camera=camera,
        region=region,
        num_patches=num_patches,
        seed=seed,
        max_instances=max_instances,
        quality=quality,
    )
    read = functools.partial(parse, model=PoseResponse)
    return Call("POST", "/pose", read, data=fields, files={"image": encode_image(image)})


def drawn(build: Callable[P, Call[PoseResponse]]) -> Callable[P, Call[bytes]]:
    """``build``'s call with ``?overlay=true``, read as the PNG bytes of the image with each 3D box drawn."""

    @functools.wraps(build, assigned=())  # its own name and docstring; inspect.signature follows to ``build``'s
    def overlay(*args: P.args, **kwargs: P.kwargs) -> Call[bytes]:
        """PNG bytes of ``image`` with each estimated 3D box drawn."""
        call = build(*args, **kwargs)
        return Call(call.method, call.path, png_bytes, params={"overlay": "true"}, data=call.data, files=call.files)

    return overlay


overlay_call = drawn(pose_call)


def detect_call(
    image: ImageInput,
    objects: list[str] | str | None = None,
    max_instances: int | None = None,
    camera: CameraInput | None = None,
) -> Call[DetectResponse]:
    """Regions where each object is found in ``image`` taken by ``camera`` (as :func:`pose_call`'s), in its pixels."""
    fields = pose_form(objects, camera=camera, max_instances=max_instances)
    read = functools.partial(parse, model=DetectResponse)
    return Call("POST", "/detect", read, data=fields, files={"image": encode_image(image)})


def models_call() -> Call[list[ModelInfo]]:
    """The server's models and their metadata."""
    return Call("GET", "/models", lambda response: parse(response, ModelsResponse).models)


def probe(path: str) -> Call[bool]:
    """One GET of ``path``, no retry: whether it answered 200 (False when the server cannot be reached)."""
    return Call("GET", path, lambda response: response.status_code == 200, retry=False, unreachable=lambda e: False)


def ready_call() -> Call[bool]:
    """Whether every model is loaded and warm (one try, no retry)."""
    return probe("/health/ready")


def live_call() -> Call[bool]:
    """Whether the server answers at all (one try, no retry)."""
    return probe("/health/live")


class Endpoint(Generic[P, T]):
    """A public method of the clients, from the builder of its :class:`Call`: on a client, ``client.name(...)``
    is ``client._run(build, ...)`` (the result, or for the async client a coroutine of it); on the class, calling
    it with the client first does the same."""

    def __init__(self, build: Callable[P, Call[T]]) -> None:
        self.build = build
        functools.update_wrapper(self, build)
        self.signature = inspect.signature(build).replace(return_annotation=inspect.Signature.empty)

    def __set_name__(self, owner: type, name: str) -> None:
        self.__name__ = name
        self.__qualname__ = f"{owner.__qualname__}.{name}"

    @overload
    def __get__(self, client: None, owner: type | None = None) -> Endpoint[P, T]: ...
    @overload
    def __get__(self, client: ClientCore[httpx.Client, Any], owner: type | None = None) -> Callable[P, T]: ...
    @overload
    def __get__(
        self, client: ClientCore[httpx.AsyncClient, Any], owner: type | None = None
    ) -> Callable[P, Coroutine[Any, Any, T]]: ...
    def __get__(self, client: ClientCore[Any, Any] | None, owner: type | None = None) -> Any:
        if client is None:
            return self
        method = functools.update_wrapper(functools.partial(client._run, self.build), self)
        method.__signature__ = self.signature  # type: ignore[attr-defined]
        return method

    def __call__(self, client: ClientCore[Any, Any], /, *args: P.args, **kwargs: P.kwargs) -> Any:
        return client._run(self.build, *args, **kwargs)


class ClientCore(ABC, Generic[HttpT, TransportT]):
    """What both clients share: construction and the public methods. ``timeout_s`` bounds each HTTP call;
    ``transport`` is for tests (e.g. ASGI). A subclass gives ``_http_type`` (``httpx.Client`` or
    ``httpx.AsyncClient``, built with ``base_url``, ``timeout``, ``transport`` and ``headers``) and ``_run``."""

    _http_type: Callable[..., HttpT]

    pose = Endpoint(pose_call)
    overlay = Endpoint(overlay_call)
    detect = Endpoint(detect_call)
    models = Endpoint(models_call)
    ready = Endpoint(ready_call)
    live = Endpoint(live_call)

    def __init__(
        self,
        base_url: str = DEFAULT_URL,
        timeout_s: float = 30.0,
        retry: RetryPolicy | None = None,
        transport: TransportT | None = None,
        headers: Mapping[str, str] | None = None,
    ) -> None:
        self.retry = retry or RetryPolicy()
        self._http: HttpT = self._http_type(base_url=base_url, timeout=timeout_s, transport=transport, headers=headers)

    @abstractmethod
    def _run(self, build: Callable[P, Call[T]], /, *args: P.args, **kwargs: P.kwargs) -> Any:
        """The driver: carry out the steps of ``Exchange(build(*args, **kwargs), self.retry, self._http)`` (send
        each request with ``self._http``, store its outcome, sleep each pause) and return its result."""
