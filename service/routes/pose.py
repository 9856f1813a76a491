"""``POST /pose`` (JSON or an overlay PNG) and ``POST /detect``."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import anyio
from fastapi import APIRouter, Query, Request, Response

from service import estimator as est
from service import schemas
from service.routes.deps import metrics_of, registry_of, settings_of
from service.routes.inputs import read_image_request
from service.routes.openapi import error_responses, image_request_body
from service.routes.results import (
    Found,
    add_timings,
    camera_K,
    check_limits,
    decode_in_thread,
    detection_schema,
    overlay_png,
    per_object,
    pose_instance,
    region_in_image,
    reject_pose_only,
)

if TYPE_CHECKING:
    from service.app import ServedModel

router = APIRouter(tags=["pose"])
ERRORS = error_responses(400, 404, 413, 415, 422, 503)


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
    settings, registry = settings_of(request), registry_of(request)
    registry.require_ready()
    req = await read_image_request(request, settings)
    opts = req.options
    check_limits(opts, settings)
    selected = registry.select(opts.objects)
    t0 = time.perf_counter()
    image, decode_ms = await decode_in_thread(req.data, settings.image_limits())
    height, width = image.shape[:2]
    cell = max(m.model.meta.heatmap_scale_px for m in selected)
    region = region_in_image(opts.region, width, height, cell)
    K = camera_K(opts.camera)

    def run(served: ServedModel) -> tuple[list[est.PoseResult], est.Timings]:
        return served.estimator.estimate(image, K, region, opts.num_patches, opts.seed, opts.max_instances)

    outputs = await per_object(selected, run)
    timings = schemas.Timings(decode_ms=decode_ms)
    found: list[Found] = []
    for served, (poses, t) in zip(selected, outputs, strict=True):
        add_timings(timings, t)
        Km = served.model.meta.camera.K() if K is None else K
        found += [Found(served, p, Km) for p in poses]
    found.sort(key=lambda f: -f.pose.score)
    metrics_of(request).observe_stages(timings.model_dump())
    if overlay:
        names = [m.name for m in selected]
        png = await anyio.to_thread.run_sync(overlay_png, image, found, names)
        return Response(content=png, media_type="image/png")
    timings.total_ms = (time.perf_counter() - t0) * 1e3
    body = schemas.PoseResponse(
        image_width=width,
        image_height=height,
        instances=[pose_instance(f.served.name, f.pose) for f in found],
        timings_ms=timings,
    )
    return Response(content=body.model_dump_json(), media_type="application/json")


@router.post(
    "/detect",
    summary="regions where each object is found",
    response_model=schemas.DetectResponse,
    responses=ERRORS,
    openapi_extra=image_request_body("the image (multipart field `image`, or `image_base64` in JSON), objects"),
)
async def detect(request: Request) -> Response:
    settings, registry = settings_of(request), registry_of(request)
    registry.require_ready()
    req = await read_image_request(request, settings)
    opts = req.options
    check_limits(opts, settings)
    reject_pose_only(opts)
    selected = registry.select(opts.objects)
    t0 = time.perf_counter()
    image, decode_ms = await decode_in_thread(req.data, settings.image_limits())

    def run(served: ServedModel) -> tuple[list[est.Detection], est.Timings]:
        t = est.Timings()
        return served.estimator.detect(image, opts.max_instances, t), t

    outputs = await per_object(selected, run)
    timings = schemas.Timings(decode_ms=decode_ms)
    detections: list[schemas.Detection] = []
    for served, (found, t) in zip(selected, outputs, strict=True):
        add_timings(timings, t)
        detections += [detection_schema(served.name, d) for d in found]
    detections.sort(key=lambda d: -d.score)
    metrics_of(request).observe_stages(timings.model_dump())
    timings.total_ms = (time.perf_counter() - t0) * 1e3
    body = schemas.DetectResponse(
        image_width=image.shape[1], image_height=image.shape[0], detections=detections, timings_ms=timings
    )
    return Response(content=body.model_dump_json(), media_type="application/json")
