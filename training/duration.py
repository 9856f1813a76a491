"""Wall-time durations as people write them: ``"2h"``, ``"30m"``, ``"1h30m"``, ``"90s"``, or ``"full"``."""

from __future__ import annotations

import re

FULL = "full"
_PART = re.compile(r"(\d+(?:\.\d+)?)([hms])")
_UNIT_S = {"h": 3600.0, "m": 60.0, "s": 1.0}


class DurationError(ValueError):
    """A duration that is neither ``full`` nor a sum of ``<number>h``, ``<number>m``, ``<number>s``."""


def parse_duration(text: str) -> float | None:
    """Seconds of ``text`` (``None`` for ``"full"``: no limit); :class:`DurationError` otherwise."""
    t = text.strip().lower().replace(" ", "")
    if t == FULL:
        return None
    parts = _PART.findall(t)
    if not parts or "".join(n + u for n, u in parts) != t:
        raise DurationError(f"expected a duration such as 2h, 30m, 1h30m, 90s or 'full', got {text!r}")
    seconds = sum(float(n) * _UNIT_S[u] for n, u in parts)
    if seconds <= 0:
        raise DurationError(f"expected a positive duration, got {text!r}")
    return seconds


def format_duration(seconds: float) -> str:
    """``seconds`` rounded for people: ``"1h05m"``, ``"12m30s"``, ``"45s"``."""
    s = max(0, round(seconds))
    h, rest = divmod(s, 3600)
    m, sec = divmod(rest, 60)
    if h:
        return f"{h}h{m:02d}m"
    if m:
        return f"{m}m{sec:02d}s"
    return f"{sec}s"
