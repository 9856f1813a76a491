"""Metres or millimetres, judged from the mesh's diameter."""

from __future__ import annotations

import pytest

from training.mesh_units import UnitsError, infer_units


def test_a_mesh_in_metres_is_scaled_and_reported() -> None:
    units = infer_units(0.18)
    assert units.to_mm == 1000.0
    assert "metres" in units.message
    assert "180.0 mm" in units.message


def test_a_mesh_in_millimetres_is_kept() -> None:
    assert infer_units(130.1).to_mm == 1.0


def test_a_size_that_is_neither_asks_for_the_factor() -> None:
    with pytest.raises(UnitsError, match="--units-to-mm"):
        infer_units(13.0)  # centimetres? a 13 mm object? the user says
    with pytest.raises(UnitsError):
        infer_units(50_000.0)


def test_a_given_factor_wins_and_an_odd_result_is_flagged() -> None:
    assert infer_units(13.0, 10.0).to_mm == 10.0
    assert "unusual" in infer_units(13.0, 1.0).message
