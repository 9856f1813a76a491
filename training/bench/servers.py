"""The two transports ``/pose`` is measured through, each an async context manager yielding a :class:`Target`.

* :func:`in_process`: the app of :func:`service.app.create_app` (its lifespan run here) behind
  ``httpx.ASGITransport``: routing, parsing and the pipeline, no socket and no HTTP/1.1;
* :func:`http_server`: ``python -m service.cli serve`` (the ``patchpose serve`` command, uvicorn) in a
  subprocess on a free loopback port, reached by ``httpx`` over TCP; its resident set is read from
  ``/proc/PID/status`` (:func:`read_rss_mib`).

Both read the settings from the ``PATCHPOSE_*`` environment except ``models_dir`` and ``pipeline``, which
they are given; both are ready once ``/health/ready`` answers 200.
"""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

from service.app import create_app
from service.settings import Settings

READY_TIMEOUT_S = 120.0
REQUEST_TIMEOUT_S = 600.0
REPO = Path(__file__).resolve().parents[2]


class ServerError(RuntimeError):
    """A server did not become ready (it exited, or the timeout passed)."""


@dataclass
class Target:
    """Where requests go: ``client`` (base URL set), the ``transport`` name, the server's process id if it has its
    own process."""

    transport: str
    client: httpx.AsyncClient
    pid: int | None = None

    def rss_mib(self) -> tuple[float | None, float | None]:
        """The server process's resident set and its high-water mark now, MiB; ``(None, None)`` in-process."""
        return read_rss_mib(self.pid) if self.pid is not None else (None, None)


def read_rss_mib(pid: int) -> tuple[float | None, float | None]:
    """``(VmRSS, VmHWM)`` of process ``pid`` in MiB from ``/proc/PID/status``; ``None`` for a field not there."""
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None, None
    fields: dict[str, float] = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            fields[key] = float(value.split()[0]) / 1024.0  # kB
    return fields.get("VmRSS"), fields.get("VmHWM")


def free_port() -> int:
    """A TCP port on 127.0.0.1 free now (the OS's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


async def wait_ready(client: httpx.AsyncClient, timeout_s: float, alive: Callable[[], str | None]) -> None:
    """Poll ``/health/ready`` until it answers 200; :class:`ServerError` when ``alive()`` returns a reason the
    server is gone, or after ``timeout_s`` (with the last answer's body)."""
    deadline = time.monotonic() + timeout_s
    last = "no answer"
    while True:
        gone = alive()
        if gone is not None:
            raise ServerError(gone)
        try:
            r = await client.get("/health/ready")
            if r.status_code == 200:
                return
            last = f"{r.status_code} {r.text[:500]}"
        except httpx.TransportError as exc:
            last = f"{type(exc).__name__}"  # not listening yet
        if time.monotonic() > deadline:
            raise ServerError(f"not ready after {timeout_s:.0f} s; /health/ready said: {last}")
        await asyncio.sleep(0.1)


def client_limits(concurrency: int) -> httpx.Limits:
    return httpx.Limits(max_connections=concurrency + 2, max_keepalive_connections=concurrency + 2)


@asynccontextmanager
async def in_process(
    models_dir: Path, pipeline: str, max_concurrency: int, timeout_s: float = READY_TIMEOUT_S
) -> AsyncIterator[Target]:
    """The app in this process (module docstring), models loaded and warm."""
    app = create_app(Settings(models_dir=models_dir, pipeline=pipeline))
    transport = httpx.ASGITransport(app=app)
    async with (
        app.router.lifespan_context(app),
        httpx.AsyncClient(
            transport=transport,
            base_url="http://bench",
            timeout=REQUEST_TIMEOUT_S,
            limits=client_limits(max_concurrency),
        ) as client,
    ):
        await wait_ready(client, timeout_s, lambda: None)
        yield Target("in-process", client)


@asynccontextmanager
async def http_server(
    models_dir: Path, pipeline: str, max_concurrency: int, log_path: Path, timeout_s: float = READY_TIMEOUT_S
) -> AsyncIterator[Target]:
    """``patchpose serve`` in a subprocess (module docstring), its output in ``log_path``; stopped with SIGTERM
    (SIGKILL after 30 s) on exit."""
    port = free_port()
    env = {**os.environ, "PATCHPOSE_PIPELINE": pipeline, "PATCHPOSE_LOG_LEVEL": "warning"}
    cmd = [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(port)]
    cmd += ["--models", str(Path(models_dir).resolve())]
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with log_path.open("wb") as log:
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)

    def alive() -> str | None:
        code = proc.poll()
        return None if code is None else f"patchpose serve exited with {code}: {log_path.read_text()[-2000:]}"

    try:
        async with httpx.AsyncClient(
            base_url=f"http://127.0.0.1:{port}", timeout=REQUEST_TIMEOUT_S, limits=client_limits(max_concurrency)
        ) as client:
            await wait_ready(client, timeout_s, alive)
            yield Target("http", client, proc.pid)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
