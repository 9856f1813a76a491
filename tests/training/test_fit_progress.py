"""The fit's progress line: the share of the estimated work done and the time left at the rate seen so far."""

from __future__ import annotations

import pytest

import training.fit_progress as fp
from training.fit_progress import FitProgress


def test_progress_counts_estimated_work_and_extrapolates_the_rate(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = [100.0]
    monkeypatch.setattr(fp.time, "perf_counter", lambda: clock[0])
    p = FitProgress({"render": 10.0, "train": 80.0, "eval": 10.0}, enabled=False)
    p.skip("render")  # done by an earlier run: counted, but not in the rate
    assert p.remaining_s() is None
    p.start("train", "phase 1/1")
    clock[0] += 20.0
    p.advance(0.25, "phase 1/1: iteration 25/100")  # 20 of 80 estimated seconds in 20 s
    assert p.line().startswith("fit  30% | phase 1/1: iteration 25/100 | 20s elapsed")
    assert p.remaining_s() == pytest.approx(70.0)  # 70 estimated seconds left at 1 per second
    clock[0] += 60.0
    p.advance(0.5, "phase 1/1: iteration 50/100")  # slower than estimated: 40 estimated seconds in 80 s
    assert p.remaining_s() == pytest.approx(50.0 * 2.0)
    p.finish()
    assert p.done_s == pytest.approx(90.0)
