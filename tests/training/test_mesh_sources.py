"""Meshes as users have them: OBJ + MTL textures (relative paths, missing files, --texture), GLB, PLY colours."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from training.mesh import MeshError, load_mesh
from training.mtl import texture_references

OBJ = """mtllib {mtl}
v 0 0 0
v 100 0 0
v 0 100 0
vt 0 0
vt 1 0
vt 0 1
usemtl printed
f 1/1 2/2 3/3
"""


def _textured_obj(root: Path, map_kd: str, mtl_dir: str = "obj/parts") -> Path:
    (root / mtl_dir).mkdir(parents=True, exist_ok=True)
    (root / mtl_dir / "box.mtl").write_text(f"newmtl printed\nKd 1 1 1\nmap_Kd {map_kd}\n")
    obj = root / mtl_dir / "box.obj"
    obj.write_text(OBJ.format(mtl="box.mtl"))
    return obj


def _png(path: Path, rgb: tuple[int, int, int]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((4, 4, 3), rgb[::-1], np.uint8))
    return path


def test_a_texture_path_relative_to_the_mtl_is_found_as_the_exporter_meant(tmp_path: Path) -> None:
    _png(tmp_path / "textures" / "cereal.png", (200, 30, 10))
    obj = _textured_obj(tmp_path, "-s 1 1 1 ../../textures/cereal.png")
    mesh = load_mesh(obj)
    assert mesh.textured
    np.testing.assert_array_equal(mesh.texture[0, 0], [200, 30, 10])  # the image, not a grey main colour
    ref = texture_references(obj)[0]
    assert ref.path == (tmp_path / "textures" / "cereal.png").resolve()


def test_a_missing_texture_is_an_error_naming_the_resolved_path(tmp_path: Path) -> None:
    obj = _textured_obj(tmp_path, "..\\..\\textures\\cereal.png")  # a Windows exporter's separators
    with pytest.raises(MeshError) as info:
        load_mesh(obj)
    assert str((tmp_path / "textures" / "cereal.png").resolve()) in str(info.value)
    assert "--texture" in str(info.value)
    given = _png(tmp_path / "elsewhere.png", (10, 200, 30))
    mesh = load_mesh(obj, texture=given)
    np.testing.assert_array_equal(mesh.texture[0, 0], [10, 200, 30])


def test_a_missing_mtl_is_an_error(tmp_path: Path) -> None:
    obj = tmp_path / "lonely.obj"
    obj.write_text(OBJ.format(mtl="gone.mtl"))
    with pytest.raises(MeshError, match=r"gone\.mtl, which does not exist"):
        load_mesh(obj)


def test_texture_for_a_mesh_without_uv_is_refused(tmp_path: Path) -> None:
    tm = trimesh.creation.box(extents=(50, 40, 30))
    tm.visual = trimesh.visual.ColorVisuals(tm, vertex_colors=np.tile([200, 10, 10, 255], (len(tm.vertices), 1)))
    ply = tmp_path / "coloured.ply"
    tm.export(ply)
    mesh = load_mesh(ply)  # PLY with vertex colours
    assert not mesh.textured
    np.testing.assert_allclose(mesh.colors[0], [200 / 255, 10 / 255, 10 / 255], atol=1e-6)
    with pytest.raises(MeshError, match="no texture coordinates"):
        load_mesh(ply, texture=_png(tmp_path / "t.png", (1, 2, 3)))


def test_a_glb_with_an_embedded_texture(tmp_path: Path) -> None:
    from PIL import Image

    tm = trimesh.creation.box(extents=(50, 40, 30))
    uv = np.random.default_rng(0).random((len(tm.vertices), 2))
    image = Image.fromarray(np.full((8, 8, 3), (20, 120, 220), np.uint8))
    tm.visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
    glb = tmp_path / "thing.glb"
    tm.export(glb)
    mesh = load_mesh(glb)
    assert mesh.textured
    np.testing.assert_array_equal(mesh.texture[0, 0], [20, 120, 220])


def test_synth_names_a_missing_texture_and_takes_one_given(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from training.synth import main as synth

    obj = _textured_obj(tmp_path, "../../textures/cereal.png")
    argv = ["--mesh", str(obj), "--out", str(tmp_path / "bop"), "--num-images", "1", "--workers", "1", "--quiet"]
    assert synth(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("patchpose synth: ")
    assert "textures/cereal.png" in err
    assert synth([*argv, "--texture", str(_png(tmp_path / "given.png", (90, 90, 200)))]) == 0
    assert (tmp_path / "bop" / "models" / "obj_000001.png").is_file()  # the model written with the given texture
