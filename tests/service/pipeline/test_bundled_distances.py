"""A bundled model's pose of an object nearer than its training distances: found by the detection pyramid.

The box sample (``models/box/samples``, 675 mm away) enlarged twice about the principal point, with the camera's
focal length kept, is what that camera sees of the scene with every depth halved: up to the box's own depth
(about +-65 mm, so up to 10 % of the new distance), the box at ``(tx, ty, tz / 2)``, 338 mm away, a third of the
calibrated 990 mm and below the 600-1000 mm of its training renders. The service's pipeline without the silhouette
refinement and with the pyramid level 0.5 finds the box there and gives that distance; with the frame alone, the
network sees a box larger than any it learnt and the distance comes back near the sample's own.
"""

from __future__ import annotations

import dataclasses
import json
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from service.model import MODEL_FILE, OnnxModel
from service.pipeline.config import DEFAULT
from service.pipeline.estimator import PoseEstimator
from service.pipeline.types import PoseResult
from tests.service.pipeline.cameras import through

MODEL = Path(__file__).resolve().parents[3] / "models" / "box"
SAMPLE = "box_test_test_000000_000000.png"


@cache
def model() -> OnnxModel:
    return OnnxModel.load(MODEL / MODEL_FILE, intra_op_threads=1)


@cache
def nearer() -> tuple[NDArray[np.uint8], NDArray[np.float64], NDArray[np.float64]]:
    """The sample with every depth halved: its image, the camera ``K`` and the box's translation mm."""
    gt = json.loads((MODEL / "samples" / "gt.json").read_text())[SAMPLE]
    image = cv2.cvtColor(cv2.imread(str(MODEL / "samples" / SAMPLE)), cv2.COLOR_BGR2RGB)
    seen = through(image, np.array(gt["K"]), 2.0, (640, 480))
    K = seen.K.copy()
    K[0, 0] /= 2.0
    K[1, 1] /= 2.0
    t = np.array(gt["t_m2c"], dtype=np.float64).reshape(3) * (1.0, 1.0, 0.5)
    return seen.image, K, t


@cache
def pose(scales: tuple[float, ...], seed: int) -> PoseResult:
    config = dataclasses.replace(DEFAULT, refine=False, detect_scales=scales).for_model(model().meta)
    image, K, _ = nearer()
    (found,), _ = PoseEstimator(model().meta, model().predict, config).estimate(image, K, seed=seed)
    return found


@pytest.mark.parametrize("seed", [0, 1])
def test_the_pyramid_finds_a_box_twice_nearer_than_trained_at_its_distance(seed: int) -> None:
    _, _, t = nearer()
    found = pose((1.0, 0.5), seed).t_m2c
    assert np.linalg.norm(found - t) < 0.1 * np.linalg.norm(t)
    frame_only = pose((1.0,), seed).t_m2c
    assert np.linalg.norm(frame_only - t) > 0.3 * np.linalg.norm(t)
