"""Work for a request that stops when its client hangs up or its deadline is cancelled.

:func:`until_disconnect` runs the work of a request whose body has been read while a task listens for the
ASGI ``http.disconnect`` message. When the client goes, the request's :class:`service.deadline.Deadline` is
cancelled with :class:`service.deadline.ClientGoneError` (answered 499, which nobody reads). However the deadline
is cancelled (the client gone, the process shutting down), its worker threads stop at their next check, the wait
for admission or for the threads is cancelled, and the call raises the cancellation's error.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import TypeVar

import anyio
from fastapi import Request

from service.deadline import ClientGoneError, Deadline
from service.telemetry import Metrics

T = TypeVar("T")


async def until_disconnect(
    request: Request, deadline: Deadline, work: Callable[[], Awaitable[T]], metrics: Metrics
) -> T:
    """``await work()``, cancelled (and ``deadline`` cancelled) if the client disconnects first."""
    outcome: list[T] = []
    failure: list[Exception] = []
    async with anyio.create_task_group() as tg:

        async def watch() -> None:
            if (await request.receive())["type"] != "http.disconnect":
                return  # the body was read to its end: nothing but a disconnect can follow
            deadline.cancel(ClientGoneError("the client closed the connection"))
            metrics.cancelled.labels(reason="client_gone").inc()
            tg.cancel_scope.cancel()

        tg.start_soon(watch)
        forget = deadline.on_cancel(tg.cancel_scope.cancel)
        try:
            outcome.append(await work())
        except Exception as exc:  # re-raised below, outside the task group (which would wrap it in a group)
            failure.append(exc)
        finally:
            forget()
            tg.cancel_scope.cancel()
    if failure:
        raise failure[0]
    if not outcome:
        raise deadline.cancelled or ClientGoneError("the client closed the connection")
    return outcome[0]
