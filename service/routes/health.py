"""Kubernetes-style health: ``/health/live`` (the process answers) and ``/health/ready`` (every model is warm)."""

from __future__ import annotations

from fastapi import APIRouter, Request

from service import schemas
from service.routes.deps import registry_of
from service.routes.openapi import error_responses

router = APIRouter(prefix="/health", tags=["health"])


@router.get("/live", summary="liveness: the server is up")
def live() -> schemas.Health:
    return schemas.Health(status="ok")


@router.get("/ready", summary="readiness: every model is loaded and warmed up", responses=error_responses(503))
def ready(request: Request) -> schemas.Health:
    served = registry_of(request).require_ready()
    return schemas.Health(status="ok", models=list(served))
