"""Symmetries suggested from the shape and the colours."""

from __future__ import annotations

import numpy as np
import trimesh

from training.demo_objects import demo_mesh_path
from training.mesh import Mesh, load_mesh, mesh_from_arrays
from training.symmetry_suggest import suggest_symmetry


def _grey(tm: trimesh.Trimesh) -> Mesh:
    return mesh_from_arrays(tm.vertices, tm.faces, colors=np.full((len(tm.vertices), 3), 0.5))


def test_a_body_of_revolution_suggests_a_continuous_symmetry() -> None:
    s = suggest_symmetry(_grey(trimesh.creation.cylinder(radius=30, height=100, sections=64)))
    assert s.flag == "continuous-z"
    assert "--symmetry continuous-z" in s.message
    can = suggest_symmetry(load_mesh(demo_mesh_path("can")))  # its texture depends on the height only
    assert can.flag == "continuous-z"


def test_a_box_with_two_equal_sides_suggests_a_quarter_turn() -> None:
    assert suggest_symmetry(_grey(trimesh.creation.box(extents=(60, 60, 30)))).flag == "discrete-z:4"


def test_a_shape_that_repeats_under_colours_that_do_not_suggests_nothing() -> None:
    box = suggest_symmetry(load_mesh(demo_mesh_path("box")))  # every face printed differently
    assert box.flag is None
    assert "discrete-z:2" in box.shape_only
    assert "colours do not" in box.message
    duck = suggest_symmetry(load_mesh(demo_mesh_path("duck")))
    assert duck.flag is None
    assert duck.shape_only == ()
