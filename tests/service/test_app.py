"""service.app: lifespan and readiness, /models, /health, /metrics, OpenAPI, batching across requests."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import anyio
import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from service.app import create_app
from service.client import AsyncPoseClient, RetryPolicy, ServiceUnavailableError
from service.metadata import CornerNoise, RescaleCalibration
from service.model import MODEL_FILE, OnnxModel
from service.schemas import ModelsResponse, PoseResponse
from tests.onnx_fixture import MESH_FILE, SMALL_CAMERA, build_fixture_model
from tests.service.conftest import LOAD_TIMEOUT_S, make_settings, registry

REGION = (100, 60, 120, 120)
REPO = Path(__file__).resolve().parents[2]


def metric(app: FastAPI, name: str, **labels: str) -> float:
    value = app.state.metrics.registry.get_sample_value(name, labels)
    return 0.0 if value is None else float(value)


def test_health_models_and_metrics(client: TestClient, app: FastAPI) -> None:
    assert client.get("/health/live").json() == {"status": "ok", "models": []}
    ready = client.get("/health/ready")
    assert ready.status_code == 200
    assert ready.json() == {"status": "ok", "models": ["ape", "can"]}
    models = ModelsResponse.model_validate(client.get("/models").json()).models
    assert [(m.name, m.metadata.obj_id, m.has_mesh) for m in models] == [("ape", 1, True), ("can", 4, False)]
    assert models[0].metadata.camera.fx == pytest.approx(572.4114)
    text = client.get("/metrics").text
    assert "patchpose_models_ready 1.0" in text
    assert 'patchpose_requests_total{endpoint="/health/ready",method="GET",status="200"}' in text
    assert 'patchpose_queue_patches{model="ape"} 0.0' in text
    assert metric(app, "patchpose_models_ready") == 1.0


def test_request_metrics_count_requests_failures_stages_and_batches(
    client: TestClient, app: FastAPI, image_png: bytes
) -> None:
    before = metric(app, "patchpose_batch_patches_sum", model="can")
    r = client.post("/pose", files={"image": ("x.png", image_png, "image/png")}, data={"objects": "can"})
    assert r.status_code == 200
    client.post("/pose", files={"image": ("x.png", b"nope", "image/png")})
    assert metric(app, "patchpose_requests_total", endpoint="/pose", method="POST", status="200") >= 1
    assert metric(app, "patchpose_request_failures_total", endpoint="/pose", code="not_an_image") >= 1
    assert metric(app, "patchpose_request_duration_seconds_count", endpoint="/pose") >= 2
    assert metric(app, "patchpose_stage_duration_seconds_count", stage="infer") >= 1
    # detection of a 320 x 240 image (300 windows) and 64 pose patches went through the batcher
    assert metric(app, "patchpose_batch_patches_sum", model="can") - before >= 300 + 64


def test_openapi_documents_both_bodies_with_examples(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    pose = spec["paths"]["/pose"]["post"]
    content = pose["requestBody"]["content"]
    assert set(content) == {"multipart/form-data", "application/json"}
    assert "image" in content["multipart/form-data"]["schema"]["required"]
    assert content["application/json"]["example"]["objects"] == ["ape"]
    assert "PoseJSONRequest" in spec["components"]["schemas"]
    assert "Camera" in spec["components"]["schemas"]
    assert {"200", "400", "404", "413", "415", "422", "503"} <= set(pose["responses"])
    assert "overloaded" in pose["responses"]["503"]["content"]["application/json"]["examples"]
    assert pose["parameters"][0]["name"] == "overlay"
    assert spec["paths"]["/detect"]["post"]["requestBody"]["content"]["multipart/form-data"]
    for path in ("/models", "/health/live", "/health/ready", "/metrics"):
        assert "get" in spec["paths"][path]


def test_not_ready_while_models_load(models_dir: Path, monkeypatch: pytest.MonkeyPatch, image_png: bytes) -> None:
    gate = threading.Event()
    original = OnnxModel.load

    def slow_load(path: Path, intra_op_threads: int | None = None) -> OnnxModel:
        assert gate.wait(LOAD_TIMEOUT_S)
        return original(path, intra_op_threads)

    monkeypatch.setattr(OnnxModel, "load", staticmethod(slow_load))
    app = create_app(make_settings(models_dir, retry_after_s=3))
    with TestClient(app) as c:
        assert c.get("/health/live").status_code == 200
        r = c.get("/health/ready")
        assert r.status_code == 503
        assert r.json()["code"] == "not_ready"
        assert r.headers["retry-after"] == "3"
        p = c.post("/pose", files={"image": ("x.png", image_png, "image/png")})
        assert (p.status_code, p.json()["code"]) == (503, "not_ready")
        assert c.get("/models").status_code == 503
        gate.set()
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        assert c.get("/health/ready").status_code == 200


@pytest.mark.parametrize("problem", ["corrupt", "empty", "duplicate", "baseline", "calibrated for another rule"])
def test_failing_models_dir_is_never_ready(tmp_path: Path, problem: str) -> None:
    build_fixture_model(tmp_path, "ape", camera=SMALL_CAMERA)
    settings = make_settings(tmp_path)  # the service aggregates by the mean
    if problem == "corrupt":
        (tmp_path / "bad").mkdir()
        (tmp_path / "bad" / MODEL_FILE).write_bytes(b"garbage")
    elif problem == "empty":
        (tmp_path / "ape" / MODEL_FILE).unlink()
    elif problem == "duplicate":
        build_fixture_model(tmp_path / "x", "ape", camera=SMALL_CAMERA)
        (tmp_path / "x" / "ape").rename(tmp_path / "ape2")
    elif problem == "baseline":
        build_fixture_model(
            tmp_path,
            "ape_cpm",
            family="holistic-heatmap",
            input_size=32,
            heatmap_height=8,
            heatmap_width=8,
            camera=SMALL_CAMERA,
        )
    else:  # a corner noise measured with the median rule cannot weight the mean's corners
        noise = CornerNoise(median_error_px=(4.0,) * 8, measured_on="x", n_poses=3, aggregation="median")
        build_fixture_model(tmp_path, "cat", corner_noise=noise, camera=SMALL_CAMERA)
    app = create_app(settings)
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        assert c.get("/health/live").status_code == 200
        r = c.get("/health/ready")
        assert r.status_code == 503
        body = r.json()
        assert body["code"] == "not_ready"
        expected = {
            "corrupt": "cannot load",
            "empty": "no <name>/model.onnx",
            "duplicate": "also used",
            "baseline": "holistic-heatmap network (a benchmark baseline) is not served",
            "calibrated for another rule": "measured with the 'median' aggregation, not 'mean'",
        }
        assert expected[problem] in body["error"]
        assert "patchpose_models_ready 0.0" in c.get("/metrics").text


async def serve(app: FastAPI, body: Any) -> Any:
    """Run ``body(client)`` against ``app`` with its lifespan, over the ASGI transport with the async SDK."""
    async with app.router.lifespan_context(app):
        assert await anyio.to_thread.run_sync(registry(app).wait_loaded, LOAD_TIMEOUT_S)
        transport = httpx.ASGITransport(app=app)
        async with AsyncPoseClient("http://patchpose", transport=transport, retry=RetryPolicy(attempts=1)) as client:
            return await body(client, transport)


def test_concurrent_requests_share_batches_and_are_answered_correctly(models_dir: Path, image_png: bytes) -> None:
    k, n = 8, 16
    # a batch fires once k requests' patches are queued (or after a minute): every request shares it
    app = create_app(make_settings(models_dir, max_batch_size=k * n, max_delay_ms=60_000))

    async def body(client: AsyncPoseClient, transport: httpx.ASGITransport) -> list[PoseResponse]:
        calls = [client.pose(image_png, objects=["ape"], region=REGION, num_patches=n, seed=i) for i in range(k)]
        return list(await asyncio.gather(*calls))

    together = asyncio.run(serve(app, body))
    assert metric(app, "patchpose_batch_patches_sum", model="ape") == k * n
    batches = metric(app, "patchpose_batch_patches_count", model="ape")
    assert batches < k  # fewer network calls than requests
    assert metric(app, "patchpose_batch_patches_sum", model="ape") / batches > n
    assert metric(app, "patchpose_batch_requests_sum", model="ape") == k

    alone_app = create_app(make_settings(models_dir, max_delay_ms=0))

    async def one_by_one(client: AsyncPoseClient, transport: httpx.ASGITransport) -> list[PoseResponse]:
        return [await client.pose(image_png, objects=["ape"], region=REGION, num_patches=n, seed=i) for i in range(k)]

    alone = asyncio.run(serve(alone_app, one_by_one))
    for a, b in zip(together, alone, strict=True):
        assert len(a.instances) == len(b.instances) == 1
        np.testing.assert_allclose(a.instances[0].corners_2d, b.instances[0].corners_2d, atol=1e-4)
        np.testing.assert_allclose(a.instances[0].t_mm, b.instances[0].t_mm, rtol=1e-4)


def test_full_queue_is_503_with_retry_after(models_dir: Path, image_png: bytes) -> None:
    n = 16
    # the first request's patches wait (up to 1.5 s) for a batch that never fills; the queue holds only them
    app = create_app(
        make_settings(models_dir, max_batch_size=4 * n, max_delay_ms=1500, max_queue_patches=n, retry_after_s=2)
    )
    batcher = None

    async def body(client: AsyncPoseClient, transport: httpx.ASGITransport) -> None:
        nonlocal batcher
        batcher = registry(app).models["ape"].batcher
        first = asyncio.create_task(client.pose(image_png, objects=["ape"], region=REGION, num_patches=n, seed=0))
        for _ in range(3000):
            if batcher.queued_patches == n:
                break
            await asyncio.sleep(0.005)
        assert batcher.queued_patches == n
        async with httpx.AsyncClient(transport=transport, base_url="http://patchpose") as raw:
            files = {"image": ("x.png", image_png, "image/png")}
            data = {"objects": "ape", "region": '{"x": 100, "y": 60, "w": 120, "h": 120}', "num_patches": str(n)}
            r = await raw.post("/pose", files=files, data=data)
        assert r.status_code == 503
        assert r.headers["retry-after"] == "2"
        assert r.json()["code"] == "overloaded"
        with pytest.raises(ServiceUnavailableError) as info:
            await client.pose(image_png, objects=["ape"], region=REGION, num_patches=n)
        assert info.value.status == 503
        assert info.value.code == "overloaded"
        assert len((await first).instances) == 1

    asyncio.run(serve(app, body))
    assert metric(app, "patchpose_request_failures_total", endpoint="/pose", code="overloaded") == 2


def test_service_never_imports_torch_or_training() -> None:
    code = (
        "import sys\n"
        "import service.app, service.client, service.server\n"
        "app = service.app.create_app()\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'training', 'torchvision'))\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr


def test_bundled_models_serve_their_samples() -> None:
    """Every real model under ``models/`` with a ``samples/`` folder answers /pose on its sample images."""
    samples = sorted(p for p in (REPO / "models").glob("*/samples/*") if p.suffix.lower() in (".png", ".jpg"))
    if not samples:
        pytest.skip("no bundled models with samples yet (models/NAME/samples/)")
    app = create_app(make_settings(REPO / "models"))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        assert c.get("/health/ready").status_code == 200
        for path in samples[:4]:
            name = path.parent.parent.name
            r = c.post("/pose", files={"image": (path.name, path.read_bytes())}, data={"objects": name, "seed": "0"})
            assert r.status_code == 200, r.text
            PoseResponse.model_validate(r.json())


def sample_distance_errors(refine: bool) -> list[float]:
    """``| |t| / |t_gt| - 1 |`` of every bundled sample's pose (ground truth in ``samples/gt.json``)."""
    errors = []
    app = create_app(make_settings(REPO / "models", refine=refine))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        for gt_file in sorted((REPO / "models").glob("*/samples/gt.json")):
            name = gt_file.parent.parent.name
            for file, gt in json.loads(gt_file.read_text()).items():
                image = (gt_file.parent / file).read_bytes()
                r = c.post("/pose", files={"image": (file, image)}, data={"objects": name, "seed": "0"})
                assert r.status_code == 200, r.text
                (inst,) = PoseResponse.model_validate(r.json()).instances
                assert inst.refined is refine
                errors.append(abs(float(np.linalg.norm(inst.t_mm) / np.linalg.norm(gt["t_m2c"]) - 1.0)))
    return errors


def test_the_silhouette_refinement_brings_the_bundled_samples_nearer_their_true_distance() -> None:
    """The service's default (refined) against the patch network's translation, on the same samples and seeds."""
    if not list((REPO / "models").glob("*/samples/gt.json")):
        pytest.skip("no bundled samples with ground truth")
    refined, plain = sample_distance_errors(True), sample_distance_errors(False)
    assert len(refined) == len(plain) >= 3
    assert np.median(refined) < np.median(plain)


RESCALE = RescaleCalibration(distance_mm=900.0, passes=1, depth_bias=0.02, measured_on="x", n_images=4)
NOISE = CornerNoise(median_error_px=(8.0, 7.0, 5.0, 5.0, 4.0, 4.0, 3.0, 3.0), measured_on="x", n_poses=4)
CALIBRATIONS = {"rescale": ("rescale", RESCALE), "weighted_pnp": ("corner_noise", NOISE)}
"""Setting (and ``PipelineConfig`` field) -> the ``ModelMetadata`` field it needs and a calibration for it."""


@pytest.mark.parametrize("enabled", [True, False])
@pytest.mark.parametrize("setting", sorted(CALIBRATIONS))
def test_models_with_a_calibration_get_its_rule_unless_the_setting_disables_it(
    tmp_path: Path, image_png: bytes, setting: str, enabled: bool
) -> None:
    """The rescaled pass (``rescale``) and the corner weighting (``weighted_pnp``) each need their calibration."""
    field, cal = CALIBRATIONS[setting]
    build_fixture_model(tmp_path, name="calibrated", **{field: cal}, camera=SMALL_CAMERA)
    build_fixture_model(tmp_path, name="plain", camera=SMALL_CAMERA)
    app = create_app(make_settings(tmp_path, **{setting: enabled}))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        served = registry(app).require_ready()
        assert getattr(served["calibrated"].estimator.config, setting) is enabled
        assert getattr(served["plain"].estimator.config, setting) is False
        listed = ModelsResponse.model_validate(c.get("/models").json())
        assert {m.name: getattr(m.metadata, field) for m in listed.models} == {"calibrated": cal, "plain": None}
        r = c.post("/pose", files={"image": ("a.png", image_png)}, data={"objects": "calibrated", "seed": "0"})
        assert r.status_code == 200, r.text


@pytest.mark.parametrize("candidates", [1, 3])
def test_the_detect_candidates_setting_reaches_every_served_estimator(tmp_path: Path, candidates: int) -> None:
    build_fixture_model(tmp_path, name="a", camera=SMALL_CAMERA)
    app = create_app(make_settings(tmp_path, detect_candidates=candidates))
    with TestClient(app):
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        assert registry(app).require_ready()["a"].estimator.config.detect_candidates == candidates


@pytest.mark.parametrize("enabled", [True, False])
def test_the_refine_setting_refines_the_poses_of_models_that_ship_a_mesh(
    tmp_path: Path, image_png: bytes, enabled: bool
) -> None:
    build_fixture_model(tmp_path, name="meshed", mesh_file=MESH_FILE, camera=SMALL_CAMERA)
    build_fixture_model(tmp_path, name="plain", camera=SMALL_CAMERA)
    app = create_app(make_settings(tmp_path, refine=enabled))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        served = registry(app).require_ready()
        assert served["meshed"].estimator.config.refine is enabled
        assert served["plain"].estimator.config.refine is False
        r = c.post("/pose", files={"image": ("a.png", image_png)}, data={"objects": "meshed,plain", "seed": "0"})
        assert r.status_code == 200, r.text
        body = PoseResponse.model_validate(r.json())
        refined = {p.object: p.refined for p in body.instances}
        assert refined == {"meshed": enabled, "plain": False}
        assert (body.timings_ms.refine_ms > 0.0) is enabled


@pytest.mark.parametrize(("rotation", "rounds", "parts"), [(True, 2, True), (True, 1, False), (False, 3, True)])
def test_the_refine_rotation_and_parts_settings_reach_the_served_estimators(
    tmp_path: Path, rotation: bool, rounds: int, parts: bool
) -> None:
    build_fixture_model(tmp_path, name="meshed", mesh_file=MESH_FILE, camera=SMALL_CAMERA)
    settings = make_settings(tmp_path, refine=True, refine_rotation=rotation, refine_rotation_rounds=rounds,
                             refine_parts=parts)  # fmt: skip
    app = create_app(settings)
    with TestClient(app):
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        cfg = registry(app).require_ready()["meshed"].estimator.config.refine_config
        assert (cfg.rotation, cfg.rotation_rounds, cfg.parts) == (rotation, rounds, parts)


def test_a_model_whose_mesh_cannot_be_read_does_not_load_when_refining(tmp_path: Path) -> None:
    path = build_fixture_model(tmp_path, name="meshed", mesh_file=MESH_FILE, camera=SMALL_CAMERA)
    (path.parent / MESH_FILE).write_text("not a mesh\n")
    app = create_app(make_settings(tmp_path, refine=True))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        r = c.get("/health/ready")
        assert r.status_code == 503
        assert "cannot read its mesh" in r.text


def test_quality_fast_runs_the_papers_single_pass_on_a_model_served_with_every_pass(
    tmp_path: Path, image_png: bytes
) -> None:
    """``quality=fast``: no rescaled pass, no corner weights, no refinement, the same answer as a service that runs
    the paper's pipeline; without it (or ``default``) the configured passes run."""
    build_fixture_model(tmp_path, name="full", rescale=RESCALE, corner_noise=NOISE, camera=SMALL_CAMERA)
    form = {"objects": "full", "seed": "0", "region": '{"x": 100, "y": 60, "w": 120, "h": 120}'}
    answers: dict[str, PoseResponse] = {}
    for label, pipeline, quality in (
        ("default", "default", None),
        ("paper", "paper", None),
        ("fast", "default", "fast"),
    ):
        app = create_app(make_settings(tmp_path, pipeline=pipeline))
        with TestClient(app) as c:
            assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
            served = registry(app).require_ready()["full"]
            assert (served.fast.config.rescale, served.fast.config.weighted_pnp, served.fast.config.refine) == (
                False, False, False,
            )  # fmt: skip
            data = form if quality is None else {**form, "quality": quality}
            r = c.post("/pose", files={"image": ("a.png", image_png)}, data=data)
            assert r.status_code == 200, r.text
            answers[label] = PoseResponse.model_validate(r.json())
            if label == "default":
                again = c.post("/pose", files={"image": ("a.png", image_png)}, data={**form, "quality": "default"})
                assert PoseResponse.model_validate(again.json()).instances == answers[label].instances
    (default,), (paper,), (fast,) = (answers[k].instances for k in ("default", "paper", "fast"))
    assert default.rescaled
    assert not fast.rescaled
    assert (fast.R, fast.t_mm, fast.corners_2d) == (paper.R, paper.t_mm, paper.corners_2d)
    assert fast.t_mm != default.t_mm


def test_an_unknown_quality_is_a_422_naming_it_and_detect_refuses_it(client: TestClient, image_png: bytes) -> None:
    r = client.post("/pose", files={"image": ("a.png", image_png)}, data={"quality": "best"})
    assert r.status_code == 422, r.text
    assert "quality" in [p["field"] for p in r.json().get("problems", [])] + [r.json().get("field")]
    r = client.post("/detect", files={"image": ("a.png", image_png)}, data={"quality": "fast"})
    assert r.status_code == 422, r.text
