"""The model alone: one onnxruntime session (:class:`service.model.OnnxModel`, the service's session options)
fed random normal patches ``(batch, 3, P, P)`` float32, no batcher, no pipeline.

Per batch size, the number of calls in a round is chosen so that a round lasts about ``round_s`` (from one
untimed call); ``rounds`` rounds are timed and the median and fastest round give the ms per call. Patches/s and
GFLOP/s come from the median round (the fastest is kept as ``best_patches_per_s``); the roofline fraction
divides that GFLOP/s by the numpy matrix-multiply roofline (:mod:`.roofline`).
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from service.model import OnnxModel
from training.bench.flops import METHOD, flops_per_sample
from training.bench.results import BatchRate, ModelThroughput

BATCHES = (1, 4, 16, 64, 256)


def time_batch(
    predict: Callable[[np.ndarray], object],
    inputs: np.ndarray,
    rounds: int,
    round_s: float,
    flops_per_patch: int,
    roofline_gflops: float,
) -> BatchRate:
    """:class:`BatchRate` of ``predict`` on ``inputs`` (one batch) over ``rounds`` rounds of about ``round_s``."""
    batch = len(inputs)
    t0 = time.perf_counter()
    predict(inputs)
    first_s = max(time.perf_counter() - t0, 1e-6)
    calls = max(1, math.ceil(round_s / first_s))
    per_call: list[float] = []
    for _ in range(max(rounds, 1)):
        t0 = time.perf_counter()
        for _ in range(calls):
            predict(inputs)
        per_call.append((time.perf_counter() - t0) / calls)
    median_s, best_s = statistics.median(per_call), min(per_call)
    gflops = batch * flops_per_patch / median_s / 1e9
    return BatchRate(
        batch=batch,
        calls_per_round=calls,
        rounds=len(per_call),
        median_ms=median_s * 1e3,
        best_ms=best_s * 1e3,
        patches_per_s=batch / median_s,
        best_patches_per_s=batch / best_s,
        gflops=gflops,
        roofline_fraction=gflops / roofline_gflops,
    )


def measure(
    path: Path,
    roofline_gflops: float,
    threads: int,
    intra_op_threads: int | None = None,
    batches: Sequence[int] = BATCHES,
    rounds: int = 5,
    round_s: float = 0.25,
    progress: Callable[[str], None] = print,
) -> ModelThroughput:
    """The model at ``path`` alone at each of ``batches`` (module docstring); ``threads`` is onnxruntime's
    thread count as counted (:func:`training.bench.roofline.onnxruntime_threads`), recorded with it."""
    count = flops_per_sample(path)
    model = OnnxModel.load(path, intra_op_threads=intra_op_threads)
    p = model.meta.patch_size
    rng = np.random.default_rng(0)
    pool = rng.standard_normal((max(batches), 3, p, p), dtype=np.float32)
    model.warm_up(tuple(batches))
    rates = []
    for b in batches:
        rate = time_batch(model.predict, pool[:b], rounds, round_s, count.total, roofline_gflops)
        progress(
            f"  model {model.meta.name} batch {b:4d}: {rate.patches_per_s:8.0f} patches/s, {rate.gflops:6.1f} GFLOP/s "
            f"({rate.roofline_fraction:.2f} of the roofline)"
        )
        rates.append(rate)
    return ModelThroughput(
        name=model.meta.name,
        path=str(path),
        threads=threads,
        flops_per_patch=count.total,
        flops_by_op=count.by_op(),
        flop_method=METHOD,
        rates=rates,
    )
