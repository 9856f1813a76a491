"""``patchpose serve``: run the service with uvicorn (one process; scale out with replicas).

Command-line options override the ``PATCHPOSE_*`` environment (see :mod:`service.settings`).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import uvicorn

from service.app import create_app
from service.settings import Settings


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


def main(argv: list[str]) -> int:
    settings = settings_from_args(argv)
    logging.basicConfig(level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        timeout_graceful_shutdown=10,
    )
    return 0
