"""service.routes.body through the ASGI app: bodies counted while they stream, refused at the limit with or without
a Content-Length, nothing spooled to disk, the multipart structure bounded, the process's body memory bounded."""

from __future__ import annotations

import asyncio
import tempfile
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

import anyio
import httpx
import pytest
from fastapi import FastAPI

from service.app import create_app
from tests.service.conftest import LOAD_TIMEOUT_S, make_settings, registry

LIMIT = 256 * 1024  # max_image_bytes of these tests
BOUNDARY = "testboundary"
MULTIPART = {"Content-Type": f"multipart/form-data; boundary={BOUNDARY}"}


def part(name: str, data: bytes, filename: str | None = None) -> bytes:
    file = f'; filename="{filename}"' if filename else ""
    return f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="{name}"{file}\r\n\r\n'.encode() + data + b"\r\n"


END = f"--{BOUNDARY}--\r\n".encode()


class Counted:
    """An async body of ``chunks`` that counts what the server pulled."""

    def __init__(self, chunks: list[bytes]) -> None:
        self.chunks = chunks
        self.sent = 0

    async def __aiter__(self) -> AsyncIterator[bytes]:
        for c in self.chunks:
            self.sent += len(c)
            yield c


async def with_app(app: FastAPI, body: Callable[[httpx.AsyncClient], Awaitable[Any]]) -> Any:
    async with app.router.lifespan_context(app):
        assert await anyio.to_thread.run_sync(registry(app).wait_loaded, LOAD_TIMEOUT_S)
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://patchpose") as client:
            return await body(client)


@pytest.fixture
def app(models_dir: Path) -> FastAPI:
    """A fresh app per test: an app's lifespan runs once."""
    return create_app(make_settings(models_dir, max_image_bytes=LIMIT))


def post(app: FastAPI, content: Any, headers: dict[str, str], path: str = "/pose") -> httpx.Response:
    async def call(client: httpx.AsyncClient) -> httpx.Response:
        return await client.post(path, content=content, headers=headers)

    response: httpx.Response = asyncio.run(with_app(app, call))
    return response


@pytest.mark.parametrize("declared", [False, True])
def test_a_multipart_body_is_refused_at_the_chunk_that_passes_the_limit(app: FastAPI, declared: bool) -> None:
    chunk = b"\0" * 65536
    chunks = [part("objects", b"ape"), part("image", b"", "x.png")[:-2], *[chunk] * 200, b"\r\n", END]
    body = Counted(chunks)
    headers = dict(MULTIPART)
    if declared:
        headers["Content-Length"] = str(sum(map(len, chunks)))
    r = post(app, body, headers)
    assert (r.status_code, r.json()["code"]) == (413, "too_large")
    total = sum(map(len, chunks))
    if declared:
        assert body.sent == 0  # refused from its Content-Length, nothing read
    else:
        assert body.sent <= LIMIT + 64 * 1024 + 2 * len(chunk) < total  # counted while streaming, not read whole


def test_a_json_body_streamed_without_a_length_is_refused_at_its_limit(app: FastAPI) -> None:
    body = Counted([b'{"image_base64": "'] + [b"A" * 65536] * 100 + [b'"}'])
    r = post(app, body, {"Content-Type": "application/json"})
    assert (r.status_code, r.json()["code"]) == (413, "too_large")
    assert body.sent < 100 * 65536


def test_nothing_is_spooled_to_disk(app: FastAPI, image_png: bytes, monkeypatch: pytest.MonkeyPatch) -> None:
    spool = Path(tempfile.mkdtemp())
    monkeypatch.setattr(tempfile, "tempdir", str(spool))
    padding = part("objects", b"ape")
    r = post(app, padding + part("image", image_png + b"\0" * (200 * 1024), "x.png") + END, MULTIPART)
    assert r.status_code in (200, 400)  # trailing zeros after IEND: decoded or refused, never spooled
    assert list(spool.iterdir()) == []


@pytest.mark.parametrize(
    ("body", "status", "match"),
    [
        (b"".join(part(f"f{i}", b"1") for i in range(20)) + END, 422, "more than 16 parts"),
        (part("objects", b"a" * 5000) + part("image", b"x", "x.png") + END, 422, "has more than 4096 bytes"),
        (part("image", b"x", "a.png") + part("image", b"y", "b.png") + END, 422, "given twice"),
        (part("seed", b"1") + part("seed", b"2") + part("image", b"x", "a.png") + END, 422, "given twice"),
        (part("image", b"x") + END, 422, "must be a file"),
        (part("objects", b"ape", "o.txt") + part("image", b"x", "a.png") + END, 422, "must be text"),
        (part("objects", b"\xff\xfe") + part("image", b"x", "a.png") + END, 422, "not UTF-8"),
        (part("objects", b"ape") + END, 422, "'image' (a JPEG or PNG file) is required"),
        (part("image", b"x", "a.png"), 400, "before its closing boundary"),
        (b"--testboundary\r\nContent-Type: text/plain\r\n\r\nx\r\n" + END, 400, "no name"),
        (b"garbage without any boundary", 400, "boundary"),
    ],
)
def test_the_multipart_structure_is_bounded_and_checked(app: FastAPI, body: bytes, status: int, match: str) -> None:
    r = post(app, body, MULTIPART)
    assert r.status_code == status, r.text
    assert match in r.json()["error"]


def test_a_multipart_type_without_boundary_is_bad_input(app: FastAPI) -> None:
    r = post(app, b"x", {"Content-Type": "multipart/form-data"})
    assert (r.status_code, r.json()["code"]) == (400, "bad_input")


def test_bodies_held_at_once_are_bounded_per_process(models_dir: Path, image_png: bytes) -> None:
    app = create_app(make_settings(models_dir, max_buffered_body_bytes=len(image_png) // 2, retry_after_s=3))
    r = post(app, part("image", image_png, "x.png") + END, MULTIPART)
    assert (r.status_code, r.json()["code"], r.json()["reason"]) == (503, "overloaded", "body_memory")
    assert r.headers["retry-after"] == "3"
    assert app.state.body_budget.held == 0  # returned when the request ended
