"""The reliability suite: bench/reliability.py's scenarios in their short versions, against real servers on
loopback (``python -m service.cli serve``), every loop bounded in count and time."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import pytest

from tests.bench.scripts import load_script
from tests.onnx_fixture import MESH_FILE, build_fixture_model

REPO = Path(__file__).resolve().parents[2]
BUNDLED = REPO / "models"


@pytest.fixture(scope="session")
def rel() -> ModuleType:
    return load_script("reliability")


@pytest.fixture(scope="session")
def bundled() -> Path:
    """The bundled models (the scenarios' load needs real networks and the bundled sample)."""
    if not (BUNDLED / "box" / "samples").is_dir() or len(list(BUNDLED.glob("*/model.onnx"))) < 3:
        pytest.skip("the bundled models (models/box, duck, can with samples) are not here")
    return BUNDLED


@pytest.fixture(scope="session")
def fixture_models(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three fixture models: ``ape`` and ``cat`` with a mesh, ``can`` without."""
    root = tmp_path_factory.mktemp("reliability-models")
    build_fixture_model(root, "ape", obj_id=1, mesh_file=MESH_FILE)
    build_fixture_model(root, "can", obj_id=4)
    build_fixture_model(root, "cat", obj_id=6, mesh_file=MESH_FILE)
    return root
