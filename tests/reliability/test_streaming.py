"""Streaming limits on a live server: a body with no Content-Length is refused at the limit while it streams (the
server stops reading and closes), nothing goes to a temp file, the memory does not follow the body."""

from __future__ import annotations

import os
import select
import socket
import time
from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.slow
LIMIT = 1024 * 1024
CHUNK = 64 * 1024
TOTAL = 64 * 1024 * 1024


def stream_chunked(port: int) -> tuple[int, bytes]:
    """POST a chunked multipart body of :data:`TOTAL` bytes: how much was sent when the answer came, and it."""
    boundary = "b0undary"
    head = (
        f"POST /pose HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n"
        f"Content-Type: multipart/form-data; boundary={boundary}\r\n\r\n"
    ).encode()
    first = f'--{boundary}\r\nContent-Disposition: form-data; name="image"; filename="x.png"\r\n\r\n'.encode()
    sent = 0
    with socket.create_connection(("127.0.0.1", port), timeout=30) as s:
        s.sendall(head + f"{len(first):x}\r\n".encode() + first + b"\r\n")
        chunk = f"{CHUNK:x}\r\n".encode() + b"\0" * CHUNK + b"\r\n"
        t_end = time.monotonic() + 60
        while sent < TOTAL and time.monotonic() < t_end:
            readable, writable, _ = select.select([s], [s], [], 5)
            if readable:
                break
            if writable:
                try:
                    s.sendall(chunk)
                except (BrokenPipeError, ConnectionResetError):
                    break
                sent += CHUNK
        answer = b""
        while b"\r\n\r\n" not in answer and (data := s.recv(65536)):
            answer += data
    return sent, answer


def test_a_chunked_body_is_refused_at_the_limit_without_a_temp_file(
    rel: ModuleType, fixture_models: Path, tmp_path: Path
) -> None:
    spool = tmp_path / "tmp"
    spool.mkdir()
    env = {"PATCHPOSE_MAX_IMAGE_BYTES": str(LIMIT), "TMPDIR": str(spool)}
    with rel.serving(fixture_models, env) as server:
        before, files = server.rss_mb(), sorted(os.listdir(spool))
        sent, answer = stream_chunked(server.port)
        assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
        assert b"connection: close" in answer.lower()
        assert sent < TOTAL // 4  # the server stopped reading long before the end
        assert server.rss_mb() - before < 32  # the body was not held
        assert sorted(os.listdir(spool)) == files  # no temp file for the body
        assert rel.run(rel.http(server.port, "GET", "/health/ready")).status == 200
