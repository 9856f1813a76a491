"""``GET /metrics`` in the Prometheus text format (an ``async`` handler: never waits for the engine's threads)."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response

from service.routes.deps import metrics_of
from service.telemetry import CONTENT_TYPE

router = APIRouter(tags=["metrics"])


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def metrics(request: Request) -> Response:
    return Response(content=metrics_of(request).exposition(), media_type=CONTENT_TYPE)
