"""service.overlay: the 12 box edges drawn where the projected corners are."""

from __future__ import annotations

import cv2
import numpy as np

from service.geometry import bbox_corners, project
from service.overlay import BOX_EDGES, BoxDrawing, draw_box, draw_boxes, encode_png, palette_colour


def test_box_edges_join_corners_differing_in_one_coordinate() -> None:
    assert len(BOX_EDGES) == 12
    corners = bbox_corners((-1, -2, -3), (1, 2, 3))
    for i, j in BOX_EDGES:
        assert np.count_nonzero(corners[i] != corners[j]) == 1
    assert sorted(np.bincount(np.ravel(BOX_EDGES)).tolist()) == [3] * 8


def test_edges_are_drawn_through_the_corners() -> None:
    image = np.zeros((200, 300, 3), np.uint8)
    K = np.array([[400.0, 0, 150], [0, 400, 100], [0, 0, 1]])
    c2d = project(bbox_corners((-30, -30, -30), (30, 30, 30)), K, np.eye(3), (0, 0, 500))
    draw_box(image, c2d, (0, 255, 0))
    for i, j in BOX_EDGES:
        mid = np.round((c2d[i] + c2d[j]) / 2).astype(int)
        patch = image[mid[1] - 1 : mid[1] + 2, mid[0] - 1 : mid[0] + 2, 1]
        assert patch.max() > 100
    assert image[:, :, 0].max() == 0
    assert image[:, :, 2].max() == 0
    assert image[100, 150].max() == 0  # the centre of the (front-facing) box is not filled


def test_draw_boxes_copies_and_skips_non_finite_corners() -> None:
    image = np.full((50, 60, 3), 10, np.uint8)
    square = np.array([[5, 5], [5, 40], [40, 5], [40, 40]] * 2, np.float64)
    out = draw_boxes(
        image, [BoxDrawing(square, "ape 0.9", palette_colour(1)), BoxDrawing(np.full((8, 2), np.nan), "x", (1, 2, 3))]
    )
    assert np.all(image == 10)
    assert np.any(np.all(out == palette_colour(1), axis=2))
    assert not np.any(np.all(out == (1, 2, 3), axis=2))


def test_encode_png_round_trip() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (7, 9, 3), dtype=np.uint8)
    back = cv2.imdecode(np.frombuffer(encode_png(rgb), np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    np.testing.assert_array_equal(back, rgb)


def test_palette_cycles() -> None:
    assert palette_colour(0) != palette_colour(1)
    assert palette_colour(0) == palette_colour(8)
