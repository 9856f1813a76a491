"""The window one pose's refinement searches in (service/refinement/window.py): the relative band, the reduced
window and its pixels, the refusals."""

from __future__ import annotations

import numpy as np
import pytest

from service.refinement.config import MIN_SILHOUETTE_PX, RefineConfig, TooSmallToRefineError
from service.refinement.score import signed_distance
from service.refinement.window import reduced_pixels, relative_band_px, search_window
from service.silhouette import SilhouetteError, Window, projected_vertices
from tests.service.refinement.scenes import R_TRUE, T_TRUE, H, K, W, centre_px, cuboid, painted_cuboid, render


def test_the_relative_band_is_a_fraction_of_the_square_root_of_the_projected_area() -> None:
    square = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0], [20.0, 20.0]])
    assert relative_band_px(square, 0.7) == 28
    assert relative_band_px(square * 2.0, 0.7) == 56
    assert relative_band_px(np.zeros((3, 2)), 0.7) == 1


def test_reduced_pixels_keep_pixel_centres_on_integers() -> None:
    outer = Window(100, 50, 300, 150)
    np.testing.assert_allclose(reduced_pixels(np.array([[100.0, 50.0]]), outer, 1.0), [[0.0, 0.0]])
    # halved: the point midway between the first two pixels' centres is the first reduced pixel's centre
    np.testing.assert_allclose(reduced_pixels(np.array([[100.5, 50.5], [299.0, 149.0]]), outer, 0.5),
                               [[0.0, 0.0], [99.25, 49.25]])  # fmt: skip


def test_a_near_object_is_searched_on_a_window_reduced_to_max_side() -> None:
    mesh = cuboid()
    t = np.array([10.0, 5.0, 260.0])
    image = render(mesh, R_TRUE, t, seed=1)
    win = search_window(image, mesh, K, R_TRUE, t, RefineConfig(max_side_px=160), None)
    assert win.f < 1.0
    assert max(win.reduced.shape) == 160
    assert win.reduced.shape == (round(win.outer.shape[0] * win.f), round(win.outer.shape[1] * win.f))
    assert win.face_labels is None
    assert win.search.parts is None
    cover, parts = win.draw(mesh, K, R_TRUE, t, 2)
    assert parts is None
    assert cover.shape == win.reduced.shape
    np.testing.assert_allclose(win.local(centre_px(t)[None]), reduced_pixels(centre_px(t)[None], win.outer, win.f))
    uv = win.local(projected_vertices(mesh, K, R_TRUE, t))
    assert (uv >= 0).all()
    assert (uv[:, 0] < win.reduced.shape[1]).all()
    assert (uv[:, 1] < win.reduced.shape[0]).all()


def test_the_window_warps_the_distance_field_it_is_given() -> None:
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    seen: list[tuple[int, int]] = []

    def recorded(cover: np.ndarray) -> np.ndarray:
        seen.append(cover.shape)
        return signed_distance(cover)

    win = search_window(image, mesh, K, R_TRUE, T_TRUE, RefineConfig(), None, recorded)
    assert seen == []  # found when first warped
    assert win.f == 1.0
    cover, _ = win.draw(mesh, K, R_TRUE, T_TRUE, RefineConfig().supersample)  # the pose's own silhouette
    # OpenCV's parallel distance transform may round the last bit differently from call to call
    np.testing.assert_allclose(win.search.sd, signed_distance(cover), rtol=0, atol=1e-4)
    assert seen == [win.reduced.shape]
    win.search.sd  # noqa: B018 - once per window
    assert len(seen) == 1


def test_with_face_labels_the_window_scores_the_parts() -> None:
    from service.parts import face_parts

    mesh = painted_cuboid()
    labels = face_parts(mesh)
    assert labels is not None
    win = search_window(render(mesh, R_TRUE, T_TRUE), mesh, K, R_TRUE, T_TRUE, RefineConfig(parts=True), labels)
    assert win.face_labels is labels
    assert win.search.parts is not None
    assert win.search.parts.shape == win.reduced.shape
    assert set(np.unique(win.search.parts)) <= {0, *range(1, int(labels.max()) + 1)}


def test_the_window_refuses_silhouettes_it_cannot_search() -> None:
    image = np.zeros((H, W, 3), dtype=np.uint8)
    cfg = RefineConfig()
    with pytest.raises(TooSmallToRefineError, match=f"under {MIN_SILHOUETTE_PX:.0f}"):
        search_window(image, cuboid(), K, R_TRUE, np.array([0.0, 0.0, 20000.0]), cfg, None)
    with pytest.raises(TooSmallToRefineError, match="outside the image"):
        search_window(image, cuboid(), K, R_TRUE, np.array([5000.0, 0.0, 700.0]), cfg, None)
    with pytest.raises(SilhouetteError):
        search_window(image, cuboid(), K, R_TRUE, np.array([0.0, 0.0, 30.0]), cfg, None)
