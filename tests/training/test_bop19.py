"""BOP 2019's errors and average recalls (:mod:`training.bop19`) on hand-built cases with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from service.geometry import K_from_intrinsics
from training import bop19
from training.bop import ObjectInfo
from training.metrics import add, adi
from training.symmetry import axis_angle_R

K = K_from_intrinsics(572.4114, 573.57043, 325.2611, 242.04899)
R0 = axis_angle_R([0.3, -0.5, 0.8], 0.7)
T0 = np.array([20.0, -15.0, 800.0])
STEPS = math.ceil(math.pi / bop19.MAX_SYM_DISC_STEP)  # 315 rotations sample a continuous symmetry


def ring(radius: float = 40.0, n: int = STEPS) -> NDArray[np.float64]:
    """``n`` points on a circle about the model's z axis, at the angles of the discretised symmetry."""
    a = np.arange(n) * 2.0 * math.pi / n
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)])


def info(**symmetries: object) -> ObjectInfo:
    half = np.array([40.0, 40.0, 40.0])
    return ObjectInfo(9, 100.0, -half, 2 * half, **symmetries)  # type: ignore[arg-type]


CAN = info(symmetries_continuous=({"axis": [0.0, 0.0, 1.0], "offset": [0.0, 0.0, 0.0]},))
HALF_TURN_Z = np.diag([-1.0, -1.0, 1.0, 1.0])


def test_the_thresholds_are_bop19s() -> None:
    np.testing.assert_allclose(bop19.MSSD_THRESHOLDS_DIAMETER, np.linspace(0.05, 0.5, 10))
    np.testing.assert_allclose(bop19.VSD_TAUS_DIAMETER, np.linspace(0.05, 0.5, 10))
    np.testing.assert_allclose(bop19.VSD_THETAS, np.linspace(0.05, 0.5, 10))
    np.testing.assert_array_equal(bop19.MSPD_THRESHOLDS_PX, [5, 10, 15, 20, 25, 30, 35, 40, 45, 50])
    assert bop19.VSD_DELTA_MM == 15.0


def test_symmetries_are_discretised_as_the_toolkit_does() -> None:
    np.testing.assert_array_equal(bop19.symmetry_transforms(info()), np.eye(4)[None])
    two = bop19.symmetry_transforms(info(symmetries_discrete=(HALF_TURN_Z,)))
    np.testing.assert_array_equal(two, np.stack([np.eye(4), HALF_TURN_Z]))
    cont = bop19.symmetry_transforms(CAN)
    assert cont.shape == (STEPS, 4, 4) == (315, 4, 4)
    np.testing.assert_allclose(cont[0], np.eye(4), atol=1e-12)  # the identity is the rotation by 0
    np.testing.assert_allclose(cont[1, :3, :3], axis_angle_R([0, 0, 1], 2 * math.pi / STEPS), atol=1e-12)
    both = info(symmetries_discrete=(HALF_TURN_Z,), symmetries_continuous=CAN.symmetries_continuous)
    assert bop19.symmetry_transforms(both).shape == (2 * STEPS, 4, 4)
    # an offset axis: the rotation about the axis through the offset, X -> R (X - o) + o
    off = info(symmetries_continuous=({"axis": [0.0, 0.0, 1.0], "offset": [10.0, 0.0, 0.0]},))
    S = bop19.symmetry_transforms(off)[STEPS // 2]
    np.testing.assert_allclose(S[:3, :3] @ [10.0, 0.0, 5.0] + S[:3, 3], [10.0, 0.0, 5.0], atol=1e-9)


def test_identity_pose_has_zero_errors_and_full_recall() -> None:
    pts = ring()
    syms = bop19.symmetry_transforms(info())
    assert bop19.mssd(R0, T0, R0, T0, pts, syms) == pytest.approx(0.0, abs=1e-9)
    assert bop19.mspd(R0, T0, R0, T0, K, pts, syms) == pytest.approx(0.0, abs=1e-9)
    depth = np.zeros((48, 64))
    depth[10:30, 20:40] = 800.0
    np.testing.assert_array_equal(bop19.vsd(depth, depth, depth, K, 100.0), np.zeros(10))
    np.testing.assert_array_equal(bop19.recall_mssd([0.0], [100.0]), np.ones(10))
    np.testing.assert_array_equal(bop19.recall_mspd([0.0], [640]), np.ones(10))
    np.testing.assert_array_equal(bop19.recall_vsd(np.zeros((1, 10))), np.ones((10, 10)))


def test_a_pure_translation_moves_every_point_by_its_length() -> None:
    # a flat square at z = 0 in the model frame, seen face-on at 1000 mm: every point at the same depth
    pts = np.array([[x, y, 0.0] for x in (-30.0, 0.0, 30.0) for y in (-30.0, 0.0, 30.0)])
    R, t = np.eye(3), np.array([0.0, 0.0, 1000.0])
    d = np.array([3.0, 4.0, 0.0])
    syms = bop19.symmetry_transforms(info())
    assert bop19.mssd(R, t + d, R, t, pts, syms) == pytest.approx(5.0)  # |d|, the MSPD of 3D
    # its projection: every point moves by f * d / z in the image
    shift = math.hypot(K[0, 0] * 3.0, K[1, 1] * 4.0) / 1000.0
    assert bop19.mspd(R, t + d, R, t, K, pts, syms) == pytest.approx(shift)
    # along the viewing ray: the farthest-from-centre point moves most in the image, MSSD is |dz|
    dz = np.array([0.0, 0.0, 50.0])
    assert bop19.mssd(R, t + dz, R, t, pts, syms) == pytest.approx(50.0)
    moves = [np.linalg.norm((K @ (p + t))[:2] / (p + t)[2] - (K @ (p + t + dz))[:2] / (p + t + dz)[2]) for p in pts]
    assert bop19.mspd(R, t + dz, R, t, K, pts, syms) == pytest.approx(max(moves))
    # a point behind the camera has no projection: a miss
    assert bop19.mspd(R, np.array([0.0, 0.0, -5.0]), R, t, K, pts, syms) == math.inf


def test_a_symmetric_object_turned_about_its_axis_has_no_mssd_or_mspd_but_add() -> None:
    pts = ring(radius=40.0)
    syms = bop19.symmetry_transforms(CAN)
    for k in (7, 100):  # angles on the toolkit's grid: exact
        R_est = R0 @ axis_angle_R([0, 0, 1], k * 2 * math.pi / STEPS)
        assert bop19.mssd(R_est, T0, R0, T0, pts, syms) == pytest.approx(0.0, abs=1e-9)
        assert bop19.mspd(R_est, T0, R0, T0, K, pts, syms) == pytest.approx(0.0, abs=1e-9)
        assert adi(R_est, T0, R0, T0, pts) == pytest.approx(0.0, abs=1e-9)  # ADD-S: the ring onto itself
    quarter = R0 @ axis_angle_R([0, 0, 1], math.pi / 2)
    assert add(quarter, T0, R0, T0, pts) == pytest.approx(40.0 * math.sqrt(2.0))  # every point moves by r sqrt 2
    # off the grid, MSSD is at most half a step's arc: far below the first threshold (5 mm of a 100 mm object)
    assert bop19.mssd(quarter, T0, R0, T0, pts, syms) <= 40.0 * math.pi / STEPS + 1e-9
    # without the symmetry the same quarter turn is a 40 sqrt 2 mm MSSD
    assert bop19.mssd(quarter, T0, R0, T0, pts, np.eye(4)[None]) == pytest.approx(40.0 * math.sqrt(2.0))


def test_mssd_and_mspd_work_through_many_symmetries_in_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    pts = ring(radius=40.0)
    syms = bop19.symmetry_transforms(CAN)
    R_est = R0 @ axis_angle_R([0, 0, 1], 0.3)
    whole = (bop19.mssd(R_est, T0 + 1.0, R0, T0, pts, syms), bop19.mspd(R_est, T0 + 1.0, R0, T0, K, pts, syms))
    monkeypatch.setattr(bop19, "SYMMETRY_CHUNK_POINTS", 1000)
    chunked = (bop19.mssd(R_est, T0 + 1.0, R0, T0, pts, syms), bop19.mspd(R_est, T0 + 1.0, R0, T0, K, pts, syms))
    assert chunked == pytest.approx(whole)


# --------------------------------------------------------------------------------------------------------- VSD

HW = (40, 60)
KC = K_from_intrinsics(500.0, 500.0, 30.0, 20.0)  # the principal point in the middle of the 60 x 40 image


def square(cols: slice, depth_mm: float) -> NDArray[np.float64]:
    d = np.zeros(HW)
    d[10:30, cols] = depth_mm
    return d


def test_distance_image_is_the_depth_along_each_pixels_ray() -> None:
    depth = np.full(HW, 1000.0)
    dist = bop19.distance_image(depth, KC)
    assert dist[20, 30] == pytest.approx(1000.0)  # the principal point
    assert dist[20, 59] == pytest.approx(1000.0 * math.hypot(1.0, 29 / 500.0))
    assert bop19.distance_image(np.zeros(HW), KC).max() == 0.0


def test_visibility_masks_follow_delta_and_count_missing_depth_as_visible() -> None:
    test = np.array([[1000.0, 1000.0, 1000.0, 0.0, 1000.0]])
    model = np.array([[1000.0, 1015.0, 1016.0, 1200.0, 0.0]])
    # within delta (15 mm) behind the test surface: visible; beyond it: hidden; no test depth: visible;
    # no model surface: never
    np.testing.assert_array_equal(bop19.visible_mask(test, model, 15.0), [[True, True, False, True, False]])


def test_vsd_of_a_flat_object_moved_along_the_ray_is_its_distance_against_tau() -> None:
    gt = square(slice(25, 35), 1000.0)  # about the principal point: distance ~ depth
    est = square(slice(25, 35), 1017.0)  # 17 mm behind: 0.17 of a 100 mm diameter
    e = bop19.vsd(gt, est, gt, KC, 100.0)
    # the estimate is hidden by its own test (17 > delta) but counts where the truth is visible: one surface,
    # every pixel 0.17 x diameter off: a mismatch below tau = 0.2, a match from it on
    np.testing.assert_array_equal(e, [1.0, 1.0, 1.0, 0, 0, 0, 0, 0, 0, 0])


def test_vsd_of_a_sideways_shift_is_the_union_outside_the_intersection() -> None:
    gt = square(slice(10, 30), 1000.0)
    est = square(slice(20, 40), 1000.0)  # 10 of its 20 columns over the truth, the other 10 on no test depth
    np.testing.assert_allclose(bop19.vsd(gt, est, gt, KC, 100.0), np.full(10, 20 / 30))
    # no overlap at all: every visible pixel is a mismatch
    np.testing.assert_allclose(bop19.vsd(gt, square(slice(40, 60), 1000.0), gt, KC, 100.0), np.ones(10))
    # nothing visible of either: 1 by definition
    np.testing.assert_array_equal(bop19.vsd(gt, np.zeros(HW), np.zeros(HW), KC, 100.0), np.ones(10))


def test_vsd_leaves_out_what_an_occluder_hides_of_both() -> None:
    gt = square(slice(10, 30), 1000.0)
    test = gt.copy()
    test[10:30, 10:20] = 500.0  # an occluder in front of the left half
    # the estimate is right on the visible half and wrong (30 mm behind) on the hidden half: only the visible
    # half counts, and it matches
    est = gt.copy()
    est[10:30, 10:20] = 1030.0
    np.testing.assert_allclose(bop19.vsd(test, est, gt, KC, 100.0), np.zeros(10))
    # an estimate on the occluder's side of the truth but hidden by it too (behind the occluder) is left out
    shifted = square(slice(5, 25), 1000.0)
    e = bop19.vsd(test, shifted, gt, KC, 100.0)
    # visible truth: columns 20-29 (10); visible estimate: 5-9 (no test depth) and 20-24 (5): union 10 + 5,
    # intersection 5, distance 0 there
    np.testing.assert_allclose(e, np.full(10, 10 / 15))


def test_vsd_refuses_depth_images_of_different_shapes() -> None:
    with pytest.raises(ValueError, match="one shape"):
        bop19.vsd(np.zeros((4, 4)), np.zeros((4, 5)), np.zeros((4, 4)), KC, 100.0)


# ------------------------------------------------------------------------------------------------ average recall


def test_average_recalls_by_hand() -> None:
    # MSSD (diameter 100 mm): 0, 0.12, 0.27 x diameter and a missing pose; correct below 0.05, 0.10, ..., 0.50:
    # 1 + 1 + 2 + 2 + 2 + 3 + 3 + 3 + 3 + 3 = 23 of 4 x 10
    mssd = bop19.recall_mssd([0.0, 12.0, 27.0, math.inf], [100.0] * 4)
    np.testing.assert_allclose(mssd, np.array([1, 1, 2, 2, 2, 3, 3, 3, 3, 3]) / 4)
    assert bop19.average_recall(mssd) == pytest.approx(23 / 40)
    # MSPD at 640 px: 3, 7, 60 px and a missing pose; below 5, 10, ..., 50: 10 + 9 + 0 + 0 = 19 of 40
    assert bop19.average_recall(bop19.recall_mspd([3.0, 7.0, 60.0, math.inf], [640] * 4)) == pytest.approx(19 / 40)
    # at 1280 px the thresholds double: 6 and 14 px count as 3 and 7 did (10 + 9), 60 px as 30 did at 640
    # (below 35-50: 4): 23 of 40
    assert bop19.average_recall(bop19.recall_mspd([6.0, 14.0, 60.0, math.inf], [1280] * 4)) == pytest.approx(23 / 40)
    # VSD: one perfect pose, one 0.32 off at every tau (correct at theta 0.35-0.50: 4 of 10)
    vsd = bop19.recall_vsd(np.array([np.zeros(10), np.full(10, 0.32)]))
    assert vsd.shape == (10, 10)
    np.testing.assert_allclose(vsd, np.tile([0.5] * 6 + [1.0] * 4, (10, 1)))
    ar_vsd = bop19.average_recall(vsd)
    assert ar_vsd == pytest.approx(0.7)
    assert bop19.ar(ar_vsd, 23 / 40, 19 / 40) == pytest.approx((0.7 + 23 / 40 + 19 / 40) / 3)
    assert bop19.ar(None, 0.5, 0.5) is None


def test_recall_is_strictly_below_the_threshold_and_refuses_nothing() -> None:
    np.testing.assert_array_equal(bop19.recall([5.0, 4.999], [5.0]), [0.5])
    with pytest.raises(ValueError, match="at least one error"):
        bop19.recall([], [5.0])
    with pytest.raises(ValueError, match="no NaN"):
        bop19.recall([math.nan], [5.0])
    with pytest.raises(ValueError, match=r"\(N, T\)"):
        bop19.recall_vsd(np.zeros(10))
