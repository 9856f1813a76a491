"""``name=value`` overrides of the refinement's settings (training/research/refine_settings.py)."""

from __future__ import annotations

import pytest

from service.refinement.config import RefineConfig
from training.research.refine_settings import WARP_SUBPIXEL, config_with, parse_literals, refine_settings


def test_config_with_replaces_the_named_fields_and_refuses_unknown_ones() -> None:
    base = RefineConfig(rotation=True)
    assert config_with(base, "") is base
    assert config_with(base, "default") is base
    cfg = config_with(base, "rotation_steps_deg=(2.0, 1.0),exclusion_px=0.75, rotation_rounds=3")
    assert (cfg.rotation_steps_deg, cfg.exclusion_px, cfg.rotation, cfg.rotation_rounds) == ((2.0, 1.0), 0.75, True, 3)
    with pytest.raises(ValueError, match="unknown refine settings"):
        config_with(base, "rounds=2")
    with pytest.raises(ValueError, match=r"unknown refine settings \['warp_subpixel'\]"):  # not a RefineConfig field
        config_with(base, "warp_subpixel=2")
    with pytest.raises(ValueError, match="no Python literal"):
        config_with(base, "exclusion_px=wide")
    with pytest.raises(ValueError, match="invalid refine config"):
        config_with(base, "rotation_rounds=0")
    with pytest.raises(ValueError, match="invalid refine config"):  # the wrong kind: compared, a TypeError inside
        config_with(base, "scale_range=None")


def test_refine_settings_takes_the_subpixel_factor_out_of_the_overrides() -> None:
    base = RefineConfig(rotation=True)
    assert WARP_SUBPIXEL == "warp_subpixel"
    assert refine_settings(base, "") == (base, 1)
    assert refine_settings(base, "default")[0] is base
    cfg, factor = refine_settings(base, "warp_subpixel=1, rotation_steps_deg=(2.0, 1.0),exclusion_px=0.75")
    assert (factor, cfg.rotation_steps_deg, cfg.exclusion_px, cfg.rotation) == (1, (2.0, 1.0), 0.75, True)
    cfg, factor = refine_settings(base, "exclusion_px=0.5,warp_subpixel=4")
    assert (factor, cfg) == (4, RefineConfig(rotation=True, exclusion_px=0.5))
    alone, factor = refine_settings(base, "warp_subpixel=2")
    assert (alone, factor) == (base, 2)
    assert refine_settings(base, "exclusion_px=0.5") == (RefineConfig(rotation=True, exclusion_px=0.5), 1)


@pytest.mark.parametrize("bad", ["0", "-1", "1.5", "True", "'2'", "None"])
def test_the_subpixel_factor_must_be_a_whole_number_of_one_or_more(bad: str) -> None:
    with pytest.raises(ValueError, match="warp_subpixel must be an integer >= 1"):
        refine_settings(RefineConfig(), f"warp_subpixel={bad}")


def test_refine_settings_refuses_what_config_with_refuses() -> None:
    with pytest.raises(ValueError, match="unknown refine settings"):
        refine_settings(RefineConfig(), "warp_subpixel=2, rounds=2")
    with pytest.raises(ValueError, match="no Python literal"):
        refine_settings(RefineConfig(), "warp_subpixel=x")


def test_parse_literals_keeps_commas_inside_values() -> None:
    assert parse_literals("a=(1, 2), b = 'x,y',c=3") == {"a": (1, 2), "b": "x,y", "c": 3}
