"""The contact-sheet tile draws the corners where they project and outlines the masks."""

from __future__ import annotations

import numpy as np

from training.contact_sheet import BOX_EDGES, draw_tile


def test_box_edges_are_the_12_edges_of_the_corner_order() -> None:
    assert len(BOX_EDGES) == 12
    assert all(bin(a ^ b).count("1") == 1 for a, b in BOX_EDGES)


def test_tile_marks_corners_and_masks() -> None:
    rgb = np.zeros((100, 120, 3), np.uint8)
    mask = np.zeros((100, 120), bool)
    mask[30:70, 40:80] = True
    visib = mask.copy()
    visib[30:50] = False
    corners = np.array([[40 + 40 * (i >> 2 & 1), 30 + 40 * (i >> 1 & 1)] for i in range(8)], dtype=np.float64)
    tile = draw_tile(rgb, mask, visib, corners, tile=128)
    assert tile.shape == (128, 128, 3)
    side = max(40 * 1.4, 64.0)  # draw_tile pads the box by 1.4, at least 64 px
    scale = 128 / round(side)
    origin = np.array([round(60 - side / 2), round(50 - side / 2)])  # crop centred on the box (60, 50)
    q = np.round((corners[0] - origin) * scale).astype(int)
    assert tile[q[1], q[0], 0] > 200  # red corner dot
    assert tile[q[1], q[0], 2] < 100
    green = (tile[..., 1] > 200) & (tile[..., 0] < 100)
    assert green.any()  # the visible mask's outline
