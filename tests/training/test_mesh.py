"""Mesh loading (both colour kinds, three file formats), PLY writing and texture sampling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from service.ply import read_ply_mesh
from training.demo_objects import demo_mesh_path
from training.mesh import MeshError, load_mesh, mesh_files, mesh_from_arrays, sample_texture, save_ply


def test_load_ply_with_vertex_colours() -> None:
    mesh = load_mesh(demo_mesh_path("duck"))
    assert not mesh.textured
    assert mesh.vertices.shape[1] == 3
    assert mesh.faces.shape[1] == 3
    assert mesh.colors.shape == mesh.vertices.shape
    assert mesh.colors.std(axis=0).max() > 0.05  # not one flat colour
    np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-4)


def test_load_obj_with_uv_texture() -> None:
    mesh = load_mesh(demo_mesh_path("box"))
    assert mesh.textured
    assert mesh.texture.ndim == 3
    assert mesh.texture.shape[0] > 1
    assert mesh.uv.min() >= 0.0
    assert mesh.uv.max() <= 1.0
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), [100.0, 70.0, 45.0], atol=1e-3)


def test_load_glb_with_texture(tmp_path: Path) -> None:
    box = load_mesh(demo_mesh_path("box"))
    from PIL import Image

    visual = trimesh.visual.TextureVisuals(uv=box.uv, image=Image.fromarray(box.texture))
    tm = trimesh.Trimesh(box.vertices / 1000.0, box.faces, visual=visual, process=False)
    path = tmp_path / "box.glb"
    tm.export(path)
    mesh = load_mesh(path, scale_to_mm=1000.0)
    assert mesh.textured
    np.testing.assert_allclose(np.ptp(mesh.vertices, axis=0), [100.0, 70.0, 45.0], atol=1e-2)
    np.testing.assert_allclose(mesh.vertex_colors_rgb().mean(axis=0), box.vertex_colors_rgb().mean(axis=0), atol=2.0)


@pytest.mark.parametrize("name", ["duck", "box"])
def test_save_ply_round_trip(tmp_path: Path, name: str) -> None:
    mesh = load_mesh(demo_mesh_path(name))
    path = tmp_path / "obj_000001.ply"
    save_ply(mesh, path)
    back = load_mesh(path)
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-4)
    np.testing.assert_array_equal(back.faces, mesh.faces)
    assert back.textured == mesh.textured
    if mesh.textured:
        np.testing.assert_array_equal(back.texture, mesh.texture)
        np.testing.assert_allclose(back.uv, mesh.uv, atol=1e-6)
    else:
        np.testing.assert_array_equal(back.vertex_colors_rgb(), mesh.vertex_colors_rgb())
    plain = trimesh.load(path, process=False)  # plain trimesh sees the vertex colours too
    assert len(plain.vertices) == len(mesh.vertices)
    runtime = read_ply_mesh(path)  # and the service's numpy reader the same geometry
    np.testing.assert_allclose(runtime.vertices, mesh.vertices, atol=1e-4)
    np.testing.assert_array_equal(runtime.faces, mesh.faces)


def test_sample_texture_known_answer() -> None:
    tex = np.zeros((2, 2, 3), np.uint8)
    tex[0, 0] = (255, 0, 0)  # top-left
    tex[1, 1] = (0, 0, 255)  # bottom-right
    uv = np.array([[0.25, 0.75], [0.75, 0.25], [0.5, 0.5]])  # texel centres (v up) and the middle
    c = sample_texture(tex, uv)
    np.testing.assert_allclose(c[0], [1, 0, 0])
    np.testing.assert_allclose(c[1], [0, 0, 1])
    np.testing.assert_allclose(c[2], [0.25, 0, 0.25])


def test_mesh_without_colour_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "plain.ply"
    trimesh.creation.box().export(path)
    with pytest.raises(MeshError):
        load_mesh(path)
    with pytest.raises(MeshError):
        mesh_from_arrays(np.zeros((3, 3)), np.array([[0, 1, 2]]))


@pytest.mark.parametrize(("name", "textured"), [("duck", False), ("box", True)])
def test_mesh_files_lists_the_texture_a_ply_names(tmp_path: Path, name: str, textured: bool) -> None:
    path = tmp_path / "obj_000001.ply"
    save_ply(load_mesh(demo_mesh_path(name)), path)
    files = mesh_files(path)
    assert files[0] == path
    assert [f.name for f in files[1:]] == (["obj_000001.png"] if textured else [])
    assert all(f.is_file() for f in files)
