"""The values that flow between the pipeline's stages (service/pipeline/types.py)."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry import quat_wxyz_to_R
from service.pipeline.types import PoseResult, PredictOutputError, Region, check_image, request_K, square_region


def test_square_region_is_centred_on_the_rounded_centre() -> None:
    assert square_region((60.0, 50.0), 40) == Region(40, 30, 40, 40)
    assert square_region(np.array([[10.4, 20.6]]), 8) == Region(6, 17, 8, 8)
    assert square_region((0.0, 0.0), 160) == Region(-80, -80, 160, 160)  # may reach off the image


def test_request_K_is_the_requests_or_the_default() -> None:
    default = np.diag([500.0, 500.0, 1.0])
    assert request_K(None, default) is default
    got = request_K([[1, 0, 2], [0, 3, 4], [0, 0, 1]], default)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, [[1, 0, 2], [0, 3, 4], [0, 0, 1]])
    np.testing.assert_array_equal(request_K(np.arange(9), default), np.arange(9.0).reshape(3, 3))


def test_check_image_takes_rgb_uint8_only() -> None:
    check_image(np.zeros((4, 5, 3), np.uint8))
    for bad in (np.zeros((4, 5), np.uint8), np.zeros((4, 5, 4), np.uint8), np.zeros((4, 5, 3), np.float32)):
        with pytest.raises(ValueError, match=r"expected an \(H, W, 3\) uint8 RGB image"):
            check_image(bad)


def test_a_pose_result_reads_its_rotation_as_a_unit_quaternion_and_defaults_to_the_first_pass() -> None:
    R = quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33))
    p = PoseResult(R, np.zeros(3), np.zeros((8, 2)), 0.5, 8, Region(0, 0, 1, 1))
    assert (p.rescaled, p.refined) == (False, False)
    q = p.quat_wxyz
    assert np.linalg.norm(q) == pytest.approx(1.0)
    assert q[0] >= 0
    np.testing.assert_allclose(quat_wxyz_to_R(q), R, atol=1e-12)
    assert issubclass(PredictOutputError, ValueError)
