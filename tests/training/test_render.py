"""The renderer against the project's projection: K -> GL matrix, mask IoU, box extent, depth, instance ids."""

from __future__ import annotations

from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from service.geometry import K_from_intrinsics, bbox_corners_of_points, project, quat_wxyz_to_R
from training.demo_objects import demo_mesh_path
from training.mesh import Mesh, load_mesh
from training.render import Instance, Renderer, gl_projection

W, H = 160, 120
K = K_from_intrinsics(150.0, 152.0, 78.3, 61.7)
POSES = [
    (quat_wxyz_to_R([0.9, 0.2, 0.3, 0.1]), np.array([5.0, -8.0, 320.0])),
    (quat_wxyz_to_R([0.3, -0.6, 0.2, 0.7]), np.array([-20.0, 10.0, 380.0])),
]


@pytest.fixture(scope="module")
def renderer() -> Iterator[Renderer]:
    r = Renderer(W, H)
    yield r
    r.release()


@pytest.fixture(scope="module")
def meshes() -> dict[str, Mesh]:
    return {name: load_mesh(demo_mesh_path(name)) for name in ("box", "duck", "can")}


def test_gl_projection_matches_pixel_projection() -> None:
    rng = np.random.default_rng(0)
    Kskew = K.copy()
    Kskew[0, 1] = 3.0
    pts_c = np.column_stack([rng.uniform(-100, 100, (20, 2)), rng.uniform(200, 900, 20)])
    P = gl_projection(Kskew, W, H, near=100.0, far=1000.0)
    clip = np.column_stack([pts_c, np.ones(20)]) @ P.T
    ndc = clip[:, :3] / clip[:, 3:]
    uv_gl = np.column_stack([(ndc[:, 0] + 1) * W / 2 - 0.5, (ndc[:, 1] + 1) * H / 2 - 0.5])
    uv_cv = project(pts_c, Kskew, np.eye(3), np.zeros(3))
    np.testing.assert_allclose(uv_gl, uv_cv, atol=1e-9)
    z_ndc = np.array([[0, 0, 100.0, 1], [0, 0, 1000.0, 1]]) @ P.T
    np.testing.assert_allclose(z_ndc[:, 2] / z_ndc[:, 3], [-1.0, 1.0])


def _rasterised(mesh: Mesh, R: np.ndarray, t: np.ndarray, ss: int = 4) -> np.ndarray:
    """The projected triangles filled with cv2.fillPoly at ``ss``x supersampling, kept where they cover > 1/2."""
    uv = project(mesh.vertices, K, R, t)
    canvas = np.zeros((H * ss, W * ss), np.uint8)
    polys = np.round(((uv + 0.5) * ss - 0.5)[mesh.faces] * 16).astype(np.int32)
    for poly in polys:  # one call per triangle: a multi-polygon fillPoly would cancel overlaps
        cv2.fillPoly(canvas, [poly], 1, shift=4)
    coverage = canvas.reshape(H, ss, W, ss).mean(axis=(1, 3))
    return np.asarray(coverage > 0.5)


@pytest.mark.parametrize("name", ["box", "duck", "can"])
@pytest.mark.parametrize("pose", range(len(POSES)))
def test_mask_matches_projected_mesh(renderer: Renderer, meshes: dict[str, Mesh], name: str, pose: int) -> None:
    R, t = POSES[pose]
    handle = renderer.add_mesh(meshes[name])
    out = renderer.render(K, [Instance(handle, R, t)])
    mask = out.instance == 1
    ref = _rasterised(meshes[name], R, t)
    iou = np.count_nonzero(mask & ref) / np.count_nonzero(mask | ref)
    assert iou > 0.95
    assert out.rgb is not None
    assert out.rgb[mask].mean() > 10
    assert out.rgb[~mask].max() == 0


@pytest.mark.parametrize("pose", range(len(POSES)))
def test_projected_corners_bound_the_rendered_box(renderer: Renderer, meshes: dict[str, Mesh], pose: int) -> None:
    R, t = POSES[pose]
    box = meshes["box"]
    handle = renderer.add_mesh(box)
    mask = renderer.render(K, [Instance(handle, R, t)], with_rgb=False).instance == 1
    corners = project(bbox_corners_of_points(box.vertices), K, R, t)
    ys, xs = np.nonzero(mask)
    # the box's silhouette is the hull of its corners: extents agree to within a pixel
    np.testing.assert_allclose([xs.min(), xs.max()], [corners[:, 0].min(), corners[:, 0].max()], atol=1.0)
    np.testing.assert_allclose([ys.min(), ys.max()], [corners[:, 1].min(), corners[:, 1].max()], atol=1.0)


def test_depth_is_camera_z_in_mm(renderer: Renderer, meshes: dict[str, Mesh]) -> None:
    handle = renderer.add_mesh(meshes["box"])
    t = np.array([0.0, 0.0, 400.0])
    out = renderer.render(K, [Instance(handle, np.eye(3), t)], with_rgb=False)
    mask = out.instance == 1
    np.testing.assert_allclose(out.depth_mm[mask], 400.0 - 22.5, atol=0.05)  # front face z = -45 / 2
    assert np.all(out.depth_mm[~mask] == 0)


def test_front_object_wins_and_ids_follow_order(renderer: Renderer, meshes: dict[str, Mesh]) -> None:
    h_box, h_can = renderer.add_mesh(meshes["box"]), renderer.add_mesh(meshes["can"])
    back = Instance(h_box, np.eye(3), np.array([0.0, 0.0, 600.0]))
    front = Instance(h_can, np.eye(3), np.array([25.0, 0.0, 350.0]))
    both = renderer.render(K, [back, front], with_rgb=False).instance
    alone_back = renderer.render(K, [back], with_rgb=False).instance == 1
    alone_front = renderer.render(K, [front], with_rgb=False).instance == 1
    np.testing.assert_array_equal(both == 2, alone_front)
    np.testing.assert_array_equal(both == 1, alone_back & ~alone_front)
    assert np.count_nonzero(alone_back & alone_front) > 50  # the test really overlaps them
