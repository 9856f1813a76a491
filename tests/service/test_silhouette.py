"""Silhouette coverage: the pixel convention, fractional coverage at edges, what cannot be drawn, and the part map
(the nearest triangle's part per pixel)."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry import K_from_intrinsics, bbox_corners, project, quat_wxyz_to_R
from service.ply import TriangleMesh
from service.silhouette import (
    SilhouetteError,
    Window,
    _block_mode,
    bounding_window,
    coverage,
    coverage_and_parts,
    front_facing,
    projected_vertices,
)
from tests.onnx_fixture import BOX_FACES

SQUARE_FACES = np.array([[0, 1, 2], [0, 2, 3]])


def square(x0: float, y0: float, side: float) -> tuple[TriangleMesh, np.ndarray]:
    uv = np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]])
    return TriangleMesh(vertices=np.zeros((4, 3)), faces=SQUARE_FACES), uv


@pytest.mark.parametrize("supersample", [4, 8])
def test_a_square_on_pixel_edges_covers_its_pixels_and_at_most_a_fine_pixel_more(supersample: int) -> None:
    """Pixel (u, v) covers [u - 0.5, u + 0.5): a square from 9.5 to 19.5 covers pixels 10..19, and the fill's
    growth (the module docstring) at most one fine pixel of their neighbours."""
    mesh, uv = square(9.5, 9.5, 10.0)
    cov = coverage(mesh, uv, Window(0, 0, 30, 30), supersample)
    inside = np.zeros((30, 30), dtype=bool)
    inside[10:20, 10:20] = True
    assert cov[inside].min() == 1.0
    assert cov[~inside].max() <= 1.0 / supersample + 1.0 / 255  # coverage is averaged in uint8
    assert cov.sum() == pytest.approx(100.0, abs=4 * 10.0 / supersample + 1e-3)


@pytest.mark.parametrize("supersample", [1, 4, 8])
def test_coverage_sums_to_the_area_within_the_fill_error(supersample: int) -> None:
    mesh, uv = square(10.3, 7.8, 23.4)
    cov = coverage(mesh, uv, Window(0, 0, 50, 50), supersample)
    area, perimeter = 23.4**2, 4 * 23.4
    assert abs(cov.sum() - area) <= perimeter / supersample + 1.0
    assert cov.min() >= 0.0
    assert cov.max() <= 1.0


def test_finer_fills_get_closer_to_the_area() -> None:
    mesh, uv = square(10.3, 7.8, 23.4)
    errors = [abs(coverage(mesh, uv, Window(0, 0, 50, 50), s).sum() - 23.4**2) for s in (1, 8)]
    assert errors[1] < errors[0]


def test_the_window_offsets_the_drawing() -> None:
    mesh, uv = square(20.0, 30.0, 8.0)
    whole = coverage(mesh, uv, Window(0, 0, 60, 60), 4)
    part = coverage(mesh, uv, Window(12, 25, 40, 45), 4)
    np.testing.assert_allclose(part, whole[25:45, 12:40], atol=1e-6)


def test_bounding_window_is_clipped_to_the_image() -> None:
    w = bounding_window(np.array([[5.2, 10.0], [30.0, 470.0]]), 10, (480, 640))
    assert (w.x0, w.y0, w.x1, w.y1) == (0, 0, 41, 480)
    assert w.shape == (480, 41)


def test_projected_vertices_are_the_projection_and_refuse_points_behind_the_camera() -> None:
    K = K_from_intrinsics(572.4, 573.6, 325.3, 242.0)
    corners = bbox_corners((-50.0, -30.0, -20.0), (50.0, 30.0, 20.0))
    mesh = TriangleMesh(vertices=corners, faces=np.array([[0, 1, 2]]))
    R = quat_wxyz_to_R((0.9, 0.1, -0.3, 0.2))
    t = np.array([10.0, -5.0, 600.0])
    np.testing.assert_allclose(projected_vertices(mesh, K, R, t), project(corners, K, R, t))
    with pytest.raises(SilhouetteError):
        projected_vertices(mesh, K, R, np.array([0.0, 0.0, 30.0]))


def two_squares() -> tuple[TriangleMesh, np.ndarray]:
    """Square A (pixels 5..14) and square B (pixels 10..19) overlapping on pixels 10..14, as one mesh."""
    _, uv_a = square(4.5, 4.5, 10.0)
    _, uv_b = square(9.5, 9.5, 10.0)
    faces = np.concatenate([SQUARE_FACES, SQUARE_FACES + 4])
    return TriangleMesh(vertices=np.zeros((8, 3)), faces=faces), np.concatenate([uv_a, uv_b])


@pytest.mark.parametrize("a_nearer", [True, False])
def test_the_part_map_shows_the_nearer_triangles_whatever_their_order(a_nearer: bool) -> None:
    mesh, uv = two_squares()
    depth = np.repeat([500.0, 600.0] if a_nearer else [600.0, 500.0], 4)
    labels = np.array([1, 1, 2, 2])
    cover, parts = coverage_and_parts(mesh, uv, depth, labels, Window(0, 0, 25, 25), 4)
    np.testing.assert_array_equal(cover, coverage(mesh, uv, Window(0, 0, 25, 25), 4))  # the same silhouette
    assert parts[12, 12] == (1 if a_nearer else 2)  # the overlap
    assert (parts[6, 6], parts[17, 17], parts[0, 0], parts[22, 3]) == (1, 2, 0, 0)
    assert parts.shape == cover.shape == (25, 25)


def test_part_labels_outside_one_to_255_are_refused() -> None:
    mesh, uv = two_squares()
    with pytest.raises(ValueError, match="parts"):
        coverage_and_parts(mesh, uv, np.ones(8), np.array([0, 1, 1, 1]), Window(0, 0, 25, 25), 2)


def test_the_front_faces_of_a_closed_box_draw_its_whole_silhouette() -> None:
    K = K_from_intrinsics(572.0, 573.0, 320.0, 240.0)
    mesh = TriangleMesh(vertices=bbox_corners((-50.0, -30.0, -20.0), (50.0, 30.0, 20.0)), faces=np.array(BOX_FACES))
    R, t = quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33)), np.array([10.0, -5.0, 600.0])
    front = front_facing(mesh, R, t)
    assert mesh.closed_outward
    assert 0 < front.sum() < len(front)
    uv = projected_vertices(mesh, K, R, t)
    whole, culled = (coverage(mesh, uv, Window(0, 0, 640, 480), 4, drawn) for drawn in (None, front))
    assert np.abs(whole - culled).sum() < 0.01 * whole.sum()  # the same silhouette, up to the fill's edge growth
    normals_towards_camera = front_facing(mesh, np.eye(3), np.array([0.0, 0.0, 500.0]))
    assert normals_towards_camera.sum() == 2  # facing the camera head-on: the two triangles of the -z side


@pytest.mark.parametrize("supersample", [2, 3, 4])
def test_the_part_map_takes_each_blocks_commonest_label_ties_to_the_lower(supersample: int) -> None:
    """Against a direct count per block, on random labels with many ties (the 2x2 case has its own code path)."""
    rng = np.random.default_rng(supersample)
    fine = rng.integers(0, 5, (6 * supersample, 7 * supersample)).astype(np.uint8)
    got = _block_mode(fine, supersample)
    for r in range(6):
        for c in range(7):
            block = fine[r * supersample : (r + 1) * supersample, c * supersample : (c + 1) * supersample]
            counts = np.bincount(block.ravel(), minlength=5)
            assert got[r, c] == int(np.argmax(counts))  # argmax keeps the first (lowest) of equal counts
