"""The one progress display of ``patchpose fit``: the step, its progress and the fit's remaining time.

The fit's work is counted in estimated seconds (:mod:`training.budget`): each step carries its estimate;
a training phase advances by its per-iteration share after every iteration, other steps when they end.
The remaining time is the work left over the rate at which estimated seconds have been done so far, so it
follows this machine's actual speed.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping

from training.duration import format_duration


class FitProgress:
    """A one-line display on stderr over the steps ``estimates`` (step name -> estimated seconds)."""

    def __init__(self, estimates: Mapping[str, float], enabled: bool = True, min_interval_s: float = 1.0) -> None:
        self.estimates = dict(estimates)
        self.total = max(sum(self.estimates.values()), 1e-9)
        self.done_s = 0.0
        self.enabled = enabled
        self.min_interval_s = min_interval_s
        self.started = time.perf_counter()
        self.work_at_start = 0.0
        self.step = ""
        self.step_done = 0.0
        self.label = ""
        self.last_draw = 0.0

    def skip(self, step: str) -> None:
        """A step finished by an earlier run: its work counts as done, not in the rate."""
        self.done_s += self.estimates.get(step, 0.0)
        self.work_at_start = self.done_s

    def start(self, step: str, label: str) -> None:
        self.step, self.step_done, self.label = step, 0.0, label
        self.draw(force=True)

    def advance(self, fraction: float, label: str) -> None:
        """The current step is ``fraction`` (0-1) done."""
        est = self.estimates.get(self.step, 0.0)
        new = min(max(fraction, 0.0), 1.0) * est
        self.done_s += new - self.step_done
        self.step_done, self.label = new, label
        self.draw()

    def finish(self) -> None:
        self.advance(1.0, self.label)
        self.draw(force=True)

    def remaining_s(self) -> float | None:
        elapsed = time.perf_counter() - self.started
        work = self.done_s - self.work_at_start
        if work <= 0 or elapsed < 1.0:
            return None
        return (self.total - self.done_s) * elapsed / work

    def line(self) -> str:
        left = self.remaining_s()
        eta = "estimating" if left is None else f"~{format_duration(left)} left"
        elapsed = format_duration(time.perf_counter() - self.started)
        return f"fit {100 * self.done_s / self.total:3.0f}% | {self.label} | {elapsed} elapsed, {eta}"

    def draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not self.enabled or (not force and now - self.last_draw < self.min_interval_s):
            return
        self.last_draw = now
        end = "\r" if sys.stderr.isatty() else "\n"
        print(self.line().ljust(100) if end == "\r" else self.line(), end=end, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled and sys.stderr.isatty():
            print(file=sys.stderr)
