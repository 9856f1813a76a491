"""The fit benchmark's mug: reproducible, the promised size, a thin handle, and no symmetry."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from training.demo_objects import ASSETS_DIR, SIDECAR_NAME, ObjectSidecar
from training.mesh import load_mesh
from training.mug import MUG_FILE, MUG_OBJ_ID, write_mug
from training.symmetry_suggest import suggest_symmetry

MUG_DIR = ASSETS_DIR / "mug"


def test_committed_mug_is_what_the_module_makes(tmp_path: Path) -> None:
    write_mug(tmp_path)
    made = sorted(p.name for p in (tmp_path / "mug").iterdir())
    assert made == sorted(p.name for p in MUG_DIR.iterdir())
    for name in made:
        assert (tmp_path / "mug" / name).read_bytes() == (MUG_DIR / name).read_bytes(), name


def test_size_handle_and_sidecar() -> None:
    sidecar = ObjectSidecar.read(MUG_DIR / SIDECAR_NAME)
    assert (sidecar.name, sidecar.obj_id, sidecar.mesh) == ("mug", MUG_OBJ_ID, MUG_FILE)
    assert sidecar.symmetries_continuous == ()
    assert sidecar.symmetries_discrete == ()
    mesh = load_mesh(MUG_DIR / MUG_FILE)
    assert mesh.textured
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    assert hi[2] - lo[2] == pytest.approx(95.0, abs=0.01)  # the body's height; the handle stays within it
    assert lo[0] == pytest.approx(-40.0, abs=0.01)  # the body's radius on the side away from the handle
    assert hi[0] == pytest.approx(40.0 - 4.0 + 26.0 + 6.0, abs=0.2)  # the handle reaches out on +x
    assert hi[1] - lo[1] == pytest.approx(80.0, abs=0.1)
    # the handle is thin: outside the body its vertices lie within the tube's 6 mm of the x-z plane
    outside = np.linalg.norm(mesh.vertices[:, :2], axis=1) > 40.5
    assert outside.sum() > 100
    assert np.abs(mesh.vertices[outside, 1]).max() <= 6.0 + 1e-3


def test_no_symmetry_is_suggested() -> None:
    suggestion = suggest_symmetry(load_mesh(MUG_DIR / MUG_FILE))
    assert suggestion.flag is None, suggestion.message
