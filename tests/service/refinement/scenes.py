"""Synthetic scenes of the refinement's tests: a cuboid (plain or one colour per side) rendered at a known pose."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from service.geometry import K_from_intrinsics, bbox_corners, project, quat_wxyz_to_R
from service.ply import TriangleMesh
from service.silhouette import Window, coverage, coverage_and_parts, projected_vertices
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
