"""service.errors: every error maps to one status and a JSON body, through the one handler."""

from __future__ import annotations

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from service.batching import BatcherClosedError, QueueFullError
from service.errors import (
    BadInputError,
    EmptyImageError,
    ImageTooLargeError,
    InvalidFieldError,
    NotAnImageError,
    NotReadyError,
    OverloadedError,
    ServiceError,
    TruncatedImageError,
    UnknownObjectError,
    UnsupportedImageTypeError,
    as_service_error,
    install_error_handler,
)


@pytest.mark.parametrize(
    ("cls", "status", "code"),
    [
        (EmptyImageError, 400, "empty_image"),
        (NotAnImageError, 400, "not_an_image"),
        (TruncatedImageError, 400, "truncated_image"),
        (InvalidFieldError, 422, "invalid_field"),
        (ImageTooLargeError, 413, "too_large"),
        (UnsupportedImageTypeError, 415, "unsupported_media_type"),
        (UnknownObjectError, 404, "unknown_object"),
        (NotReadyError, 503, "not_ready"),
        (OverloadedError, 503, "overloaded"),
    ],
)
def test_status_and_code(cls: type[ServiceError], status: int, code: str) -> None:
    err = cls("msg", field="x")
    assert (err.status, err.code) == (status, code)
    assert err.body() == {"error": "msg", "code": code, "field": "x"}


def test_foreign_errors_are_mapped() -> None:
    full = as_service_error(QueueFullError("ape", 10, 5, 12), retry_after_s=4)
    assert isinstance(full, OverloadedError)
    assert (full.retry_after_s, full.details["model"]) == (4, "ape")
    closed = as_service_error(BatcherClosedError("closed"), retry_after_s=1)
    assert isinstance(closed, NotReadyError)
    assert closed.retry_after_s == 1
    bug = as_service_error(KeyError("oops"), retry_after_s=1)
    assert (bug.status, bug.code) == (500, "internal_error")
    assert "oops" not in bug.message  # internals are logged, not sent


def make_app() -> FastAPI:
    app = FastAPI()
    install_error_handler(app, retry_after_s=7)

    @app.get("/raise/{kind}")
    def raise_(kind: str) -> dict[str, str]:
        errors: dict[str, Exception] = {
            "bad": BadInputError("bad thing"),
            "full": QueueFullError("ape", 1, 1, 1),
            "ready": NotReadyError("loading", retry_after_s=3),
            "bug": RuntimeError("a bug"),
        }
        raise errors[kind]

    @app.get("/typed")
    def typed(n: int) -> dict[str, int]:
        return {"n": n}

    return app


def test_handler_statuses_bodies_and_retry_after() -> None:
    with TestClient(make_app(), raise_server_exceptions=False) as c:
        r = c.get("/raise/bad")
        assert (r.status_code, r.json()) == (400, {"error": "bad thing", "code": "bad_input"})
        assert "retry-after" not in r.headers
        r = c.get("/raise/full")
        assert (r.status_code, r.json()["code"], r.headers["retry-after"]) == (503, "overloaded", "7")
        r = c.get("/raise/ready")
        assert (r.status_code, r.headers["retry-after"]) == (503, "3")
        r = c.get("/raise/bug")
        assert (r.status_code, r.json()) == (500, {"error": "internal server error", "code": "internal_error"})
        r = c.get("/typed", params={"n": "x"})
        assert r.status_code == 422
        assert r.json()["code"] == "invalid_field"
        assert r.json()["problems"][0]["field"] == "query.n"
        r = c.get("/missing")
        assert (r.status_code, r.json()["code"]) == (404, "not_found")
