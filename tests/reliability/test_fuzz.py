"""Fuzzing a live server: schema-driven (schemathesis over its OpenAPI) and hand-made (hypothesis) requests plus
the fixed cases that answered 500 before; no 5xx, every request answered, the same pose afterwards."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from tests.service.conftest import png_bytes, synthetic_image

pytestmark = pytest.mark.slow
EXAMPLES = 300


def test_fuzzed_requests_never_break_the_service(rel: ModuleType, fixture_models: Path) -> None:
    fields = {"objects": "ape", "region": '{"x": 100, "y": 60, "w": 120, "h": 120}', "seed": "0", "num_patches": "32"}
    sample = png_bytes(np.pad(synthetic_image(), ((0, 240), (0, 320), (0, 0))))  # the models' 640 x 480 camera
    result = rel.scenario_fuzz(
        fixture_models, EXAMPLES, sample=sample, fields=fields, env={"PATCHPOSE_REFINE": "false"}
    )
    assert result["requests"] >= EXAMPLES
    assert result["problems"] == []
    assert result["server_errors"] == 0
    assert result["no_answer"] == 0  # no reset, no timeout
    assert result["by_status"].get("200", 0) > 10  # valid requests were among them, and answered
    assert result["ready_after"] == 200
    assert result["alive_after"]
    assert result["same_pose_after"]
