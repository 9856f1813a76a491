"""Kubernetes-style health: ``/health/live`` (the process answers) and ``/health/ready`` (it should get traffic).

Both are ``async`` handlers that only read state: they run on the event loop, never wait for the engine's
threads, and answer at once however loaded the process is. Liveness is always 200. Readiness is 503 while the
models load, when none loaded (or, with ``ready_requires_all_models``, any failed), while draining, and, if
``readiness_overload_s`` is set, after shedding load that long; its body names the models served and those that
failed to load, with why (no paths).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from service import schemas
from service.errors import NotReadyError
from service.routes.deps import engine_of, lifecycle_of, registry_of, settings_of
from service.routes.openapi import error_responses

router = APIRouter(prefix="/health", tags=["health"])


@router.get("/live", summary="liveness: the server is up", response_model=schemas.Health)
async def live() -> JSONResponse:
    return JSONResponse(schemas.Health(status="ok").model_dump(exclude_none=True))


@router.get(
    "/ready",
    summary="readiness: the models are loaded and warmed up, and the server takes requests",
    response_model=schemas.Health,
    responses=error_responses(503),
)
async def ready(request: Request) -> JSONResponse:
    registry, settings = registry_of(request), settings_of(request)
    served = registry.require_ready()
    details: dict[str, Any] = {"models": sorted(served), "failed": dict(registry.failures)}
    if lifecycle_of(request).draining:
        raise NotReadyError("the service is shutting down", retry_after_s=settings.retry_after_s, **details)
    limit = settings.readiness_overload_s
    shedding = engine_of(request).admission.shedding_for_s()
    if limit is not None and shedding >= limit:
        raise NotReadyError(
            f"the service has been shedding load for {shedding:.0f} s", retry_after_s=settings.retry_after_s, **details
        )
    health = schemas.Health(status="ok", models=list(served), failed=dict(registry.failures) or None)
    return JSONResponse(health.model_dump(exclude_none=True))
