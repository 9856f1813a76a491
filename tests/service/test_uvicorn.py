"""A real server: ``patchpose serve`` (the container's start command) on a loopback port, the SDK as client."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
from numpy.typing import NDArray

from service.client import AsyncPoseClient, BadRequestError, NotFoundError, PoseClient, RetryPolicy
from tests.onnx_fixture import FIXTURE_t_m2c
from tests.service.conftest import SQUARE, png_bytes

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
START_TIMEOUT_S = 120.0
CONCURRENT, PATCHES = 12, 16
REGION = (100, 60, 120, 120)


@dataclass
class Server:
    url: str
    process: subprocess.Popen[bytes]
    log: Path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@pytest.fixture(scope="module")
def server(models_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    port = free_port()
    log = tmp_path_factory.mktemp("uvicorn") / "server.log"
    env = {
        **os.environ,
        "PATCHPOSE_WARMUP_BATCH_SIZES": "[1]",
        # a batch fires once CONCURRENT requests' patches are queued, or 0.4 s after its oldest patch
        "PATCHPOSE_MAX_BATCH_SIZE": str(CONCURRENT * PATCHES),
        "PATCHPOSE_MAX_DELAY_MS": "400",
        "PATCHPOSE_LOG_LEVEL": "warning",
        "PATCHPOSE_REFINE": "false",  # the synthetic image is not a render of the fixture's box (conftest)
    }
    cmd = [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(port)]
    with log.open("wb") as out:
        proc = subprocess.Popen([*cmd, "--models", str(models_dir)], cwd=REPO, env=env, stdout=out, stderr=out)
    srv = Server(url=f"http://127.0.0.1:{port}", process=proc, log=log)
    try:
        with PoseClient(srv.url, timeout_s=5) as client:
            deadline = time.monotonic() + START_TIMEOUT_S
            while not client.ready():
                assert proc.poll() is None, f"server exited: {log.read_text()}"
                assert time.monotonic() < deadline, f"server not ready: {log.read_text()}"
                time.sleep(0.1)
        yield srv
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)


@pytest.fixture(scope="module")
def client(server: Server) -> Iterator[PoseClient]:
    with PoseClient(server.url, timeout_s=60, retry=RetryPolicy(attempts=2, backoff_s=0.1)) as c:
        yield c


def test_pose_from_array_path_and_bytes(client: PoseClient, image: NDArray[np.uint8], tmp_path: Path) -> None:
    path = tmp_path / "sample.png"
    path.write_bytes(png_bytes(image))
    answers = [
        client.pose(img, objects=["ape"], region=REGION, num_patches=32, seed=4)
        for img in (image, path, str(path), path.read_bytes())
    ]
    first = answers[0]
    assert (first.image_width, first.image_height) == (320, 240)
    assert len(first.instances) == 1
    assert abs(first.instances[0].t_mm[2] - FIXTURE_t_m2c[2]) < 0.1 * FIXTURE_t_m2c[2]
    for other in answers[1:]:
        assert other.instances == first.instances


def test_detect_models_and_health(client: PoseClient, image: NDArray[np.uint8], server: Server) -> None:
    res = client.detect(image, objects="can")
    assert [d.object for d in res.detections] == ["can"]
    x, y, w, h = SQUARE
    cx, cy = res.detections[0].centre_xy
    assert x <= cx <= x + w
    assert y <= cy <= y + h
    assert [m.name for m in client.models()] == ["ape", "can"]
    assert client.live()
    assert client.ready()
    assert httpx.get(f"{server.url}/health/ready").json()["models"] == ["ape", "can"]


def test_overlay_png(client: PoseClient, image: NDArray[np.uint8]) -> None:
    png = client.overlay(image, objects="ape", region=REGION, seed=0)
    drawn = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert drawn.shape == image.shape
    assert np.count_nonzero(np.any(drawn[:, :, ::-1] != image, axis=2)) > 100


def test_errors_are_typed(client: PoseClient, image: NDArray[np.uint8]) -> None:
    with pytest.raises(NotFoundError) as missing:
        client.pose(image, objects="duck")
    assert missing.value.status == 404
    assert missing.value.body["unknown"] == ["duck"]
    with pytest.raises(BadRequestError) as bad:
        client.pose(b"not an image")
    assert (bad.value.status, bad.value.code) == (400, "not_an_image")
    with pytest.raises(BadRequestError) as invalid:
        client.pose(image, num_patches=0)
    assert invalid.value.status == 422


def test_concurrent_requests_share_batches(client: PoseClient, image: NDArray[np.uint8], server: Server) -> None:
    def metric(name: str) -> float:
        for line in httpx.get(f"{server.url}/metrics").text.splitlines():
            if line.startswith(f'{name}{{model="ape"}}'):
                return float(line.split()[-1])
        return 0.0

    patches0, batches0 = metric("patchpose_batch_patches_sum"), metric("patchpose_batch_patches_count")

    def one(seed: int) -> tuple[int, list[list[float]]]:
        res = client.pose(image, objects="ape", region=REGION, num_patches=PATCHES, seed=seed)
        return len(res.instances), res.instances[0].corners_2d

    with ThreadPoolExecutor(CONCURRENT) as pool:
        together = list(pool.map(one, range(CONCURRENT)))
    patches = metric("patchpose_batch_patches_sum") - patches0
    batches = metric("patchpose_batch_patches_count") - batches0
    assert patches == CONCURRENT * PATCHES
    assert batches < CONCURRENT
    assert patches / batches > PATCHES
    assert all(count == 1 for count, _ in together)
    for seed in range(3):
        assert together[seed][1] == one(seed)[1]  # the same answer as the request made alone


def test_async_client(server: Server, image: NDArray[np.uint8]) -> None:
    async def run() -> list[int]:
        async with AsyncPoseClient(server.url, timeout_s=60) as client:
            assert await client.ready()
            calls = [client.pose(image, objects=["can"], region=REGION, num_patches=PATCHES, seed=i) for i in range(4)]
            results = await asyncio.gather(*calls)
            assert [m.name for m in await client.models()] == ["ape", "can"]
            return [len(r.instances) for r in results]

    assert asyncio.run(run()) == [1, 1, 1, 1]


def test_graceful_shutdown_on_sigterm(server: Server) -> None:
    server.process.send_signal(signal.SIGTERM)
    # nothing in flight: the drain ends at once, the lifespan stops the models, the process exits 0
    assert server.process.wait(30) == 0
    assert "Traceback" not in server.log.read_text()
