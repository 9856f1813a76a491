"""``GET /models``: the loaded models and the metadata their ONNX files carry (models that failed to load are
in ``/health/ready``)."""

from __future__ import annotations

from fastapi import APIRouter, Request

from service import schemas
from service.routes.deps import registry_of
from service.routes.openapi import error_responses

router = APIRouter(tags=["models"])


@router.get("/models", summary="loaded models and their metadata", responses=error_responses(503))
async def list_models(request: Request) -> schemas.ModelsResponse:
    served = registry_of(request).require_serving()
    return schemas.ModelsResponse(
        models=[
            schemas.ModelInfo(name=name, metadata=m.model.meta, has_mesh=m.model.mesh_path is not None)
            for name, m in served.items()
        ]
    )
