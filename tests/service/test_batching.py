"""service.batching: concurrent submissions share network calls and each gets its own rows back."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from numpy.typing import NDArray

from service.batching import BatchConfigError, BatcherClosedError, BatchingConfig, DynamicBatcher, QueueFullError

WAIT_S = 30.0


class Recorder:
    """A ``predict`` that records each call's batch size, can be held at a gate, and maps ``x -> 2 x + 1``."""

    def __init__(self, hold: bool = False) -> None:
        self.calls: list[int] = []
        self.gate = threading.Event()
        self.entered = threading.Event()
        if not hold:
            self.gate.set()

    def __call__(self, x: NDArray[np.float32]) -> NDArray[np.float32]:
        self.entered.set()
        assert self.gate.wait(WAIT_S)
        self.calls.append(len(x))
        return 2 * x + 1


def rows(start: int, n: int) -> NDArray[np.float32]:
    """``n`` distinguishable rows ``(n, 2, 3)``."""
    return np.arange(start, start + n * 6, dtype=np.float32).reshape(n, 2, 3)


def test_single_submission_round_trips() -> None:
    rec = Recorder()
    with DynamicBatcher(rec, BatchingConfig(max_batch_size=8, max_delay_ms=0)) as b:
        x = rows(0, 3)
        np.testing.assert_array_equal(b(x), 2 * x + 1)
    assert rec.calls == [3]


def test_queued_submissions_share_one_call_and_get_their_own_rows() -> None:
    rec = Recorder(hold=True)
    seen: list[tuple[int, int]] = []
    cfg = BatchingConfig(max_batch_size=64, max_delay_ms=0, max_queue_patches=1000)
    with DynamicBatcher(rec, cfg, on_batch=lambda r, q: seen.append((r, q))) as b:
        first = b.submit(rows(0, 1))
        assert rec.entered.wait(WAIT_S)  # the worker is inside predict with the first row
        inputs = [rows(100 * i, 1 + i % 4) for i in range(10)]
        futures = [b.submit(x) for x in inputs]
        assert b.queued_patches == sum(len(x) for x in inputs)
        rec.gate.set()
        for x, f in zip(inputs, futures, strict=True):
            np.testing.assert_array_equal(f.result(WAIT_S), 2 * x + 1)
        first.result(WAIT_S)
    assert rec.calls == [1, sum(len(x) for x in inputs)]
    assert seen == [(1, 1), (sum(len(x) for x in inputs), 10)]
    assert b.queued_patches == 0


def test_concurrent_threads_are_answered_correctly() -> None:
    rec = Recorder()
    cfg = BatchingConfig(max_batch_size=32, max_delay_ms=5, max_queue_patches=10_000)
    with DynamicBatcher(rec, cfg) as b, ThreadPoolExecutor(8) as pool:
        inputs = [rows(1000 * i, 1 + i % 7) for i in range(40)]
        outputs = list(pool.map(b, inputs))
    for x, y in zip(inputs, outputs, strict=True):
        np.testing.assert_array_equal(y, 2 * x + 1)
    assert sum(rec.calls) == sum(len(x) for x in inputs)
    assert max(rec.calls) <= 32


def test_large_submission_is_split_into_batches_and_reassembled() -> None:
    rec = Recorder()
    with DynamicBatcher(rec, BatchingConfig(max_batch_size=4, max_delay_ms=0, max_queue_patches=2)) as b:
        x = rows(0, 10)
        np.testing.assert_array_equal(b(x), 2 * x + 1)
    assert rec.calls == [4, 4, 2]


def test_batch_fires_when_full_before_the_delay() -> None:
    rec = Recorder(hold=True)
    cfg = BatchingConfig(max_batch_size=4, max_delay_ms=600_000, max_queue_patches=100)
    with DynamicBatcher(rec, cfg) as b:
        futures = [b.submit(rows(i, 1)) for i in range(4)]
        rec.gate.set()
        for i, f in enumerate(futures):
            np.testing.assert_array_equal(f.result(WAIT_S), 2 * rows(i, 1) + 1)
    assert rec.calls == [4]


def test_full_queue_raises_queue_full() -> None:
    rec = Recorder(hold=True)
    cfg = BatchingConfig(max_batch_size=2, max_delay_ms=0, max_queue_patches=3)
    with DynamicBatcher(rec, cfg, name="ape") as b:
        running = b.submit(rows(0, 2))
        assert rec.entered.wait(WAIT_S)
        queued = b.submit(rows(10, 3))
        with pytest.raises(QueueFullError, match="ape") as info:
            b.submit(rows(20, 1))
        assert (info.value.queued, info.value.requested, info.value.capacity) == (3, 1, 3)
        rec.gate.set()
        running.result(WAIT_S)
        np.testing.assert_array_equal(queued.result(WAIT_S), 2 * rows(10, 3) + 1)
        np.testing.assert_array_equal(b(rows(20, 1)), 2 * rows(20, 1) + 1)


def test_empty_queue_accepts_a_submission_larger_than_the_bound() -> None:
    with DynamicBatcher(Recorder(), BatchingConfig(max_batch_size=8, max_delay_ms=0, max_queue_patches=2)) as b:
        np.testing.assert_array_equal(b(rows(0, 5)), 2 * rows(0, 5) + 1)


def test_zero_rows_call_predict_directly() -> None:
    rec = Recorder()
    with DynamicBatcher(rec) as b:
        assert b(np.zeros((0, 2, 3), np.float32)).shape == (0, 2, 3)
    assert rec.calls == [0]


def test_predict_failure_reaches_every_caller_and_the_worker_survives() -> None:
    calls = []

    def flaky(x: NDArray[np.float32]) -> NDArray[np.float32]:
        calls.append(len(x))
        if len(calls) == 1:
            raise RuntimeError("boom")
        return x

    with DynamicBatcher(flaky, BatchingConfig(max_delay_ms=0)) as b:
        with pytest.raises(RuntimeError, match="boom"):
            b(rows(0, 2))
        np.testing.assert_array_equal(b(rows(5, 1)), rows(5, 1))


def test_wrong_row_count_from_predict_is_an_error() -> None:
    with (
        DynamicBatcher(lambda x: x[:1], BatchingConfig(max_delay_ms=0)) as b,
        pytest.raises(RuntimeError, match="rows"),
    ):
        b(rows(0, 3))


def test_failing_observer_does_not_stop_the_worker() -> None:
    def observer(r: int, q: int) -> None:
        raise ValueError("observer bug")

    with DynamicBatcher(Recorder(), BatchingConfig(max_delay_ms=0), on_batch=observer) as b:
        b(rows(0, 1))
        np.testing.assert_array_equal(b(rows(1, 1)), 2 * rows(1, 1) + 1)


def test_close_fails_queued_submissions_and_refuses_new_ones() -> None:
    rec = Recorder(hold=True)
    b = DynamicBatcher(rec, BatchingConfig(max_batch_size=1, max_delay_ms=0, max_queue_patches=10))
    running = b.submit(rows(0, 1))
    assert rec.entered.wait(WAIT_S)
    queued = b.submit(rows(1, 1))
    closer = threading.Thread(target=b.close)
    closer.start()
    with pytest.raises(BatcherClosedError):
        queued.result(WAIT_S)
    rec.gate.set()
    closer.join(WAIT_S)
    np.testing.assert_array_equal(running.result(WAIT_S), 2 * rows(0, 1) + 1)
    with pytest.raises(BatcherClosedError):
        b.submit(rows(2, 1))


@pytest.mark.parametrize("fields", [{"max_batch_size": 0}, {"max_queue_patches": 0}, {"max_delay_ms": -1.0}])
def test_invalid_config_is_rejected(fields: dict[str, float]) -> None:
    with pytest.raises(BatchConfigError):
        BatchingConfig(**fields)  # type: ignore[arg-type]
