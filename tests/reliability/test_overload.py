"""Overload: twice the capacity of region requests, then a burst of 100 detection requests for all objects.

Admitted requests are answered correctly within their deadline, the rest refused 503 with Retry-After (the
server's decision within 100 ms for those refused at their headers), nothing else; liveness answers every probe;
the memory stays under the Deployment's limit and returns near idle after. Client-side times include the shared
machine's load, so they get generous bounds; the server's own (``Server-Timing``) get the targets'.
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.slow
SECONDS = 15.0


def test_overload_is_shed_and_health_answers(rel: ModuleType, bundled: Path) -> None:
    r = rel.scenario_overload(bundled, SECONDS)
    for phase in ("overload", "burst"):
        p = r[phase]
        assert p["other"] == 0, (phase, p["by_status"])  # no timeout, no reset, no other status
        assert p["answered"]["n"] >= 1, phase
        assert p["answered_wrong"] == 0, phase
        assert p["answered_late"] == 0, phase
        assert p["shed_without_retry_after"] == 0, phase
        if p["shed"]:
            # refused at its headers: at once; refused once its body was read (its cost known): after the upload
            assert p["shed_server_s"]["p50"] <= 0.1, (phase, p["shed_server_s"])
            assert p["shed_server_s"]["max"] <= 0.5, (phase, p["shed_server_s"])
            assert p["shed"]["p50"] <= 1.0, (phase, p["shed"])
    assert r["burst"]["shed"]["n"] >= 50  # 100 requests at once: most of them past the capacity
    live = r["liveness"]
    assert live["probes"] >= SECONDS
    assert live["failed"] == 0
    assert live["server_s"]["max"] <= 0.1
    assert live["latency_s"]["max"] <= 1.0
    mem = r["memory_mb"]
    assert mem["peak"] < mem["limit"]
    assert mem["after"] <= 1.2 * mem["idle"]
    assert r["after"]["correct"]
