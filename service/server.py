"""``patchpose serve``: run the service with uvicorn (one process; scale out with replicas).

Command-line options override the ``PATCHPOSE_*`` environment (see :mod:`service.settings`).

Shutdown drains: on the first SIGTERM (or SIGINT) the app answers new requests 503 ``shutting_down``
(:mod:`service.lifecycle`) and readiness 503, while the requests in flight finish. :data:`CANCEL_S` before
``drain_timeout_s`` is up, the requests still running are cancelled (answered 503 ``shutting_down`` once their
threads reach a check); once none is left, or :data:`CLOSE_S` before the time is up, uvicorn closes its
connections and the lifespan stops the models, and the process exits with status 0, within ``drain_timeout_s`` of
the signal. A second signal stops it at once.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import time
from pathlib import Path
from types import FrameType
from typing import Any

import uvicorn

from service.app import create_app
from service.lifecycle import Lifecycle
from service.memory import limit_arenas
from service.settings import Settings

log = logging.getLogger(__name__)
CANCEL_S = 3.0
"""Of the drain time, what is kept for the requests still running to stop once cancelled (at most a third)."""
CLOSE_S = 1.0
"""Of the drain time, what is kept for closing the connections, stopping the models and exiting (at most an
sixth)."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="patchpose serve", description=__doc__)
    parser.add_argument("--host", help="address to bind (env PATCHPOSE_HOST, default 127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (env PATCHPOSE_PORT, default 8000)")
    parser.add_argument("--models", type=Path, help="models directory (env PATCHPOSE_MODELS_DIR, default models)")
    parser.add_argument("--log-level", choices=["critical", "error", "warning", "info", "debug"])
    return parser


def settings_from_args(argv: list[str]) -> Settings:
    """The environment's settings with the command line's options on top."""
    args = build_parser().parse_args(argv)
    given: dict[str, Any] = {
        "host": args.host,
        "port": args.port,
        "models_dir": args.models,
        "log_level": args.log_level,
    }
    return Settings(**{k: v for k, v in given.items() if v is not None})


class DrainingServer(uvicorn.Server):
    """uvicorn's server, draining ``lifecycle``'s requests for up to ``drain_timeout_s`` after a signal (module
    docstring) instead of stopping at once and re-raising the signal."""

    def __init__(self, config: uvicorn.Config, lifecycle: Lifecycle, drain_timeout_s: float) -> None:
        super().__init__(config)
        self.lifecycle = lifecycle
        self.drain_timeout_s = drain_timeout_s
        self.drain_until: float | None = None
        self.cancelled = False

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        if self.drain_until is None:
            log.info("signal %d: draining (at most %.0f s)", sig, self.drain_timeout_s)
            self.drain_until = time.monotonic() + self.drain_timeout_s
            self.lifecycle.begin_drain()
            return
        log.warning("signal %d again: stopping now", sig)
        self.should_exit = True
        self.force_exit = sig == signal.SIGINT

    async def on_tick(self, counter: int) -> bool:
        if self.drain_until is not None and not self.should_exit:
            left = self.drain_until - time.monotonic()
            if not self.cancelled and left <= min(CANCEL_S, self.drain_timeout_s / 3):
                self.cancelled = True
                log.warning("drain time nearly up: cancelled %d request(s)", self.lifecycle.cancel_all())
            inflight = self.lifecycle.inflight
            if inflight == 0 or left <= min(CLOSE_S, self.drain_timeout_s / 6):
                log.info("drained (%d request(s) still in flight)", inflight)
                self.config.timeout_graceful_shutdown = 1 if inflight == 0 else 0
                self.should_exit = True
        return await super().on_tick(counter)


def main(argv: list[str]) -> int:
    settings = settings_from_args(argv)
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if settings.malloc_arena_max is not None:
        limit_arenas(settings.malloc_arena_max)
    app = create_app(settings)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        timeout_graceful_shutdown=max(1, math.ceil(settings.drain_timeout_s)),
    )
    DrainingServer(config, app.state.lifecycle, settings.drain_timeout_s).run()
    return 0
