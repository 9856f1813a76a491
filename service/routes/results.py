"""Between the estimator and the API: request checks, per-object fan-out, results as schemas, overlays."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, TypeVar

import anyio
import numpy as np
from numpy.typing import NDArray

from service import estimator as est
from service import schemas
from service.decode import ImageLimits, decode_image
from service.errors import InvalidFieldError
from service.geometry import K_from_intrinsics, project
from service.overlay import BoxDrawing, draw_boxes, encode_png, palette_colour
from service.settings import Settings

if TYPE_CHECKING:
    from service.app import ServedModel

T = TypeVar("T")


@dataclass(frozen=True)
class Found:
    """A pose of one served model, with the intrinsics it was estimated with."""

    served: ServedModel
    pose: est.PoseResult
    K: NDArray[np.float64]


def check_limits(options: schemas.PoseOptions, settings: Settings) -> None:
    """422 when ``num_patches`` or ``max_instances`` exceed the configured limits."""
    if options.num_patches is not None and options.num_patches > settings.max_num_patches:
        raise InvalidFieldError(f"num_patches must be at most {settings.max_num_patches}", field="num_patches")
    if options.max_instances is not None and options.max_instances > settings.max_instances_limit:
        raise InvalidFieldError(f"max_instances must be at most {settings.max_instances_limit}", field="max_instances")


def reject_pose_only(options: schemas.PoseOptions) -> None:
    """422 when ``/detect`` gets an option that only ``/pose`` uses."""
    given = [k for k in ("camera", "region", "num_patches", "seed") if getattr(options, k) is not None]
    if given:
        raise InvalidFieldError(f"/detect does not take {', '.join(given)} (only objects and max_instances)")


def region_in_image(region: schemas.Region | None, width: int, height: int, cell_px: int) -> est.Region | None:
    """The estimator's region; 422 unless it overlaps the image by at least ``cell_px`` in x and y."""
    if region is None:
        return None
    overlap_x = min(region.x + region.w, width) - max(region.x, 0)
    overlap_y = min(region.y + region.h, height) - max(region.y, 0)
    if overlap_x < cell_px or overlap_y < cell_px:
        raise InvalidFieldError(
            f"region {region.model_dump()} must overlap the {width}x{height} image by at least {cell_px} px",
            field="region",
        )
    return est.Region(x=region.x, y=region.y, w=region.w, h=region.h)


def camera_K(camera: schemas.Camera | None) -> NDArray[np.float64] | None:
    return None if camera is None else K_from_intrinsics(camera.fx, camera.fy, camera.cx, camera.cy)


async def decode_in_thread(data: bytes, limits: ImageLimits) -> tuple[NDArray[np.uint8], float]:
    """The decoded RGB image and the time it took, ms (decoded off the event loop)."""
    t0 = time.perf_counter()
    image = await anyio.to_thread.run_sync(decode_image, data, limits)
    return image, (time.perf_counter() - t0) * 1e3


async def per_object(selected: list[ServedModel], run: Callable[[ServedModel], T]) -> list[T]:
    """``run(model)`` for every model, concurrently in worker threads; results in the order of ``selected``."""
    if len(selected) == 1:
        return [await anyio.to_thread.run_sync(run, selected[0])]
    results: dict[int, T] = {}

    async def one(i: int, served: ServedModel) -> None:
        results[i] = await anyio.to_thread.run_sync(run, served)

    try:
        async with anyio.create_task_group() as tg:
            for i, served in enumerate(selected):
                tg.start_soon(one, i, served)
    except ExceptionGroup as group:  # answer with the first failure, as a single model would
        raise group.exceptions[0] from group
    return [results[i] for i in range(len(selected))]


def add_timings(total: schemas.Timings, t: est.Timings) -> None:
    total.detect_ms += t.detect_ms
    total.infer_ms += t.infer_ms
    total.accumulate_ms += t.accumulate_ms
    total.pnp_ms += t.pnp_ms
    total.refine_ms += t.refine_ms


def region_schema(r: est.Region) -> schemas.Region:
    return schemas.Region(x=r.x, y=r.y, w=r.w, h=r.h)


def pose_instance(name: str, pose: est.PoseResult) -> schemas.PoseInstance:
    return schemas.PoseInstance(
        object=name,
        score=float(pose.score),
        R=np.asarray(pose.R_m2c, dtype=np.float64).tolist(),
        t_mm=np.asarray(pose.t_m2c, dtype=np.float64).tolist(),
        quaternion_wxyz=pose.quat_wxyz.tolist(),
        corners_2d=np.asarray(pose.corners_2d, dtype=np.float64).tolist(),
        region=region_schema(pose.region),
        inliers=int(pose.inliers),
        rescaled=pose.rescaled,
        refined=pose.refined,
    )


def detection_schema(name: str, d: est.Detection) -> schemas.Detection:
    return schemas.Detection(
        object=name, region=region_schema(d.region), centre_xy=[float(v) for v in d.centre_xy], score=float(d.score)
    )


def overlay_png(image_rgb: NDArray[np.uint8], found: list[Found], names: list[str]) -> bytes:
    """PNG of ``image_rgb`` with each pose's 3D box (model corners projected with its pose and ``K``).

    ``names`` fixes each object's colour (its index). A box reaching behind the camera is not drawn.
    """
    boxes = []
    for f in found:
        try:
            corners = project(f.served.model.meta.corners_3d(), f.K, f.pose.R_m2c, f.pose.t_m2c)
        except ValueError:
            continue
        label = f"{f.served.name} {f.pose.score:.2f}"
        boxes.append(BoxDrawing(corners, label, palette_colour(names.index(f.served.name))))
    return encode_png(draw_boxes(image_rgb, boxes))
