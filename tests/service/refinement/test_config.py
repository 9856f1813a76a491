"""The refinement's settings (service/refinement/config.py): what they refuse."""

from __future__ import annotations

import pytest

from service.refinement.config import DEFAULT_REFINE, RefineConfig


@pytest.mark.parametrize(
    "bad",
    [{"colour_levels": 24}, {"colour_levels": 512}, {"band_px": 0}, {"coarse_rounds": 0}, {"fine_rounds": -1},
     {"scale_range": 1.0}, {"scale_step": 0.0}, {"blur_sigma_px": -1.0}, {"max_side_px": 8},
     {"band_px": None, "band_fraction": 0.0}, {"rotation_steps_deg": ()}, {"rotation_range_deg": 0.0},
     {"rotation_supersample": 0}, {"part_colour_levels": 12}, {"part_weight": -1.0},
     {"rotation_rounds": 0}, {"colour_normalisation": "sepia"}],
)  # fmt: skip
def test_invalid_configs_are_refused(bad: dict) -> None:
    with pytest.raises(ValueError, match=r"colour_levels|colour_normalisation|invalid|steps"):
        RefineConfig(**bad)


def test_the_default_search_is_the_translation_alone_on_the_outline() -> None:
    assert RefineConfig() == DEFAULT_REFINE
    assert (DEFAULT_REFINE.rotation, DEFAULT_REFINE.parts, DEFAULT_REFINE.band_px) == (False, False, None)
    assert DEFAULT_REFINE.rotation_rounds == 1
    assert DEFAULT_REFINE.colour_normalisation == "none"
    assert not hasattr(DEFAULT_REFINE, "warp_subpixel")  # the subpixel distance is a research seam now
