"""Typed service errors and the one handler that maps every error to a status and a JSON body.

Body: ``{"error": "<message>", "code": "<code>", ...details}``; a 503 or a 429 also carries ``Retry-After``, a 401
``WWW-Authenticate``. Bad input is always a 4xx: only a genuine fault of the service answers 500. The middlewares,
which answer outside FastAPI's handlers, send the same responses with :func:`send_error`.
"""

from __future__ import annotations

import logging
from typing import Any, ClassVar

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.types import Receive, Scope, Send

from service.batching import BatcherClosedError, QueueFullError
from service.deadline import ClientGoneError, DeadlineExceededError, RequestCancelledError, ShutdownError

log = logging.getLogger(__name__)


class ServiceError(Exception):
    """An error with an HTTP status, a stable ``code`` and JSON-able ``details``."""

    status: int = 500
    code: ClassVar[str] = "internal_error"

    def __init__(
        self, message: str, retry_after_s: int | None = None, status: int | None = None, **details: Any
    ) -> None:
        super().__init__(message)
        self.message = message
        if status is not None:
            self.status = status
        self.retry_after_s = retry_after_s
        self.details = details

    def body(self) -> dict[str, Any]:
        return {"error": self.message, "code": self.code, **self.details}

    def headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after_s)} if self.retry_after_s is not None else {}


class BadInputError(ServiceError):
    status = 400
    code = "bad_input"


class EmptyImageError(BadInputError):
    code = "empty_image"


class NotAnImageError(BadInputError):
    code = "not_an_image"


class TruncatedImageError(BadInputError):
    code = "truncated_image"


class InvalidFieldError(ServiceError):
    """A request field is missing, of the wrong type or out of range."""

    status = 422
    code = "invalid_field"


class ImageTooLargeError(ServiceError):
    status = 413
    code = "too_large"


class BodyTooLargeError(ImageTooLargeError):
    """The request body passed its limit while it was read: answered, then the connection is closed (the rest of
    the body is not read)."""

    def headers(self) -> dict[str, str]:
        return {"Connection": "close"}


class TooCostlyError(ServiceError):
    """The request's estimated cost exceeds what one request may cost (:mod:`service.cost`)."""

    status = 413
    code = "too_costly"


class RequestTimeoutError(ServiceError):
    """The request's body did not arrive before its deadline."""

    status = 408
    code = "request_timeout"


class UnauthorizedError(ServiceError):
    """No API key, or not one of the configured keys."""

    status = 401
    code = "unauthorized"

    def headers(self) -> dict[str, str]:
        return {"WWW-Authenticate": 'Bearer realm="patchpose"'}


class RateLimitedError(ServiceError):
    """The client sent more requests than its rate limit allows."""

    status = 429
    code = "rate_limited"


class UnsupportedImageTypeError(ServiceError):
    status = 415
    code = "unsupported_media_type"


class UnknownObjectError(ServiceError):
    status = 404
    code = "unknown_object"


class NotFoundError(ServiceError):
    status = 404
    code = "not_found"


class MethodNotAllowedError(ServiceError):
    status = 405
    code = "method_not_allowed"


class NotReadyError(ServiceError):
    status = 503
    code = "not_ready"


class OverloadedError(ServiceError):
    status = 503
    code = "overloaded"


class ShuttingDownError(ServiceError):
    status = 503
    code = "shutting_down"

    def headers(self) -> dict[str, str]:
        return {**super().headers(), "Connection": "close"}


class ModelUnavailableError(ServiceError):
    """A model asked for by name did not load (the reason is logged and in ``/health/ready``)."""

    status = 503
    code = "model_unavailable"


class DeadlineError(ServiceError):
    """The request's deadline passed while it was computed."""

    status = 503
    code = "deadline_exceeded"


class ClientClosedError(ServiceError):
    """The client hung up before the answer was ready (logged and counted; nobody reads the answer)."""

    status = 499
    code = "client_closed_request"


def as_service_error(exc: Exception, retry_after_s: int) -> ServiceError:
    """The :class:`ServiceError` an exception is answered with."""
    if isinstance(exc, ServiceError):
        return exc
    if isinstance(exc, QueueFullError):
        return OverloadedError(str(exc), retry_after_s=retry_after_s, model=exc.name)
    if isinstance(exc, BatcherClosedError):
        return NotReadyError("the service is shutting down", retry_after_s=retry_after_s)
    if isinstance(exc, DeadlineExceededError):
        return DeadlineError(str(exc), retry_after_s=retry_after_s)
    if isinstance(exc, ClientGoneError | ClientDisconnect):
        return ClientClosedError("the client closed the connection")
    if isinstance(exc, ShutdownError):
        return ShuttingDownError("the service stopped before the request could finish", retry_after_s=retry_after_s)
    if isinstance(exc, RequestCancelledError):
        return ServiceError(f"the request was cancelled: {exc}")
    if isinstance(exc, RequestValidationError):
        problems = [
            {"field": ".".join(str(p) for p in e.get("loc", ()) if p != "body"), "message": e.get("msg", "")}
            for e in exc.errors()
        ]
        summary = "; ".join(f"{p['field']}: {p['message']}" for p in problems)
        return InvalidFieldError(f"invalid request: {summary}", problems=problems)
    if isinstance(exc, StarletteHTTPException):
        if exc.status_code == 404:
            return NotFoundError(str(exc.detail))
        if exc.status_code == 405:
            return MethodNotAllowedError(str(exc.detail))
        return (BadInputError if 400 <= exc.status_code < 500 else ServiceError)(
            str(exc.detail), status=exc.status_code
        )
    log.error("unhandled error", exc_info=exc)
    return ServiceError("internal server error")


def error_response(error: ServiceError) -> JSONResponse:
    """The JSON response of ``error``: its status, body and headers."""
    return JSONResponse(error.body(), status_code=error.status, headers=error.headers() or None)


async def send_error(scope: Scope, receive: Receive, send: Send, error: ServiceError) -> None:
    """Answer an ASGI request with ``error`` (for middlewares), its code recorded for the metrics."""
    scope.setdefault("state", {})["error_code"] = error.code
    await error_response(error)(scope, receive, send)


HANDLED = (
    ServiceError,
    QueueFullError,
    BatcherClosedError,
    RequestCancelledError,
    ClientDisconnect,
    RequestValidationError,
    StarletteHTTPException,
)


def install_error_handler(app: FastAPI, retry_after_s: int) -> None:
    """Answer every error raised while handling a request with :func:`as_service_error`'s status and body."""

    async def handle(request: Request, exc: Exception) -> JSONResponse:
        error = as_service_error(exc, retry_after_s)
        request.state.error_code = error.code
        return error_response(error)

    for exc_type in HANDLED:
        app.add_exception_handler(exc_type, handle)
    app.add_exception_handler(Exception, handle)
