"""The requests in flight and the drain: what graceful shutdown needs to know, as an ASGI middleware.

:class:`LifecycleMiddleware` counts the requests in flight (all but the probes and ``/metrics``, :func:`exempt`),
kicks the memory trimmer (:mod:`service.memory`) each time the count returns to zero, and once
:meth:`Lifecycle.begin_drain` was called (on SIGTERM, :mod:`service.server`) answers every new request 503
``shutting_down`` with ``Retry-After`` and ``Connection: close`` while the requests in flight finish. The probes and
the metrics are always served: liveness stays 200, readiness turns 503 (:mod:`service.routes.health`).

The routes register each request's deadline (:meth:`Lifecycle.tracking`), so that when the drain time is nearly up
:meth:`Lifecycle.cancel_all` can stop what is still running: those requests are answered 503 ``shutting_down``
rather than cut.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from starlette.types import ASGIApp, Receive, Scope, Send

from service.deadline import Deadline, ShutdownError
from service.errors import ShuttingDownError, send_error
from service.memory import MemoryTrimmer

EXEMPT_PREFIXES = ("/health/",)
EXEMPT_PATHS = ("/metrics",)


def exempt(path: str) -> bool:
    """Whether ``path`` is a probe or the metrics: never counted, drained, authenticated or rate limited."""
    return path.startswith(EXEMPT_PREFIXES) or path in EXEMPT_PATHS


@dataclass
class Lifecycle:
    """The app's requests in flight and whether it is draining; ``trimmer`` runs after each burst."""

    trimmer: MemoryTrimmer | None = None
    retry_after_s: int = 1
    inflight: int = 0
    draining_since: float | None = None
    served: int = 0
    _deadlines: weakref.WeakSet[Deadline] = field(default_factory=weakref.WeakSet)

    @property
    def draining(self) -> bool:
        return self.draining_since is not None

    def begin_drain(self) -> None:
        """Refuse new requests from now on (the probes and metrics excepted)."""
        if self.draining_since is None:
            self.draining_since = time.monotonic()

    @contextmanager
    def tracking(self, deadline: Deadline) -> Iterator[Deadline]:
        """Count ``deadline`` among the running requests' for the block (:meth:`cancel_all`)."""
        self._deadlines.add(deadline)
        try:
            yield deadline
        finally:
            self._deadlines.discard(deadline)

    def cancel_all(self) -> int:
        """Cancel every running request's deadline with :class:`service.deadline.ShutdownError`; how many."""
        running = list(self._deadlines)
        for deadline in running:
            deadline.cancel(ShutdownError("the service is shutting down"))
        return len(running)


class LifecycleMiddleware:
    """ASGI middleware of a :class:`Lifecycle` (module docstring)."""

    def __init__(self, app: ASGIApp, lifecycle: Lifecycle) -> None:
        self.app = app
        self.lifecycle = lifecycle

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or exempt(scope.get("path", "")):
            await self.app(scope, receive, send)
            return
        life = self.lifecycle
        if life.draining:
            error = ShuttingDownError("the service is shutting down", retry_after_s=life.retry_after_s)
            await send_error(scope, receive, send, error)
            return
        life.inflight += 1
        try:
            await self.app(scope, receive, send)
        finally:
            life.inflight -= 1
            life.served += 1
            if life.inflight == 0 and life.trimmer is not None:
                life.trimmer.kick()
