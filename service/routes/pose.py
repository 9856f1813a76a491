"""``POST /pose`` (JSON or an overlay PNG) and ``POST /detect``: parse, ask the engine, shape the answer.

Each request gets a deadline (``request_timeout_s``, lowered by the client's ``X-Request-Timeout``) and passes
admission's first test before its body is read (:meth:`service.engine.Engine.arrival`); the body is read within
the deadline, and the engine's work for it stops when the deadline passes or the client hangs up
(:func:`service.routes.watch.until_disconnect`).
"""

from __future__ import annotations

from fastapi import APIRouter, Header, Query, Request, Response

from service import schemas
from service.routes.deps import budget_of, engine_of, lifecycle_of, metrics_of, settings_of
from service.routes.inputs import TIMEOUT_HEADER, pose_query, read_image_request, reject_pose_only, request_deadline
from service.routes.openapi import error_responses, image_request_body
from service.routes.responses import detect_response, pose_response
from service.routes.watch import until_disconnect

router = APIRouter(tags=["pose"])
ERRORS = error_responses(400, 401, 404, 408, 413, 415, 422, 429, 503)
JSON = "application/json"
TIMEOUT_DOC = "seconds this request may take at most (lowers the server's request_timeout_s, never raises it)"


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
    timeout: str | None = Header(default=None, alias=TIMEOUT_HEADER, description=TIMEOUT_DOC),
) -> Response:
    settings, engine = settings_of(request), engine_of(request)
    deadline = request_deadline(timeout, settings)
    engine.require_ready()
    with (
        lifecycle_of(request).tracking(deadline),
        engine.arrival(deadline) as arrival,
        budget_of(request).account() as hold,
    ):
        req = await read_image_request(request, settings, hold, deadline)
        query = pose_query(req.options, settings)

        async def work() -> Response:
            answer = await engine.pose(req.data, query, deadline, arrival)
            if overlay:
                return Response(content=await engine.overlay_png(answer), media_type="image/png")
            return Response(content=pose_response(answer).model_dump_json(), media_type=JSON)

        return await until_disconnect(request, deadline, work, metrics_of(request))


@router.post(
    "/detect",
    summary="regions where each object is found",
    response_model=schemas.DetectResponse,
    responses=ERRORS,
    openapi_extra=image_request_body(
        "the image (multipart field `image`, or `image_base64` in JSON), objects, camera, max_instances"
    ),
)
async def detect(
    request: Request, timeout: str | None = Header(default=None, alias=TIMEOUT_HEADER, description=TIMEOUT_DOC)
) -> Response:
    settings, engine = settings_of(request), engine_of(request)
    deadline = request_deadline(timeout, settings)
    engine.require_ready()
    with (
        lifecycle_of(request).tracking(deadline),
        engine.arrival(deadline) as arrival,
        budget_of(request).account() as hold,
    ):
        req = await read_image_request(request, settings, hold, deadline)
        opts = req.options
        query = pose_query(opts, settings)  # the same limits and camera as /pose
        reject_pose_only(opts)

        async def work() -> Response:
            answer = await engine.detect(
                req.data, opts.objects, opts.max_instances, deadline, arrival, query.K, query.distortion
            )
            return Response(content=detect_response(answer).model_dump_json(), media_type=JSON)

        return await until_disconnect(request, deadline, work, metrics_of(request))
