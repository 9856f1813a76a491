"""The engine between the routes and the estimators (service/engine.py): fan-out over models, region checks,
pairing poses with their intrinsics, summing timings, the overlay."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any, cast

import anyio
import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from service.deadline import ClientGoneError, Deadline, DeadlineExceededError, RequestCancelledError
from service.decode import ImageLimits
from service.engine import Answer, Engine, Found, PoseQuery, check_region, fan_out, overlay_png
from service.errors import InvalidFieldError, OverloadedError, TooCostlyError, UnknownObjectError
from service.geometry import K_from_intrinsics
from service.overlay import palette_colour
from service.pipeline.config import PAPER
from service.pipeline.timing import Timings, stage
from service.pipeline.types import Detection, PoseResult, Region
from service.telemetry import Metrics
from tests.onnx_fixture import SMALL_CAMERA, FIXTURE_R_m2c, FIXTURE_t_m2c, fixture_metadata
from tests.service.conftest import png_bytes


def pose(t_mm: tuple[float, float, float] = (0.0, 0.0, 700.0), score: float = 0.75) -> PoseResult:
    return PoseResult(
        R_m2c=FIXTURE_R_m2c,
        t_m2c=np.asarray(t_mm, dtype=np.float64),
        corners_2d=np.arange(16, dtype=np.float64).reshape(8, 2),
        score=score,
        inliers=7,
        region=Region(1, 2, 160, 160),
    )


class FakeEstimator:
    """What the engine calls of an estimator: fixed answers, the arguments recorded."""

    config = PAPER

    def __init__(self, poses: list[PoseResult], detections: list[Detection], timings: Timings) -> None:
        self.poses, self.detections, self.timings = poses, detections, timings
        self.calls: list[tuple[Any, ...]] = []

    def estimate(
        self, image: NDArray[np.uint8], *args: Any, cancel: Callable[[], None] | None = None, distortion: Any = None
    ) -> tuple[list[PoseResult], Timings]:
        assert cancel is not None  # the engine always hands the request's deadline check
        cancel()
        self.calls.append((image.shape, *args))
        return self.poses, self.timings

    def detect(
        self, image: NDArray[np.uint8], max_instances: int | None, K: Any = None, distortion: Any = None
    ) -> list[Detection]:
        self.calls.append((image.shape, max_instances, K, distortion))
        with stage("detect"):
            time.sleep(0.01)
        return self.detections


def served(
    name: str, *poses: PoseResult, detections: tuple[Detection, ...] = (), timings: Timings | None = None
) -> Any:
    """A stand-in for ServedModel: what the engine reads of it."""
    estimator = FakeEstimator(list(poses), list(detections), timings or Timings())
    served = SimpleNamespace(name=name, model=SimpleNamespace(meta=fixture_metadata(name, camera=SMALL_CAMERA)))
    served.estimator = estimator
    served.estimator_for = lambda quality: served.estimator  # a test may swap the estimator
    return served


class FakeRegistry:
    def __init__(self, *models: Any) -> None:
        self.models = {m.name: m for m in models}

    def require_ready(self) -> dict[str, Any]:
        return self.models

    def select(self, objects: list[str] | None) -> list[Any]:
        if objects is None:
            return list(self.models.values())
        unknown = [o for o in objects if o not in self.models]
        if unknown:
            raise UnknownObjectError(f"unknown object(s): {unknown}", unknown=unknown, known=sorted(self.models))
        return [self.models[o] for o in objects]


def engine(*models: Any) -> tuple[Engine, Metrics]:
    metrics = Metrics()
    return Engine(cast(Any, FakeRegistry(*models)), ImageLimits(), metrics), metrics


IMAGE = np.zeros((240, 320, 3), np.uint8)


# --- fan_out ------------------------------------------------------------------------------------------------------


def test_fan_out_runs_concurrently_and_keeps_the_order() -> None:
    models = [served(n) for n in ("a", "b", "c")]
    barrier = threading.Barrier(3, timeout=30)

    def run(m: Any) -> str:
        barrier.wait()  # only passes if all three run at the same time
        return cast(str, m.name)

    assert anyio.run(fan_out, models, run) == ["a", "b", "c"]
    assert anyio.run(fan_out, models[1:2], lambda m: m.name) == ["b"]  # one model: no task group


def test_fan_out_raises_the_failure_itself() -> None:
    def run(m: Any) -> str:
        if m.name == "b":
            raise OverloadedError("busy", retry_after_s=1)
        return cast(str, m.name)

    with pytest.raises(OverloadedError):
        anyio.run(fan_out, [served("a"), served("b")], run)
    with pytest.raises(OverloadedError):
        anyio.run(fan_out, [served("b")], run)


def test_fan_out_raises_the_first_failure_of_several() -> None:
    first_failed = threading.Event()

    def run(m: Any) -> str:
        if m.name == "b":
            first_failed.set()
            raise OverloadedError("busy", retry_after_s=1)
        if m.name == "c":
            assert first_failed.wait(30)
            time.sleep(0.05)
            raise RuntimeError("later")
        return cast(str, m.name)

    with pytest.raises(OverloadedError, match="busy"):
        anyio.run(fan_out, [served("a"), served("b"), served("c")], run)


# --- check_region -------------------------------------------------------------------------------------------------


def test_region_must_overlap_the_image_by_a_cell() -> None:
    assert check_region(Region(-10, -10, 20, 20), 100, 50, 4) is None  # overlaps by 10 x 10 px
    assert check_region(Region(96, 46, 50, 50), 100, 50, 4) is None  # exactly one cell
    for bad in (Region(97, 0, 50, 50), Region(0, -10, 10, 12), Region(400, 0, 50, 50), Region(-60, 0, 50, 50)):
        with pytest.raises(InvalidFieldError, match="must overlap the 100x50 image by at least 4 px") as err:
            check_region(bad, 100, 50, 4)
        assert err.value.details == {"field": "region"}


# --- the engine's answers ----------------------------------------------------------------------------------------


def test_pose_pairs_each_pose_with_its_intrinsics_sorts_them_and_sums_the_timings() -> None:
    a = served("a", pose(score=0.2), pose(score=0.9), timings=Timings(infer_ms=1.0, pnp_ms=2.0))
    b = served("b", pose(score=0.5), timings=Timings(infer_ms=3.0, refine_ms=4.0))
    eng, metrics = engine(a, b)
    data = png_bytes(IMAGE)
    answer = anyio.run(eng.pose, data, PoseQuery(seed=7, num_patches=16))
    assert isinstance(answer, Answer)
    assert [(f.name, f.pose.score) for f in answer.poses] == [("a", 0.9), ("b", 0.5), ("a", 0.2)]
    for f in answer.poses:  # no K asked for: each model's training camera
        np.testing.assert_array_equal(f.K, SMALL_CAMERA.K())
        np.testing.assert_array_equal(f.corners_3d, fixture_metadata(f.name).corners_3d())
    assert answer.timings == Timings(infer_ms=4.0, pnp_ms=2.0, refine_ms=4.0)
    assert answer.objects == ["a", "b"]
    assert answer.detections == []
    assert answer.image_wh == (320, 240)
    np.testing.assert_array_equal(answer.image_rgb, IMAGE)
    assert 0.0 <= answer.decode_ms <= answer.total_ms
    assert a.estimator.calls == [((240, 320, 3), None, None, 16, 7, None)]
    assert metrics.registry.get_sample_value("patchpose_stage_duration_seconds_count", {"stage": "refine"}) == 1
    assert metrics.registry.get_sample_value("patchpose_stage_duration_seconds_sum", {"stage": "infer"}) == 0.004

    K = K_from_intrinsics(500.0, 500.0, 160.0, 120.0)
    region = Region(100, 60, 120, 120)
    asked = anyio.run(eng.pose, data, PoseQuery(objects=["b"], K=K, region=region, max_instances=2))
    assert [f.name for f in asked.poses] == ["b"]
    np.testing.assert_array_equal(asked.poses[0].K, K)  # the request's camera
    assert asked.objects == ["b"]
    assert b.estimator.calls[-1] == ((240, 320, 3), K, region, None, None, 2)


def test_pose_refuses_a_region_off_the_image_before_any_estimator_runs() -> None:
    a = served("a", pose())
    eng, _ = engine(a)
    with pytest.raises(InvalidFieldError, match="must overlap"):
        anyio.run(eng.pose, png_bytes(IMAGE), PoseQuery(region=Region(400, 0, 50, 50)))
    assert a.estimator.calls == []
    with pytest.raises(UnknownObjectError):
        anyio.run(eng.pose, png_bytes(IMAGE), PoseQuery(objects=["duck"]))


def test_detect_gathers_every_models_detections_best_first_with_their_timings() -> None:
    d = [Detection(Region(0, 0, 160, 160), (80.0, 80.0), s) for s in (1.2, 1.9, 1.5)]
    eng, _ = engine(served("a", detections=(d[0], d[1])), served("b", detections=(d[2],)))
    answer = anyio.run(eng.detect, png_bytes(IMAGE), None, 3)
    assert [(name, det.score) for name, det in answer.detections] == [("a", 1.9), ("b", 1.5), ("a", 1.2)]
    assert answer.poses == []
    assert answer.timings.detect_ms >= 2 * 10.0  # each model's stages recorded around its detect call
    assert answer.timings.infer_ms == 0.0


# --- the overlay --------------------------------------------------------------------------------------------------


def test_overlay_draws_the_projected_box_and_skips_boxes_behind_the_camera() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    meta = fixture_metadata("ape")

    def answer(*found: Found) -> Answer:
        return Answer(image, list(found), [], Timings(), 0.0, 0.0, ["ape"])

    front = Found("ape", pose(tuple(FIXTURE_t_m2c)), meta.camera.K(), meta.corners_3d())
    drawn = cv2.imdecode(np.frombuffer(overlay_png(answer(front)), np.uint8), cv2.IMREAD_COLOR)
    assert drawn.shape == image.shape
    ys, xs = np.nonzero(drawn.max(axis=2))
    # the box of ~100 x 70 x 45 mm at 700 mm sits around the principal point (325, 242)
    assert abs(np.median(xs) - meta.camera.cx) < 60
    assert abs(np.median(ys) - meta.camera.cy) < 60
    behind = Found("ape", pose((0.0, 0.0, -700.0)), meta.camera.K(), meta.corners_3d())
    blank = cv2.imdecode(np.frombuffer(overlay_png(answer(behind)), np.uint8), cv2.IMREAD_COLOR)
    assert blank.max() == 0
    eng, _ = engine(served("ape"))
    assert anyio.run(eng.overlay_png, answer(front)) == overlay_png(answer(front))  # off the event loop, the same


def test_each_object_is_drawn_in_its_own_colour() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    meta = fixture_metadata("can")
    found = Found("can", pose(tuple(FIXTURE_t_m2c)), meta.camera.K(), meta.corners_3d())
    png = overlay_png(Answer(image, [found], [], Timings(), 0.0, 0.0, ["ape", "can"]))
    rgb = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert (rgb == palette_colour(1)).all(axis=2).sum() > 50  # the second object's colour, not the first's
    assert (rgb == palette_colour(0)).all(axis=2).sum() == 0


def test_the_overlay_of_a_distorted_camera_draws_the_box_through_the_lens() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    meta = fixture_metadata("can")
    t = (150.0, 100.0, 700.0)  # off the axis, where the lens moves the box by pixels
    dist = np.array([-0.3, 0.0, 0.0, 0.0, 0.0])

    def drawn(d: Any) -> Any:
        found = Found("can", pose(t), meta.camera.K(), meta.corners_3d(), d)
        png = overlay_png(Answer(image, [found], [], Timings(), 0.0, 0.0, ["can"]))
        ys, xs = np.nonzero(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).max(axis=2))
        return np.array([np.median(xs), np.median(ys)])

    pinhole, lens = drawn(None), drawn(dist)
    centre = np.array([meta.camera.cx, meta.camera.cy])
    assert np.linalg.norm(lens - centre) < np.linalg.norm(pinhole - centre) - 3  # barrel: pulled to the centre


# --- cost, deadline, cancellation -----------------------------------------------------------------------------------


def test_a_request_costing_more_than_the_limit_is_refused_before_anything_runs() -> None:
    a = served("a", pose())
    eng = Engine(cast(Any, FakeRegistry(a)), ImageLimits(), Metrics(), max_request_cost=200)
    with pytest.raises(TooCostlyError, match="estimated cost") as info:
        anyio.run(eng.pose, png_bytes(IMAGE), PoseQuery())  # detection over 320 x 240: 300 windows
    assert info.value.details["max_cost"] == 200
    assert a.estimator.calls == []
    anyio.run(eng.pose, png_bytes(IMAGE), PoseQuery(region=Region(100, 60, 120, 120)))  # a region is cheap
    with pytest.raises(TooCostlyError):
        anyio.run(eng.detect, png_bytes(IMAGE), None, None)


def test_a_cancelled_request_runs_nothing() -> None:
    a = served("a", pose())
    eng, _ = engine(a)
    deadline = Deadline(None)
    deadline.cancel(ClientGoneError("gone"))
    with pytest.raises(ClientGoneError):
        anyio.run(eng.pose, png_bytes(IMAGE), PoseQuery(), deadline)
    assert a.estimator.calls == []


def test_a_deadline_passed_is_counted_and_raised() -> None:
    class Slow(FakeEstimator):
        def estimate(
            self, image: NDArray[np.uint8], *args: Any, cancel: Callable[[], None] | None = None, distortion: Any = None
        ) -> Any:
            assert cancel is not None
            time.sleep(0.05)
            cancel()
            raise AssertionError("not reached")

    a = served("a")
    a.estimator = Slow([], [], Timings())
    eng, metrics = engine(a)
    with pytest.raises(DeadlineExceededError):
        anyio.run(eng.pose, png_bytes(IMAGE), PoseQuery(), Deadline(0.01))
    assert metrics.registry.get_sample_value("patchpose_cancelled_total", {"reason": "deadline"}) == 1


def test_one_objects_failure_stops_the_others() -> None:
    stopped = threading.Event()

    class Failing(FakeEstimator):
        def estimate(
            self, image: NDArray[np.uint8], *args: Any, cancel: Callable[[], None] | None = None, distortion: Any = None
        ) -> Any:
            time.sleep(0.05)
            raise InvalidFieldError("bad", field="x")

    class Patient(FakeEstimator):
        def estimate(
            self, image: NDArray[np.uint8], *args: Any, cancel: Callable[[], None] | None = None, distortion: Any = None
        ) -> Any:
            assert cancel is not None
            for _ in range(1000):  # at most 10 s
                try:
                    cancel()
                except RequestCancelledError:
                    stopped.set()
                    raise
                time.sleep(0.01)
            raise AssertionError("never cancelled")

    a, b = served("a"), served("b")
    a.estimator, b.estimator = Failing([], [], Timings()), Patient([], [], Timings())
    eng, _ = engine(a, b)
    with pytest.raises(InvalidFieldError, match="bad"):  # the failure itself, not the cancellation it caused
        anyio.run(eng.pose, png_bytes(IMAGE), PoseQuery())
    assert stopped.is_set()
