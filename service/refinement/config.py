"""The silhouette refinement's settings and its refusals (:mod:`service.refinement`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

ColourNormalisation = Literal["none", "grey_world", "rank"]
"""How the window's colours are normalised before they are quantised
(:func:`service.refinement.score.normalise_colours`)."""
COLOUR_NORMALISATIONS: tuple[ColourNormalisation, ...] = ("none", "grey_world", "rank")

MIN_SILHOUETTE_PX = 50.0
"""Silhouettes covering fewer pixels (in the search's resolution) are too small to refine."""


class TooSmallToRefineError(ValueError):
    """The silhouette at the pose covers too few pixels of the image to refine it."""


@dataclass(frozen=True)
class RefineConfig:
    """The silhouette search (:mod:`service.refinement`).

    Attributes:
        band_px: the domain ``D`` is the silhouette dilated by this many pixels; ``None``: by ``band_fraction``
            of the object's apparent size (:func:`relative_band_px`).
        band_fraction: with ``band_px`` ``None``, the band's width over the square root of the projected area.
        exclusion_px: pixels nearer the hypothesis' boundary than this count in neither region (module docstring).
        colour_levels: quantisation levels per RGB channel (a power of two up to 256).
        blur_sigma_px: Gaussian blur of the image before quantisation (0: none).
        colour_normalisation: the window's colours normalised before quantisation: ``"none"``, ``"grey_world"``
            (each channel scaled to the window's grey mean: undoes a white balance) or ``"rank"`` (each channel
            equalised over the window: undoes any increasing per-channel curve, gains, exposure, gamma).
        supersample: fill factor of the silhouette (:func:`service.silhouette.coverage`).
        scale_range: ``k`` stays within ``[1 - scale_range, 1 + scale_range]``.
        shift_range_px: each shift stays within ``+-shift_range_px``.
        scale_reach, scale_step, shift_reach_px, shift_step_px: a coarse round's grids around the best so far.
        coarse_rounds: coarse rounds at most (they stop at the first that moves nothing), ``>= 1``.
        fine_scale_range, fine_scale_step, fine_shift_range_px, fine_shift_step_px: a fine round's grids.
        fine_rounds: fine rounds after the coarse ones, ``>= 0``.
        max_side_px: the search runs on the window reduced so that its longer side is at most this.
        rotation: after the translation, also search the rotation about the camera's x and y axes through the
            object's origin (:func:`refine_rotation`), then the translation again.
        rotation_steps_deg: the rotation search's pattern steps, coarse to fine.
        rotation_range_deg: each angle of the rotation search stays within this.
        rotation_supersample: fill factor of the silhouettes the rotation search draws (one per hypothesis).
        rotation_rounds: with ``rotation``, how many times the rotation and then the translation are refined
            after the first translation (each round starts on the pose the last one left), ``>= 1``.
        parts: also score the mesh's parts of one colour inside the silhouette (:mod:`service.parts`, meshes with
            vertex colours; module docstring) and search the rotation about all three camera axes.
        part_colour_levels: quantisation levels per RGB channel of the parts' term.
        part_weight: the parts' term's weight (per pixel, times the pose's silhouette area).
    """

    band_px: int | None = None
    band_fraction: float = 0.7
    exclusion_px: float = 0.75
    colour_levels: int = 32
    blur_sigma_px: float = 1.0
    colour_normalisation: ColourNormalisation = "none"
    supersample: int = 4
    scale_range: float = 0.14
    shift_range_px: float = 8.0
    scale_reach: float = 0.04
    scale_step: float = 0.01
    shift_reach_px: float = 2.0
    shift_step_px: float = 1.0
    coarse_rounds: int = 12
    fine_scale_range: float = 0.0125
    fine_scale_step: float = 0.0025
    fine_shift_range_px: float = 1.0
    fine_shift_step_px: float = 0.5
    fine_rounds: int = 2
    max_side_px: int = 240
    rotation: bool = False
    rotation_steps_deg: tuple[float, ...] = (2.0, 1.0, 0.5)
    rotation_range_deg: float = 8.0
    rotation_supersample: int = 2
    rotation_rounds: int = 1
    parts: bool = False
    part_colour_levels: int = 8
    part_weight: float = 1.0

    def __post_init__(self) -> None:
        for levels in (self.colour_levels, self.part_colour_levels):
            if not 2 <= levels <= 256 or levels & (levels - 1):
                raise ValueError(
                    f"colour_levels and part_colour_levels must be powers of two in [2, 256], got {levels}"
                )
        if self.colour_normalisation not in COLOUR_NORMALISATIONS:
            raise ValueError(
                f"colour_normalisation must be one of {COLOUR_NORMALISATIONS}, got {self.colour_normalisation!r}"
            )
        if self.part_weight < 0:
            raise ValueError(f"invalid refine config {self}")
        positive_counts = (
            self.coarse_rounds,
            self.supersample,
            self.rotation_supersample,
            self.rotation_rounds,
        )
        if (self.band_px is not None and self.band_px < 1) or min(positive_counts) < 1 or self.fine_rounds < 0:
            raise ValueError(f"invalid refine config {self}")
        if self.max_side_px < 16 or self.blur_sigma_px < 0 or self.band_fraction <= 0:
            raise ValueError(f"invalid refine config {self}")
        if not 0.0 < self.scale_range < 1.0 or not self.rotation_steps_deg or self.rotation_range_deg <= 0:
            raise ValueError(f"invalid refine config {self}")
        steps = (self.scale_step, self.shift_step_px, self.fine_scale_step, self.fine_shift_step_px)
        for step in (*steps, *self.rotation_steps_deg):
            if step <= 0:
                raise ValueError(f"grid steps must be > 0, got {self}")


DEFAULT_REFINE = RefineConfig()
"""The searches' defaults (the translation alone, on the outline)."""
