"""Reading ``/pose`` and ``/detect`` inputs: a multipart upload or a JSON body with a base64 image.

Multipart: the file field ``image`` plus text fields ``objects`` (comma-separated names), ``camera``
and ``region`` (JSON objects), ``num_patches``, ``seed``, ``max_instances``, ``quality`` (``fast`` or
``default``). JSON: a
:class:`service.schemas.PoseJSONRequest`. Both end as the encoded image bytes and one validated
:class:`service.schemas.PoseOptions`. The body is read asynchronously as it streams (a slow client holds no
thread), within the limits of :mod:`service.routes.body` and by the request's deadline (408 after it).

Every value is checked strictly: numbers are finite and in range, integers are integers (not ``true``, not
``2.0``), a JSON text field is at most :data:`MAX_JSON_DEPTH` deep before it is parsed, ``objects`` names at
least one object.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
from dataclasses import dataclass
from typing import Any

import anyio
from fastapi import Request
from pydantic import ValidationError

from service.deadline import Deadline
from service.engine import PoseQuery
from service.errors import InvalidFieldError, RequestTimeoutError, UnsupportedImageTypeError
from service.geometry import K_from_intrinsics
from service.pipeline.types import Region
from service.routes.body import BodyHold, read_body, read_form, too_large
from service.schemas import PoseJSONRequest, PoseOptions
from service.settings import Settings
from service.undistort import DISTORTION_FIELDS, distortion_or_none

MULTIPART = "multipart/form-data"
JSON = "application/json"
FORM_OVERHEAD_BYTES = 64 * 1024
JSON_FIELDS = ("camera", "region")
INT_FIELDS = ("num_patches", "seed", "max_instances")
TEXT_FIELDS = ("objects", "camera", "region", "num_patches", "seed", "max_instances", "quality")
MAX_JSON_DEPTH = 4
INTEGER = re.compile(r"[+-]?[0-9]{1,19}")
TIMEOUT_HEADER = "X-Request-Timeout"
SECONDS = re.compile(r"[0-9]{1,9}(\.[0-9]{1,9})?")


@dataclass(frozen=True)
class ImageRequest:
    """The encoded image and the validated options of one request."""

    data: bytes
    options: PoseOptions


def body_limit(settings: Settings, content_type: str) -> int:
    """Largest request body accepted, bytes: the image limit plus encoding overhead (4/3 for base64)."""
    image = settings.max_image_bytes
    return (image * 4 // 3 + FORM_OVERHEAD_BYTES) if content_type == JSON else image + FORM_OVERHEAD_BYTES


def request_deadline(header: str | None, settings: Settings) -> Deadline:
    """The request's deadline: ``request_timeout_s``, or the client's ``X-Request-Timeout`` (seconds) if lower."""
    timeout = settings.request_timeout_s
    if header is not None:
        value = header.strip()
        if not SECONDS.fullmatch(value) or not float(value) > 0:
            raise InvalidFieldError(f"{TIMEOUT_HEADER} must be a positive number of seconds", field=TIMEOUT_HEADER)
        timeout = min(timeout, float(value))
    return Deadline(timeout)


async def read_image_request(request: Request, settings: Settings, hold: BodyHold, deadline: Deadline) -> ImageRequest:
    """Parse a multipart or JSON ``request``; typed 4xx errors for anything malformed, 408 when the body has not
    arrived by ``deadline``."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type not in (MULTIPART, JSON):
        raise UnsupportedImageTypeError(
            f"send {MULTIPART} (field 'image') or {JSON} (field 'image_base64'), not {content_type or 'no type'}"
        )
    limit = body_limit(settings, content_type)
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise too_large(int(declared), limit)
    remaining = deadline.remaining_s()
    try:
        with anyio.fail_after(None if math.isinf(remaining) else remaining):
            if content_type == JSON:
                return from_json(await read_body(request, limit, hold))
            form = await read_form(request, limit, settings.max_image_bytes, hold)
    except TimeoutError as exc:
        raise RequestTimeoutError("the request body did not arrive before the request's deadline") from exc
    return ImageRequest(data=form.image, options=options_from_form(form.fields))


def from_json(body: bytes) -> ImageRequest:
    """A JSON body (:class:`PoseJSONRequest`) -> the image bytes and the options."""
    try:
        parsed = PoseJSONRequest.model_validate_json(body, strict=True)
    except ValidationError as exc:
        raise invalid_options(exc) from exc
    encoded = parsed.image_base64
    if encoded.startswith("data:") and "," in encoded:
        encoded = encoded.split(",", 1)[1]
    try:
        data = base64.b64decode(encoded, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise InvalidFieldError(f"image_base64 is not valid base64: {exc}", field="image_base64") from exc
    options = {k: getattr(parsed, k) for k in PoseOptions.model_fields}
    return ImageRequest(data=data, options=PoseOptions(**options))


def json_depth(text: str) -> int:
    """How deeply the arrays and objects of JSON ``text`` nest (brackets inside strings ignored)."""
    depth = deepest = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth -= 1
    return deepest


def reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a finite number")


def json_field(key: str, text: str) -> Any:
    """A multipart JSON text field, parsed once it is known to nest at most :data:`MAX_JSON_DEPTH` deep."""
    if json_depth(text) > MAX_JSON_DEPTH:
        raise InvalidFieldError(f"{key} nests deeper than {MAX_JSON_DEPTH} levels", field=key)
    try:
        value = json.loads(text, parse_constant=reject_constant)
    except ValueError as exc:  # json.JSONDecodeError, a non-finite constant, an integer of too many digits
        raise InvalidFieldError(f"{key} must be a JSON object of finite numbers: {exc}", field=key) from exc
    if not isinstance(value, dict):
        raise InvalidFieldError(f"{key} must be a JSON object, not {type(value).__name__}", field=key)
    return value


def int_field(key: str, text: str) -> int:
    if not INTEGER.fullmatch(text):
        raise InvalidFieldError(f"{key} must be an integer", field=key)
    return int(text)


def options_from_form(fields: dict[str, str]) -> PoseOptions:
    """Multipart text fields -> :class:`PoseOptions` (``objects`` comma-separated, ``camera``/``region`` JSON)."""
    unknown = sorted(set(fields) - set(TEXT_FIELDS))
    if unknown:
        raise InvalidFieldError(f"unknown field(s): {', '.join(unknown)}; known: image, {', '.join(TEXT_FIELDS)}")
    values: dict[str, Any] = {k: v.strip() for k, v in fields.items() if v.strip() != ""}
    if "objects" in values:
        values["objects"] = [o.strip() for o in values["objects"].split(",") if o.strip()]
    for key in JSON_FIELDS:
        if key in values:
            values[key] = json_field(key, values[key])
    for key in INT_FIELDS:
        if key in values:
            values[key] = int_field(key, values[key])
    try:
        return PoseOptions.model_validate(values, strict=True)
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
    dist = None if cam is None else distortion_or_none([getattr(cam, k) for k in DISTORTION_FIELDS])
    return PoseQuery(
        objects=options.objects,
        K=None if cam is None else K_from_intrinsics(cam.fx, cam.fy, cam.cx, cam.cy),
        distortion=dist,
        region=None if reg is None else Region(x=reg.x, y=reg.y, w=reg.w, h=reg.h),
        num_patches=options.num_patches,
        seed=options.seed,
        max_instances=options.max_instances,
        quality=options.quality,
    )


def reject_pose_only(options: PoseOptions) -> None:
    """422 when ``/detect`` gets an option that only ``/pose`` uses."""
    given = [k for k in ("region", "num_patches", "seed", "quality") if getattr(options, k) is not None]
    if given:
        raise InvalidFieldError(f"/detect does not take {', '.join(given)} (only objects, camera and max_instances)")
