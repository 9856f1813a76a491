"""Shared fixtures of the service tests: fixture models on disk, a synthetic image, a running app."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from numpy.typing import NDArray

from service.app import create_app
from service.registry import ModelRegistry
from service.settings import Settings
from tests.onnx_fixture import MESH_FILE, SMALL_CAMERA, build_fixture_model

LOAD_TIMEOUT_S = 60.0
IMAGE_WH = (320, 240)
SQUARE = (130, 90, 60, 60)  # x, y, w, h of the bright square in the synthetic image


def synthetic_image() -> NDArray[np.uint8]:
    """A black (240, 320, 3) RGB image with a white square: the fixture network sees it as the object."""
    img = np.zeros((IMAGE_WH[1], IMAGE_WH[0], 3), dtype=np.uint8)
    x, y, w, h = SQUARE
    img[y : y + h, x : x + w] = 255
    img[y + 20 : y + 40, x + 20 : x + 40] = (200, 180, 160)
    return img


def png_bytes(image_rgb: NDArray[np.uint8]) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image_rgb[:, :, ::-1]))
    assert ok
    return buf.tobytes()


def jpeg_bytes(image_rgb: NDArray[np.uint8], quality: int = 95) -> bytes:
    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(image_rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def make_settings(models_dir: Path, **overrides: object) -> Settings:
    """Settings for tests: small warm-up, short batching delay, the given models, no silhouette refinement (the
    synthetic images are not renders of the fixture's box, so refining on them says nothing; the refinement's own
    tests turn it on)."""
    fields: dict[str, object] = {
        "models_dir": models_dir,
        "warmup_batch_sizes": (1,),
        "max_delay_ms": 1.0,
        "refine": False,
    }
    fields.update(overrides)
    return Settings(**fields)  # type: ignore[arg-type]


def registry(app: FastAPI) -> ModelRegistry:
    reg: ModelRegistry = app.state.registry
    return reg


@pytest.fixture(scope="session")
def models_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two fixture models: ``ape`` (with a mesh) and ``can``."""
    root = tmp_path_factory.mktemp("models")
    build_fixture_model(root, "ape", obj_id=1, mesh_file=MESH_FILE, camera=SMALL_CAMERA)
    build_fixture_model(root, "can", obj_id=4, camera=SMALL_CAMERA)
    return root


@pytest.fixture(scope="session")
def image() -> NDArray[np.uint8]:
    return synthetic_image()


@pytest.fixture(scope="session")
def image_png(image: NDArray[np.uint8]) -> bytes:
    return png_bytes(image)


@pytest.fixture(scope="module")
def app(models_dir: Path) -> FastAPI:
    return create_app(make_settings(models_dir))


@pytest.fixture(scope="module")
def client(app: FastAPI) -> Iterator[TestClient]:
    """A TestClient whose app has finished loading its models."""
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        yield c
