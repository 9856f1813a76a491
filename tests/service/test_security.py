"""service.security: API keys (constant-time, every endpoint but the probes) and the per-client rate limit."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.security import MAX_CLIENTS, ApiKeys, RateLimiter
from tests.service.conftest import LOAD_TIMEOUT_S, make_settings, registry

KEY = "k" * 20
OTHER = "o" * 24


@pytest.fixture(scope="module")
def guarded(models_dir: Path) -> Iterator[TestClient]:
    app = create_app(make_settings(models_dir, api_keys=f"{KEY}, {OTHER}"))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        yield c


def test_every_endpoint_but_the_probes_needs_a_key(guarded: TestClient, image_png: bytes) -> None:
    assert guarded.get("/health/live").status_code == 200
    assert guarded.get("/health/ready").status_code == 200
    for path in ("/models", "/metrics", "/openapi.json", "/docs", "/nowhere"):
        r = guarded.get(path)
        assert r.status_code == 401, path
        assert r.json()["code"] == "unauthorized"
        assert r.headers["www-authenticate"].startswith("Bearer")
    files = {"image": ("x.png", image_png, "image/png")}
    assert guarded.post("/pose", files=files).status_code == 401
    for bad in ("Bearer nope", f"Basic {KEY}", KEY, f"Bearer {KEY}x", "Bearer "):
        assert guarded.get("/models", headers={"Authorization": bad}).status_code == 401, bad
    for key in (KEY, OTHER):
        assert guarded.get("/models", headers={"Authorization": f"Bearer {key}"}).status_code == 200
    r = guarded.post("/pose", files=files, data={"objects": "ape"}, headers={"Authorization": f"bearer {KEY}"})
    assert r.status_code == 200
    text = guarded.get("/metrics", headers={"Authorization": f"Bearer {KEY}"}).text
    assert 'patchpose_request_failures_total{code="unauthorized",endpoint="unmatched"}' in text  # refused unrouted


def test_keys_are_matched_by_digest() -> None:
    keys = ApiKeys([KEY])
    assert keys.enabled
    assert keys.match(f"Bearer {KEY}") is not None
    assert keys.match(f"Bearer {KEY[:-1]}") is None
    assert keys.match(None) is None
    assert not ApiKeys([]).enabled


def test_settings_take_comma_separated_keys_of_sixteen_characters(monkeypatch: pytest.MonkeyPatch) -> None:
    from pydantic import ValidationError

    from service.settings import Settings

    monkeypatch.setenv("PATCHPOSE_API_KEYS", f" {KEY} ,{OTHER},")
    s = Settings()
    assert [k.get_secret_value() for k in s.api_keys] == [KEY, OTHER]
    assert KEY not in repr(s)
    monkeypatch.setenv("PATCHPOSE_API_KEYS", "short")
    with pytest.raises(ValidationError, match="at least 16 characters"):
        Settings()


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_the_rate_limit_is_a_token_bucket_per_client() -> None:
    clock = Clock()
    limiter = RateLimiter(2.0, burst=3, clock=clock)
    assert [limiter.take("a") for _ in range(3)] == [0.0, 0.0, 0.0]
    assert limiter.take("a") == pytest.approx(0.5)  # empty: one more token in 0.5 s at 2 per second
    assert limiter.take("b") == 0.0  # another client has its own bucket
    clock.now += 0.5
    assert limiter.take("a") == 0.0
    assert limiter.take("a") > 0.0
    for i in range(MAX_CLIENTS + 10):
        limiter.take(f"c{i}")
    assert len(limiter._buckets) == MAX_CLIENTS  # bounded: the least recently seen are forgotten


def test_a_client_over_its_rate_is_answered_429_with_retry_after(models_dir: Path) -> None:
    app = create_app(make_settings(models_dir, rate_limit_per_s=0.01, rate_limit_burst=2))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        assert [c.get("/models").status_code for _ in range(2)] == [200, 200]
        r = c.get("/models")
        assert (r.status_code, r.json()["code"]) == (429, "rate_limited")
        assert int(r.headers["retry-after"]) >= 1
        assert all(c.get("/health/live").status_code == 200 for _ in range(5))  # the probes are never limited
