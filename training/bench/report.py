"""The markdown of a :class:`~training.bench.results.BenchResult`: the command, the machine, the method, the model
alone against the roofline, the figures of record (ratios within the run), where the time goes, every cell, the
server's memory, and the plot. Every figure comes from the result; the method text states how each is measured.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from pathlib import Path

from training.bench.results import BenchResult, Cell

IN_PROCESS, HTTP = "in-process", "http"
STAGES = ("decode", "detect", "infer", "accumulate", "pnp", "refine")

METHOD = """\
- **Roofline**: numpy's float32 `a @ b` of two random n×n matrices (its BLAS), in a fresh interpreter whose BLAS
  uses as many threads as onnxruntime does (`OPENBLAS_NUM_THREADS` etc.), the best of the repeats after one
  untimed product, 2n³ FLOPs. onnxruntime's own `MatMul` (MLAS, the kernel of the model's `Gemm` layers) is timed
  the same way in-process as a cross-check. onnxruntime's thread count is counted, not assumed: the threads the
  process gains when it creates a session with the service's options (`/proc/self/task`).
- **FLOPs of the model**: from the ONNX graph after onnx shape inference at batch 1, 2 FLOPs per
  multiply-accumulate of `Conv` (output elements × C_in/group × kernel), `ConvTranspose` (input elements ×
  C_out/group × kernel) and `Gemm`/`MatMul` (M·N·K); biases, activations and pooling are not counted
  (`training/bench/flops.py`).
- **The model alone**: `service.model.OnnxModel` (the service's session options), random normal patches, per
  batch size timed rounds of about a fixed duration; patches/s and GFLOP/s from the median round, compared with
  the roofline.
- **`/pose`**: the bundled sample image sent as a multipart upload, seed 0, to the app in this process
  (`httpx.ASGITransport`: routing, parsing and the pipeline, no socket) and to `patchpose serve` (uvicorn) in a
  subprocess on a loopback port (the client runs in the benchmark's process, on the same cores). Both
  pipelines on both transports are up at once, and each scenario and concurrency runs on the four back to back
  (in reverse order every other time), so a drift of the machine's load weighs alike on what a ratio compares.
  Per cell, `c` clients in a closed loop (each sends its next request when its last is answered) until the
  cell has run for its duration and started its minimum number of requests; one unmeasured request per
  scenario first. The
  service runs as its `PATCHPOSE_*` environment configures it, admission control included: a refused request
  (503) counts as an error and its client waits the `Retry-After` before the next, as the SDK does. Latency of
  the successful requests at the client, send to last byte; throughput = successful answers / (first send to
  last answer); stages are the mean of the answers' `timings_ms` (summed over objects, so with several objects
  they add up to more than the wall time; `infer` includes the wait in the batcher). Percentiles interpolate
  linearly between ranks: with few requests p95 and p99 are close to the slowest request, read them with `n`.
- **Model-bound rate**: the model alone's patches/s at batch ≥ 64 (the batcher's sizes under load) divided by the
  patches a request really sent through the network (the server's `patchpose_batch_patches` histogram over the
  cell, `/metrics`); the achieved throughput is reported as a fraction of it.
- **Memory**: the resident set of the `patchpose serve` process (`/proc/PID/status`): once ready, before any
  request (`ready`), after its last request (`idle`), and its high-water mark (`peak`)."""


def fmt(x: float | None, digits: int = 0) -> str:
    """``x`` with ``digits`` decimals, thousands separated; an en dash for ``None``."""
    return "–" if x is None else f"{x:,.{digits}f}"


def table(header: Sequence[str], rows: Iterable[Sequence[str]], right_from: int = 1) -> list[str]:
    """A markdown table; columns from ``right_from`` on are right-aligned."""
    align = ["---" if i < right_from else "---:" for i in range(len(header))]
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    return out + ["| " + " | ".join(r) + " |" for r in rows]


def find(cells: Sequence[Cell], pipeline: str, scenario: str, transport: str, concurrency: int) -> Cell | None:
    for c in cells:
        if (c.pipeline, c.scenario, c.transport, c.concurrency) == (pipeline, scenario, transport, concurrency):
            return c
    return None


def ratio(a: float | None, b: float | None, digits: int = 2) -> str:
    return "–" if a is None or b is None or b == 0 else f"{a / b:.{digits}f}"


def unique(values: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(values))


def machine_lines(r: BenchResult) -> list[str]:
    m = r.machine
    packages = ", ".join(f"{k} {v}" for k, v in m.packages.items() if v is not None)
    load = " / ".join(f"{x:.2f}" for x in m.load_start), " / ".join(f"{x:.2f}" for x in m.load_end)
    return [
        f"**Machine**: {m.cpu or 'unknown CPU'}, {m.logical_cpus} logical CPUs ({m.usable_cpus} usable), "
        f"ISA {' '.join(m.isa) or 'none listed'}; Python {m.python}, {packages}.",
        "",
        f"**Load average** (1 / 5 / 15 min): {load[0]} at the start, {load[1]} at the end "
        f"({m.usable_cpus} CPUs; the machine may be shared).",
    ]


def model_lines(r: BenchResult) -> list[str]:
    rf, md = r.roofline, r.model
    by_op = ", ".join(f"{op} {f / 1e6:.2f}" for op, f in md.flops_by_op.items()) or "none counted"
    numpy_rates = ", ".join(f"{x.n}×{x.n} {x.gflops:.1f}" for x in rf.numpy)
    ort_rates = ", ".join(f"{x.n}×{x.n} {x.gflops:.1f}" for x in rf.onnxruntime) or "not measured"
    ort = rf.onnxruntime_gflops
    rows = [
        [
            str(b.batch),
            fmt(b.median_ms, 2),
            fmt(b.patches_per_s),
            fmt(b.best_patches_per_s),
            fmt(b.gflops, 1),
            fmt(b.roofline_fraction, 2),
            ratio(b.gflops, ort),
        ]
        for b in md.rates
    ]
    header = ["batch", "ms per call", "patches/s", "best patches/s", "GFLOP/s", "of the roofline", "of ort MatMul"]
    return [
        f"Roofline ({rf.threads} threads, onnxruntime's count): numpy {numpy_rates} GFLOP/s, so **{rf.gflops:.1f}"
        f" GFLOP/s**; onnxruntime's MatMul {ort_rates} GFLOP/s.",
        "",
        f"The model `{md.name}`: {md.flops_per_patch / 1e6:.2f} MFLOP per patch ({by_op} MFLOP), {md.threads} "
        f"threads. Model-bound rate (best median-round rate at batch ≥ 64): "
        f"**{md.model_bound_patches_per_s:,.0f} patches/s**.",
        "",
        *table(header, rows),
    ]


def record_lines(r: BenchResult) -> list[str]:
    cells = r.cells
    cmax, cmin = max(c.concurrency for c in cells), min(c.concurrency for c in cells)
    pipelines, scenarios = unique(c.pipeline for c in cells), unique(c.scenario for c in cells)
    header = [
        "pipeline",
        "scenario",
        f"p50 ms (c={cmin})",
        f"HTTP / in-process p50 (c={cmin})",
        "patches per request",
        f"req/s at c={cmax}",
        f"req/s c={cmax} / c={cmin}",
        "model-bound req/s",
        f"c={cmax} / model-bound",
    ]
    rows = []
    for p in pipelines:
        for s in scenarios:
            ip1, http1 = find(cells, p, s, IN_PROCESS, cmin), find(cells, p, s, HTTP, cmin)
            base = ip1 or http1
            top = find(cells, p, s, IN_PROCESS, cmax) or find(cells, p, s, HTTP, cmax)
            if base is None:
                continue
            rows.append(
                [
                    p,
                    s,
                    fmt(base.p50_ms),
                    ratio(http1.p50_ms if http1 else None, ip1.p50_ms if ip1 else None),
                    fmt(base.patches_per_request),
                    fmt(top.throughput_rps, 2) if top else "–",
                    ratio(top.throughput_rps if top else None, base.throughput_rps),
                    fmt(top.model_bound_rps, 1) if top else "–",
                    fmt(top.bound_fraction, 2) if top else "–",
                ]
            )
    out = [
        f"In-process unless only HTTP ran; c = concurrent clients. 'default / paper' is the p50 at c={cmin}.",
        "",
        *table(header, rows, right_from=2),
    ]
    if {"default", "paper"} <= set(pipelines):
        trows = []
        for s in scenarios:
            for t in (IN_PROCESS, HTTP):
                d, q = find(cells, "default", s, t, cmin), find(cells, "paper", s, t, cmin)
                if d and q:
                    trows.append([s, t, fmt(d.p50_ms), fmt(q.p50_ms), ratio(d.p50_ms, q.p50_ms)])
        out += ["", *table(["scenario", "transport", "default p50 ms", "paper p50 ms", "default / paper"], trows, 2)]
    return out


def stage_lines(r: BenchResult) -> list[str]:
    cmin = min(c.concurrency for c in r.cells)
    transport = IN_PROCESS if any(c.transport == IN_PROCESS for c in r.cells) else HTTP
    header = ["pipeline", "scenario", "client p50", "server total", *STAGES]
    rows = [
        [c.pipeline, c.scenario, fmt(c.p50_ms), fmt(c.stages_ms.get("total_ms"))]
        + [fmt(c.stages_ms.get(f"{s}_ms"), 1) for s in STAGES]
        for c in r.cells
        if c.transport == transport and c.concurrency == cmin
    ]
    return [f"Mean ms per request, {transport}, c={cmin} (stages summed over objects).", "", *table(header, rows, 2)]


def cell_lines(r: BenchResult) -> list[str]:
    header = ["pipeline", "scenario", "transport", "c", "n", "errors", "p50 ms", "p95 ms", "p99 ms", "req/s"]
    header += ["patches/request", "mean batch", "model-bound req/s", "of bound"]
    rows = [
        [
            c.pipeline,
            c.scenario,
            c.transport,
            str(c.concurrency),
            str(c.n),
            errors(c),
            fmt(c.p50_ms),
            fmt(c.p95_ms),
            fmt(c.p99_ms),
            fmt(c.throughput_rps, 2),
            fmt(c.patches_per_request),
            fmt(c.mean_batch_patches),
            fmt(c.model_bound_rps, 1),
            fmt(c.bound_fraction, 2),
        ]
        for c in r.cells
    ]
    return table(header, rows, right_from=3)


def errors(c: Cell) -> str:
    """``"0"``, or the count with its statuses, e.g. ``"3 (503×3)"``."""
    if not c.errors:
        return "0"
    return f"{c.errors} ({', '.join(f'{k}×{v}' for k, v in c.error_statuses.items())})"


def memory_lines(r: BenchResult) -> list[str]:
    if not r.memory:
        return ["Not measured (no HTTP server ran)."]
    rows = [[m.pipeline, fmt(m.ready_mib), fmt(m.idle_mib), fmt(m.peak_mib)] for m in r.memory]
    return table(["pipeline", "ready MiB", "idle MiB", "peak MiB"], rows)


def markdown(r: BenchResult, plot_path: Path | None, md_path: Path) -> str:
    """The whole page; ``plot_path`` is linked relative to ``md_path``'s directory."""
    region = r.region
    lines = [
        "# Performance",
        "",
        "Written by",
        "",
        "```sh",
        r.command,
        "```",
        "",
        f"started {r.started}, wall time {r.wall_s:.0f} s, on `{r.image}` (region {region['w']}×{region['h']} at "
        f"{region['x']}, {region['y']} where given). The figures of record are the ratios within this run "
        "(default / paper, HTTP / in-process, throughput against the model-bound rate); the absolute milliseconds "
        "are this machine's at its load.",
        "",
        *machine_lines(r),
        "",
        "## Method",
        "",
        METHOD,
        "",
        "## The model alone against the roofline",
        "",
        *model_lines(r),
        "",
        "## Figures of record",
        "",
        *record_lines(r),
        "",
        "## Where the time goes",
        "",
        *stage_lines(r),
        "",
        "## Every cell",
        "",
        *cell_lines(r),
        "",
        "## Server memory",
        "",
        *memory_lines(r),
    ]
    if plot_path is not None:
        rel = os.path.relpath(plot_path, md_path.parent)
        lines += ["", f"![the model against the roofline, the stages, throughput against concurrency]({rel})"]
    return "\n".join(lines) + "\n"


def write_markdown(r: BenchResult, path: Path, plot_path: Path | None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(markdown(r, plot_path, path))
    return path
