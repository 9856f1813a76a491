"""Keeping the process's memory bounded on glibc: few malloc arenas, and freed memory returned when idle.

Worker threads each get a malloc arena of their own by default, and memory freed after a burst stays in them.
:func:`limit_arenas` caps the arenas (``mallopt(M_ARENA_MAX)``, before the threads start); a
:class:`MemoryTrimmer` calls ``malloc_trim(0)`` in its own thread shortly after the process goes idle, so that
memory a burst took is given back. Where the C library has neither (not glibc), both say so in the log once and
do nothing else.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import threading
from typing import Any

log = logging.getLogger(__name__)

M_ARENA_MAX = -8
TRIM_DELAY_S = 0.5


def _libc() -> Any:
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name) if name else None


def limit_arenas(count: int) -> bool:
    """Cap glibc's malloc arenas at ``count``; False (logged) where the C library cannot."""
    libc = _libc()
    if libc is None or not hasattr(libc, "mallopt"):
        log.info("mallopt is not available: malloc arenas are not limited")
        return False
    return bool(libc.mallopt(M_ARENA_MAX, count))


class MemoryTrimmer:
    """Returns freed heap memory to the system (``malloc_trim``) :data:`TRIM_DELAY_S` after each :meth:`kick`."""

    def __init__(self, delay_s: float = TRIM_DELAY_S) -> None:
        self.delay_s = delay_s
        self.trims = 0
        libc = _libc()
        self._trim = getattr(libc, "malloc_trim", None) if libc is not None else None
        if self._trim is None:
            log.info("malloc_trim is not available: memory freed after a burst stays with the process")
        self._wake = threading.Event()
        self._stop = False
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self._trim is not None and self._thread is None:
            self._thread = threading.Thread(target=self._run, name="memory-trimmer", daemon=True)
            self._thread.start()

    def kick(self) -> None:
        """The process has gone idle: trim soon (once, however many kicks come first)."""
        self._wake.set()

    def close(self) -> None:
        self._stop = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def _run(self) -> None:
        while True:
            self._wake.wait()
            if self._stop:
                return
            self._wake.clear()
            if self._wake.wait(self.delay_s) and not self._stop:
                continue  # kicked again: wait for a quiet moment
            if self._stop:
                return
            assert self._trim is not None
            self._trim(0)
            self.trims += 1
