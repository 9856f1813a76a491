"""Models isolated (service.registry): one that fails to load is reported by name without paths, the others serve;
readiness needs all of them only when ``ready_requires_all_models`` says so."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.model import MODEL_FILE
from service.registry import public_reason
from tests.onnx_fixture import MESH_FILE, SMALL_CAMERA, build_fixture_model
from tests.service.conftest import LOAD_TIMEOUT_S, make_settings, registry


def broken_models(root: Path) -> Path:
    """``good`` (fine), ``corrupt`` (garbage ONNX), ``meshless`` (names a mesh that is missing, refinement on)."""
    build_fixture_model(root, "good", camera=SMALL_CAMERA)
    (root / "corrupt").mkdir(parents=True)
    (root / "corrupt" / MODEL_FILE).write_bytes(b"definitely not an onnx file")
    path = build_fixture_model(root, "meshless", mesh_file=MESH_FILE, camera=SMALL_CAMERA)
    (path.parent / MESH_FILE).unlink()
    return root


@pytest.mark.parametrize("require_all", [True, False])
def test_a_broken_model_is_reported_and_the_others_serve(
    tmp_path: Path, image_png: bytes, require_all: bool, caplog: pytest.LogCaptureFixture
) -> None:
    root = broken_models(tmp_path / "models")
    settings = make_settings(root, refine=True, ready_requires_all_models=require_all)
    app = create_app(settings)
    with caplog.at_level(logging.ERROR, logger="service.registry"), TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        ready = c.get("/health/ready")
        body = ready.json()
        assert ready.status_code == (503 if require_all else 200)
        assert body["models"] == ["good"]
        assert sorted(body["failed"]) == ["corrupt", "meshless"]
        assert "cannot load" in body["failed"]["corrupt"]
        assert "cannot read its mesh" in body["failed"]["meshless"]
        for text in (ready.text, c.get("/models").text):
            assert str(tmp_path) not in text
        assert "corrupt/model.onnx" in body["failed"]["corrupt"]  # relative to the models directory
        files = {"image": ("x.png", image_png, "image/png")}
        assert c.post("/pose", files=files, data={"objects": "good"}).status_code == 200
        everything = c.post("/pose", files=files)  # every object: those that are served
        assert everything.status_code == 200
        assert {i["object"] for i in everything.json()["instances"]} <= {"good"}
        r = c.post("/pose", files=files, data={"objects": "corrupt"})
        assert (r.status_code, r.json()["code"]) == (503, "model_unavailable")
        assert str(tmp_path) not in r.text
        assert [m["name"] for m in c.get("/models").json()["models"]] == ["good"]
        assert "patchpose_models_failed 2.0" in c.get("/metrics").text
        assert f"patchpose_models_ready {0.0 if require_all else 1.0}" in c.get("/metrics").text
    logged = "\n".join(r.getMessage() for r in caplog.records)
    assert str(root / "corrupt") in logged  # the paths are in the log
    assert str(root / "meshless") in logged


def test_no_model_at_all_is_never_serving(tmp_path: Path, image_png: bytes) -> None:
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / MODEL_FILE).write_bytes(b"x")
    app = create_app(make_settings(tmp_path, ready_requires_all_models=False))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        assert c.get("/health/ready").status_code == 503
        r = c.post("/pose", files={"image": ("x.png", image_png, "image/png")})
        assert (r.status_code, r.json()["code"]) == (503, "not_ready")
        assert "no model is served" in r.json()["error"]


def test_public_reasons_carry_no_absolute_path(tmp_path: Path) -> None:
    models = tmp_path / "models"
    message = f"{models}/box/model.onnx: cannot read /etc/secret/thing and {models.resolve()}/duck/mesh.ply"
    reason = public_reason(message, models)
    assert reason == "box/model.onnx: cannot read <path> and duck/mesh.ply"
    assert public_reason("N/A and 3/4 of it", models) == "N/A and 3/4 of it"
