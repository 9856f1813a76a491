"""Silhouette refinement: synthetic round trips (pose -> rendered silhouette -> perturbed distance -> refined),
its score on hand-computed cases, and what it refuses."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

import service.refine as refine_module
from service.geometry import K_from_intrinsics, bbox_corners, project, quat_wxyz_to_R, rotation_angle_deg
from service.ply import TriangleMesh
from service.refine import (
    RefineConfig,
    TooSmallToRefineError,
    camera_axes_rotation,
    colour_separation,
    config_with,
    part_interiors,
    part_separation,
    refine_pose,
    refine_rotation,
    refine_translation,
    relative_band_px,
    scaled_about,
    signed_distance,
    subpixel_signed_distance,
    translation_on_ray,
)
from service.silhouette import SilhouetteError, Window, coverage, coverage_and_parts, projected_vertices
from tests.onnx_fixture import BOX_FACES

W, H = 640, 480
K = K_from_intrinsics(572.4114, 573.57043, 325.2611, 242.04899)
R_TRUE = quat_wxyz_to_R((0.8, 0.3, -0.4, 0.33))
T_TRUE = np.array([30.0, -20.0, 700.0])
NOISE = 6.0
"""Per-pixel noise (std, grey levels) of the rendered colours."""


def cuboid() -> TriangleMesh:
    corners = bbox_corners((-50.0, -35.0, -22.5), (50.0, 35.0, 22.5))
    return TriangleMesh(vertices=corners, faces=np.array(BOX_FACES))


def render(mesh: TriangleMesh, R: NDArray, t: NDArray, seed: int = 0) -> NDArray[np.uint8]:
    """A textured reddish object on a textured greenish background, edges anti-aliased by the coverage."""
    rng = np.random.default_rng(seed)
    cov = coverage(mesh, projected_vertices(mesh, K, R, t), Window(0, 0, W, H), supersample=8)[..., None]
    bg = np.array([70.0, 140.0, 90.0]) + rng.normal(0.0, NOISE, (H, W, 3))
    obj = np.array([200.0, 60.0, 50.0]) + rng.normal(0.0, NOISE, (H, W, 3))
    return np.clip(cov * obj + (1.0 - cov) * bg, 0, 255).astype(np.uint8)


def centre_px(t: NDArray) -> NDArray:
    return project(np.zeros((1, 3)), K, np.eye(3), t)[0]


@pytest.mark.parametrize(("distance_factor", "shift_px"), [(1.06, (2.0, -3.0)), (0.95, (-1.0, 1.5)), (1.0, (0, 0))])
def test_a_wrong_distance_and_image_position_are_recovered(distance_factor: float, shift_px: tuple) -> None:
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    c = centre_px(T_TRUE) + np.asarray(shift_px)
    t_est = translation_on_ray(K, c, distance_factor * float(np.linalg.norm(T_TRUE)))
    found = refine_translation(image, mesh, K, R_TRUE, t_est)
    # within 2 %: the criterion keeps a bias of a fraction of a pixel at the boundary (the module docstring)
    assert np.linalg.norm(found.t_m2c) / np.linalg.norm(T_TRUE) == pytest.approx(1.0, abs=0.02)
    assert np.linalg.norm(centre_px(found.t_m2c) - centre_px(T_TRUE)) < 0.5
    assert found.scale == pytest.approx(distance_factor, abs=0.025)
    assert found.gain >= 0.0


def test_a_near_object_is_refined_on_the_reduced_window() -> None:
    """The silhouette spans ~330 px, more than ``max_side_px``: the search runs on a reduced image."""
    mesh = cuboid()
    t_true = np.array([10.0, 5.0, 260.0])
    image = render(mesh, R_TRUE, t_true, seed=1)
    t_est = t_true * 1.05
    found = refine_translation(image, mesh, K, R_TRUE, t_est, RefineConfig(max_side_px=160))
    assert np.linalg.norm(found.t_m2c) / np.linalg.norm(t_true) == pytest.approx(1.0, abs=0.006)


def test_an_image_without_contrast_leaves_the_pose_where_it_is() -> None:
    """Every hypothesis scores alike on a flat image: the search keeps the nearest, the pose itself."""
    image = np.full((H, W, 3), 128, dtype=np.uint8)
    found = refine_translation(image, cuboid(), K, R_TRUE, T_TRUE)
    np.testing.assert_allclose(found.t_m2c, T_TRUE, atol=1e-9)
    assert found.scale == 1.0
    assert found.gain == 0.0


def test_the_search_range_bounds_the_distance_change() -> None:
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    cfg = RefineConfig(scale_range=0.03)
    found = refine_translation(image, mesh, K, R_TRUE, T_TRUE * 1.2, cfg)
    assert 1.2 / 1.03 - 1e-6 <= np.linalg.norm(found.t_m2c) / np.linalg.norm(T_TRUE) <= 1.2 / 0.97 + 1e-6


def test_silhouettes_too_small_or_behind_the_camera_are_refused() -> None:
    image = np.zeros((H, W, 3), dtype=np.uint8)
    with pytest.raises(TooSmallToRefineError):
        refine_translation(image, cuboid(), K, R_TRUE, np.array([0.0, 0.0, 20000.0]))
    with pytest.raises(SilhouetteError):
        refine_translation(image, cuboid(), K, R_TRUE, np.array([0.0, 0.0, 30.0]))
    for off_image in ([5000.0, 0.0, 700.0], [0.0, -4000.0, 700.0], [5000.0, -4000.0, 700.0]):  # wholly off the frame
        with pytest.raises(TooSmallToRefineError):
            refine_translation(image, cuboid(), K, R_TRUE, np.array(off_image))


def test_colour_separation_on_hand_computed_splits() -> None:
    codes = np.array([0, 0, 1, 1])
    inside = np.array([1.0, 1.0, 0.0, 0.0], np.float32)
    assert colour_separation(codes, 2, inside, 1.0 - inside) == pytest.approx(0.0)
    half = np.full(4, 0.5, np.float32)  # both regions hold half a pixel of each: 2 regions x 2 bins x 1 log(1 / 2)
    assert colour_separation(codes, 2, half, half) == pytest.approx(-4 * np.log(2), rel=1e-6)
    mixed = np.array([1.0, 0.0, 1.0, 0.0], np.float32)
    assert colour_separation(codes, 2, mixed, 1.0 - mixed) == pytest.approx(-4 * np.log(2))
    # pixels in neither region do not count: the pure split of the other two
    assert colour_separation(codes, 2, np.array([1.0, 0, 0, 0], np.float32), np.array([0, 0, 1.0, 0], np.float32)) == 0


def test_signed_distance_is_positive_inside_and_fractional_at_the_boundary() -> None:
    cover = np.zeros((20, 20), np.float32)
    cover[5:15, 5:15] = 1.0
    cover[5:15, 15] = 0.3  # the boundary crosses column 15
    sd = signed_distance(cover)
    assert sd[10, 10] == pytest.approx(4.5)  # 5 pixels from the outside, the edge half a pixel before
    assert sd[10, 15] == pytest.approx(-0.2)
    assert sd[10, 2] == pytest.approx(-2.5)
    assert (sd[cover == 1.0] > 0).all()
    assert (sd[cover == 0.0] < 0).all()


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
    distance (at ``warp_subpixel`` ``factor``) is warped there, less its change to the silhouette drawn there."""
    cfg = RefineConfig(warp_subpixel=factor)
    win = refine_module._window(image, mesh, K, R_TRUE, T_TRUE, cfg, None)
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


def test_the_relative_band_is_a_fraction_of_the_square_root_of_the_projected_area() -> None:
    square = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0], [20.0, 20.0]])
    assert relative_band_px(square, 0.7) == 28
    assert relative_band_px(square * 2.0, 0.7) == 56
    assert relative_band_px(np.zeros((3, 2)), 0.7) == 1


def test_a_five_percent_distance_error_shrinks_near_and_far() -> None:
    """The band scales with the object, so the search works at 500 and 1100 mm alike (what is left is the
    criterion's bias of a fraction of a pixel at the boundary, relatively larger for the smaller silhouette)."""
    mesh = cuboid()
    for t_true, tolerance in ((np.array([20.0, -10.0, 500.0]), 0.02), (np.array([20.0, -10.0, 1100.0]), 0.03)):
        image = render(mesh, R_TRUE, t_true, seed=2)
        found = refine_translation(image, mesh, K, R_TRUE, 1.05 * t_true)
        assert abs(np.linalg.norm(found.t_m2c) / np.linalg.norm(t_true) - 1.0) < tolerance


def test_scaled_about_keeps_its_centre_and_translation_on_ray_sits_on_the_ray() -> None:
    A = scaled_about(1.1, np.array([100.0, 50.0]), np.array([2.0, -1.0]))
    np.testing.assert_allclose(A @ [100.0, 50.0, 1.0], [102.0, 49.0])
    np.testing.assert_allclose(A @ [110.0, 50.0, 1.0], [113.0, 49.0])
    t = translation_on_ray(K, (400.0, 120.0), 900.0)
    assert np.linalg.norm(t) == pytest.approx(900.0)
    np.testing.assert_allclose(centre_px(t), [400.0, 120.0], atol=1e-9)


@pytest.mark.parametrize(
    "bad",
    [{"colour_levels": 24}, {"colour_levels": 512}, {"band_px": 0}, {"coarse_rounds": 0}, {"fine_rounds": -1},
     {"scale_range": 1.0}, {"scale_step": 0.0}, {"blur_sigma_px": -1.0}, {"max_side_px": 8},
     {"band_px": None, "band_fraction": 0.0}, {"rotation_steps_deg": ()}, {"rotation_range_deg": 0.0},
     {"rotation_supersample": 0}, {"part_colour_levels": 12}, {"part_weight": -1.0},
     {"rotation_rounds": 0}],
)  # fmt: skip
def test_invalid_configs_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError, match=r"colour_levels|invalid|steps"):
        RefineConfig(**bad)


def test_a_wrong_out_of_plane_rotation_is_recovered() -> None:
    """The silhouette of a box turned 4 degrees about the camera's x axis and -3 about its y axis is not the image's:
    the rotation search turns it back (to within a step of the finest pattern)."""
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    wrong = camera_axes_rotation((4.0, -3.0)) @ R_TRUE
    found = refine_rotation(image, mesh, K, wrong, T_TRUE)
    assert rotation_angle_deg(wrong, R_TRUE) > 4.5
    assert rotation_angle_deg(found, R_TRUE) < 1.0
    np.testing.assert_allclose(found @ found.T, np.eye(3), atol=1e-9)


def test_the_rotation_search_keeps_the_pose_on_a_flat_image_and_within_its_range() -> None:
    flat = np.full((H, W, 3), 128, dtype=np.uint8)
    np.testing.assert_allclose(refine_rotation(flat, cuboid(), K, R_TRUE, T_TRUE), R_TRUE, atol=1e-12)
    mesh = cuboid()
    image = render(mesh, R_TRUE, T_TRUE)
    wrong = camera_axes_rotation((6.0, 0.0)) @ R_TRUE
    found = refine_rotation(image, mesh, K, wrong, T_TRUE, RefineConfig(rotation_range_deg=2.0))
    assert rotation_angle_deg(found, wrong) <= 2.0 + 1e-6


def test_camera_axes_rotation_is_the_identity_at_zero_and_turns_about_x_and_y() -> None:
    np.testing.assert_allclose(camera_axes_rotation((0.0, 0.0)), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(camera_axes_rotation((0.0, 0.0, 90.0)) @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="angles"):
        camera_axes_rotation((1.0,))
    R = camera_axes_rotation((90.0, 0.0))
    np.testing.assert_allclose(R @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-12)  # y turns into z about x
    assert rotation_angle_deg(camera_axes_rotation((3.0, 4.0)), np.eye(3)) == pytest.approx(5.0)


SIDE_COLOURS = np.array([[200, 60, 50], [230, 200, 40], [40, 70, 200], [235, 235, 230], [130, 40, 160], [40, 40, 40]])
"""The painted cuboid's six sides: colours far apart (more than ``service.parts.MERGE_DISTANCE``)."""


def painted_cuboid() -> TriangleMesh:
    """The cuboid with a colour per side: each triangle its own vertices, coloured as its side (two triangles)."""
    box = cuboid()
    faces = np.arange(3 * len(box.faces)).reshape(-1, 3)
    colours = np.repeat(SIDE_COLOURS, 6, axis=0).astype(np.uint8)
    return TriangleMesh(vertices=box.vertices[box.faces.reshape(-1)], faces=faces, colors=colours)


def render_painted(mesh: TriangleMesh, R: NDArray, t: NDArray, seed: int = 0) -> NDArray[np.uint8]:
    """The painted cuboid, each pixel the colour of its side (shaded by the side's normal), on a noisy background."""
    rng = np.random.default_rng(seed)
    uv = projected_vertices(mesh, K, R, t)
    cov = coverage(mesh, uv, Window(0, 0, W, H), supersample=8)[..., None]
    _, parts = coverage_and_parts(mesh, uv, mesh.vertices @ R[2] + t[2], np.arange(len(mesh.faces)) // 2 + 1,
                                  Window(0, 0, W, H), 1)  # fmt: skip
    shade = np.array([0.9, 1.0, 0.8, 0.95, 0.85, 1.0, 1.0])[parts][..., None]
    colour = np.vstack([[0, 0, 0], SIDE_COLOURS])[parts] * shade + rng.normal(0.0, NOISE, (H, W, 3))
    bg = np.array([70.0, 140.0, 90.0]) + rng.normal(0.0, NOISE, (H, W, 3))
    return np.clip(cov * colour + (1.0 - cov) * bg, 0, 255).astype(np.uint8)


def test_part_separation_splits_the_inside_and_part_interiors_leave_their_boundaries_out() -> None:
    codes = np.array([0, 0, 1, 1])
    regions = np.array([0, 0, 1, 1])
    w = np.ones(4, np.float32)
    inside = (regions == 1).astype(np.float32)
    assert part_separation(codes, 2, regions, w, 2) == colour_separation(codes, 2, inside, 1.0 - inside) == 0.0
    assert part_separation(codes, 2, np.zeros(4, np.int64), w, 2) == pytest.approx(-4 * np.log(2))
    parts = np.zeros((5, 8), np.int64)
    parts[1:4, 1:4], parts[1:4, 4:7] = 1, 2
    interior = part_interiors(parts)
    assert interior[2, 2]
    assert interior[2, 6]
    assert not interior[2, 3]
    assert not interior[2, 4]
    assert not interior[0, 0]


def test_a_turn_about_the_viewing_axis_is_recovered_from_the_parts() -> None:
    """Turned 4 degrees about the camera's z axis (and 2 about x and y), 4.9 in all: the rotation search with the
    painted sides as regions turns it back to within 2 degrees (about each axis alone the score peaks within half a
    degree of the truth; turns about y and z together change this view little, and the noise decides along them);
    without the parts it searches only x and y and leaves the turn."""
    mesh = painted_cuboid()
    image = render_painted(mesh, R_TRUE, T_TRUE)
    wrong = camera_axes_rotation((2.0, -2.0, 4.0)) @ R_TRUE
    found = refine_rotation(image, mesh, K, wrong, T_TRUE, RefineConfig(parts=True))
    assert rotation_angle_deg(found, R_TRUE) < 2.0
    outline_only = refine_rotation(image, mesh, K, wrong, T_TRUE, RefineConfig(parts=False))
    assert rotation_angle_deg(outline_only, R_TRUE) > 3.5


def test_refine_pose_recovers_the_distance_and_the_rotation_together() -> None:
    """5 % too far and 4.1 degrees off: the distance comes back to within 1 %, the rotation nearer (the search
    starts on the wrong distance's window; the view's nearly flat direction, above, keeps it from the truth)."""
    mesh = painted_cuboid()
    image = render_painted(mesh, R_TRUE, T_TRUE, seed=3)
    wrong = camera_axes_rotation((3.0, 2.0, -2.0)) @ R_TRUE
    R, t = refine_pose(image, mesh, K, wrong, 1.05 * T_TRUE, RefineConfig(rotation=True, parts=True))
    assert rotation_angle_deg(R, R_TRUE) < 0.7 * rotation_angle_deg(wrong, R_TRUE)  # 4.1 degrees at the start
    assert np.linalg.norm(t) / np.linalg.norm(T_TRUE) == pytest.approx(1.0, abs=0.01)
    R2, t2 = refine_pose(
        image, mesh, K, wrong, 1.05 * T_TRUE, RefineConfig(rotation=True, parts=True, rotation_rounds=2)
    )
    assert rotation_angle_deg(R2, R) > 0.0  # the second round starts where the first stopped and moves on
    assert rotation_angle_deg(R2, R_TRUE) < 0.7 * rotation_angle_deg(wrong, R_TRUE)
    assert np.linalg.norm(t2) / np.linalg.norm(T_TRUE) == pytest.approx(1.0, abs=0.01)
    R_t, t_t = refine_pose(image, mesh, K, wrong, 1.05 * T_TRUE, RefineConfig(rotation=False, parts=True))
    np.testing.assert_array_equal(R_t, wrong)  # the translation alone keeps the rotation
    assert abs(np.linalg.norm(t_t) / np.linalg.norm(T_TRUE) - 1.0) < 0.03


def test_a_mesh_of_one_colour_is_refined_on_its_outline_its_parts_looked_for_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    box = cuboid()
    one_colour = TriangleMesh(vertices=box.vertices, faces=box.faces, colors=np.full((8, 3), 200, np.uint8))
    image = render(box, R_TRUE, T_TRUE)
    calls: list[TriangleMesh] = []
    real = refine_module.face_parts

    def counted(mesh: TriangleMesh) -> NDArray[np.int64] | None:
        calls.append(mesh)
        return real(mesh)

    monkeypatch.setattr(refine_module, "face_parts", counted)
    wrong = camera_axes_rotation((2.0, -1.0)) @ R_TRUE
    R, t = refine_pose(image, one_colour, K, wrong, 1.04 * T_TRUE, RefineConfig(rotation=True, parts=True))
    assert len(calls) == 1  # once per refine_pose, not once per step
    assert calls[0] is one_colour
    R_outline, t_outline = refine_pose(image, box, K, wrong, 1.04 * T_TRUE, RefineConfig(rotation=True))
    np.testing.assert_array_equal(R, R_outline)
    np.testing.assert_array_equal(t, t_outline)


def test_config_with_replaces_the_named_fields_and_refuses_unknown_ones() -> None:
    base = RefineConfig(rotation=True)
    assert config_with(base, "") is base
    assert config_with(base, "default") is base
    cfg = config_with(base, "warp_subpixel=1, rotation_steps_deg=(2.0, 1.0),exclusion_px=0.75")
    assert (cfg.warp_subpixel, cfg.rotation_steps_deg, cfg.exclusion_px, cfg.rotation) == (1, (2.0, 1.0), 0.75, True)
    with pytest.raises(ValueError, match="unknown refine settings"):
        config_with(base, "rounds=2")
    with pytest.raises(ValueError, match="no Python literal"):
        config_with(base, "exclusion_px=wide")
    with pytest.raises(ValueError, match="invalid refine config"):
        config_with(base, "warp_subpixel=0")
    with pytest.raises(ValueError, match="invalid refine config"):  # the wrong kind: compared, a TypeError inside
        config_with(base, "scale_range=None")
