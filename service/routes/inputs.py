"""Reading ``/pose`` and ``/detect`` inputs: a multipart upload or a JSON body with a base64 image.

Multipart: the file field ``image`` plus text fields ``objects`` (comma-separated names), ``camera``
and ``region`` (JSON objects), ``num_patches``, ``seed``, ``max_instances``. JSON: a
:class:`service.schemas.PoseJSONRequest`. Both end as the encoded image bytes and one validated
:class:`service.schemas.PoseOptions`; the body is read asynchronously (a slow client holds no thread).
"""

from __future__ import annotations

import base64
import binascii
import json
from dataclasses import dataclass
from typing import Any

from fastapi import Request
from pydantic import ValidationError
from starlette.datastructures import UploadFile

from service.engine import PoseQuery
from service.errors import ImageTooLargeError, InvalidFieldError, UnsupportedImageTypeError
from service.geometry import K_from_intrinsics
from service.pipeline.types import Region
from service.schemas import PoseJSONRequest, PoseOptions
from service.settings import Settings

MULTIPART = "multipart/form-data"
JSON = "application/json"
FORM_OVERHEAD_BYTES = 64 * 1024
MAX_FORM_FIELDS = 16
JSON_FIELDS = ("camera", "region")
TEXT_FIELDS = ("objects", "camera", "region", "num_patches", "seed", "max_instances")


@dataclass(frozen=True)
class ImageRequest:
    """The encoded image and the validated options of one request."""

    data: bytes
    options: PoseOptions


def body_limit(settings: Settings, content_type: str) -> int:
    """Largest request body accepted, bytes: the image limit plus encoding overhead (4/3 for base64)."""
    image = settings.max_image_bytes
    return (image * 4 // 3 + FORM_OVERHEAD_BYTES) if content_type == JSON else image + FORM_OVERHEAD_BYTES


def too_large(size: int, limit: int) -> ImageTooLargeError:
    return ImageTooLargeError(f"the request body has {size} bytes, more than the limit of {limit}", max_bytes=limit)


async def read_image_request(request: Request, settings: Settings) -> ImageRequest:
    """Parse a multipart or JSON ``request``; typed 4xx errors for anything malformed."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type not in (MULTIPART, JSON):
        raise UnsupportedImageTypeError(
            f"send {MULTIPART} (field 'image') or {JSON} (field 'image_base64'), not {content_type or 'no type'}"
        )
    limit = body_limit(settings, content_type)
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise too_large(int(declared), limit)
    if content_type == JSON:
        return await _from_json(request, limit)
    return await _from_multipart(request, settings)


async def _read_body(request: Request, limit: int) -> bytes:
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise too_large(size, limit)
        chunks.append(chunk)
    return b"".join(chunks)


async def _from_json(request: Request, limit: int) -> ImageRequest:
    body = await _read_body(request, limit)
    try:
        parsed = PoseJSONRequest.model_validate_json(body)
    except ValidationError as exc:
        raise invalid_options(exc) from exc
    encoded = parsed.image_base64
    if encoded.startswith("data:") and "," in encoded:
        encoded = encoded.split(",", 1)[1]
    try:
        data = base64.b64decode(encoded, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InvalidFieldError(f"image_base64 is not valid base64: {exc}", field="image_base64") from exc
    return ImageRequest(data=data, options=PoseOptions(**parsed.model_dump(exclude={"image_base64"})))


async def _from_multipart(request: Request, settings: Settings) -> ImageRequest:
    form = await request.form(max_files=1, max_fields=MAX_FORM_FIELDS)
    try:
        image = form.get("image")
        if image is None:
            raise InvalidFieldError("the multipart field 'image' (a JPEG or PNG file) is required", field="image")
        if not isinstance(image, UploadFile):
            raise InvalidFieldError("the multipart field 'image' must be a file, not text", field="image")
        if image.size is not None and image.size > settings.max_image_bytes:
            raise ImageTooLargeError(
                f"the image has {image.size} bytes, more than the limit of {settings.max_image_bytes}",
                bytes=image.size,
                max_bytes=settings.max_image_bytes,
            )
        data = await image.read(settings.max_image_bytes + 1)
        if len(data) > settings.max_image_bytes:
            raise ImageTooLargeError(
                f"the image is larger than the limit of {settings.max_image_bytes} bytes",
                max_bytes=settings.max_image_bytes,
            )
        fields: dict[str, str] = {}
        for key, value in form.multi_items():
            if key == "image":
                continue
            if not isinstance(value, str):
                raise InvalidFieldError(f"the multipart field {key!r} must be text, not a file", field=key)
            fields[key] = value
        return ImageRequest(data=data, options=options_from_form(fields))
    finally:
        await form.close()


def options_from_form(fields: dict[str, str]) -> PoseOptions:
    """Multipart text fields -> :class:`PoseOptions` (``objects`` comma-separated, ``camera``/``region`` JSON)."""
    unknown = sorted(set(fields) - set(TEXT_FIELDS))
    if unknown:
        raise InvalidFieldError(f"unknown field(s): {', '.join(unknown)}; known: image, {', '.join(TEXT_FIELDS)}")
    values: dict[str, Any] = {k: v for k, v in fields.items() if v.strip() != ""}
    if "objects" in values:
        values["objects"] = [o.strip() for o in values["objects"].split(",") if o.strip()]
    for key in JSON_FIELDS:
        if key in values:
            try:
                values[key] = json.loads(values[key])
            except json.JSONDecodeError as exc:
                raise InvalidFieldError(f"{key} must be a JSON object: {exc}", field=key) from exc
    try:
        return PoseOptions.model_validate(values)
    except ValidationError as exc:
        raise invalid_options(exc) from exc


def invalid_options(exc: ValidationError) -> InvalidFieldError:
    """A 422 listing each problem of a validation error as ``{"field", "message"}``."""
    problems = [{"field": ".".join(str(p) for p in e["loc"]), "message": e["msg"]} for e in exc.errors()]
    summary = "; ".join(f"{p['field'] or 'body'}: {p['message']}" for p in problems)
    return InvalidFieldError(f"invalid request: {summary}", problems=problems)


def pose_query(options: PoseOptions, settings: Settings) -> PoseQuery:
    """The engine's query of validated ``options``; 422 when ``num_patches`` or ``max_instances`` exceed the
    configured limits."""
    if options.num_patches is not None and options.num_patches > settings.max_num_patches:
        raise InvalidFieldError(f"num_patches must be at most {settings.max_num_patches}", field="num_patches")
    if options.max_instances is not None and options.max_instances > settings.max_instances_limit:
        raise InvalidFieldError(f"max_instances must be at most {settings.max_instances_limit}", field="max_instances")
    cam, reg = options.camera, options.region
    return PoseQuery(
        objects=options.objects,
        K=None if cam is None else K_from_intrinsics(cam.fx, cam.fy, cam.cx, cam.cy),
        region=None if reg is None else Region(x=reg.x, y=reg.y, w=reg.w, h=reg.h),
        num_patches=options.num_patches,
        seed=options.seed,
        max_instances=options.max_instances,
    )


def reject_pose_only(options: PoseOptions) -> None:
    """422 when ``/detect`` gets an option that only ``/pose`` uses."""
    given = [k for k in ("camera", "region", "num_patches", "seed") if getattr(options, k) is not None]
    if given:
        raise InvalidFieldError(f"/detect does not take {', '.join(given)} (only objects and max_instances)")
