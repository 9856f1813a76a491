"""A request's deadline and cancellation, shared by the event loop that serves it and the threads computing it.

A :class:`Deadline` is made when a request arrives. The HTTP layer cancels it when the client hangs up
(:meth:`Deadline.cancel`); the engine's worker threads call :meth:`Deadline.check` between the pipeline's stages,
per region and before every network call (:func:`cancellable`), which raises :class:`DeadlineExceededError` once
the deadline has passed and the cancellation's error once cancelled. Work for a request that nobody will read
stops there, instead of running to the end.

:meth:`Deadline.bound` makes a deadline the current one of a thread (a context variable), which is how the
network calls of the estimators, which know nothing of requests, find it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import TypeVar

Clock = Callable[[], float]
T = TypeVar("T")
R = TypeVar("R")


class RequestCancelledError(RuntimeError):
    """The request's work was stopped before it finished; ``reason`` says why."""

    reason = "cancelled"


class DeadlineExceededError(RequestCancelledError):
    """The request's deadline passed before its work finished."""

    reason = "deadline"


class ClientGoneError(RequestCancelledError):
    """The client closed the connection before the answer was ready."""

    reason = "client_gone"


class ShutdownError(RequestCancelledError):
    """The process stops: its drain time is nearly up and the request is not done."""

    reason = "shutdown"


class Deadline:
    """The moment a request's work must be done by (``timeout_s`` from now; ``None``: never), and whether it was
    cancelled. Safe to check from any thread; cancelled from the event loop, where the callbacks added with
    :meth:`on_cancel` then run."""

    def __init__(self, timeout_s: float | None, clock: Clock = time.monotonic) -> None:
        if timeout_s is not None and not (timeout_s > 0 and math.isfinite(timeout_s)):
            raise ValueError(f"a timeout must be a positive number of seconds, got {timeout_s}")
        self.clock = clock
        self.timeout_s = timeout_s
        self.at = None if timeout_s is None else clock() + timeout_s
        self._cancelled: RequestCancelledError | None = None
        self._callbacks: list[Callable[[], None]] = []

    def remaining_s(self) -> float:
        """Seconds left (``inf`` without a deadline; 0 once passed)."""
        return math.inf if self.at is None else max(0.0, self.at - self.clock())

    @property
    def cancelled(self) -> RequestCancelledError | None:
        """The error the request was cancelled with, if it was."""
        return self._cancelled

    def cancel(self, error: RequestCancelledError, notify: bool = True) -> None:
        """Stop the request's work at its next :meth:`check` and, with ``notify`` (only on the event loop), run the
        callbacks; the first cancellation wins. A worker thread cancels without ``notify``: it stops its siblings,
        and its own failure reaches the event loop by itself."""
        if self._cancelled is None:
            self._cancelled = error
            if notify:
                for callback in self._callbacks:
                    callback()

    def on_cancel(self, callback: Callable[[], None]) -> Callable[[], None]:
        """Call ``callback`` when cancelled (at once if already); the returned function removes it."""
        if self._cancelled is not None:
            callback()
        self._callbacks.append(callback)
        return lambda: self._callbacks.remove(callback)

    def check(self) -> None:
        """Raise the cancellation's error, or :class:`DeadlineExceededError` once the deadline has passed."""
        if self._cancelled is not None:
            raise self._cancelled
        if self.at is not None and self.clock() >= self.at:
            raise DeadlineExceededError(f"the request's deadline of {self.timeout_s:g} s passed")

    @contextmanager
    def bound(self) -> Iterator[Deadline]:
        """Make this the current thread's deadline (:func:`check_current`) inside the block."""
        token = _current.set(self)
        try:
            yield self
        finally:
            _current.reset(token)


_current: ContextVar[Deadline | None] = ContextVar("patchpose_deadline", default=None)


def check_current() -> None:
    """:meth:`Deadline.check` of the current thread's deadline (:meth:`Deadline.bound`); nothing without one."""
    deadline = _current.get()
    if deadline is not None:
        deadline.check()


def cancellable(fn: Callable[[T], R]) -> Callable[[T], R]:
    """``fn`` that first checks the current deadline: a cancelled request makes no further call."""

    def call(x: T) -> R:
        check_current()
        return fn(x)

    return call
