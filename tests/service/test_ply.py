"""The runtime's PLY reader: ASCII and binary (both byte orders), polygons split into fans, typed errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.geometry import bbox_corners
from service.ply import PlyError, TriangleMesh, read_ply_mesh
from tests.onnx_fixture import BOX_FACES

VERTICES = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 20.0, 0.0], [0.0, 20.0, 5.5], [3.0, 4.0, 30.0]])
QUAD_AND_TRIANGLE = [[0, 1, 2, 3], [0, 1, 4]]


def write_ascii(path: Path, vertices: np.ndarray, polygons: list[list[int]]) -> Path:
    lines = ["ply", "format ascii 1.0", "comment made by a test", f"element vertex {len(vertices)}"]
    lines += ["property float x", "property float y", "property float z", "property uchar red"]
    lines += [f"element face {len(polygons)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{v:g}" for v in row) + " 200" for row in vertices]
    lines += [" ".join(str(v) for v in [len(p), *p]) for p in polygons]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_binary(path: Path, vertices: np.ndarray, polygons: list[list[int]], order: str) -> Path:
    fmt = "binary_little_endian" if order == "<" else "binary_big_endian"
    header = ["ply", f"format {fmt} 1.0", f"element vertex {len(vertices)}", "property double x"]
    header += ["property double y", "property double z", "property float nx", "property uchar alpha"]
    header += [f"element face {len(polygons)}", "property list uchar uint vertex_indices", "end_header"]
    vert = np.zeros(len(vertices), dtype=[("x", order + "f8"), ("y", order + "f8"), ("z", order + "f8"),
                                          ("nx", order + "f4"), ("alpha", "u1")])  # fmt: skip
    for i, n in enumerate("xyz"):
        vert[n] = vertices[:, i]
    body = vert.tobytes()
    for p in polygons:
        body += np.array([len(p)], dtype="u1").tobytes() + np.asarray(p, dtype=order + "u4").tobytes()
    path.write_bytes(("\n".join(header) + "\n").encode("ascii") + body)
    return path


@pytest.mark.parametrize("kind", ["ascii", "<", ">"])
def test_reads_vertices_and_splits_polygons_into_fans(tmp_path: Path, kind: str) -> None:
    path = tmp_path / "m.ply"
    if kind == "ascii":
        write_ascii(path, VERTICES, QUAD_AND_TRIANGLE)
    else:
        write_binary(path, VERTICES, QUAD_AND_TRIANGLE, kind)
    mesh = read_ply_mesh(path)
    np.testing.assert_allclose(mesh.vertices, VERTICES)
    np.testing.assert_array_equal(mesh.faces, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])
    assert mesh.faces.dtype == np.int64


def test_the_bundled_meshes_read_with_their_counts() -> None:
    root = Path(__file__).resolve().parents[2] / "models"
    for ply in sorted(root.glob("*/obj_*.ply")):
        header = ply.read_bytes()[:1000].decode("ascii", errors="replace")
        n_vertex = int(header.split("element vertex ")[1].split()[0])
        n_face = int(header.split("element face ")[1].split()[0])
        mesh = read_ply_mesh(ply)
        assert mesh.vertices.shape == (n_vertex, 3)
        assert mesh.faces.shape == (n_face, 3)
        assert np.isfinite(mesh.vertices).all()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"solid stl\n", "end_header"),
        (b"not ply\nend_header\n", "not a PLY"),
        (b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nend_header\n", "vertex and face"),
        (b"ply\nformat weird 1.0\nelement vertex 0\nelement face 0\nend_header\n", "format"),
        (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nelement face 0\nend_header\n", "type"),
        (b"ply\nformat ascii 1.0\nbanana\nend_header\n", "unexpected header"),
        (b"ply\nformat ascii 1.0\nelement vertex\nend_header\n", "malformed header"),
        (b"ply\nformat ascii 1.0\nelement vertex many\nend_header\n", "malformed header"),
    ],
)
def test_malformed_files_raise_ply_error(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(PlyError, match=message):
        read_ply_mesh(path)


def test_face_indices_outside_the_vertices_and_truncated_bodies_raise(tmp_path: Path) -> None:
    with pytest.raises(PlyError, match="outside"):
        read_ply_mesh(write_ascii(tmp_path / "a.ply", VERTICES, [[0, 1, 9]]))
    full = write_binary(tmp_path / "b.ply", VERTICES, QUAD_AND_TRIANGLE, "<").read_bytes()
    (tmp_path / "c.ply").write_bytes(full[:-6])
    with pytest.raises(PlyError, match="truncated"):
        read_ply_mesh(tmp_path / "c.ply")


def test_vertex_colours_are_read_where_red_green_and_blue_are_all_there(tmp_path: Path) -> None:
    assert read_ply_mesh(write_ascii(tmp_path / "red_only.ply", VERTICES, QUAD_AND_TRIANGLE)).colors is None
    assert read_ply_mesh(write_binary(tmp_path / "none.ply", VERTICES, QUAD_AND_TRIANGLE, "<")).colors is None
    rgb = np.array([[i * 50, 255 - i * 50, 7] for i in range(len(VERTICES))])
    lines = ["ply", "format ascii 1.0", f"element vertex {len(VERTICES)}", "property float x", "property float y"]
    lines += ["property float z", "property uchar red", "property uchar green", "property uchar blue"]
    lines += ["element face 1", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{v:g}" for v in (*row, *c)) for row, c in zip(VERTICES, rgb, strict=True)]
    path = tmp_path / "rgb.ply"
    path.write_text("\n".join([*lines, "3 0 1 2"]) + "\n")
    mesh = read_ply_mesh(path)
    assert mesh.colors is not None
    assert mesh.colors.dtype == np.uint8
    np.testing.assert_array_equal(mesh.colors, rgb)
    path.write_text(path.read_text().replace(" 7\n", " 300\n", 1))
    with pytest.raises(PlyError, match="colours"):
        read_ply_mesh(path)


def test_closed_outward_needs_a_closed_surface_wound_counter_clockwise_from_outside() -> None:
    corners = bbox_corners((-1.0, -2.0, -3.0), (1.0, 2.0, 3.0))
    faces = np.array(BOX_FACES)
    box = TriangleMesh(vertices=corners, faces=faces)
    inward = TriangleMesh(vertices=corners, faces=faces[:, ::-1])
    opened = TriangleMesh(vertices=corners, faces=faces[:-1])
    # a seam: each triangle its own vertices (as texture seams split them), still closed once welded
    seamed = TriangleMesh(vertices=corners[faces.reshape(-1)], faces=np.arange(3 * len(faces)).reshape(-1, 3))
    assert (box.closed_outward, inward.closed_outward, opened.closed_outward, seamed.closed_outward) == (
        True,
        False,
        False,
        True,
    )
    root = Path(__file__).resolve().parents[2] / "models"
    assert all(read_ply_mesh(p).closed_outward for p in sorted(root.glob("*/obj_*.ply")))
