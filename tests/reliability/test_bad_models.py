"""A corrupt model and a missing mesh on a live server: the other models serve, readiness names the broken ones
without a path, the log has the paths."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.slow


def test_broken_models_are_isolated(rel: ModuleType, fixture_models: Path) -> None:
    r = rel.scenario_bad_models(fixture_models, corrupt="can", meshless="ape")
    assert r["ready"] == 200  # the scenario asks readiness for one model, not all
    assert r["failed"] == ["ape", "can"]
    assert r["served"] == {"cat": 200}
    assert r["broken_request"] == (503, "model_unavailable")
    assert not r["paths_in_answers"]
    assert r["paths_in_log"]
