"""The pose score's consistency factor on synthetic corners with known residuals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from service.confidence import CONSISTENCY_SCALE, corner_consistency, max_corner_residual_px
from service.geometry import bbox_corners, project, quat_wxyz_to_R

K = np.array([[572.0, 0.0, 320.0], [0.0, 573.0, 240.0], [0.0, 0.0, 1.0]])
X = bbox_corners((-60.0, -45.0, -40.0), (60.0, 45.0, 40.0))
R = quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33))
t = np.array([40.0, -25.0, 800.0])


def test_exact_projections_are_fully_consistent() -> None:
    uv = project(X, K, R, t)
    r, d = max_corner_residual_px(X, uv, K, R, t)
    assert r == pytest.approx(0.0, abs=1e-9)
    assert d == pytest.approx(np.linalg.norm(uv.max(0) - uv.min(0)))
    assert corner_consistency(X, uv, K, R, t) == pytest.approx(1.0)


def test_the_worst_corner_sets_the_factor() -> None:
    uv = project(X, K, R, t)
    d = float(np.linalg.norm(uv.max(0) - uv.min(0)))
    off = uv.copy()
    off[3] += (0.0, CONSISTENCY_SCALE * d)  # one corner off by the scale: 1/e
    off[5] += (1.0, 0.0)  # a smaller residual elsewhere does not count
    assert corner_consistency(X, off, K, R, t) == pytest.approx(math.exp(-1.0))
    far = uv.copy()
    far[0] += (2 * CONSISTENCY_SCALE * d, 0.0)
    assert corner_consistency(X, far, K, R, t) == pytest.approx(math.exp(-2.0))
    assert corner_consistency(X, far, K, R, t, scale=2 * CONSISTENCY_SCALE) == pytest.approx(math.exp(-1.0))


def test_the_factor_is_scale_free() -> None:
    """The same relative corner error scores the same whatever the distance to the camera."""
    near, far = np.array([0.0, 0.0, 500.0]), np.array([0.0, 0.0, 1500.0])
    scores = []
    for tz in (near, far):
        uv = project(X, K, R, tz)
        d = float(np.linalg.norm(uv.max(0) - uv.min(0)))
        bad = uv.copy()
        bad[2] += (0.03 * d, 0.0)
        scores.append(corner_consistency(X, bad, K, R, tz))
    assert scores[0] == pytest.approx(scores[1])
    assert scores[0] == pytest.approx(math.exp(-0.03 / CONSISTENCY_SCALE))


def test_degenerate_inputs() -> None:
    with pytest.raises(ValueError, match="scale"):
        corner_consistency(X, project(X, K, R, t), K, R, t, scale=0.0)
    point = np.zeros((8, 3))
    assert corner_consistency(point, project(point, K, R, t), K, R, t) == 0.0
