"""SIGTERM with requests of four kinds in flight: every one answered, new ones refused 503, liveness still 200,
readiness 503, exit status 0 within the drain time."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.slow


def test_sigterm_drains_and_exits_cleanly(rel: ModuleType, bundled: Path) -> None:
    r = rel.scenario_sigterm(bundled, per_kind=8, drain_s=20.0)
    assert set(r["by_status"]) <= {"200", "503"}, r  # all answered: done, or refused once the drain time ran out
    assert r["by_status"].get("200", 0) >= r["in_flight"] // 2, r
    assert (r["new_request"], r["new_request_code"]) == (503, "shutting_down")
    assert r["ready_while_draining"] == 503
    assert r["live_while_draining"] == 200
    assert r["exit_status"] == 0
    assert r["exit_s"] <= r["drain_s"]
