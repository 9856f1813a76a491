"""service.lifecycle: requests in flight, the drain (503 for new requests, the probes still served), cancellation."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from service.app import create_app
from service.deadline import Deadline, ShutdownError
from service.lifecycle import Lifecycle, exempt
from service.memory import MemoryTrimmer
from tests.service.conftest import LOAD_TIMEOUT_S, make_settings, registry


def test_the_probes_and_metrics_are_exempt() -> None:
    assert exempt("/health/live")
    assert exempt("/health/ready")
    assert exempt("/metrics")
    assert not exempt("/pose")
    assert not exempt("/metrics/x")


def test_draining_refuses_new_requests_and_readiness_but_not_liveness(models_dir: Path, image_png: bytes) -> None:
    app = create_app(make_settings(models_dir, retry_after_s=4))
    with TestClient(app) as c:
        assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
        files = {"image": ("x.png", image_png, "image/png")}
        assert c.post("/pose", files=files, data={"objects": "ape"}).status_code == 200
        lifecycle: Lifecycle = app.state.lifecycle
        assert lifecycle.inflight == 0
        assert lifecycle.served >= 1
        lifecycle.begin_drain()
        r = c.post("/pose", files=files)
        assert (r.status_code, r.json()["code"]) == (503, "shutting_down")
        assert r.headers["retry-after"] == "4"
        assert r.headers["connection"] == "close"
        assert c.get("/models").status_code == 503
        assert c.get("/health/live").status_code == 200
        ready = c.get("/health/ready")
        assert (ready.status_code, ready.json()["code"]) == (503, "not_ready")
        assert ready.json()["models"] == ["ape", "can"]
        assert "patchpose_requests_in_flight 0.0" in c.get("/metrics").text


def test_cancel_all_cancels_the_tracked_deadlines() -> None:
    life = Lifecycle()
    a, b, done = Deadline(None), Deadline(None), Deadline(None)
    with life.tracking(done):
        pass
    with life.tracking(a), life.tracking(b):
        assert life.cancel_all() == 2
    assert isinstance(a.cancelled, ShutdownError)
    assert isinstance(b.cancelled, ShutdownError)
    assert done.cancelled is None


def test_the_trimmer_runs_once_the_process_is_idle() -> None:
    trimmer = MemoryTrimmer(delay_s=0.05)
    trimmer.start()
    try:
        trimmer.kick()
        trimmer.kick()
        for _ in range(200):
            if trimmer.trims:
                break
            import time

            time.sleep(0.01)
        assert trimmer.trims == 1
    finally:
        trimmer.close()


def test_readiness_follows_sustained_shedding_only_when_asked(models_dir: Path) -> None:
    for limit, expected in ((None, 200), (5.0, 503)):
        app = create_app(make_settings(models_dir, readiness_overload_s=limit))
        with TestClient(app) as c:
            assert registry(app).wait_loaded(LOAD_TIMEOUT_S)
            assert c.get("/health/ready").status_code == 200
            app.state.engine.admission.shedding_for_s = lambda: 6.0  # shedding load for 6 s
            r = c.get("/health/ready")
            assert r.status_code == expected
            if expected == 503:
                assert "shedding load" in r.json()["error"]
            assert c.get("/health/live").status_code == 200  # liveness never follows the load
