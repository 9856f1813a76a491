"""A mesh's length unit judged from its size: metres, or millimetres as the project's meshes are.

The patch networks are trained at 600-1000 mm from the camera, where objects of roughly 30 mm to 1 m
across fill a useful part of the image. A mesh whose diameter (largest vertex distance) in file units
is below :data:`METRES_BELOW` is taken to be in metres; one that is then still outside
:data:`PLAUSIBLE_MM`, or that is in neither range, needs ``--units-to-mm``.
"""

from __future__ import annotations

from dataclasses import dataclass

METRES_BELOW = 3.0
"""A diameter below this (file units) is read as metres (a 3 mm object is not one this method can see)."""
PLAUSIBLE_MM = (20.0, 2000.0)
"""Diameters (mm) of objects that fit the training distances."""


class UnitsError(ValueError):
    """The mesh's unit cannot be judged from its size: ``--units-to-mm`` must say it."""


@dataclass(frozen=True)
class Units:
    """The factor from the file's units to mm and the sentence that reports how it was chosen."""

    to_mm: float
    message: str


def infer_units(diameter_file_units: float, given_to_mm: float | None = None) -> Units:
    """The unit of a mesh of diameter ``diameter_file_units`` (file units); ``given_to_mm`` when the user gave one.

    Raises:
        UnitsError: no factor given and the diameter is neither plausible millimetres nor plausible metres.
    """
    d = float(diameter_file_units)
    if given_to_mm is not None:
        mm = d * given_to_mm
        note = "" if PLAUSIBLE_MM[0] <= mm <= PLAUSIBLE_MM[1] else " (unusual for this method: check the factor)"
        return Units(given_to_mm, f"mesh diameter {d:.4g} file units x {given_to_mm:g} = {mm:.1f} mm{note}")
    if d < METRES_BELOW and PLAUSIBLE_MM[0] <= d * 1000.0 <= PLAUSIBLE_MM[1]:
        return Units(
            1000.0,
            f"mesh diameter {d:.4g} file units: read as metres, scaled by 1000 to {d * 1000:.1f} mm "
            "(pass --units-to-mm to say otherwise)",
        )
    if PLAUSIBLE_MM[0] <= d <= PLAUSIBLE_MM[1]:
        return Units(1.0, f"mesh diameter {d:.1f} mm (read as millimetres; pass --units-to-mm to say otherwise)")
    raise UnitsError(
        f"mesh diameter {d:.4g} file units is neither a plausible size in millimetres ({PLAUSIBLE_MM[0]:g}-"
        f"{PLAUSIBLE_MM[1]:g}) nor in metres: give its unit with --units-to-mm (10 for centimetres, 1000 for metres)"
    )
