"""OpenAPI documentation of the hand-parsed ``/pose`` and ``/detect`` bodies and of the error responses."""

from __future__ import annotations

import json
from typing import Any

from service.schemas import CAMERA_EXAMPLE, REGION_EXAMPLE, ErrorBody

MULTIPART_SCHEMA: dict[str, Any] = {
    "type": "object",
    "required": ["image"],
    "properties": {
        "image": {"type": "string", "format": "binary", "description": "JPEG or PNG file"},
        "objects": {"type": "string", "description": "comma-separated object names; default all", "example": "ape"},
        "camera": {
            "type": "string",
            "description": "JSON {fx, fy, cx, cy} in px; default: each model's training camera",
            "example": json.dumps(CAMERA_EXAMPLE),
        },
        "region": {
            "type": "string",
            "description": "JSON {x, y, w, h} in px: skip detection and estimate here",
            "example": json.dumps(REGION_EXAMPLE),
        },
        "num_patches": {"type": "integer", "minimum": 1, "description": "patches per region", "example": 64},
        "seed": {"type": "integer", "minimum": 0, "description": "seed of the patch sampling", "example": 0},
        "max_instances": {"type": "integer", "minimum": 1, "description": "instances per object", "example": 1},
    },
}


def image_request_body(summary: str) -> dict[str, Any]:
    """``openapi_extra`` for a route reading ``image`` as multipart or base64 JSON."""
    return {
        "requestBody": {
            "required": True,
            "description": summary,
            "content": {
                "multipart/form-data": {"schema": MULTIPART_SCHEMA},
                "application/json": {
                    "schema": {"$ref": "#/components/schemas/PoseJSONRequest"},
                    "example": {
                        "image_base64": "iVBORw0KGgoAAAANSUhEUgAA...",
                        "objects": ["ape"],
                        "camera": CAMERA_EXAMPLE,
                        "num_patches": 64,
                        "seed": 0,
                    },
                },
            },
        }
    }


ERROR_EXAMPLES: dict[int, list[tuple[str, str]]] = {
    400: [("not_an_image", "the data is not a JPEG or PNG image"), ("truncated_image", "the PNG is truncated")],
    401: [("unauthorized", "a valid API key is required: Authorization: Bearer <key>")],
    404: [("unknown_object", "unknown object(s): duck")],
    408: [("request_timeout", "the request body did not arrive before the request's deadline")],
    413: [
        ("too_large", "the image has 30000000 bytes, more than the limit of 20971520"),
        ("too_costly", "the request's estimated cost is 70000, more than the limit of 40000: send a region, ..."),
    ],
    415: [("unsupported_media_type", "gif images are not supported; send JPEG or PNG")],
    422: [("invalid_field", "camera must be a JSON object: Expecting value: line 1 column 1 (char 0)")],
    429: [("rate_limited", "too many requests from this client")],
    503: [
        ("not_ready", "models are still loading"),
        ("overloaded", "the service is overloaded: the estimated wait is 7.5 s"),
        ("deadline_exceeded", "the request's deadline of 30 s passed"),
        ("shutting_down", "the service is shutting down"),
        ("model_unavailable", "model(s) not loaded: duck"),
    ],
}
RETRY_AFTER = {"Retry-After": {"description": "seconds to wait", "schema": {"type": "integer"}}}


def error_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """``responses`` entries documenting the JSON error body of each status, with examples."""
    out: dict[int | str, dict[str, Any]] = {}
    for status in statuses:
        examples = {code: {"value": {"error": msg, "code": code}} for code, msg in ERROR_EXAMPLES[status]}
        entry: dict[str, Any] = {"model": ErrorBody, "content": {"application/json": {"examples": examples}}}
        if status in (429, 503):
            entry["headers"] = RETRY_AFTER
        out[status] = entry
    return out
