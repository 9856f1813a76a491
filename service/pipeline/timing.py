"""Stage timings: one context manager, :func:`stage`, records where a call's time goes.

:func:`recording` opens a :class:`Timings` for the current thread's context; inside it every
``with stage(name):`` block adds its wall time to ``Timings.<name>_ms``, less the time of the stages nested
in it (each millisecond counts in exactly one stage). Outside :func:`recording` a stage records nothing, so
the stages' code never needs to know whether anyone is timing it. Recordings nest: an inner
:func:`recording` collects its own :class:`Timings` (which the caller may :meth:`Timings.add` to its own).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass, field, fields

STAGES = ("detect", "infer", "accumulate", "pnp", "refine")
"""The stages, in pipeline order: detection (without its network calls), patch cutting and the network calls
(the frame's undistortion and resampling into the model's camera and the rescaled pass's zoom included), heatmap
aggregation and peaks, PnP, silhouette refinement."""


@dataclass
class Timings:
    """Milliseconds per stage (:data:`STAGES`), accumulated over a call."""

    detect_ms: float = 0.0
    infer_ms: float = 0.0
    accumulate_ms: float = 0.0
    pnp_ms: float = 0.0
    refine_ms: float = 0.0

    def add(self, other: Timings) -> None:
        """Accumulate ``other``'s stage times into these (one call made of several)."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


@dataclass
class _Recorder:
    timings: Timings
    nested_s: list[float] = field(default_factory=list)
    """Per open stage, the time of the stages nested in it so far."""


_current: ContextVar[_Recorder | None] = ContextVar("patchpose_timings", default=None)


@contextmanager
def recording() -> Iterator[Timings]:
    """The :class:`Timings` that the stages run inside this block fill."""
    timings = Timings()
    token = _current.set(_Recorder(timings))
    try:
        yield timings
    finally:
        _current.reset(token)


@contextmanager
def stage(name: str) -> Iterator[None]:
    """Add this block's time, less its nested stages', to ``<name>_ms`` of the current recording (if any)."""
    if name not in STAGES:
        raise ValueError(f"unknown stage {name!r}; known: {list(STAGES)}")
    rec = _current.get()
    if rec is None:
        yield
        return
    start = time.perf_counter()
    rec.nested_s.append(0.0)
    try:
        yield
    finally:
        elapsed = time.perf_counter() - start
        own = elapsed - rec.nested_s.pop()
        attr = f"{name}_ms"
        setattr(rec.timings, attr, getattr(rec.timings, attr) + own * 1e3)
        if rec.nested_s:
            rec.nested_s[-1] += elapsed
