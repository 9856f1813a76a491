"""training.bench.latency: percentiles, the closed loop, the batch histogram, the cell summary."""

from __future__ import annotations

import asyncio
import json
import time

import pytest

from training.bench.latency import (
    STAGE_KEYS,
    Loop,
    Sample,
    Scenario,
    batch_totals,
    closed_loop,
    percentile,
    pose_form,
    retry_after,
    scenarios,
    summarize,
)


def test_percentiles_interpolate_linearly_between_ranks() -> None:
    values = [4.0, 1.0, 3.0, 2.0]
    assert percentile(values, 0) == 1.0
    assert percentile(values, 50) == 2.5
    assert percentile(values, 100) == 4.0
    assert percentile(values, 95) == pytest.approx(1.0 + 0.95 * 3.0)
    assert percentile([7.0], 99) == 7.0


def test_percentile_of_nothing_is_none_and_out_of_range_is_refused() -> None:
    assert percentile([], 50) is None
    with pytest.raises(ValueError, match="outside"):
        percentile([1.0], 101)


def test_the_closed_loop_starts_the_minimum_with_at_most_concurrency_in_flight() -> None:
    in_flight = peak = 0

    async def send() -> Sample:
        nonlocal in_flight, peak
        in_flight += 1
        peak = max(peak, in_flight)
        await asyncio.sleep(0.001)
        in_flight -= 1
        return Sample(1.0, 200, {})

    loop = asyncio.run(closed_loop(send, concurrency=3, duration_s=0.0, min_requests=7))
    assert len(loop.samples) == 7
    assert peak == 3
    assert loop.wall_s > 0


def test_the_closed_loop_runs_for_its_duration() -> None:
    async def send() -> Sample:
        await asyncio.sleep(0.01)
        return Sample(10.0, 200, {})

    loop = asyncio.run(closed_loop(send, concurrency=2, duration_s=0.1, min_requests=1))
    assert loop.wall_s >= 0.1
    assert len(loop.samples) > 2


def test_a_refused_request_makes_its_worker_wait_its_retry_after() -> None:
    sent: list[float] = []

    async def send() -> Sample:
        sent.append(time.perf_counter())
        return Sample(1.0, 503, {}, 0.05) if len(sent) == 1 else Sample(1.0, 200, {})

    loop = asyncio.run(closed_loop(send, concurrency=1, duration_s=0.0, min_requests=2))
    assert [s.status for s in loop.samples] == [503, 200]
    assert sent[1] - sent[0] >= 0.05


def test_retry_after_reads_the_delay_form_only() -> None:
    assert retry_after("2") == 2.0
    assert retry_after(None) is None
    assert retry_after("Wed, 21 Oct 2015 07:28:00 GMT") is None


def test_the_closed_loop_needs_a_client() -> None:
    async def send() -> Sample:
        return Sample(1.0, 200, {})

    with pytest.raises(ValueError, match="concurrency"):
        asyncio.run(closed_loop(send, concurrency=0, duration_s=0.0, min_requests=1))


METRICS = """\
# HELP patchpose_batch_patches patches per network call
# TYPE patchpose_batch_patches histogram
patchpose_batch_patches_bucket{le="1.0",model="box"} 0.0
patchpose_batch_patches_bucket{le="+Inf",model="box"} 3.0
patchpose_batch_patches_count{model="box"} 3.0
patchpose_batch_patches_sum{model="box"} 192.0
patchpose_batch_patches_bucket{le="+Inf",model="duck"} 1.0
patchpose_batch_patches_count{model="duck"} 1.0
patchpose_batch_patches_sum{model="duck"} 64.0
# HELP patchpose_batch_requests submissions merged into one network call
# TYPE patchpose_batch_requests histogram
patchpose_batch_requests_count{model="box"} 3.0
patchpose_batch_requests_sum{model="box"} 5.0
"""


def test_batch_totals_sum_the_patch_histogram_over_models() -> None:
    assert batch_totals(METRICS) == (256.0, 4.0)
    assert batch_totals("") == (0.0, 0.0)


def test_scenarios_cover_region_and_detection_for_one_and_all() -> None:
    found = scenarios("box", ["box", "can", "duck"])
    assert [(s.name, s.objects, s.region) for s in found] == [
        ("region, box", "box", True),
        ("region, all 3", None, True),
        ("detection, box", "box", False),
        ("detection, all 3", None, False),
    ]
    assert [s.name for s in scenarios("box", ["box"], detection=False)] == ["region, box"]


def test_the_form_names_the_objects_and_the_region_only_when_asked() -> None:
    region = {"x": 1, "y": 2, "w": 30, "h": 40}
    form = pose_form(Scenario("region, box", "box", True), region)
    assert form["objects"] == "box"
    assert json.loads(form["region"]) == region
    assert form["seed"] == "0"
    assert "objects" not in pose_form(Scenario("detection, all 2", None, False), region)
    assert "region" not in pose_form(Scenario("detection, all 2", None, False), region)


def timed(ms: float, ok: bool = True) -> Sample:
    return Sample(ms, 200, dict.fromkeys(STAGE_KEYS, ms / 2)) if ok else Sample(ms, 503, {}, 1.0)


def test_a_cell_leaves_errors_out_of_the_latencies_and_relates_throughput_to_the_model() -> None:
    loop = Loop([timed(10.0), timed(20.0), timed(30.0), timed(5.0, ok=False)], wall_s=2.0)
    cell = summarize(
        loop,
        pipeline="paper",
        scenario=Scenario("region, box", "box", True),
        transport="in-process",
        concurrency=4,
        batches_before=(100.0, 2.0),
        batches_after=(100.0 + 3 * 64, 4.0),
        model_patches_per_s=1280.0,
    )
    assert (cell.n, cell.errors, cell.error_statuses) == (3, 1, {"503": 1})
    assert cell.p50_ms == 20.0
    assert cell.mean_ms == 20.0
    assert cell.throughput_rps == 1.5
    assert cell.stages_ms["infer_ms"] == 10.0
    assert cell.patches_per_request == 64.0
    assert cell.mean_batch_patches == 96.0
    assert cell.model_bound_rps == 20.0
    assert cell.bound_fraction == pytest.approx(1.5 / 20.0)


def test_a_cell_without_answers_has_no_latency() -> None:
    cell = summarize(
        Loop([timed(1.0, ok=False)], wall_s=1.0),
        pipeline="default",
        scenario=Scenario("region, box", "box", True),
        transport="http",
        concurrency=1,
        batches_before=(0.0, 0.0),
        batches_after=(0.0, 0.0),
        model_patches_per_s=1000.0,
    )
    assert (cell.n, cell.p50_ms, cell.throughput_rps, cell.stages_ms) == (0, None, 0.0, {})
    assert cell.model_bound_rps is None
