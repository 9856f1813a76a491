"""training.bench.roofline and .model_rate: what the rates are made of (no timing assertions)."""

from __future__ import annotations

import numpy as np
import pytest

from training.bench.model_rate import time_batch
from training.bench.roofline import numpy_in_subprocess, onnxruntime_matmul, onnxruntime_threads, thread_count


def test_a_single_threaded_session_adds_no_thread() -> None:
    assert thread_count() is not None
    assert onnxruntime_threads(1) == 1


def test_the_subprocess_reports_each_size_at_the_thread_count_it_was_given() -> None:
    rates = numpy_in_subprocess([32, 64], repeats=2, threads=1)
    assert [(r.library, r.n, r.threads, r.repeats) for r in rates] == [("numpy", 32, 1, 2), ("numpy", 64, 1, 2)]
    for r in rates:
        assert r.gflops == pytest.approx(2 * r.n**3 / (r.best_ms * 1e-3) / 1e9)


def test_onnxruntime_matmul_counts_two_n_cubed_flops() -> None:
    r = onnxruntime_matmul(48, repeats=2, intra_op_threads=1, threads=1)
    assert (r.library, r.n) == ("onnxruntime", 48)
    assert r.gflops == pytest.approx(2 * 48**3 / (r.best_ms * 1e-3) / 1e9)


def test_a_batch_rate_comes_from_its_rounds_and_the_flop_count() -> None:
    calls = []

    def predict(x: np.ndarray) -> None:
        calls.append(len(x))

    rate = time_batch(
        predict, np.zeros((16, 3, 4, 4), np.float32), rounds=3, round_s=0.0, flops_per_patch=1000, roofline_gflops=2.0
    )
    assert calls == [16] * (1 + 3 * rate.calls_per_round)
    assert (rate.batch, rate.rounds) == (16, 3)
    assert rate.best_ms <= rate.median_ms
    assert rate.patches_per_s == pytest.approx(16 / (rate.median_ms * 1e-3))
    assert rate.gflops == pytest.approx(rate.patches_per_s * 1000 / 1e9)
    assert rate.roofline_fraction == pytest.approx(rate.gflops / 2.0)
