"""What one ``patchpose bench`` run measured, as frozen dataclasses (the JSON is their :func:`dataclasses.asdict`).

Units are in the field names: ``_ms`` milliseconds, ``_s`` seconds, ``_mib`` MiB (2**20 bytes), ``gflops``
10**9 floating-point operations per second, ``_rps`` requests per second. ``None`` marks a figure not measured.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class Machine:
    """Where the run happened: CPU model (``/proc/cpuinfo``), logical CPUs, those this process may use, the
    kernel-selecting ISA flags, library versions, and the 1/5/15-minute load averages at start and end."""

    cpu: str | None
    logical_cpus: int | None
    usable_cpus: int
    isa: list[str]
    python: str
    packages: dict[str, str | None]
    load_start: tuple[float, float, float]
    load_end: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class MatmulRate:
    """Best of ``repeats`` ``n x n`` fp32 matrix products by ``library`` on ``threads`` threads (2 n^3 FLOPs)."""

    library: str
    n: int
    threads: int
    repeats: int
    best_ms: float
    gflops: float


@dataclass(frozen=True)
class Roofline:
    """The machine's fp32 matrix-multiply rate; :attr:`gflops` (numpy's best) is the roofline of record."""

    threads: int
    numpy: list[MatmulRate]
    onnxruntime: list[MatmulRate] = field(default_factory=list)

    @property
    def gflops(self) -> float:
        return max(r.gflops for r in self.numpy)

    @property
    def onnxruntime_gflops(self) -> float | None:
        """onnxruntime's best ``MatMul`` rate, ``None`` if not measured."""
        return max((r.gflops for r in self.onnxruntime), default=None)


@dataclass(frozen=True)
class BatchRate:
    """The model alone at one batch size: ``rounds`` timed rounds of ``calls_per_round`` calls each.

    ``median_ms``/``best_ms`` per call (median and fastest round); ``patches_per_s`` and ``gflops`` from the
    median round, ``best_patches_per_s`` from the fastest; ``roofline_fraction`` = ``gflops`` / the roofline.
    """

    batch: int
    calls_per_round: int
    rounds: int
    median_ms: float
    best_ms: float
    patches_per_s: float
    best_patches_per_s: float
    gflops: float
    roofline_fraction: float


@dataclass(frozen=True)
class ModelThroughput:
    """One model's onnxruntime session alone (``service.model.OnnxModel``, the service's session options)."""

    name: str
    path: str
    threads: int
    flops_per_patch: int
    flops_by_op: dict[str, int]
    flop_method: str
    rates: list[BatchRate]

    @property
    def model_bound_patches_per_s(self) -> float:
        """The best median-round rate at batch 64 or more (the batcher's sizes under load), else at any batch."""
        big = [r.patches_per_s for r in self.rates if r.batch >= 64]
        return max(big or [r.patches_per_s for r in self.rates])


@dataclass(frozen=True)
class Cell:
    """``/pose`` under a closed loop of ``concurrency`` clients for one pipeline, scenario and transport.

    ``n`` successful requests, ``errors`` others (per status in ``error_statuses``); latency percentiles and
    mean of the successful ones, client side (request sent to body read), ms; ``throughput_rps`` = ``n`` /
    ``wall_s`` (first send to last answer); ``stages_ms`` the mean of each response ``timings_ms`` field
    (stage times are summed over objects, so with several objects they can exceed the wall time);
    ``patches_per_request`` (per successful request: a refused one sends none) and ``mean_batch_patches`` from
    the server's batch histograms (``/metrics``) over the cell; ``model_bound_rps`` = the model's patches/s at
    batch >= 64 / ``patches_per_request``; ``bound_fraction`` = ``throughput_rps`` / it.
    """

    pipeline: str
    scenario: str
    objects: str | None
    region: bool
    transport: str
    concurrency: int
    n: int
    errors: int
    error_statuses: dict[str, int]
    wall_s: float
    p50_ms: float | None
    p95_ms: float | None
    p99_ms: float | None
    mean_ms: float | None
    throughput_rps: float
    stages_ms: dict[str, float]
    patches_per_request: float | None
    mean_batch_patches: float | None
    model_bound_rps: float | None
    bound_fraction: float | None


@dataclass(frozen=True)
class ServerMemory:
    """Resident set of one ``patchpose serve`` process (``/proc/PID/status``): ``ready_mib`` once ready, before
    any request; ``idle_mib`` after its last cell; ``peak_mib`` the high-water mark (``VmHWM``)."""

    pipeline: str
    ready_mib: float | None
    idle_mib: float | None
    peak_mib: float | None


@dataclass(frozen=True)
class BenchResult:
    """A whole run: the command, when, how long (s), where, with which options, on which image and region."""

    command: str
    started: str
    wall_s: float
    machine: Machine
    options: dict[str, Any]
    image: str
    region: dict[str, int]
    roofline: Roofline
    model: ModelThroughput
    cells: list[Cell]
    memory: list[ServerMemory]

    def to_json(self) -> dict[str, Any]:
        """Every figure as plain JSON types, the derived ones (roofline, model-bound rate) included."""
        out = dataclasses.asdict(self)
        out["roofline"]["gflops"] = self.roofline.gflops
        out["roofline"]["onnxruntime_gflops"] = self.roofline.onnxruntime_gflops
        out["model"]["model_bound_patches_per_s"] = self.model.model_bound_patches_per_s
        return out


def write_json(result: BenchResult, path: Path) -> Path:
    """``result`` as indented JSON at ``path`` (parents created)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result.to_json(), indent=2) + "\n")
    return path
