"""The translation search on a signed distance resolved finer than a pixel (training/research/subpixel.py)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from service.ply import TriangleMesh
from service.refinement.config import RefineConfig
from service.refinement.score import signed_distance
from service.refinement.translation import refine_translation, scaled_about, translation_on_ray
from service.refinement.window import search_window
from tests.service.refinement.scenes import R_TRUE, T_TRUE, K, centre_px, cuboid, render
from training.research.subpixel import subpixel_distance_field, subpixel_signed_distance


def disc_cover(centre: tuple[float, float], radius: float, shape: tuple[int, int] = (40, 40)) -> NDArray[np.float32]:
    """The fraction of each pixel (centres at integers) inside a disc, from 16 x 16 samples per pixel."""
    s = (np.arange(16) + 0.5) / 16 - 0.5
    y, x = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    inside = [((x + dx - centre[0]) ** 2 + (y + dy - centre[1]) ** 2 < radius**2) for dx in s for dy in s]
    return np.mean(inside, axis=0).astype(np.float32)


def test_the_subpixel_signed_distance_is_the_discs_distance_and_factor_one_the_pixels() -> None:
    centre, radius = (19.3, 20.6), 11.0
    cover = disc_cover(centre, radius)
    np.testing.assert_allclose(subpixel_signed_distance(cover, 1), signed_distance(cover), atol=1e-5)
    y, x = np.mgrid[0:40, 0:40]
    truth = radius - np.hypot(x - centre[0], y - centre[1])
    near = np.abs(truth) < 3.0
    fine = (subpixel_signed_distance(cover, 2) - truth)[near]
    pixel = (signed_distance(cover) - truth)[near]
    assert np.abs(fine).max() < 0.75 * np.abs(pixel).max()  # 0.32 against 0.50 px
    assert np.abs(fine).mean() < np.abs(pixel).mean()
    assert abs(fine.mean()) < 0.01  # no bias in or out


def warp_errors(image: NDArray[np.uint8], mesh: TriangleMesh, factor: int, moves: list[tuple[float, float]]) -> NDArray:
    """Per move ``(k, dx)`` of the translation search from the true pose, the score's change when the pose's signed
    distance (:func:`subpixel_distance_field` at ``factor``) is warped there, less its change to the silhouette drawn
    there."""
    cfg = RefineConfig()
    win = search_window(image, mesh, K, R_TRUE, T_TRUE, cfg, None, subpixel_distance_field(factor))
    c = win.local(centre_px(T_TRUE)[None])[0]
    changes = []
    for k, dx in [(1.0, 0.0), *moves]:
        warped = win.search.score(scaled_about(k, c, np.array([dx, 0.0])), k)
        t = translation_on_ray(K, centre_px(T_TRUE) + np.array([dx, 0.0]) / win.f, np.linalg.norm(T_TRUE) / k)
        changes.append((warped, win.search.score_cover(win.draw(mesh, K, R_TRUE, t, cfg.supersample)[0])))
    (w0, d0), *rest = changes
    return np.array([(w - w0) - (d - d0) for w, d in rest])


def test_warped_hypotheses_score_as_the_silhouettes_drawn_there() -> None:
    """The translation search warps the pose's signed distance instead of drawing each hypothesis: the score's change
    from the pose to a hypothesis must be about the change to the silhouette drawn there. Warping the pixel's
    distances cost every move about as much as the moves' real differences (the pose itself was favoured); the
    subpixel distances keep that error a fraction of it."""
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    moves = [(1.0, 0.25), (1.0, 0.5), (0.99, 0.0), (1.01, 0.3), (0.98, -0.4)]
    pixel, subpixel = warp_errors(image, mesh, 1, moves), warp_errors(image, mesh, 2, moves)
    assert (pixel < 0).all()  # the old warp: every move scored worse than drawn, the pose kept
    assert np.abs(subpixel).max() < 0.5 * np.abs(pixel).mean()


def test_the_distance_field_of_a_factor_is_the_subpixel_distance_and_needs_a_factor_of_one_or_more() -> None:
    cover = disc_cover((19.3, 20.6), 11.0)
    # OpenCV's parallel kernels may round the last bit differently from call to call
    np.testing.assert_allclose(subpixel_distance_field(3)(cover), subpixel_signed_distance(cover, 3), atol=1e-5)
    np.testing.assert_allclose(subpixel_distance_field(1)(cover), signed_distance(cover), rtol=0, atol=1e-5)
    for bad in (0, -2):
        with pytest.raises(ValueError, match="at least 1"):
            subpixel_distance_field(bad)


def test_the_translation_search_runs_on_the_subpixel_distance() -> None:
    """The same round trip as the pixel's distance (service.refinement.translation), warping the finer one."""
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    t_est = translation_on_ray(K, centre_px(T_TRUE) + np.array([2.0, -3.0]), 1.06 * float(np.linalg.norm(T_TRUE)))
    found = refine_translation(image, mesh, K, R_TRUE, t_est, RefineConfig(), None, subpixel_distance_field(2))
    assert np.linalg.norm(found.t_m2c) / np.linalg.norm(T_TRUE) == pytest.approx(1.0, abs=0.02)
    assert np.linalg.norm(centre_px(found.t_m2c) - centre_px(T_TRUE)) < 0.5
    pixel = refine_translation(image, mesh, K, R_TRUE, t_est, RefineConfig(), None, subpixel_distance_field(1))
    np.testing.assert_array_equal(pixel.t_m2c, refine_translation(image, mesh, K, R_TRUE, t_est).t_m2c)
