"""service.settings: PATCHPOSE_* environment variables, defaults, consistency, the pipeline they configure."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from pydantic import ValidationError

from service.batching import BatchingConfig
from service.decode import ImageLimits
from service.pipeline.config import DEFAULT, PAPER
from service.settings import Settings


def test_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in ("PATCHPOSE_MODELS_DIR", "PATCHPOSE_PORT", "PATCHPOSE_HOST"):
        monkeypatch.delenv(key, raising=False)
    s = Settings()
    assert (s.models_dir, s.host, s.port, s.default_num_patches) == (Path("models"), "127.0.0.1", 8000, None)
    assert s.pipeline_config().num_patches == 64  # None: the preset's


def test_environment_with_prefix(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("PATCHPOSE_MODELS_DIR", str(tmp_path))
    monkeypatch.setenv("PATCHPOSE_PORT", "9123")
    monkeypatch.setenv("PATCHPOSE_MAX_BATCH_SIZE", "32")
    monkeypatch.setenv("PATCHPOSE_MAX_DELAY_MS", "7.5")
    monkeypatch.setenv("PATCHPOSE_WARMUP_BATCH_SIZES", "[1, 8]")
    monkeypatch.setenv("PATCHPOSE_INTRA_OP_THREADS", "2")
    s = Settings()
    assert (s.models_dir, s.port, s.warmup_batch_sizes, s.intra_op_threads) == (tmp_path, 9123, (1, 8), 2)
    assert s.batching() == BatchingConfig(max_batch_size=32, max_delay_ms=7.5, max_queue_patches=s.max_queue_patches)
    assert Settings(port=1).port == 1  # explicit arguments win over the environment


def test_detect_candidates_default_to_three_and_come_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PATCHPOSE_DETECT_CANDIDATES", raising=False)
    monkeypatch.delenv("PATCHPOSE_PIPELINE", raising=False)
    assert Settings().detect_candidates is None
    assert Settings().pipeline_config().detect_candidates == 3
    monkeypatch.setenv("PATCHPOSE_DETECT_CANDIDATES", "1")
    assert Settings().detect_candidates == 1
    assert Settings().pipeline_config().detect_candidates == 1
    with pytest.raises(ValidationError):
        Settings(detect_candidates=0)


def test_the_detection_pyramid_comes_from_the_environment_and_is_validated(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PATCHPOSE_PIPELINE", raising=False)
    monkeypatch.setenv("PATCHPOSE_DETECT_SCALES", "1, 0.5,2")
    assert Settings().pipeline_config().detect_scales == (1.0, 0.5, 2.0)
    for bad in ("1,0", "1,1", "1,-0.5", "", "1,x"):
        monkeypatch.setenv("PATCHPOSE_DETECT_SCALES", bad)
        with pytest.raises(ValidationError):
            Settings()


def test_refinement_is_on_by_default_and_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PATCHPOSE_PIPELINE", raising=False)
    monkeypatch.delenv("PATCHPOSE_REFINE", raising=False)
    assert Settings().refine is None
    assert Settings().pipeline_config().refine is True
    monkeypatch.setenv("PATCHPOSE_REFINE", "false")
    assert Settings().refine is False
    assert Settings().pipeline_config().refine is False
    monkeypatch.delenv("PATCHPOSE_REFINE_ROTATION", raising=False)
    assert Settings().refine_rotation is None
    assert Settings().pipeline_config().refine_config.rotation is True
    monkeypatch.setenv("PATCHPOSE_REFINE_ROTATION", "false")
    assert Settings().refine_rotation is False
    assert Settings().pipeline_config().refine_config.rotation is False
    monkeypatch.delenv("PATCHPOSE_REFINE_ROTATION_ROUNDS", raising=False)
    assert Settings().refine_rotation_rounds is None
    assert Settings().pipeline_config().refine_config.rotation_rounds == 2
    monkeypatch.setenv("PATCHPOSE_REFINE_ROTATION_ROUNDS", "1")
    assert Settings().refine_rotation_rounds == 1
    assert Settings().pipeline_config().refine_config.rotation_rounds == 1
    with pytest.raises(ValidationError):
        Settings(refine_rotation_rounds=0)
    monkeypatch.delenv("PATCHPOSE_REFINE_PARTS", raising=False)
    assert Settings().refine_parts is None
    assert Settings().pipeline_config().refine_config.parts is True
    monkeypatch.setenv("PATCHPOSE_REFINE_PARTS", "false")
    assert Settings().refine_parts is False
    assert Settings().pipeline_config().refine_config.parts is False


def test_the_pipeline_preset_comes_from_the_environment_and_must_be_known(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in [k for k in os.environ if k.startswith("PATCHPOSE_")]:
        monkeypatch.delenv(key)
    assert Settings().pipeline == "default"
    assert Settings().pipeline_config() == DEFAULT
    monkeypatch.setenv("PATCHPOSE_PIPELINE", "paper")
    assert Settings().pipeline_config() == PAPER
    with pytest.raises(ValidationError, match="unknown pipeline preset 'mode'"):
        Settings(pipeline="mode")


def test_the_aggregation_is_no_setting(monkeypatch: pytest.MonkeyPatch) -> None:
    """The service runs the mean (service.heatmaps.MEAN); other rules are research's, never served."""
    assert "aggregation" not in Settings.model_fields
    monkeypatch.setenv("PATCHPOSE_AGGREGATION", "median")
    assert not hasattr(Settings(), "aggregation")


def test_image_limits() -> None:
    assert Settings(max_image_bytes=10, max_image_pixels=20).image_limits() == ImageLimits(10, 20)


@pytest.mark.parametrize(
    "fields",
    [
        {"port": 70000},
        {"max_batch_size": 0},
        {"default_num_patches": 100, "max_num_patches": 50},
        {"default_max_instances": 20, "max_instances_limit": 16},
        {"default_num_patches": 0},
        {"detect_candidates": 0},
        {"intra_op_threads": 0},
    ],
)
def test_invalid_settings(fields: dict[str, int]) -> None:
    with pytest.raises(ValidationError):
        Settings(**fields)  # type: ignore[arg-type]
