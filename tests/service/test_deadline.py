"""service.deadline: a request's deadline and cancellation, seen from the threads that compute it."""

from __future__ import annotations

import threading

import pytest

from service.deadline import (
    ClientGoneError,
    Deadline,
    DeadlineExceededError,
    ShutdownError,
    cancellable,
    check_current,
)


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_deadline_passes() -> None:
    clock = Clock()
    d = Deadline(2.0, clock)
    d.check()
    assert d.remaining_s() == 2.0
    clock.now = 1.5
    assert d.remaining_s() == pytest.approx(0.5)
    clock.now = 2.0
    with pytest.raises(DeadlineExceededError, match="deadline of 2 s passed"):
        d.check()
    assert d.remaining_s() == 0.0
    assert Deadline(None).remaining_s() == float("inf")


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_timeout_is_a_positive_finite_number(bad: float) -> None:
    with pytest.raises(ValueError, match="positive number of seconds"):
        Deadline(bad)


def test_the_first_cancellation_wins_and_runs_the_callbacks_once() -> None:
    d = Deadline(None)
    calls: list[str] = []
    forget = d.on_cancel(lambda: calls.append("a"))
    d.on_cancel(lambda: calls.append("b"))
    forget()
    gone = ClientGoneError("gone")
    d.cancel(gone)
    d.cancel(ShutdownError("late"))
    assert d.cancelled is gone
    assert calls == ["b"]
    with pytest.raises(ClientGoneError):
        d.check()
    d.on_cancel(lambda: calls.append("c"))  # already cancelled: called at once
    assert calls == ["b", "c"]


def test_the_current_deadline_is_the_threads_own() -> None:
    d = Deadline(None)
    d.cancel(ShutdownError("stop"))
    calls: list[int] = []
    predict = cancellable(lambda x: calls.append(x) or x)
    assert predict(1) == 1  # no current deadline here
    seen: list[BaseException] = []

    def worker() -> None:
        with d.bound():
            try:
                predict(2)
            except ShutdownError as exc:
                seen.append(exc)
        check_current()  # unbound again

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert calls == [1]
    assert len(seen) == 1
