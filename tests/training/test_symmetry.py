import numpy as np
import pytest

from service.geometry import K_from_intrinsics, bbox_corners, look_at_R_m2c, project
from training.symmetry import (
    ObjectSymmetry,
    SymmetryError,
    axis_angle_R,
    camera_in_model,
    canonical_pose,
    close_group,
    compose_pose,
)

K = K_from_intrinsics(572.0, 572.0, 320.0, 240.0)
CORNERS = bbox_corners([-33.0, -33.0, -60.0], [33.0, 33.0, 60.0])


def _pose(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    d = rng.normal(size=3)
    R = look_at_R_m2c(d / np.linalg.norm(d), up_m=rng.normal(size=3))
    return R, np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(600, 1000)])


def _sym_T(R: np.ndarray, offset: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = offset - R @ offset
    return T


@pytest.mark.parametrize("seed", range(5))
def test_continuous_canonical_targets_invariant_to_rotation_about_the_axis(seed: int) -> None:
    offset = np.array([0.0, 0.0, 5.0])
    sym = ObjectSymmetry.from_models_info([], [{"axis": [0, 0, 1], "offset": list(offset)}], (0, 0, 0))
    R, t = _pose(seed)
    ref = project(CORNERS, K, *canonical_pose(R, t, sym))
    for alpha in (0.3, 1.7, -2.9):
        R2, t2 = compose_pose(R, t, _sym_T(axis_angle_R([0, 0, 1], alpha), offset))
        np.testing.assert_allclose(project(CORNERS, K, *canonical_pose(R2, t2, sym)), ref, atol=1e-6)


def test_continuous_canonical_pose_is_an_equivalent_pose_with_the_camera_at_azimuth_zero() -> None:
    sym = ObjectSymmetry.from_models_info([], [{"axis": [0, 0, 1], "offset": [0, 0, 0]}], (0, 0, 0))
    R, t = _pose(11)
    Rc, tc = canonical_pose(R, t, sym)
    c = camera_in_model(Rc, tc)
    assert c[0] > 0
    assert abs(c[1]) < 1e-6
    rel = R.T @ Rc  # a rotation about z
    assert abs(rel[2, 2] - 1.0) < 1e-9
    np.testing.assert_allclose(Rc @ np.zeros(3) + tc, t)  # the axis passes through the origin


@pytest.mark.parametrize("seed", range(5))
def test_discrete_canonical_targets_invariant_to_the_symmetry(seed: int) -> None:
    S = _sym_T(axis_angle_R([0, 0, 1], np.pi), np.zeros(3))
    sym = ObjectSymmetry.from_models_info([S.reshape(16).tolist()], [], (0, 0, 0))
    R, t = _pose(seed)
    a = canonical_pose(R, t, sym)
    b = canonical_pose(*compose_pose(R, t, S), sym)
    np.testing.assert_allclose(project(CORNERS, K, *a), project(CORNERS, K, *b), atol=1e-6)
    # half the range: the kept pose puts the camera on the reference side of the symmetry
    assert camera_in_model(*a) @ np.array([0.31, 0.52, 0.0]) >= -1e-9


def test_no_symmetry_keeps_the_pose() -> None:
    R, t = _pose(3)
    Rc, tc = canonical_pose(R, t, ObjectSymmetry.none())
    np.testing.assert_array_equal(Rc, R)
    np.testing.assert_array_equal(tc, t)
    assert ObjectSymmetry.none().kind == "none"


def test_group_closure_and_kinds() -> None:
    g = close_group([_sym_T(axis_angle_R([0, 1, 0], np.pi / 2), np.zeros(3))])
    assert len(g) == 4
    np.testing.assert_array_equal(g[0], np.eye(4))
    sym = ObjectSymmetry.from_models_info([g[1]], [], (0, 0, 0))
    assert sym.kind == "discrete"
    assert len(sym.transforms()) == 4
    cont = ObjectSymmetry.from_models_info([], [{"axis": [0, 0, 2], "offset": [0, 0, 0]}], (0, 0, 0))
    assert cont.kind == "continuous"
    assert len(cont.transforms(num_continuous=12)) == 12


def test_malformed_symmetries_raise() -> None:
    with pytest.raises(SymmetryError):
        ObjectSymmetry.from_models_info([np.diag([1.0, 1.0, -1.0, 1.0])], [], (0, 0, 0))
    with pytest.raises(SymmetryError):
        ObjectSymmetry.from_models_info([], [{"axis": [0, 0, 0], "offset": [0, 0, 0]}], (0, 0, 0))
