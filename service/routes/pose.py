"""``POST /pose`` (JSON or an overlay PNG) and ``POST /detect``: parse, ask the engine, shape the answer."""

from __future__ import annotations

from fastapi import APIRouter, Query, Request, Response

from service import schemas
from service.routes.deps import engine_of, settings_of
from service.routes.inputs import pose_query, read_image_request, reject_pose_only
from service.routes.openapi import error_responses, image_request_body
from service.routes.responses import detect_response, pose_response

router = APIRouter(tags=["pose"])
ERRORS = error_responses(400, 404, 413, 415, 422, 503)
JSON = "application/json"


@router.post(
    "/pose",
    summary="6-DoF poses of the objects in an image",
    response_model=schemas.PoseResponse,
    responses={200: {"content": {"image/png": {}}, "description": "poses (JSON), or the overlay PNG"}, **ERRORS},
    openapi_extra=image_request_body("the image (multipart field `image`, or `image_base64` in JSON) and options"),
)
async def pose(
    request: Request,
    overlay: bool = Query(default=False, description="answer with a PNG of the image with each 3D box drawn"),
) -> Response:
    settings, engine = settings_of(request), engine_of(request)
    engine.require_ready()
    req = await read_image_request(request, settings)
    answer = await engine.pose(req.data, pose_query(req.options, settings))
    if overlay:
        return Response(content=await engine.overlay_png(answer), media_type="image/png")
    return Response(content=pose_response(answer).model_dump_json(), media_type=JSON)


@router.post(
    "/detect",
    summary="regions where each object is found",
    response_model=schemas.DetectResponse,
    responses=ERRORS,
    openapi_extra=image_request_body("the image (multipart field `image`, or `image_base64` in JSON), objects"),
)
async def detect(request: Request) -> Response:
    settings, engine = settings_of(request), engine_of(request)
    engine.require_ready()
    req = await read_image_request(request, settings)
    opts = req.options
    pose_query(opts, settings)  # the same limits as /pose
    reject_pose_only(opts)
    answer = await engine.detect(req.data, opts.objects, opts.max_instances)
    return Response(content=detect_response(answer).model_dump_json(), media_type=JSON)
