"""An object's parts of one colour: the palette, the vertices' parts spread over the mesh, triangles by majority."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.parts import face_parts, palette
from service.ply import TriangleMesh, read_ply_mesh

YELLOW, WHITE, BLUE = (240.0, 200.0, 40.0), (235.0, 235.0, 230.0), (30.0, 90.0, 180.0)


def strip(colours: list[tuple[float, float, float]]) -> TriangleMesh:
    """A strip of triangles ``(i, i+1, i+2)`` over vertices on a line, vertex ``i`` coloured ``colours[i]``."""
    n = len(colours)
    vertices = np.stack([np.arange(n, dtype=np.float64), np.arange(n) % 2, np.zeros(n)], axis=1)
    faces = np.array([[i, i + 1, i + 2] for i in range(n - 2)])
    return TriangleMesh(vertices=vertices, faces=faces, colors=np.array(colours, dtype=np.uint8))


def test_the_palette_keeps_common_distinct_colours_most_common_first() -> None:
    shade = (242.0, 206.0, 44.0)  # a shade of the yellow: merged into it
    colors = np.array([YELLOW] * 5 + [shade] * 4 + [WHITE] * 3 + [BLUE] * 1)
    np.testing.assert_array_equal(palette(colors, min_share=0.0), [YELLOW, WHITE, BLUE])
    np.testing.assert_array_equal(palette(colors, min_share=0.2), [YELLOW, WHITE])  # blue: 1 of 13
    np.testing.assert_array_equal(palette(colors, max_parts=1, min_share=0.0), [YELLOW])
    with pytest.raises(ValueError, match="max_parts"):
        palette(colors, max_parts=0)


def test_triangles_take_their_majority_and_a_rare_colour_its_neighbours_part() -> None:
    # vertex 2 is a rare colour (a stripe) amid yellow: it joins the yellow part, not a part of its own
    colours = [YELLOW, YELLOW, (200.0, 40.0, 40.0), YELLOW, YELLOW, YELLOW, WHITE, WHITE, WHITE]
    parts = face_parts(strip(colours), min_share=0.2)
    assert parts is not None
    # faces (i, i+1, i+2): up to (3,4,5) yellow; (4,5,6) yellow by its majority; (5,6,7) (6,7,8) white
    np.testing.assert_array_equal(parts, [1, 1, 1, 1, 1, 2, 2])


def test_meshes_without_colours_or_with_one_have_no_parts() -> None:
    mesh = strip([YELLOW] * 5)
    assert face_parts(mesh) is None
    assert face_parts(TriangleMesh(vertices=mesh.vertices, faces=mesh.faces)) is None


def test_the_bundled_meshes_have_the_parts_they_are_painted_with() -> None:
    root = Path(__file__).resolve().parents[2] / "models"
    expected = {"box": 6, "duck": 4, "can": 4}  # six faces; body, belly, spots, beak; body, label, lid, band
    for name, n_parts in expected.items():
        mesh = read_ply_mesh(next((root / name).glob("obj_*.ply")))
        parts = face_parts(mesh)
        assert parts is not None
        assert parts.shape == (len(mesh.faces),)
        assert sorted(set(parts.tolist())) == list(range(1, n_parts + 1))
