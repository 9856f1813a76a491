"""Stage timings (service/pipeline/timing.py): one timer, exclusive nested stages, nested recordings."""

from __future__ import annotations

import dataclasses
import time

import pytest

from service.pipeline.timing import STAGES, Timings, recording, stage

SLEEP_S = 0.1
TOLERANCE_MS = 80.0
"""Slack for a shared, loaded machine (a sleep lasts at least its time, sometimes longer); under ``SLEEP_S``, so a
stage that counted a nested one would fail."""


def test_the_stages_are_the_timings_fields_in_pipeline_order() -> None:
    assert STAGES == ("detect", "infer", "accumulate", "pnp", "refine")
    assert [f.name for f in dataclasses.fields(Timings)] == [f"{s}_ms" for s in STAGES]


def test_timings_add_accumulates_every_stage() -> None:
    total = Timings(detect_ms=1.0, infer_ms=2.0)
    total.add(Timings(detect_ms=0.5, infer_ms=1.0, accumulate_ms=3.0, pnp_ms=4.0, refine_ms=5.0))
    assert total == Timings(detect_ms=1.5, infer_ms=3.0, accumulate_ms=3.0, pnp_ms=4.0, refine_ms=5.0)


def test_outside_a_recording_a_stage_runs_its_block_and_records_nothing() -> None:
    ran = []
    with stage("infer"):
        ran.append(1)
        with stage("pnp"):
            ran.append(2)
    assert ran == [1, 2]
    with recording() as timings:
        pass
    with stage("detect"):  # after the recording has closed
        time.sleep(0.001)
    assert timings == Timings()


def test_nested_stages_are_exclusive_and_sum_to_the_wall_time() -> None:
    t0 = time.perf_counter()
    with recording() as timings:
        with stage("detect"):
            time.sleep(SLEEP_S)
            with stage("infer"):
                time.sleep(2 * SLEEP_S)
                with stage("accumulate"):
                    time.sleep(SLEEP_S)
            time.sleep(SLEEP_S)
        with stage("pnp"):
            time.sleep(SLEEP_S)
    wall_ms = (time.perf_counter() - t0) * 1e3
    ms = 1e3 * SLEEP_S
    # each stage's own time: at least its sleeps, and not its nested stages' (those would add 3 sleeps or more)
    assert 2 * ms <= timings.detect_ms < 2 * ms + TOLERANCE_MS
    assert 2 * ms <= timings.infer_ms < 2 * ms + TOLERANCE_MS
    assert ms <= timings.accumulate_ms < ms + TOLERANCE_MS
    assert ms <= timings.pnp_ms < ms + TOLERANCE_MS
    assert timings.refine_ms == 0.0
    total = timings.detect_ms + timings.infer_ms + timings.accumulate_ms + timings.pnp_ms
    assert total == pytest.approx(wall_ms, abs=2.0)  # each millisecond counts in exactly one stage


def test_a_stage_nested_in_itself_counts_once() -> None:
    t0 = time.perf_counter()
    with recording() as timings, stage("infer"):
        time.sleep(SLEEP_S)
        with stage("infer"):
            time.sleep(SLEEP_S)
    wall_ms = (time.perf_counter() - t0) * 1e3
    assert 2e3 * SLEEP_S <= timings.infer_ms <= wall_ms


def test_stages_add_up_over_a_call() -> None:
    with recording() as timings:
        for _ in range(3):
            with stage("pnp"):
                time.sleep(SLEEP_S / 2)
    assert 1.5e3 * SLEEP_S <= timings.pnp_ms < 1.5e3 * SLEEP_S + TOLERANCE_MS


def test_a_nested_recording_collects_separately() -> None:
    with recording() as outer:
        with stage("pnp"):
            time.sleep(SLEEP_S)
        with recording() as inner:
            with stage("pnp"):
                time.sleep(2 * SLEEP_S)
            with stage("refine"):
                time.sleep(SLEEP_S)
        with stage("refine"):
            time.sleep(SLEEP_S)
    ms = 1e3 * SLEEP_S
    assert ms <= outer.pnp_ms < ms + TOLERANCE_MS  # not the inner recording's
    assert ms <= outer.refine_ms < ms + TOLERANCE_MS
    assert 2 * ms <= inner.pnp_ms < 2 * ms + TOLERANCE_MS
    assert ms <= inner.refine_ms < ms + TOLERANCE_MS
    assert (inner.detect_ms, inner.infer_ms, inner.accumulate_ms) == (0.0, 0.0, 0.0)
    both = dataclasses.replace(outer)
    both.add(inner)
    assert both.pnp_ms == pytest.approx(outer.pnp_ms + inner.pnp_ms)


def test_a_recording_inside_an_open_stage_leaves_that_time_to_the_stage() -> None:
    with recording() as outer, stage("detect"), recording() as inner, stage("infer"):
        time.sleep(SLEEP_S)
    assert inner.infer_ms >= 1e3 * SLEEP_S
    assert outer.infer_ms == 0.0
    assert outer.detect_ms >= inner.infer_ms  # the outer recording sees its own open stage run on


def test_unknown_stage_names_raise_inside_and_outside_a_recording() -> None:
    with pytest.raises(ValueError, match=r"unknown stage 'decode'; known: \['detect', 'infer'"), stage("decode"):
        pass
    with recording() as timings:
        with pytest.raises(ValueError, match="unknown stage 'nope'"), stage("nope"):
            pass
        with stage("pnp"):  # the recording goes on
            pass
    assert timings.pnp_ms >= 0.0


def fail_after_a_sleep() -> None:
    with stage("refine"):
        time.sleep(SLEEP_S)
        raise RuntimeError("boom")


def test_a_failing_block_still_records_its_time() -> None:
    with recording() as timings, pytest.raises(RuntimeError, match="boom"):
        fail_after_a_sleep()
    assert timings.refine_ms >= 1e3 * SLEEP_S
