"""Drawing estimated 3D boxes on an image: pure functions on arrays (no HTTP, no models).

Boxes are the 8 projected corners in the project's fixed corner order (``service.geometry``); the
12 edges join corners whose indices differ in one bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

BOX_EDGES: tuple[tuple[int, int], ...] = tuple(
    (i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1
)
MAX_COORD_PX = 1e6  # corners further out than this (or non-finite) are not drawn
PALETTE_RGB: tuple[tuple[int, int, int], ...] = (
    (0, 255, 0),
    (255, 64, 64),
    (64, 160, 255),
    (255, 200, 0),
    (255, 0, 255),
    (0, 255, 255),
    (255, 128, 0),
    (160, 96, 255),
)


@dataclass(frozen=True)
class BoxDrawing:
    """One box to draw: projected corners ``(8, 2)`` px, a label and an RGB colour."""

    corners_2d: NDArray[np.float64]
    label: str
    colour_rgb: tuple[int, int, int]


def palette_colour(index: int) -> tuple[int, int, int]:
    """A distinct RGB colour for the ``index``-th object."""
    return PALETTE_RGB[index % len(PALETTE_RGB)]


def draw_box(image_rgb: NDArray[np.uint8], corners_2d: ArrayLike, colour_rgb: tuple[int, int, int]) -> None:
    """Draw the 12 edges of the box with corners ``(8, 2)`` px onto ``image_rgb`` (H, W, 3) in place.

    An edge with a non-finite or absurdly distant end is skipped.
    """
    c = np.asarray(corners_2d, dtype=np.float64).reshape(8, 2)
    thickness = max(1, round(min(image_rgb.shape[:2]) / 240))
    shift = 4  # sub-pixel line positions: coordinates are passed in 1/16 px
    drawable = np.all(np.isfinite(c) & (np.abs(c) < MAX_COORD_PX), axis=1)
    pts = np.round(np.where(drawable[:, None], c, 0.0) * (1 << shift)).astype(np.int64)
    for i, j in BOX_EDGES:
        if drawable[i] and drawable[j]:
            p, q = (int(pts[i, 0]), int(pts[i, 1])), (int(pts[j, 0]), int(pts[j, 1]))
            cv2.line(image_rgb, p, q, colour_rgb, thickness, cv2.LINE_AA, shift)


def draw_label(image_rgb: NDArray[np.uint8], text: str, anchor_xy: ArrayLike, colour_rgb: tuple[int, int, int]) -> None:
    """Write ``text`` on a dark backing just above ``anchor_xy`` (clamped into the image), in place."""
    h, w = image_rgb.shape[:2]
    scale = max(0.4, min(h, w) / 900)
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    ax, ay = np.asarray(anchor_xy, dtype=np.float64).reshape(2)
    x = int(np.clip(ax, 0, max(0, w - tw - 1)))
    y = int(np.clip(ay - base, th + 1, max(th + 1, h - base - 1)))
    cv2.rectangle(image_rgb, (x, y - th - 1), (x + tw, y + base), (0, 0, 0), cv2.FILLED)
    cv2.putText(image_rgb, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, colour_rgb, 1, cv2.LINE_AA)


def draw_boxes(image_rgb: NDArray[np.uint8], boxes: list[BoxDrawing]) -> NDArray[np.uint8]:
    """A copy of ``image_rgb`` (H, W, 3) uint8 with every box and its label drawn."""
    out = np.ascontiguousarray(image_rgb.copy())
    for box in boxes:
        draw_box(out, box.corners_2d, box.colour_rgb)
    for box in boxes:
        c = np.asarray(box.corners_2d, dtype=np.float64).reshape(8, 2)
        if np.all(np.isfinite(c)):
            draw_label(out, box.label, (c[:, 0].min(), c[:, 1].min()), box.colour_rgb)
    return out


def encode_png(image_rgb: NDArray[np.uint8]) -> bytes:
    """PNG bytes of an (H, W, 3) uint8 RGB image."""
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image_rgb[:, :, ::-1]))
    if not ok:
        raise ValueError(f"cannot encode an image of shape {image_rgb.shape} as PNG")
    return buf.tobytes()
