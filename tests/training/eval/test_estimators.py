"""Loading the estimators under evaluation (:mod:`training.eval.estimators`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.onnx_fixture import build_fixture_model, fixture_metadata
from tests.training.eval.tiny_bop import oracle_model, quiet
from training.bop import BopDataset
from training.eval.config import EvalConfig
from training.eval.errors import EvaluationError
from training.eval.estimators import load_models
from training.eval.run import evaluate_models


def test_unknown_object_or_model_name_is_an_error(dataset: BopDataset, tmp_path: Path) -> None:
    with pytest.raises(EvaluationError, match="not in the dataset"):
        evaluate_models(dataset, [oracle_model(dataset, meta=fixture_metadata(obj_id=7))], quiet())
    build_fixture_model(tmp_path / "models")
    with pytest.raises(EvaluationError, match="no model named"):
        load_models(tmp_path / "models", ["nope"], EvalConfig().pipeline)
    with pytest.raises(EvaluationError, match="no models found"):
        load_models(tmp_path / "empty", [], EvalConfig().pipeline)
