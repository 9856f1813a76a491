"""Access control as an ASGI middleware: API keys and a per-client rate limit, on everything but the probes.

* API keys (``PATCHPOSE_API_KEYS``): when any is configured, a request needs ``Authorization: Bearer <key>`` with
  one of them, else 401 with ``WWW-Authenticate``. The token's SHA-256 is compared with every key's in constant
  time (:func:`hmac.compare_digest`, all keys compared), so neither a key's length nor its prefix leaks by timing.
* Rate limit (``PATCHPOSE_RATE_LIMIT_PER_S``, ``PATCHPOSE_RATE_LIMIT_BURST``): a token bucket per client, the API
  key when keys are configured, else the peer address (what the socket says; forwarded headers are not trusted).
  A request finding its bucket empty is answered 429 with ``Retry-After``. At most :data:`MAX_CLIENTS` buckets are
  kept (the least recently used dropped first), so the table's memory is bounded.

The probes, ``/health/*``, need neither (a kubelet's probe carries no key); everything else does, ``/metrics``,
``/docs`` and ``/openapi.json`` included (a Prometheus scrape sends the key as its bearer token).
"""

from __future__ import annotations

import hashlib
import hmac
import math
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Receive, Scope, Send

from service.errors import RateLimitedError, UnauthorizedError, send_error

PUBLIC_PREFIX = "/health/"
MAX_CLIENTS = 10_000
Clock = Callable[[], float]


def digest(token: str) -> bytes:
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).digest()


class ApiKeys:
    """The configured keys, kept as digests; no keys: every request is allowed."""

    def __init__(self, keys: Iterable[str]) -> None:
        self._digests = [digest(k) for k in keys]

    @property
    def enabled(self) -> bool:
        return bool(self._digests)

    def match(self, authorization: str | None) -> bytes | None:
        """The digest of the bearer token in ``authorization`` when it is one of the keys, else ``None``."""
        scheme, _, token = (authorization or "").partition(" ")
        given = digest(token.strip())
        ok = False
        for known in self._digests:
            ok |= hmac.compare_digest(given, known)
        return given if ok and scheme.lower() == "bearer" else None


class RateLimiter:
    """A token bucket of ``burst`` requests refilled at ``rate_per_s`` per client key."""

    def __init__(self, rate_per_s: float, burst: int, clock: Clock = time.monotonic) -> None:
        self.rate = rate_per_s
        self.burst = float(burst)
        self.clock = clock
        self._buckets: OrderedDict[str, tuple[float, float]] = OrderedDict()

    def take(self, client: str) -> float:
        """Take one request from ``client``'s bucket: 0 when allowed, else the seconds until one is."""
        now = self.clock()
        tokens, last = self._buckets.pop(client, (self.burst, now))
        tokens = min(self.burst, tokens + (now - last) * self.rate)
        wait = 0.0
        if tokens >= 1.0:
            tokens -= 1.0
        else:
            wait = (1.0 - tokens) / self.rate
        self._buckets[client] = (tokens, now)
        while len(self._buckets) > MAX_CLIENTS:
            self._buckets.popitem(last=False)
        return wait


class SecurityMiddleware:
    """ASGI middleware checking the API key, then the rate limit (module docstring)."""

    def __init__(self, app: ASGIApp, keys: ApiKeys, limiter: RateLimiter | None = None) -> None:
        self.app = app
        self.keys = keys
        self.limiter = limiter

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("path", "").startswith(PUBLIC_PREFIX):
            await self.app(scope, receive, send)
            return
        client = f"addr:{(scope.get('client') or ('?', 0))[0]}"
        if self.keys.enabled:
            matched = self.keys.match(Headers(scope=scope).get("authorization"))
            if matched is None:
                error = UnauthorizedError("a valid API key is required: Authorization: Bearer <key>")
                await send_error(scope, receive, send, error)
                return
            client = f"key:{matched.hex()[:16]}"
        if self.limiter is not None:
            wait = self.limiter.take(client)
            if wait > 0:
                limited = RateLimitedError("too many requests from this client", retry_after_s=max(1, math.ceil(wait)))
                await send_error(scope, receive, send, limited)
                return
        await self.app(scope, receive, send)
