"""The pipeline's one configuration (service/pipeline/config.py): the presets, overrides, validation."""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import pytest

from service.pipeline.config import DEFAULT, PAPER, PRESETS, Overrides, PipelineConfig, preset
from service.pnp import PnPConfig
from service.refinement.config import RefineConfig
from service.settings import Settings
from tests.service.pipeline.oracles import linemod_meta


def differences(a: PipelineConfig, b: PipelineConfig) -> set[str]:
    return {f.name for f in dataclasses.fields(PipelineConfig) if getattr(a, f.name) != getattr(b, f.name)}


def test_the_paper_preset_is_the_plain_config() -> None:
    assert PipelineConfig() == PAPER
    assert (PAPER.num_patches, PAPER.max_instances, PAPER.detect_candidates) == (64, 1, 1)
    assert (PAPER.rescale, PAPER.weighted_pnp, PAPER.refine) == (False, False, False)
    assert PAPER.pnp == PnPConfig()
    assert PAPER.refine_config == RefineConfig()


def test_the_default_preset_differs_from_the_paper_exactly_in_the_services_additions() -> None:
    assert differences(PAPER, DEFAULT) == {"detect_candidates", "rescale", "weighted_pnp", "refine", "refine_config"}
    assert DEFAULT.detect_candidates == 3
    assert (DEFAULT.rescale, DEFAULT.weighted_pnp, DEFAULT.refine) == (True, True, True)
    assert DEFAULT.refine_config == RefineConfig(rotation=True, rotation_rounds=2, parts=True)
    assert (
        dataclasses.replace(
            PAPER,
            detect_candidates=3,
            rescale=True,
            weighted_pnp=True,
            refine=True,
            refine_config=RefineConfig(rotation=True, rotation_rounds=2, parts=True),
        )
        == DEFAULT
    )


def test_presets_by_name_are_read_only_and_an_unknown_one_names_the_known() -> None:
    assert dict(PRESETS) == {"paper": PAPER, "default": DEFAULT}
    assert preset("paper") is PAPER
    assert preset("default") is DEFAULT
    with pytest.raises(ValueError, match=r"unknown pipeline preset 'nope'; known: \['default', 'paper'\]"):
        preset("nope")
    with pytest.raises(TypeError):
        PRESETS["mine"] = PAPER  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        PAPER.num_patches = 1  # type: ignore[misc]


@pytest.mark.parametrize("base", [PAPER, DEFAULT], ids=["paper", "default"])
def test_no_overrides_keep_the_preset(base: PipelineConfig) -> None:
    assert Overrides().apply(base) == base


OVERRIDES: list[tuple[str, Any, str]] = [
    ("num_patches", 7, "num_patches"),
    ("max_instances", 3, "max_instances"),
    ("detect_candidates", 5, "detect_candidates"),
    ("rescale", None, "rescale"),
    ("weighted_pnp", None, "weighted_pnp"),
    ("refine", None, "refine"),
    ("refine_rotation", None, "refine_config.rotation"),
    ("refine_rotation_rounds", 4, "refine_config.rotation_rounds"),
    ("refine_parts", None, "refine_config.parts"),
]
"""Override field, the value it is set to (``None``: the preset's boolean flipped) and where it lands."""


def landed(config: PipelineConfig, where: str) -> Any:
    value: Any = config
    for part in where.split("."):
        value = getattr(value, part)
    return value


@pytest.mark.parametrize("base", [PAPER, DEFAULT], ids=["paper", "default"])
@pytest.mark.parametrize(("name", "value", "where"), OVERRIDES, ids=[o[0] for o in OVERRIDES])
def test_each_override_lands_where_it_should_and_nowhere_else(
    base: PipelineConfig, name: str, value: Any, where: str
) -> None:
    value = (not landed(base, where)) if value is None else value
    got = Overrides(**{name: value}).apply(base)
    assert landed(got, where) == value
    if "." in where:  # a field of the refinement: the rest of the preset's refinement stays
        field = where.split(".")[1]
        assert got == dataclasses.replace(base, refine_config=dataclasses.replace(base.refine_config, **{field: value}))
        assert differences(base, got) == {"refine_config"}
    else:
        assert got == dataclasses.replace(base, **{where: value})
        assert differences(base, got) == {where}


def test_several_refinement_overrides_apply_together() -> None:
    got = Overrides(refine_rotation=False, refine_rotation_rounds=1, refine_parts=False, num_patches=32).apply(DEFAULT)
    assert got.refine_config == dataclasses.replace(
        DEFAULT.refine_config, rotation=False, rotation_rounds=1, parts=False
    )
    assert got.num_patches == 32
    assert got.refine  # the refinement itself stays on


@pytest.mark.parametrize(
    "fields",
    [
        {"num_patches": 0},
        {"num_patches": -1},
        {"max_patches_per_call": 0},
        {"max_instances": -1},
        {"detect_candidates": 0},
        {"detect_stride_px": 0},
    ],
)
def test_invalid_configs_raise_at_construction(fields: dict[str, int]) -> None:
    with pytest.raises(ValueError, match="invalid pipeline config"):
        PipelineConfig(**fields)


def test_invalid_overrides_raise_and_no_instances_is_valid() -> None:
    assert PipelineConfig(max_instances=0).max_instances == 0
    with pytest.raises(ValueError, match="invalid pipeline config"):
        Overrides(num_patches=0).apply(DEFAULT)
    with pytest.raises(ValueError, match="invalid refine config"):
        Overrides(refine_rotation_rounds=0).apply(PAPER)


def test_for_model_keeps_only_what_the_model_can_run() -> None:
    meta = linemod_meta()  # no calibrations, no mesh
    plain = DEFAULT.for_model(meta)
    assert (plain.rescale, plain.weighted_pnp, plain.refine) == (False, False, False)
    assert differences(DEFAULT, plain) == {"rescale", "weighted_pnp", "refine"}
    assert DEFAULT.for_model(meta.model_copy(update={"mesh_file": "m.ply"})).refine
    assert PAPER.for_model(meta.model_copy(update={"mesh_file": "m.ply"})) == PAPER


@pytest.fixture
def clean_env(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    for key in [k for k in os.environ if k.startswith("PATCHPOSE_")]:
        monkeypatch.delenv(key)
    return monkeypatch


def test_the_service_runs_the_default_preset_and_the_environment_picks_another(clean_env: pytest.MonkeyPatch) -> None:
    assert Settings().pipeline == "default"
    assert Settings().pipeline_config() == DEFAULT
    clean_env.setenv("PATCHPOSE_PIPELINE", "paper")
    assert Settings().pipeline_config() == PAPER
    clean_env.setenv("PATCHPOSE_DEFAULT_NUM_PATCHES", "32")
    assert Settings().pipeline_config() == dataclasses.replace(PAPER, num_patches=32)
