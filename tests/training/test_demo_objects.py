"""The committed demo objects are what ``training.demo_objects`` makes, with the promised sizes and sidecars."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from training.demo_objects import ASSETS_DIR, DEMO_OBJECTS, SIDECAR_NAME, ObjectSidecar, write_demo_objects
from training.mesh import load_mesh


def test_committed_assets_are_reproducible(tmp_path: Path) -> None:
    write_demo_objects(tmp_path)
    made = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    committed = sorted(
        p.relative_to(ASSETS_DIR) for name in DEMO_OBJECTS for p in (ASSETS_DIR / name).rglob("*") if p.is_file()
    )
    assert made == committed
    for rel in made:
        assert (tmp_path / rel).read_bytes() == (ASSETS_DIR / rel).read_bytes(), rel
        assert (ASSETS_DIR / rel).stat().st_size < 1_000_000


@pytest.mark.parametrize(
    ("name", "size"), [("box", (100.0, 70.0, 45.0)), ("duck", (110.0, None, None)), ("can", (66.0, 66.0, 120.0))]
)
def test_sizes_and_sidecars(name: str, size: tuple[float | None, ...]) -> None:
    sidecar = ObjectSidecar.read(ASSETS_DIR / name / SIDECAR_NAME)
    assert (sidecar.obj_id, sidecar.mesh) == DEMO_OBJECTS[name]
    mesh = load_mesh(ASSETS_DIR / name / sidecar.mesh)
    extent = np.ptp(mesh.vertices, axis=0)
    for got, want in zip(extent, size, strict=True):
        if want is not None:
            assert got == pytest.approx(want, abs=0.01)
    assert max(extent) == pytest.approx(max(s for s in size if s is not None), abs=0.01)
    assert bool(sidecar.symmetries_continuous) == (name == "can")


def test_can_texture_depends_on_height_only() -> None:
    can = load_mesh(ASSETS_DIR / "can" / "can.obj")
    colours = can.vertex_colors_rgb().astype(int)
    side = np.abs(np.linalg.norm(can.vertices[:, :2], axis=1) - 33.0) < 1e-3
    side &= np.abs(np.abs(can.vertices[:, 2]) - 60.0) > 1e-3
    for z in np.unique(np.round(can.vertices[side, 2], 3)):
        ring = colours[side & (np.round(can.vertices[:, 2], 3) == z)]
        assert np.all(ring == ring[0])
