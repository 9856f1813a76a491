"""Validation during training: held-out renders through the service's pipeline with a torch ``predict``.

The paper's single pass (:data:`service.pipeline.config.PAPER`): the service's sampling, aggregation, peaks and
PnP. By default the region is the ground-truth one (fast enough to run during training); with ``detect`` the
detection is in the loop as well. The 2D reprojection error is the minimum over the object's symmetries
(:meth:`training.symmetry.ObjectSymmetry.transforms`), AD{D|I} is ADI for symmetric objects.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from service.metadata import ModelMetadata
from service.pipeline.config import PAPER
from service.pipeline.estimator import PoseEstimator
from service.pipeline.types import Predict, Region
from training import metrics
from training.bop import BopDataset
from training.eval.scoring import gt_region
from training.symmetry import ObjectSymmetry


@dataclass(frozen=True)
class ValFrame:
    """One held-out image and the ground truth of the object in it."""

    rgb: NDArray[np.uint8]
    K: NDArray[np.float64]
    R_m2c: NDArray[np.float64]
    t_m2c: NDArray[np.float64]
    region: Region
    visib_fract: float


def load_val_frames(dataset: BopDataset, obj_id: int, limit: int, region_size_px: int) -> list[ValFrame]:
    """The first ``limit`` frames of the split showing ``obj_id`` (first instance of it)."""
    out = []
    for frame in dataset.frames():
        inst = next((i for i in frame.instances if i.obj_id == obj_id), None)
        if inst is None:
            continue
        out.append(
            ValFrame(
                dataset.rgb(frame), frame.K, inst.R_m2c, inst.t_m2c, gt_region(inst, region_size_px), inst.visib_fract
            )
        )
        if len(out) >= limit:
            break
    return out


def torch_predict(net: torch.nn.Module, device: torch.device) -> Predict:
    """A :data:`service.pipeline.types.Predict` running ``net`` (eval mode, no gradients)."""

    def predict(patches: NDArray[np.float32]) -> NDArray[np.float32]:
        with torch.no_grad():
            out = net(torch.from_numpy(np.ascontiguousarray(patches)).to(device))
        return out.cpu().numpy().astype(np.float32)

    return predict


def validate(
    predict: Predict,
    meta: ModelMetadata,
    frames: Sequence[ValFrame],
    pts: NDArray[np.float64],
    symmetry: ObjectSymmetry,
    detect: bool,
    num_patches: int = 64,
    seed: int = 0,
) -> dict[str, Any]:
    """2D-5px and AD{D|I}-10 % rates (fractions) and median errors over ``frames``; no pose is a failure."""
    est = PoseEstimator(meta, predict, dataclasses.replace(PAPER, num_patches=num_patches))
    transforms = symmetry.transforms(num_continuous=72)
    symmetric = symmetry.kind != "none"
    proj, rel3d = [], []
    for i, f in enumerate(frames):
        poses, _ = est.estimate(f.rgb, K=f.K, region=None if detect else f.region, seed=seed + i)
        if not poses:
            proj.append(float("inf"))
            rel3d.append(float("inf"))
            continue
        p = poses[0]
        proj.append(metrics.proj_2d_error_sym(p.R_m2c, p.t_m2c, f.R_m2c, f.t_m2c, pts, f.K, transforms))
        rel3d.append(metrics.adi_or_add(symmetric, p.R_m2c, p.t_m2c, f.R_m2c, f.t_m2c, pts) / meta.diameter_mm)
    finite = [e for e in proj if math.isfinite(e)]
    return {
        "n_images": len(frames),
        "detection": "in the loop" if detect else "ground-truth region",
        "proj_2d_5px": metrics.accuracy(proj, metrics.PROJ_2D_THRESHOLD_PX),
        "add_adi_10pct": metrics.accuracy(rel3d, metrics.ADD_THRESHOLD_DIAMETER),
        "median_proj_2d_px": float(np.median(finite)) if finite else None,
        "pose_rate": len(finite) / max(len(frames), 1),
    }
