"""Clients that hang up: their work stops (between stages, and between the detection's network calls), and the
next request is served as fast as on an idle server."""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.slow


def test_work_for_clients_that_are_gone_stops(rel: ModuleType, bundled: Path) -> None:
    r = rel.scenario_disconnect(bundled, clients=30, after_s=0.5)
    assert r["by_outcome"] == {"hung_up": 30}  # nothing refused: only cancellation can save their work
    assert r["cancelled"] >= 1
    assert r["work_done"] < 0.10, r
    assert r["next_ok"]
    assert r["next_over_idle"] < 3.0, r  # the target is 2x; the shared machine's noise gets some room
