"""A dynamic batcher: patches submitted by concurrent threads share one network call.

In the spirit of Triton's dynamic batcher. Each :meth:`DynamicBatcher.submit` queues ``(n, ...)``
rows (split into chunks of at most ``max_batch_size``); one worker thread takes the oldest chunks,
as many as fit in ``max_batch_size`` rows, once the queue holds that many rows or the oldest chunk
has waited ``max_delay_ms``. It runs ``predict`` once on their concatenation and hands each caller
its own rows back, in order.

The queue is bounded in rows: a submission that would take it past ``max_queue_patches`` raises
:class:`QueueFullError` at once (callers answer 503 rather than letting latency grow without bound).
A submission to an *empty* queue is always accepted, so a request larger than the bound still runs
when the model is otherwise idle.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

log = logging.getLogger(__name__)

Predict = Callable[[NDArray[np.float32]], NDArray[np.float32]]
BatchObserver = Callable[[int, int], None]
"""Called after each network call with ``(rows, requests)`` in the batch."""


class QueueFullError(RuntimeError):
    """The batcher's queue cannot take a submission now; retry later."""

    def __init__(self, name: str, queued: int, requested: int, capacity: int) -> None:
        super().__init__(
            f"model {name!r} is overloaded: {queued} patches queued, {requested} more requested, capacity {capacity}"
        )
        self.name = name
        self.queued = queued
        self.requested = requested
        self.capacity = capacity


class BatchConfigError(ValueError):
    """Batching knobs out of range."""


class BatcherClosedError(RuntimeError):
    """The batcher was closed before (or while) a submission ran."""


@dataclass(frozen=True)
class BatchingConfig:
    """Batching knobs: rows per call, longest wait of the oldest row (ms), rows queued at most."""

    max_batch_size: int = 256
    max_delay_ms: float = 2.0
    max_queue_patches: int = 8192

    def __post_init__(self) -> None:
        if self.max_batch_size < 1 or self.max_queue_patches < 1 or self.max_delay_ms < 0:
            raise BatchConfigError(f"invalid batching config {self}")


@dataclass(eq=False)
class _Job:
    """One submission: its future, how many chunks are still out, the output being assembled."""

    rows: int
    chunks_left: int
    future: Future[NDArray[np.float32]] = field(default_factory=Future)
    out: NDArray[np.float32] | None = None


@dataclass(eq=False)
class _Chunk:
    job: _Job
    start: int
    x: NDArray[np.float32]
    enqueued_s: float


class DynamicBatcher:
    """Merge concurrent ``predict`` calls on ``(n, ...)`` float32 rows into batches of at most ``max_batch_size``."""

    def __init__(
        self,
        predict: Predict,
        config: BatchingConfig | None = None,
        name: str = "model",
        on_batch: BatchObserver | None = None,
    ) -> None:
        self.name = name
        self.config = config or BatchingConfig()
        self._predict = predict
        self._on_batch = on_batch
        self._queue: deque[_Chunk] = deque()
        self._queued = 0
        self._closed = False
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._run, name=f"batcher-{name}", daemon=True)
        self._thread.start()

    @property
    def queued_patches(self) -> int:
        """Rows waiting in the queue (not counting the batch being run)."""
        return self._queued

    def submit(self, x: NDArray[np.float32]) -> Future[NDArray[np.float32]]:
        """Queue rows ``x`` ``(n, ...)``; the future resolves to ``predict``'s output ``(n, ...)`` for them.

        Raises :class:`QueueFullError` when the queue is full and :class:`BatcherClosedError` after :meth:`close`.
        """
        n = len(x)
        if n == 0:
            done: Future[NDArray[np.float32]] = Future()
            done.set_result(self._predict(x))
            return done
        size = self.config.max_batch_size
        job = _Job(rows=n, chunks_left=-(-n // size))
        now = time.monotonic()
        with self._cond:
            if self._closed:
                raise BatcherClosedError(f"batcher {self.name!r} is closed")
            if self._queued and self._queued + n > self.config.max_queue_patches:
                raise QueueFullError(self.name, self._queued, n, self.config.max_queue_patches)
            for start in range(0, n, size):
                self._queue.append(_Chunk(job=job, start=start, x=x[start : start + size], enqueued_s=now))
            self._queued += n
            self._cond.notify()
        return job.future

    def __call__(self, x: NDArray[np.float32]) -> NDArray[np.float32]:
        """Blocking :meth:`submit`: the output rows for ``x``."""
        return self.submit(x).result()

    def close(self, timeout_s: float | None = 10.0) -> None:
        """Stop the worker after the batch it is running; queued submissions fail with BatcherClosedError."""
        with self._cond:
            self._closed = True
            pending = list(self._queue)
            self._queue.clear()
            self._queued = 0
            self._cond.notify_all()
        for chunk in pending:
            if not chunk.job.future.done():
                chunk.job.future.set_exception(BatcherClosedError(f"batcher {self.name!r} closed"))
        self._thread.join(timeout_s)

    def __enter__(self) -> DynamicBatcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _next_batch(self) -> list[_Chunk] | None:
        """Wait for a batch and take it off the queue; ``None`` once closed."""
        cfg = self.config
        with self._cond:
            while not self._queue and not self._closed:
                self._cond.wait()
            if self._closed:
                return None
            deadline = self._queue[0].enqueued_s + cfg.max_delay_ms / 1000.0
            while not self._closed and self._queued < cfg.max_batch_size:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            if self._closed:
                return None
            batch = [self._queue.popleft()]
            rows = len(batch[0].x)
            while self._queue and rows + len(self._queue[0].x) <= cfg.max_batch_size:
                chunk = self._queue.popleft()
                batch.append(chunk)
                rows += len(chunk.x)
            self._queued -= rows
            return batch

    def _run(self) -> None:
        while (batch := self._next_batch()) is not None:
            self._run_batch(batch)

    def _run_batch(self, batch: list[_Chunk]) -> None:
        try:
            x = batch[0].x if len(batch) == 1 else np.concatenate([c.x for c in batch])
            y = self._predict(x)
            if len(y) != len(x):
                raise RuntimeError(f"predict returned {len(y)} rows for {len(x)}")
        except Exception as exc:  # handed to every caller in the batch, whatever predict raised
            for chunk in batch:
                if not chunk.job.future.done():
                    chunk.job.future.set_exception(exc)
            return
        offset = 0
        for chunk in batch:
            job, n = chunk.job, len(chunk.x)
            if job.out is None:
                job.out = np.empty((job.rows, *y.shape[1:]), dtype=y.dtype)
            job.out[chunk.start : chunk.start + n] = y[offset : offset + n]
            offset += n
            job.chunks_left -= 1
            if job.chunks_left == 0 and not job.future.done():
                job.future.set_result(job.out)
        if self._on_batch is not None:
            try:
                self._on_batch(len(x), len({id(c.job) for c in batch}))
            except Exception:  # an observer's failure must not stop the worker
                log.exception("batch observer of %r failed", self.name)
