"""service.telemetry: metric families and the request-counting middleware."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi.testclient import TestClient

from service.pipeline.timing import STAGES, Timings
from service.telemetry import Metrics, MetricsMiddleware


def value(m: Metrics, name: str, **labels: str) -> float | None:
    return m.registry.get_sample_value(name, labels)


def test_batch_observer_queue_gauge_and_stages() -> None:
    m = Metrics()
    observe = m.batch_observer("ape")
    observe(64, 2)
    observe(32, 1)
    assert value(m, "patchpose_batch_patches_sum", model="ape") == 96
    assert value(m, "patchpose_batch_patches_count", model="ape") == 2
    assert value(m, "patchpose_batch_requests_sum", model="ape") == 3
    assert value(m, "patchpose_batch_patches_bucket", model="ape", le="32.0") == 1
    depth = [5.0]
    m.track_queue("ape", lambda: depth[0])
    assert value(m, "patchpose_queue_patches", model="ape") == 5
    depth[0] = 0.0
    assert value(m, "patchpose_queue_patches", model="ape") == 0
    assert value(m, "patchpose_stage_duration_seconds_count", stage="pnp") is None
    m.observe_stages(2.0, Timings(infer_ms=10.0, refine_ms=5.0))
    assert value(m, "patchpose_stage_duration_seconds_sum", stage="infer") == 0.01
    assert value(m, "patchpose_stage_duration_seconds_sum", stage="decode") == 0.002
    assert value(m, "patchpose_stage_duration_seconds_sum", stage="refine") == 0.005  # a recorded stage too
    for stage in ("decode", *STAGES):  # every stage once per request, the ones that did not run at 0
        assert value(m, "patchpose_stage_duration_seconds_count", stage=stage) == 1
    assert value(m, "patchpose_stage_duration_seconds_sum", stage="pnp") == 0.0
    assert value(m, "patchpose_stage_duration_seconds_count", stage="total") is None  # the whole call is no stage
    assert b"patchpose_batch_patches_bucket" in m.exposition()


def test_two_apps_have_separate_registries() -> None:
    a, b = Metrics(), Metrics()
    a.batch_observer("ape")(1, 1)
    assert value(b, "patchpose_batch_patches_count", model="ape") is None


def test_middleware_counts_by_route_template_status_and_code() -> None:
    m = Metrics()
    app = FastAPI()
    app.add_middleware(MetricsMiddleware, metrics=m)

    @app.get("/items/{item}")
    def item(item: int, request: Request) -> JSONResponse:
        if item < 0:
            request.state.error_code = "negative"
            return JSONResponse({"error": "negative"}, status_code=400)
        return JSONResponse({"item": item})

    with TestClient(app) as c:
        c.get("/items/1")
        c.get("/items/2")
        c.get("/items/-1")
        c.get("/elsewhere")
    assert value(m, "patchpose_requests_total", endpoint="/items/{item}", method="GET", status="200") == 2
    assert value(m, "patchpose_requests_total", endpoint="/items/{item}", method="GET", status="400") == 1
    assert value(m, "patchpose_request_failures_total", endpoint="/items/{item}", code="negative") == 1
    assert value(m, "patchpose_requests_total", endpoint="unmatched", method="GET", status="404") == 1
    assert value(m, "patchpose_request_failures_total", endpoint="unmatched", code="404") == 1
    assert value(m, "patchpose_request_duration_seconds_count", endpoint="/items/{item}") == 3
