"""The app factory and its lifespan: the settings, the model registry, the engine, the routes, one error handler.

At start-up the lifespan starts a loader thread (:meth:`service.registry.ModelRegistry.load`), so
``/health/live`` answers while models load; ``/health/ready`` turns 200 once the models are loaded and warm.
Routes (:mod:`service.routes`) parse and shape; the :class:`service.engine.Engine` schedules, behind its
:class:`service.admission.Admission`. Around the routes, outermost first: the request metrics
(:mod:`service.telemetry`), the requests in flight and the drain (:mod:`service.lifecycle`), the API keys and the
rate limit (:mod:`service.security`). ``/docs`` is a self-contained page (:mod:`service.routes.docs`) or, with the
``docs`` setting off, absent with ``/openapi.json``.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel

from service.admission import Admission
from service.engine import Engine
from service.errors import install_error_handler
from service.lifecycle import Lifecycle, LifecycleMiddleware
from service.memory import MemoryTrimmer
from service.registry import ModelRegistry
from service.routes import docs, health, metrics, models, pose
from service.routes.body import BodyBudget
from service.schemas import PoseJSONRequest
from service.security import ApiKeys, RateLimiter, SecurityMiddleware
from service.settings import Settings
from service.telemetry import Metrics, MetricsMiddleware

API_DESCRIPTION = """\
6-DoF object pose from a single RGB image, robust to partial occlusion (patch heatmaps, Oberweger et
al., ECCV 2018). Poses map model to camera coordinates in the OpenCV camera frame; translations are
in millimetres, image coordinates in pixels, quaternions scalar first (w, x, y, z).
"""


def openapi_with_schemas(app: FastAPI, extra: tuple[type[BaseModel], ...]) -> Callable[[], dict[str, Any]]:
    """``app.openapi`` that also lists ``extra`` models (used by hand-written request bodies) in components."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        for model in extra:
            js = model.model_json_schema(ref_template="#/components/schemas/{model}")
            for name, definition in js.pop("$defs", {}).items():
                components.setdefault(name, definition)
            components.setdefault(model.__name__, js)
        app.openapi_schema = schema
        return schema

    return openapi


def admission_value(admission: Admission, what: str) -> float:
    return float(getattr(admission, what))


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service: every model under ``settings.models_dir``, loaded when the app starts."""
    s = settings or Settings()
    metrics_ = Metrics()
    registry = ModelRegistry(s, metrics_)
    admission = Admission(s.admission(), on_shed=lambda reason: metrics_.shed.labels(reason=reason).inc())
    for what in ("inflight", "inflight_cost", "queued", "throughput"):
        metrics_.track_admission(what, functools.partial(admission_value, admission, what))
    trimmer = MemoryTrimmer()
    lifecycle = Lifecycle(trimmer=trimmer, retry_after_s=s.retry_after_s)
    metrics_.in_flight.set_function(lambda: float(lifecycle.inflight))

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        loader = threading.Thread(target=registry.load, name="model-loader", daemon=True)
        loader.start()
        trimmer.start()
        try:
            yield
        finally:
            loader.join()
            registry.close()
            trimmer.close()

    app = FastAPI(
        title="patchpose",
        version="0.1.0",
        description=API_DESCRIPTION,
        lifespan=lifespan,
        openapi_url="/openapi.json" if s.docs else None,
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = s
    app.state.metrics = metrics_
    app.state.registry = registry
    app.state.lifecycle = lifecycle
    app.state.body_budget = BodyBudget(s.max_buffered_body_bytes, s.retry_after_s)
    app.state.engine = Engine(registry, s.image_limits(), metrics_, admission, s.max_request_cost)
    install_error_handler(app, s.retry_after_s)
    keys = ApiKeys(k.get_secret_value() for k in s.api_keys)
    limiter = None if s.rate_limit_per_s is None else RateLimiter(s.rate_limit_per_s, s.rate_limit_burst)
    app.add_middleware(SecurityMiddleware, keys=keys, limiter=limiter)
    app.add_middleware(LifecycleMiddleware, lifecycle=lifecycle)
    app.add_middleware(MetricsMiddleware, metrics=metrics_)
    for module in (pose, models, health, metrics):
        app.include_router(module.router)
    if s.docs:
        app.include_router(docs.router)
    app.openapi = openapi_with_schemas(app, (PoseJSONRequest,))  # type: ignore[method-assign]
    return app
