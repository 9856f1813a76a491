"""The engine's answers as API schemas (:mod:`service.schemas`)."""

from __future__ import annotations

import numpy as np

from service import schemas
from service.engine import Answer
from service.pipeline.types import Detection, PoseResult, Region


def region_schema(r: Region) -> schemas.Region:
    return schemas.Region(x=r.x, y=r.y, w=r.w, h=r.h)


def pose_instance(name: str, pose: PoseResult) -> schemas.PoseInstance:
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


def detection_schema(name: str, d: Detection) -> schemas.Detection:
    return schemas.Detection(
        object=name, region=region_schema(d.region), centre_xy=[float(v) for v in d.centre_xy], score=float(d.score)
    )


def timings_schema(answer: Answer) -> schemas.Timings:
    t = answer.timings
    return schemas.Timings(
        decode_ms=answer.decode_ms,
        detect_ms=t.detect_ms,
        infer_ms=t.infer_ms,
        accumulate_ms=t.accumulate_ms,
        pnp_ms=t.pnp_ms,
        refine_ms=t.refine_ms,
        total_ms=answer.total_ms,
    )


def pose_response(answer: Answer) -> schemas.PoseResponse:
    width, height = answer.image_wh
    return schemas.PoseResponse(
        image_width=width,
        image_height=height,
        instances=[pose_instance(f.name, f.pose) for f in answer.poses],
        timings_ms=timings_schema(answer),
    )


def detect_response(answer: Answer) -> schemas.DetectResponse:
    width, height = answer.image_wh
    return schemas.DetectResponse(
        image_width=width,
        image_height=height,
        detections=[detection_schema(name, d) for name, d in answer.detections],
        timings_ms=timings_schema(answer),
    )
