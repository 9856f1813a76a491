"""The engine between the HTTP routes and the estimators: per request, decode, fan out over objects, gather.

Routes parse a request into encoded image bytes and a :class:`PoseQuery` and shape what the engine returns;
the engine (as vLLM's split of entrypoints and engine) picks the models (:class:`service.registry.ModelRegistry`),
reads the image's size from its header, estimates the request's cost (:mod:`service.cost`; 413 past
``max_request_cost``) and waits for admission (:class:`service.admission.Admission`; 503 when refused). Admitted,
it decodes the image off the event loop, checks the region against the image, runs every model's estimator
concurrently in its own worker threads (their patches meet in each model's batcher), pairs each pose with the
intrinsics it was estimated with (the request's ``K`` and distortion, else the model's training camera), sorts
the poses best score first and sums the stage timings over the models. Each estimator sees the image in its
model's own camera (:mod:`service.pipeline.camera`) and answers in the request's pixels.

The camera is checked against the image before admission (:func:`check_camera`): without one the image must
have the size of each model's training camera; a principal point may lie at most one image size outside the
image.

Every call takes the request's :class:`service.deadline.Deadline`: the estimators check it between stages, per
region and before each network call, so a request past its deadline or cancelled (its client gone) stops
computing; when one object's estimator fails, the others stop at their next check.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import TypeVar

import anyio
import numpy as np
from numpy.typing import NDArray

from service.admission import Admission, Arrival
from service.cost import CostQuery, detect_cost, request_cost
from service.deadline import Deadline, DeadlineExceededError, RequestCancelledError
from service.decode import ImageLimits, decode_image, probe_image
from service.errors import InvalidFieldError, TooCostlyError
from service.geometry import project
from service.metadata import ModelMetadata
from service.overlay import BoxDrawing, draw_boxes, encode_png, palette_colour
from service.pipeline.timing import Timings, recording
from service.pipeline.types import Detection, PoseResult, Region
from service.registry import ModelRegistry, ServedModel
from service.schemas import Quality
from service.telemetry import Metrics
from service.undistort import distort_points
from service.virtual_camera import focal_scale

T = TypeVar("T")
WORKER_THREADS = 64
"""Threads the engine computes in at most (its own pool: health, metrics and the event loop never wait for it)."""


@dataclass(frozen=True)
class PoseQuery:
    """What a ``/pose`` request asks, parsed: ``None`` leaves each to the model's configuration.

    ``objects`` model names (all when ``None``); ``K`` (3, 3) the camera's intrinsics, px, and ``distortion``
    (5,) its OpenCV coefficients ``k1, k2, p1, p2, k3`` (``None``: none; only with ``K``); ``region`` skips
    detection; ``num_patches`` per region; ``seed`` of the patch sampling and RANSAC; ``max_instances`` per object;
    ``quality`` which pipeline runs (``"fast"``: the paper's single pass; ``None`` or ``"default"``: the configured
    one).
    """

    objects: list[str] | None = None
    K: NDArray[np.float64] | None = None
    distortion: NDArray[np.float64] | None = None
    region: Region | None = None
    num_patches: int | None = None
    seed: int | None = None
    max_instances: int | None = None
    quality: Quality | None = None


@dataclass(frozen=True)
class Found:
    """A pose of one served model with the intrinsics ``K`` (3, 3) and the ``distortion`` (5,) (``None``: none) it
    was estimated with."""

    name: str
    pose: PoseResult
    K: NDArray[np.float64]
    corners_3d: NDArray[np.float64]
    distortion: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class Answer:
    """A request's result: the decoded image, what was found (poses best first, or detections), the stage times
    summed over the models, the decoding's, the whole call's and the wait for admission's wall time (ms)."""

    image_rgb: NDArray[np.uint8]
    poses: list[Found]
    detections: list[tuple[str, Detection]]
    timings: Timings
    decode_ms: float
    total_ms: float
    objects: list[str]
    queue_ms: float = 0.0

    @property
    def image_wh(self) -> tuple[int, int]:
        return self.image_rgb.shape[1], self.image_rgb.shape[0]


class Engine:
    """Schedules requests over the models of ``registry``; ``limits`` bound the images it decodes, ``admission``
    the work it computes at once, ``max_request_cost`` the cost of one request."""

    def __init__(
        self,
        registry: ModelRegistry,
        limits: ImageLimits,
        metrics: Metrics,
        admission: Admission | None = None,
        max_request_cost: int | None = None,
    ) -> None:
        self.registry = registry
        self.limits = limits
        self.metrics = metrics
        self.admission = admission or Admission()
        self.max_request_cost = max_request_cost
        self.limiter = anyio.CapacityLimiter(WORKER_THREADS)

    def require_ready(self) -> None:
        """:class:`service.errors.NotReadyError` (503) while no model can be served (loading, none loaded, closing)."""
        self.registry.require_serving()

    def arrival(self, deadline: Deadline) -> Arrival:
        """A request whose body is about to be read (:meth:`service.admission.Admission.arrive`; 503 if refused)."""
        return self.admission.arrive(deadline)

    async def pose(
        self, data: bytes, query: PoseQuery, deadline: Deadline | None = None, arrival: Arrival | None = None
    ) -> Answer:
        """The poses of the objects ``query`` asks for in the encoded image ``data``, by ``deadline`` (``arrival``:
        the request's :meth:`arrival`, if it made one).

        Raises the registry's errors (503 not ready, 404 unknown object), the decoder's (4xx),
        :class:`service.errors.TooCostlyError` (413), admission's (503),
        :class:`service.errors.InvalidFieldError` for a region that does not overlap the image by a heatmap cell
        or a camera that does not fit the image (:func:`check_camera`), and
        :class:`service.deadline.RequestCancelledError` once the deadline passes or the request is cancelled.
        """
        deadline = deadline or Deadline(None)
        selected = self.registry.select(query.objects)
        t0 = time.perf_counter()
        header = probe_image(data, self.limits)
        metas = [(m.name, m.model.meta) for m in selected]
        check_camera(query.K, header.width, header.height, metas, self.limits.max_pixels)
        focal = None if query.K is None else (float(query.K[0, 0]), float(query.K[1, 1]))
        q = CostQuery(query.region is None, query.num_patches, query.max_instances, focal)
        configs = [(m.estimator_for(query.quality).config, m.model.meta) for m in selected]
        cost = request_cost(configs, header.width, header.height, q)
        self._check_cost(cost)
        async with self.admission.admitted(cost, deadline, arrival):
            queue_ms = (time.perf_counter() - t0) * 1e3
            deadline.check()
            image, decode_ms = await self._decode(data)
            height, width = image.shape[:2]
            if query.region is not None:
                for name, meta in metas:  # in each model's camera, where the region is resized
                    scale = (1.0, 1.0) if query.K is None else focal_scale(query.K, (meta.camera.fx, meta.camera.fy))
                    check_region(query.region, width, height, meta.heatmap_scale_px, scale, name)

            def run(served: ServedModel) -> tuple[list[PoseResult], Timings]:
                with self._guarded(deadline):
                    qr = query
                    return served.estimator_for(qr.quality).estimate(
                        image,
                        qr.K,
                        qr.region,
                        qr.num_patches,
                        qr.seed,
                        qr.max_instances,
                        cancel=deadline.check,
                        distortion=qr.distortion,
                    )

            outputs = await fan_out(selected, run, self.limiter)
        timings, found = Timings(), []
        for served, (poses, t) in zip(selected, outputs, strict=True):
            timings.add(t)
            K = served.model.meta.camera.K() if query.K is None else query.K
            corners = served.model.meta.corners_3d()
            found += [Found(served.name, p, K, corners, query.distortion) for p in poses]
        found.sort(key=lambda f: -f.pose.score)
        return self._answer(image, found, [], timings, decode_ms, t0, selected, queue_ms)

    async def detect(
        self,
        data: bytes,
        objects: list[str] | None,
        max_instances: int | None,
        deadline: Deadline | None = None,
        arrival: Arrival | None = None,
        K: NDArray[np.float64] | None = None,
        distortion: NDArray[np.float64] | None = None,
    ) -> Answer:
        """The regions where each of ``objects`` (all when ``None``) is found in ``data`` seen with ``K`` and
        ``distortion`` (as :class:`PoseQuery`'s), best score first, in ``data``'s pixels; the errors of
        :meth:`pose`."""
        deadline = deadline or Deadline(None)
        selected = self.registry.select(objects)
        t0 = time.perf_counter()
        header = probe_image(data, self.limits)
        metas = [(m.name, m.model.meta) for m in selected]
        check_camera(K, header.width, header.height, metas, self.limits.max_pixels)
        focal = None if K is None else (float(K[0, 0]), float(K[1, 1]))
        configs = [(m.estimator.config, m.model.meta) for m in selected]
        cost = detect_cost(configs, header.width, header.height, focal)
        self._check_cost(cost)
        async with self.admission.admitted(cost, deadline, arrival):
            queue_ms = (time.perf_counter() - t0) * 1e3
            deadline.check()
            image, decode_ms = await self._decode(data)

            def run(served: ServedModel) -> tuple[list[Detection], Timings]:
                with self._guarded(deadline), recording() as t:
                    return served.estimator.detect(image, max_instances, K, distortion), t

            outputs = await fan_out(selected, run, self.limiter)
        timings, detections = Timings(), []
        for served, (found, t) in zip(selected, outputs, strict=True):
            timings.add(t)
            detections += [(served.name, d) for d in found]
        detections.sort(key=lambda nd: -nd[1].score)
        return self._answer(image, [], detections, timings, decode_ms, t0, selected, queue_ms)

    async def overlay_png(self, answer: Answer) -> bytes:
        """A PNG of the answer's image with each pose's 3D box drawn (off the event loop)."""
        return await anyio.to_thread.run_sync(overlay_png, answer, limiter=self.limiter)

    def _check_cost(self, cost: int) -> None:
        if self.max_request_cost is not None and cost > self.max_request_cost:
            raise TooCostlyError(
                f"the request's estimated cost is {cost}, more than the limit of {self.max_request_cost}: "
                "send a region, fewer objects or a smaller image",
                cost=cost,
                max_cost=self.max_request_cost,
            )

    @contextmanager
    def _guarded(self, deadline: Deadline) -> Iterator[None]:
        """A worker thread's block: ``deadline`` current (the network calls check it), a deadline passed counted,
        and any failure cancelling the request's other threads."""
        with deadline.bound():
            try:
                yield
            except DeadlineExceededError:
                self.metrics.cancelled.labels(reason="deadline").inc()
                raise
            except Exception:
                deadline.cancel(RequestCancelledError("another object of the request failed"), notify=False)
                raise

    async def _decode(self, data: bytes) -> tuple[NDArray[np.uint8], float]:
        t0 = time.perf_counter()
        image = await anyio.to_thread.run_sync(decode_image, data, self.limits, limiter=self.limiter)
        return image, (time.perf_counter() - t0) * 1e3

    def _answer(
        self,
        image: NDArray[np.uint8],
        poses: list[Found],
        detections: list[tuple[str, Detection]],
        timings: Timings,
        decode_ms: float,
        t0: float,
        selected: list[ServedModel],
        queue_ms: float,
    ) -> Answer:
        self.metrics.observe_stages(decode_ms, timings)
        total_ms = (time.perf_counter() - t0) * 1e3
        return Answer(image, poses, detections, timings, decode_ms, total_ms, [m.name for m in selected], queue_ms)


def check_camera(
    K: NDArray[np.float64] | None,
    width: int,
    height: int,
    models: list[tuple[str, ModelMetadata]],
    max_pixels: int,
) -> None:
    """:class:`InvalidFieldError` (field ``camera``, ``camera.fx``, ``camera.cx`` or ``camera.cy``) unless the
    camera fits the ``width x height`` image: without ``K`` (3, 3) the image must have the size of each model's
    training camera (where its metadata records one), so that its default camera applies; with one the principal
    point must lie within one image size of the image (``-width <= cx <= 2 width``, the same for ``cy``) and each
    model's view of the image (:mod:`service.pipeline.camera`) must have at most ``max_pixels`` pixels."""
    if K is None:
        for name, meta in models:
            cam = meta.camera
            if cam.width is not None and cam.height is not None and (cam.width, cam.height) != (width, height):
                raise InvalidFieldError(
                    f"the image is {width}x{height} px but model {name!r}'s default camera is that of its "
                    f"{cam.width}x{cam.height} training images: send camera (fx, fy, cx, cy in px of the camera "
                    "that took this image)",
                    field="camera",
                )
        return
    for key, value, size in (("cx", float(K[0, 2]), width), ("cy", float(K[1, 2]), height)):
        if not -size <= value <= 2 * size:
            raise InvalidFieldError(
                f"camera.{key} = {value:g} px lies more than the image's size ({size} px) outside the image: "
                "send the principal point of the camera that took this image, in its pixels",
                field=f"camera.{key}",
            )
    for name, meta in models:
        view_px = width * meta.camera.fx / float(K[0, 0]) * height * meta.camera.fy / float(K[1, 1])
        if view_px > max_pixels:
            raise InvalidFieldError(
                f"model {name!r} (fx {meta.camera.fx:g} px) would see this {width}x{height} image through "
                f"fx {float(K[0, 0]):g} px as {view_px:.3g} pixels, more than the limit of {max_pixels}: send the "
                "camera's own focal length, or a smaller image",
                field="camera.fx",
            )


def check_region(
    region: Region,
    width: int,
    height: int,
    cell_px: int,
    scale: tuple[float, float] = (1.0, 1.0),
    model: str | None = None,
) -> None:
    """:class:`InvalidFieldError` unless ``region`` overlaps the ``width x height`` image by ``cell_px`` in x and y
    once resized by ``scale`` ``(sx, sy)`` (into ``model``'s camera, :mod:`service.pipeline.camera`)."""
    overlap_x = (min(region.x + region.w, width) - max(region.x, 0)) * scale[0]
    overlap_y = (min(region.y + region.h, height) - max(region.y, 0)) * scale[1]
    if overlap_x < cell_px or overlap_y < cell_px:
        box = {"x": region.x, "y": region.y, "w": region.w, "h": region.h}
        seen = "" if model is None else f" (in model {model!r}'s camera, resized by {scale[0]:.3g} x {scale[1]:.3g})"
        raise InvalidFieldError(
            f"region {box} must overlap the {width}x{height} image by at least {cell_px} px{seen}", field="region"
        )


async def fan_out(
    selected: list[ServedModel], run: Callable[[ServedModel], T], limiter: anyio.CapacityLimiter | None = None
) -> list[T]:
    """``run(model)`` for every model, concurrently in worker threads (of ``limiter``, default anyio's); results in
    the order of ``selected``."""
    if len(selected) == 1:
        return [await anyio.to_thread.run_sync(run, selected[0], limiter=limiter)]
    results: dict[int, T] = {}

    async def one(i: int, served: ServedModel) -> None:
        results[i] = await anyio.to_thread.run_sync(run, served, limiter=limiter)

    try:
        async with anyio.create_task_group() as tg:
            for i, served in enumerate(selected):
                tg.start_soon(one, i, served)
    except ExceptionGroup as group:  # answer with the first failure, as a single model would
        raise group.exceptions[0] from group
    return [results[i] for i in range(len(selected))]


def overlay_png(answer: Answer) -> bytes:
    """PNG of the answer's image with each pose's 3D box (model corners projected with its pose, ``K`` and
    distortion).

    Each object's colour is fixed by its index among the answer's objects. A box reaching behind the camera is
    not drawn.
    """
    boxes = []
    for f in answer.poses:
        try:
            corners = project(f.corners_3d, f.K, f.pose.R_m2c, f.pose.t_m2c)
        except ValueError:
            continue
        if f.distortion is not None:
            corners = distort_points(corners, f.K, f.distortion)
        label = f"{f.name} {f.pose.score:.2f}"
        boxes.append(BoxDrawing(corners, label, palette_colour(answer.objects.index(f.name))))
    return encode_png(draw_boxes(answer.image_rgb, boxes))
