"""Prometheus metrics of one app (its own registry, so several apps can live in one process).

* ``patchpose_requests_total{endpoint, method, status}`` and
  ``patchpose_request_failures_total{endpoint, code}`` (every 4xx/5xx, by error code);
* ``patchpose_request_duration_seconds{endpoint}``: latency histogram;
* ``patchpose_stage_duration_seconds{stage}``: per request, decode and each pipeline stage (detect, infer,
  accumulate, pnp, refine);
* ``patchpose_batch_patches{model}`` and ``patchpose_batch_requests{model}``: histograms of rows and
  of requests merged into each network call; ``patchpose_queue_patches{model}``: rows waiting now;
* ``patchpose_models_ready``: 1 while ready (:attr:`service.registry.ModelRegistry.ready`);
  ``patchpose_models_failed``: models that did not load;
* ``patchpose_requests_in_flight``: requests being served, the probes and metrics not counted;
* admission (:mod:`service.admission`): ``patchpose_admission_inflight``, ``patchpose_admission_inflight_cost``,
  ``patchpose_admission_queued``, ``patchpose_admission_throughput`` (cost per busy second), and
  ``patchpose_shed_total{reason}``: requests refused; ``patchpose_cancelled_total{reason}``: requests whose work
  stopped early (``deadline``, ``client_gone``);
* ``process_*``: the process's memory, CPU and file descriptors (``process_resident_memory_bytes``).

Endpoints are labelled by route template (``/pose``), unknown paths as ``unmatched``. Every response carries
``Server-Timing: app;dur=<ms>``, the time from the request's arrival at the app to its answer's start.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, ProcessCollector, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.pipeline.timing import STAGES, Timings

LATENCY_BUCKETS_S = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048, 4096)
REQUEST_BUCKETS = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 64)
CONTENT_TYPE = CONTENT_TYPE_LATEST


@dataclass
class Metrics:
    """The app's metric families on their own registry."""

    registry: CollectorRegistry = field(default_factory=CollectorRegistry)

    def __post_init__(self) -> None:
        r = self.registry
        self.requests = Counter(
            "patchpose_requests", "HTTP requests answered", ["endpoint", "method", "status"], registry=r
        )
        self.failures = Counter(
            "patchpose_request_failures", "HTTP requests answered with an error", ["endpoint", "code"], registry=r
        )
        self.latency = Histogram(
            "patchpose_request_duration_seconds",
            "request latency",
            ["endpoint"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.stages = Histogram(
            "patchpose_stage_duration_seconds",
            "time per pipeline stage and request",
            ["stage"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.batch_patches = Histogram(
            "patchpose_batch_patches", "patches per network call", ["model"], buckets=BATCH_BUCKETS, registry=r
        )
        self.batch_requests = Histogram(
            "patchpose_batch_requests",
            "submissions merged into one network call",
            ["model"],
            buckets=REQUEST_BUCKETS,
            registry=r,
        )
        self.queue_patches = Gauge("patchpose_queue_patches", "patches waiting per model", ["model"], registry=r)
        self.models_ready = Gauge("patchpose_models_ready", "1 while the models are ready", registry=r)
        self.models_failed = Gauge("patchpose_models_failed", "models that failed to load", registry=r)
        self.admission = {
            what: Gauge(f"patchpose_admission_{what}", help_, registry=r)
            for what, help_ in (
                ("inflight", "requests admitted and computing"),
                ("inflight_cost", "estimated cost of the requests computing"),
                ("queued", "requests waiting for admission"),
                ("throughput", "cost completed per second while busy"),
            )
        }
        self.in_flight = Gauge(
            "patchpose_requests_in_flight", "requests being served (the probes and metrics not counted)", registry=r
        )
        self.shed = Counter("patchpose_shed", "requests refused by admission control", ["reason"], registry=r)
        self.cancelled = Counter("patchpose_cancelled", "requests whose work stopped early", ["reason"], registry=r)
        ProcessCollector(registry=r)

    def batch_observer(self, model: str) -> Callable[[int, int], None]:
        """A :data:`service.batching.BatchObserver` recording into the batch histograms of ``model``."""
        patches, requests = self.batch_patches.labels(model=model), self.batch_requests.labels(model=model)

        def observe(rows: int, submissions: int) -> None:
            patches.observe(rows)
            requests.observe(submissions)

        return observe

    def track_queue(self, model: str, queued: Callable[[], float]) -> None:
        """Report ``queued()`` as the queue depth of ``model`` at every scrape."""
        self.queue_patches.labels(model=model).set_function(queued)

    def track_admission(self, what: str, value: Callable[[], float]) -> None:
        """Report ``value()`` as the admission gauge ``what`` (``inflight``, ``inflight_cost``, ...) at every scrape."""
        self.admission[what].set_function(value)

    def observe_stages(self, decode_ms: float, timings: Timings) -> None:
        """Record one request's decoding and pipeline stage times (ms) in the stage histogram."""
        self.stages.labels(stage="decode").observe(decode_ms / 1000.0)
        for stage in STAGES:
            self.stages.labels(stage=stage).observe(getattr(timings, f"{stage}_ms") / 1000.0)

    def exposition(self) -> bytes:
        """The registry in the Prometheus text format."""
        return generate_latest(self.registry)


class MetricsMiddleware:
    """ASGI middleware counting every HTTP request by route template, status and error code."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500
        start = time.perf_counter()

        async def send_wrapper(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
                timing = f"app;dur={(time.perf_counter() - start) * 1e3:.1f}".encode()
                message = {**message, "headers": [*message.get("headers", []), (b"server-timing", timing)]}
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            endpoint = route_template(scope)
            m = self.metrics
            m.requests.labels(endpoint=endpoint, method=scope.get("method", ""), status=str(status)).inc()
            m.latency.labels(endpoint=endpoint).observe(time.perf_counter() - start)
            if status >= 400:
                state: dict[str, Any] = scope.get("state", {})
                m.failures.labels(endpoint=endpoint, code=str(state.get("error_code", status))).inc()


def route_template(scope: Scope) -> str:
    """The matched route's path template, ``unmatched`` when no route matched."""
    route = scope.get("route")
    path = getattr(route, "path", None)
    return path if isinstance(path, str) else "unmatched"
