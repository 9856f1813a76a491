"""``GET /docs``: the OpenAPI schema as one self-contained HTML page (no script, no asset from anywhere else).

FastAPI's Swagger UI and ReDoc pages load their code from a CDN; this page is rendered on the server from
``app.openapi()`` and sent with a ``Content-Security-Policy`` that lets the browser load nothing else. The raw
schema is ``/openapi.json``. Both exist only while the ``docs`` setting is on.
"""

from __future__ import annotations

import json
from html import escape
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

router = APIRouter()
CSP = "default-src 'none'; style-src 'unsafe-inline'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'"
STYLE = """body{font:15px/1.45 system-ui,sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;color:#222}
h2{margin-top:2.2rem;border-bottom:1px solid #ccc}code,pre{background:#f4f4f4;border-radius:3px;padding:0 .25em}
pre{padding:.5em;overflow-x:auto}table{border-collapse:collapse}td,th{border:1px solid #ddd;padding:.2em .5em;
text-align:left;vertical-align:top}.m{font-weight:bold;text-transform:uppercase}"""


def _schema_rows(schema: dict[str, Any]) -> str:
    rows = []
    required = set(schema.get("required", []))
    for name, prop in schema.get("properties", {}).items():
        kind = prop.get("type") or prop.get("$ref", "").rsplit("/", 1)[-1] or "any"
        desc = prop.get("description", "")
        flag = " (required)" if name in required else ""
        cells = (f"<code>{escape(name)}</code>{flag}", escape(str(kind)), escape(desc))
        rows.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
    return "<table><tr><th>field</th><th>type</th><th>description</th></tr>" + "".join(rows) + "</table>"


def _operation(path: str, method: str, op: dict[str, Any]) -> str:
    out = [f"<h3><span class=m>{escape(method)}</span> <code>{escape(path)}</code></h3>"]
    out.append(f"<p>{escape(op.get('summary', ''))}</p>")
    params = op.get("parameters", [])
    if params:
        items = "".join(
            f"<li><code>{escape(p['name'])}</code> ({escape(p.get('in', ''))}): {escape(p.get('description', ''))}</li>"
            for p in params
        )
        out.append(f"<p>Parameters:</p><ul>{items}</ul>")
    for content_type, body in op.get("requestBody", {}).get("content", {}).items():
        out.append(f"<p>Body <code>{escape(content_type)}</code>:</p>")
        if "properties" in body.get("schema", {}):
            out.append(_schema_rows(body["schema"]))
        if "example" in body:
            out.append(f"<pre>{escape(json.dumps(body['example'], indent=2))}</pre>")
    codes = ", ".join(escape(str(code)) for code in op.get("responses", {}))
    out.append(f"<p>Responses: {codes}</p>")
    return "\n".join(out)


def render(spec: dict[str, Any]) -> str:
    """The HTML page of an OpenAPI ``spec``: every operation, its parameters, bodies and statuses, the schemas."""
    info = spec.get("info", {})
    parts = [
        "<!doctype html><html lang=en><head><meta charset=utf-8>",
        f"<title>{escape(info.get('title', 'API'))} API</title><style>{STYLE}</style></head><body>",
        f"<h1>{escape(info.get('title', ''))} {escape(info.get('version', ''))}</h1>",
        f"<p>{escape(info.get('description', ''))}</p><p>The schema: <code>/openapi.json</code>.</p>",
        "<h2>Endpoints</h2>",
    ]
    for path, methods in spec.get("paths", {}).items():
        parts += [_operation(path, method, op) for method, op in methods.items()]
    parts.append("<h2>Schemas</h2>")
    for name, schema in spec.get("components", {}).get("schemas", {}).items():
        parts.append(f"<h3 id='{escape(name)}'>{escape(name)}</h3><p>{escape(schema.get('description', ''))}</p>")
        if "properties" in schema:
            parts.append(_schema_rows(schema))
    parts.append("</body></html>")
    return "\n".join(parts)


@router.get("/docs", include_in_schema=False)
async def docs(request: Request) -> HTMLResponse:
    return HTMLResponse(render(request.app.openapi()), headers={"Content-Security-Policy": CSP})
