"""``/pose`` under load: a closed loop of concurrent clients, and what one cell of the loop measured.

A cell is one pipeline, scenario (a region given or detection; one object or all), transport and concurrency
``c``: ``c`` workers each send a request, wait for its answer and send the next, for as long as fewer than
``min_requests`` requests have been started or ``duration_s`` has not yet passed since the cell began
(:func:`closed_loop`); requests started before that end are all awaited. Latency is measured at the client
from sending the request to having read the whole answer; the throughput is the successful requests over the
time from the first send to the last answer. Answers other than 200 count as errors (by status) and are left out
of the latency figures; after one with a ``Retry-After`` header (a 503 of the service's admission control) that
worker waits as long before its next request, as the SDK's client does. Per-stage times are the mean of the
answers' ``timings_ms``.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass

import httpx
import numpy as np
from prometheus_client.parser import text_string_to_metric_families

from training.bench.results import Cell

STAGE_KEYS = ("decode_ms", "detect_ms", "infer_ms", "accumulate_ms", "pnp_ms", "refine_ms", "total_ms")
"""The ``timings_ms`` fields of a ``/pose`` answer (``total_ms`` is the server's wall time for the request)."""


def percentile(values: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile (0 to 100) of ``values``, interpolating linearly between the two closest ranks
    (rank ``(n - 1) * q / 100`` of the sorted values, numpy's default); ``None`` for no values."""
    if not 0.0 <= q <= 100.0:
        raise ValueError(f"percentile {q} is outside [0, 100]")
    if len(values) == 0:
        return None
    return float(np.percentile(np.asarray(values, dtype=np.float64), q, method="linear"))


@dataclass(frozen=True)
class Scenario:
    """What a request asks: ``objects`` (a comma-separated list, ``None`` for all served) and whether it gives
    the region (else detection finds it)."""

    name: str
    objects: str | None
    region: bool


def scenarios(one: str, served: Sequence[str], detection: bool = True) -> list[Scenario]:
    """Region given and (if ``detection``) detection, each for the object ``one`` and (when more than one model
    is served) for all of them."""
    kinds = [True, False] if detection else [True]
    out = []
    for region in kinds:
        where = "region" if region else "detection"
        out.append(Scenario(f"{where}, {one}", one, region))
        if len(served) > 1:
            out.append(Scenario(f"{where}, all {len(served)}", None, region))
    return out


def pose_form(scenario: Scenario, region: dict[str, int], seed: int = 0) -> dict[str, str]:
    """The multipart form fields of a ``/pose`` request of ``scenario`` (the image goes as a file)."""
    form = {"seed": str(seed)}
    if scenario.objects is not None:
        form["objects"] = scenario.objects
    if scenario.region:
        form["region"] = json.dumps(region)
    return form


@dataclass(frozen=True)
class Sample:
    """One request: client-side latency (ms), its status, its ``timings_ms`` (if 200) and ``Retry-After`` (s)."""

    latency_ms: float
    status: int
    timings: dict[str, float]
    retry_after_s: float | None = None

    @property
    def ok(self) -> bool:
        return self.status == 200


def retry_after(value: str | None) -> float | None:
    """A ``Retry-After`` header's seconds (the delay form); ``None`` when absent or not a number."""
    try:
        return max(float(value), 0.0) if value is not None else None
    except ValueError:
        return None


async def post_pose(client: httpx.AsyncClient, image: bytes, form: dict[str, str]) -> Sample:
    """One ``POST /pose`` with ``image`` (PNG or JPEG bytes) and ``form``, timed (module docstring)."""
    t0 = time.perf_counter()
    r = await client.post("/pose", files={"image": ("image.png", image, "application/octet-stream")}, data=form)
    body = await r.aread()
    latency_ms = (time.perf_counter() - t0) * 1e3
    if r.status_code != 200:
        return Sample(latency_ms, r.status_code, {}, retry_after(r.headers.get("retry-after")))
    timings = json.loads(body)["timings_ms"]
    return Sample(latency_ms, 200, {k: float(timings.get(k, 0.0)) for k in STAGE_KEYS})


@dataclass(frozen=True)
class Loop:
    """The samples of one closed loop, in order of completion, and its wall time (s, first send to last answer)."""

    samples: list[Sample]
    wall_s: float


async def closed_loop(
    send: Callable[[], Awaitable[Sample]], concurrency: int, duration_s: float, min_requests: int
) -> Loop:
    """``concurrency`` workers running ``send`` back to back (module docstring)."""
    if concurrency < 1:
        raise ValueError(f"concurrency must be >= 1, not {concurrency}")
    samples: list[Sample] = []
    started = 0
    t0 = time.perf_counter()

    async def worker() -> None:
        nonlocal started
        while started < min_requests or time.perf_counter() - t0 < duration_s:
            started += 1
            sample = await send()
            samples.append(sample)
            if not sample.ok and sample.retry_after_s:
                await asyncio.sleep(sample.retry_after_s)

    await asyncio.gather(*(worker() for _ in range(concurrency)))
    return Loop(samples, time.perf_counter() - t0)


def batch_totals(metrics_text: str) -> tuple[float, float]:
    """``(patches, network calls)`` summed over models, from the ``patchpose_batch_patches`` histogram of a
    ``/metrics`` answer (cumulative since the server started)."""
    patches = calls = 0.0
    for family in text_string_to_metric_families(metrics_text):
        if family.name != "patchpose_batch_patches":
            continue
        for s in family.samples:
            if s.name.endswith("_sum"):
                patches += s.value
            elif s.name.endswith("_count"):
                calls += s.value
    return patches, calls


async def scrape_batches(
    client: httpx.AsyncClient, settle_s: float = 0.05, max_wait_s: float = 2.0
) -> tuple[float, float]:
    """:func:`batch_totals` of the server behind ``client`` once two scrapes ``settle_s`` apart agree (the batcher
    records a network call just after handing its rows back), or after ``max_wait_s``."""
    deadline = time.monotonic() + max_wait_s
    last: tuple[float, float] | None = None
    while True:
        r = await client.get("/metrics")
        r.raise_for_status()
        now = batch_totals(r.text)
        if now == last or time.monotonic() > deadline:
            return now
        last = now
        await asyncio.sleep(settle_s)


def summarize(
    loop: Loop,
    *,
    pipeline: str,
    scenario: Scenario,
    transport: str,
    concurrency: int,
    batches_before: tuple[float, float],
    batches_after: tuple[float, float],
    model_patches_per_s: float,
) -> Cell:
    """The :class:`Cell` of one loop; ``batches_*`` are :func:`scrape_batches` before and after it."""
    ok = [s for s in loop.samples if s.ok]
    lat = [s.latency_ms for s in ok]
    stages = {k: float(np.mean([s.timings[k] for s in ok])) for k in STAGE_KEYS} if ok else {}
    patches = batches_after[0] - batches_before[0]
    calls = batches_after[1] - batches_before[1]
    per_request = patches / len(ok) if ok else None  # a refused request sends no patch
    throughput = len(ok) / loop.wall_s if loop.wall_s > 0 else 0.0
    bound = model_patches_per_s / per_request if per_request else None
    return Cell(
        pipeline=pipeline,
        scenario=scenario.name,
        objects=scenario.objects,
        region=scenario.region,
        transport=transport,
        concurrency=concurrency,
        n=len(ok),
        errors=len(loop.samples) - len(ok),
        error_statuses=dict(sorted(Counter(str(s.status) for s in loop.samples if not s.ok).items())),
        wall_s=loop.wall_s,
        p50_ms=percentile(lat, 50),
        p95_ms=percentile(lat, 95),
        p99_ms=percentile(lat, 99),
        mean_ms=float(np.mean(lat)) if lat else None,
        throughput_rps=throughput,
        stages_ms=stages,
        patches_per_request=per_request,
        mean_batch_patches=patches / calls if calls else None,
        model_bound_rps=bound,
        bound_fraction=throughput / bound if bound else None,
    )
