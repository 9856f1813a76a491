"""Admission control: how much work one process computes at once, and who waits or is refused.

Every ``/pose`` and ``/detect`` request has an estimated cost (:mod:`service.cost`, in network patches). A request
is admitted while fewer than ``max_inflight_requests`` are computing and their costs sum to at most
``max_inflight_cost`` (a request costing more than that runs alone). The others wait, first come first served, in a
queue of at most ``max_queued_requests``. Waiting is only offered when the request can still be answered in time:
the process measures its throughput (cost completed per second while busy) and estimates, at arrival, how long
the request would wait for admission and when it would be done. A request is refused at once
(:class:`service.errors.OverloadedError`, 503 with ``Retry-After``) when the queue is full, when its estimated wait
exceeds ``max_queue_wait_s``, or when it would finish after its deadline; a queued request still waiting when only
the time to compute it is left of its deadline is refused then. Refusing at arrival keeps a shed request's answer
fast and an admitted request's latency bounded, whatever the offered load.

The same test runs twice: once when the request's headers arrive (:meth:`Admission.arrive`), before its body is
read, with the typical cost of recent requests and counting the requests whose bodies are still being read
(a burst is refused without reading its bodies), and again with the request's own cost once the body is parsed
(:meth:`Admission.admitted`).

All methods run on the event loop (no locks); the work itself runs in threads while a slot is held.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass, field

import anyio

from service.deadline import Deadline
from service.errors import OverloadedError

Clock = Callable[[], float]
ShedObserver = Callable[[str], None]
"""Called with the reason (``queue_full``, ``estimated_wait``, ``queue_timeout``) each time a request is refused."""
EPISODE_GAP_S = 1.0
"""Refusals further apart than this start a new episode of shedding (:meth:`Admission.shedding_for_s`)."""
MAX_RETRY_AFTER_S = 60


@dataclass(frozen=True)
class AdmissionConfig:
    """The knobs of :class:`Admission` (module docstring); ``window_s`` of busy time per throughput sample,
    ``smoothing`` the weight of a new sample."""

    max_inflight_requests: int = 8
    max_inflight_cost: int = 10_000
    max_queued_requests: int = 32
    max_queue_wait_s: float = 5.0
    initial_throughput: float = 2000.0
    retry_after_s: int = 1
    window_s: float = 2.0
    smoothing: float = 0.3

    def __post_init__(self) -> None:
        if min(self.max_inflight_requests, self.max_inflight_cost, self.retry_after_s) < 1:
            raise ValueError(f"invalid admission config {self}")
        if self.max_queued_requests < 0 or self.max_queue_wait_s < 0 or not self.initial_throughput > 0:
            raise ValueError(f"invalid admission config {self}")


@dataclass(eq=False)
class Arrival:
    """A request whose body is being read: it counts, with a provisional ``cost``, until it :meth:`leave` s (for a
    slot or an answer)."""

    admission: Admission
    cost: int
    active: bool = True

    def leave(self) -> None:
        if self.active:
            self.active = False
            self.admission.pending -= 1
            self.admission.pending_cost -= self.cost

    def __enter__(self) -> Arrival:
        return self

    def __exit__(self, *exc: object) -> None:
        self.leave()


@dataclass(eq=False)
class _Waiter:
    cost: int
    event: anyio.Event = field(default_factory=anyio.Event)
    admitted: bool = False


class Admission:
    """The admission of one process's requests (module docstring)."""

    def __init__(
        self, config: AdmissionConfig | None = None, clock: Clock = time.monotonic, on_shed: ShedObserver | None = None
    ) -> None:
        self.config = config or AdmissionConfig()
        self.clock = clock
        self.on_shed = on_shed
        self.inflight = 0
        self.inflight_cost = 0
        self.queued_cost = 0
        self.pending = 0
        self.pending_cost = 0
        self.typical_cost = 1
        self._costs_seen = False
        self._queue: deque[_Waiter] = deque()
        self.throughput = self.config.initial_throughput
        self.measured = False
        self._busy_s = 0.0
        self._units = 0
        self._last = clock()
        self._shedding_since: float | None = None
        self._last_shed = -math.inf

    @property
    def queued(self) -> int:
        """Requests waiting for admission."""
        return len(self._queue)

    def clamp(self, cost: int) -> int:
        """The cost a request holds while admitted: at least 1, at most ``max_inflight_cost``."""
        return min(max(int(cost), 1), self.config.max_inflight_cost)

    def estimated_wait_s(self, cost: int, ahead: int = 0) -> float:
        """Seconds a request of ``cost`` arriving now would wait: until the work ahead of it (and ``ahead`` more)
        leaves room."""
        excess = self.queued_cost + self.inflight_cost + ahead + self.clamp(cost) - self.config.max_inflight_cost
        return max(0, excess) / self.throughput

    def estimated_done_s(self, cost: int, ahead: int = 0) -> float:
        """Seconds until a request of ``cost`` arriving now would be done: all work ahead of it and its own."""
        return (self.queued_cost + self.inflight_cost + ahead + self.clamp(cost)) / self.throughput

    def arrive(self, deadline: Deadline) -> Arrival:
        """A request's headers arrived: refuse it now (:class:`service.errors.OverloadedError`) if one of the
        typical cost would be, counting the requests still reading their bodies; else count it among them."""
        cfg, cost = self.config, self.typical_cost
        if self._queue or self.pending or not self._fits(cost):
            free = max(0, cfg.max_inflight_requests - self.inflight)
            waiting = len(self._queue) + self.pending
            wait_s = self.estimated_wait_s(cost, self.pending_cost)
            if waiting >= cfg.max_queued_requests + free:
                raise self._shed("queue_full", f"{waiting} requests are waiting", wait_s)
            self._check_wait(cost, deadline, self.pending_cost)
        self.pending += 1
        self.pending_cost += cost
        return Arrival(self, cost)

    def shedding_for_s(self) -> float:
        """How long requests have been refused without a pause of ``EPISODE_GAP_S``; 0 when not refusing."""
        now = self.clock()
        if self._shedding_since is None or now - self._last_shed > EPISODE_GAP_S:
            return 0.0
        return now - self._shedding_since

    @asynccontextmanager
    async def admitted(self, cost: int, deadline: Deadline, arrival: Arrival | None = None) -> AsyncIterator[None]:
        """Hold a slot of ``cost`` for the block, waiting for one if the request may (module docstring); the
        request's ``arrival`` leaves first.

        Raises :class:`service.errors.OverloadedError` when the request is refused. The block's cost counts as
        completed work (the throughput) only when it exits without an exception; its time counts as busy either way.
        """
        if arrival is not None:
            arrival.leave()
        cost = self.clamp(cost)
        self._note_cost(cost)
        await self._acquire(cost, deadline)
        ok = False
        try:
            yield
            ok = True
        finally:
            self._release(cost, ok)

    async def _acquire(self, cost: int, deadline: Deadline) -> None:
        cfg = self.config
        if not self._queue and self._fits(cost):
            self._start(cost)
            return
        if len(self._queue) >= cfg.max_queued_requests:
            raise self._shed("queue_full", f"{len(self._queue)} requests are waiting", self.estimated_wait_s(cost))
        self._check_wait(cost, deadline)
        remaining = deadline.remaining_s()
        waiter = _Waiter(cost)
        self._queue.append(waiter)
        self.queued_cost += cost
        # give up once only the time to compute it at full load is left of its deadline
        patience = remaining - min(cost, cfg.max_inflight_cost) / self.throughput
        entered = False
        try:
            with anyio.move_on_after(max(0.0, patience)):
                await waiter.event.wait()
            entered = waiter.admitted
        finally:
            if not entered:
                self._abandon(waiter)
        if not entered:
            raise self._shed("queue_timeout", "it waited for admission until its deadline drew near", 0.0)

    def _check_wait(self, cost: int, deadline: Deadline, ahead: int = 0) -> None:
        wait_s, done_s = self.estimated_wait_s(cost, ahead), self.estimated_done_s(cost, ahead)
        if wait_s > self.config.max_queue_wait_s:
            raise self._shed("estimated_wait", f"the estimated wait is {wait_s:.1f} s", wait_s)
        if done_s > deadline.remaining_s():
            raise self._shed("estimated_wait", f"it would be done in {done_s:.1f} s, after its deadline", wait_s)

    def _note_cost(self, cost: int) -> None:
        """Follow the typical cost of a request (what :meth:`arrive` assumes)."""
        a = self.config.smoothing
        self.typical_cost = cost if not self._costs_seen else max(1, round((1 - a) * self.typical_cost + a * cost))
        self._costs_seen = True

    def _fits(self, cost: int) -> bool:
        cfg = self.config
        return self.inflight < cfg.max_inflight_requests and self.inflight_cost + cost <= cfg.max_inflight_cost

    def _account(self) -> None:
        """Add the time since the last change to the busy time, while anything is in flight."""
        now = self.clock()
        if self.inflight > 0:
            self._busy_s += now - self._last
        self._last = now

    def _start(self, cost: int) -> None:
        self._account()
        self.inflight += 1
        self.inflight_cost += cost

    def _release(self, cost: int, completed: bool | None) -> None:
        """Free a slot; ``completed`` credits its cost to the throughput (a failed or cancelled request's busy time
        counts without its cost: the estimate errs low, towards refusing)."""
        self._account()
        self.inflight -= 1
        self.inflight_cost -= cost
        if completed:
            self._units += cost
            self._sample()
        self._dispatch()

    def _sample(self) -> None:
        cfg = self.config
        if self._busy_s < cfg.window_s:
            return
        rate = self._units / self._busy_s
        self.throughput = rate if not self.measured else (1 - cfg.smoothing) * self.throughput + cfg.smoothing * rate
        self.measured = True
        self._busy_s, self._units = 0.0, 0

    def _dispatch(self) -> None:
        """Admit waiters from the head of the queue while they fit."""
        while self._queue and self._fits(self._queue[0].cost):
            waiter = self._queue.popleft()
            self.queued_cost -= waiter.cost
            self._start(waiter.cost)
            waiter.admitted = True
            waiter.event.set()

    def _abandon(self, waiter: _Waiter) -> None:
        """A waiter that gives up (timed out, or its request was cancelled): out of the queue, or its slot freed."""
        if waiter.admitted:
            self._release(waiter.cost, None)
            return
        self._queue.remove(waiter)
        self.queued_cost -= waiter.cost
        self._dispatch()

    def _shed(self, reason: str, why: str, wait_s: float) -> OverloadedError:
        now = self.clock()
        if self._shedding_since is None or now - self._last_shed > EPISODE_GAP_S:
            self._shedding_since = now
        self._last_shed = now
        if self.on_shed is not None:
            self.on_shed(reason)
        retry = min(MAX_RETRY_AFTER_S, max(self.config.retry_after_s, math.ceil(wait_s)))
        return OverloadedError(f"the service is overloaded: {why}", retry_after_s=retry, reason=reason)
