"""``patchpose bench``: the roofline, the model alone and ``/pose`` end to end, side by side in one run.

    patchpose bench [--models models] [--out docs/performance] [--quick] [--repeats N] [--concurrency 1,4,16]
                    [--duration-s S] [--object box] [--image PNG] [--transports in-process,http]
                    [--pipelines default,paper] [--region-only]

Writes ``OUT.json`` (every figure, the machine, the options), ``OUT.md`` (the tables, the command at the top)
and ``OUT/bench.png``; progress goes to stdout as it runs. Every pipeline on every transport (an app in this
process, a ``patchpose serve`` subprocess) is open for the whole ``/pose`` part, and each scenario and
concurrency runs on all of them back to back (:func:`measure_pose`).
"""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import functools
import os
import platform
import shlex
import sys
import time
from collections.abc import Callable
from contextlib import AbstractAsyncContextManager, AsyncExitStack
from dataclasses import asdict, dataclass, field
from pathlib import Path

import httpx

from service.model import find_model_files
from service.settings import Settings
from training.bench import model_rate, roofline
from training.bench.latency import (
    Scenario,
    closed_loop,
    pose_form,
    post_pose,
    scenarios,
    scrape_batches,
    summarize,
)
from training.bench.plot import write_plot
from training.bench.report import write_markdown
from training.bench.results import BenchResult, Cell, Machine, ModelThroughput, ServerMemory, write_json
from training.bench.servers import Target, http_server, in_process
from training.environment import describe, package_version

TRANSPORTS = ("in-process", "http")
PIPELINES = ("default", "paper")
EXTRA_PACKAGES = ("onnx", "fastapi", "uvicorn", "httpx", "matplotlib")
PLOT_FILE = "bench.png"


@dataclass(frozen=True)
class Plan:
    """What one run measures. ``repeats``: products per matrix size, timed rounds per batch size and the least
    requests per cell; ``duration_s``: the least time per cell; ``round_s``: the model's round length."""

    models_dir: Path
    out: Path
    model_path: Path
    image: Path
    repeats: int
    concurrency: tuple[int, ...]
    duration_s: float
    transports: tuple[str, ...]
    pipelines: tuple[str, ...]
    detection: bool
    matmul_sizes: tuple[int, ...]
    round_s: float


def int_list(text: str) -> tuple[int, ...]:
    values = tuple(int(v) for v in text.split(",") if v.strip())
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"want positive integers separated by commas, not {text!r}")
    return values


def choices(known: tuple[str, ...]) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        values = tuple(v.strip() for v in text.split(",") if v.strip())
        if not values or any(v not in known for v in values):
            raise argparse.ArgumentTypeError(f"want some of {', '.join(known)} separated by commas, not {text!r}")
        return values

    return parse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="patchpose bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--models", type=Path, default=Path("models"), help="models directory (default models)")
    p.add_argument("--out", type=Path, default=Path("docs/performance"), help="writes OUT.json, OUT.md, OUT/")
    p.add_argument("--quick", action="store_true", help="a short run: 2 repeats, c=1,4, region only, short cells")
    p.add_argument("--repeats", type=int, help="matmuls per size, model rounds, least requests per cell (5)")
    p.add_argument("--concurrency", type=int_list, help="concurrent clients per cell (1,4,16)")
    p.add_argument("--duration-s", type=float, help="least seconds per /pose cell (3)")
    p.add_argument("--object", default="box", help="the one object (default box, else the first model)")
    p.add_argument("--image", type=Path, help="image sent (default the object's last samples/*.png by name)")
    p.add_argument("--transports", type=choices(TRANSPORTS), default=TRANSPORTS, help="in-process,http")
    p.add_argument("--pipelines", type=choices(PIPELINES), default=PIPELINES, help="default,paper")
    p.add_argument("--region-only", action="store_true", help="leave out the detection scenarios")
    return p


def model_file(models_dir: Path, name: str) -> Path:
    """``models_dir/name/model.onnx``, else the first model file; ``SystemExit`` when there is none."""
    wanted = models_dir / name / "model.onnx"
    if wanted.is_file():
        return wanted
    files = find_model_files(models_dir)
    if not files:
        raise SystemExit(f"patchpose bench: no <name>/model.onnx under {models_dir}")
    return files[0]


def plan_from_args(args: argparse.Namespace) -> Plan:
    path = model_file(args.models, args.object)
    image = args.image
    if image is None:
        samples = sorted((path.parent / "samples").glob("*.png"))
        if not samples:
            raise SystemExit(f"patchpose bench: no samples/*.png beside {path}; pass --image")
        image = samples[-1]
    q = args.quick
    return Plan(
        models_dir=args.models,
        out=args.out,
        model_path=path,
        image=image,
        repeats=args.repeats or (2 if q else 5),
        concurrency=args.concurrency or ((1, 4) if q else (1, 4, 16)),
        duration_s=args.duration_s if args.duration_s is not None else (0.3 if q else 3.0),
        transports=args.transports,
        pipelines=args.pipelines,
        detection=not (q or args.region_only),
        matmul_sizes=(256, 512) if q else (1024, 2048),
        round_s=0.02 if q else 0.25,
    )


class Progress:
    """Prints lines with the seconds since the run began."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    def __call__(self, line: str) -> None:
        print(f"[{time.perf_counter() - self.t0:6.1f} s] {line}", flush=True)


def machine_now(load_start: tuple[float, float, float]) -> Machine:
    env = describe()
    packages = {**env["packages"], **{p: package_version(p) for p in EXTRA_PACKAGES}}
    return Machine(
        cpu=env["cpu"],
        logical_cpus=os.cpu_count(),
        usable_cpus=len(os.sched_getaffinity(0)),
        isa=env["isa"],
        python=platform.python_version(),
        packages=packages,
        load_start=load_start,
        load_end=os.getloadavg(),
    )


async def pick_region(client: httpx.AsyncClient, image: bytes, one: str) -> dict[str, int]:
    """The best region ``/detect`` finds for ``one`` in ``image``; else the model's region size at the centre."""
    r = await client.post("/detect", files={"image": ("image.png", image)}, data={"objects": one})
    r.raise_for_status()
    body = r.json()
    if body["detections"]:
        reg = body["detections"][0]["region"]
        return {k: int(reg[k]) for k in ("x", "y", "w", "h")}
    models = (await client.get("/models")).json()["models"]
    size = int(next(m for m in models if m["name"] == one)["metadata"]["region_size_px"])
    w, h = body["image_width"], body["image_height"]
    return {"x": (w - size) // 2, "y": (h - size) // 2, "w": size, "h": size}


@dataclass
class Arm:
    """One pipeline on one transport, open for the whole ``/pose`` part of the run."""

    pipeline: str
    target: Target
    ready_mib: float | None = None
    warmed: set[str] = field(default_factory=set)


def open_arm(plan: Plan, pipeline: str, transport: str) -> AbstractAsyncContextManager[Target]:
    if transport == "http":
        return http_server(plan.models_dir, pipeline, max(plan.concurrency), plan.out / f"server_{pipeline}.log")
    return in_process(plan.models_dir, pipeline, max(plan.concurrency))


async def run_cell(
    plan: Plan, arm: Arm, sc: Scenario, c: int, region: dict[str, int], image: bytes, model: ModelThroughput
) -> Cell:
    """One cell on ``arm``, after one unmeasured request if it is the arm's first of ``sc``."""
    form = pose_form(sc, region)
    client = arm.target.client
    if sc.name not in arm.warmed:
        if not (await post_pose(client, image, form)).ok:
            raise RuntimeError(f"{arm.pipeline} {arm.target.transport} {sc.name}: the warm-up request failed")
        arm.warmed.add(sc.name)
    before = await scrape_batches(client)
    loop = await closed_loop(functools.partial(post_pose, client, image, form), c, plan.duration_s, plan.repeats)
    after = await scrape_batches(client)
    return summarize(
        loop,
        pipeline=arm.pipeline,
        scenario=sc,
        transport=arm.target.transport,
        concurrency=c,
        batches_before=before,
        batches_after=after,
        model_patches_per_s=model.model_bound_patches_per_s,
    )


def describe_cell(cell: Cell) -> str:
    return (
        f"{cell.pipeline:7s} {cell.transport:10s} {cell.scenario:18s} c={cell.concurrency:<3d} n {cell.n:3d}  "
        f"p50 {cell.p50_ms or 0:7.0f} p95 {cell.p95_ms or 0:7.0f} p99 {cell.p99_ms or 0:7.0f} ms  "
        f"{cell.throughput_rps:6.2f} req/s  ({cell.bound_fraction or 0:.2f} of model-bound, {cell.errors} errors)"
    )


async def measure_pose(
    plan: Plan, model: ModelThroughput, progress: Progress
) -> tuple[list[Cell], list[ServerMemory], dict[str, int]]:
    """Every ``/pose`` cell of the plan, the servers' memory and the region used.

    Every pipeline on every transport is open at once (an arm each), and each (scenario, concurrency) runs on
    every arm back to back, in reverse order every other time, so that a drift of the machine's load between
    cells weighs alike on the arms a ratio compares. Cells are returned by pipeline, transport, scenario and
    concurrency.
    """
    image = plan.image.read_bytes()
    cells: list[Cell] = []
    async with AsyncExitStack() as stack:
        arms = []
        for pipeline in plan.pipelines:
            for transport in plan.transports:
                progress(f"starting {pipeline} {transport}")
                arms.append(Arm(pipeline, await stack.enter_async_context(open_arm(plan, pipeline, transport))))
        for arm in arms:
            arm.ready_mib = arm.target.rss_mib()[0]
        first = arms[0].target.client
        served = [m["name"] for m in (await first.get("/models")).json()["models"]]
        one = model.name if model.name in served else served[0]
        region = await pick_region(first, image, one)
        progress(f"region {region} (from /detect of {one})")
        todo = scenarios(one, served, plan.detection)
        rounds = [(sc, c) for sc in todo for c in plan.concurrency]
        for i, (sc, c) in enumerate(rounds):
            for arm in arms if i % 2 == 0 else arms[::-1]:
                cell = await run_cell(plan, arm, sc, c, region, image, model)
                progress(describe_cell(cell))
                cells.append(cell)
        memory = []
        for arm in arms:
            if arm.target.pid is not None:
                idle, peak = arm.target.rss_mib()
                memory.append(ServerMemory(arm.pipeline, arm.ready_mib, idle, peak))
                progress(
                    f"{arm.pipeline} server RSS ready {arm.ready_mib or 0:.0f} MiB, idle {idle or 0:.0f}, "
                    f"peak {peak or 0:.0f}"
                )
    names = [sc.name for sc in todo]

    def order(cell: Cell) -> tuple[int, int, int, int]:
        return (
            plan.pipelines.index(cell.pipeline),
            plan.transports.index(cell.transport),
            names.index(cell.scenario),
            cell.concurrency,
        )

    return sorted(cells, key=order), memory, region


def run(plan: Plan, command: str, progress: Progress) -> BenchResult:
    """The whole run (module docstring), written to the plan's outputs."""
    t0, started = time.perf_counter(), dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    load_start = os.getloadavg()
    progress(f"load average {load_start[0]:.2f} / {load_start[1]:.2f} / {load_start[2]:.2f}")
    intra = Settings().intra_op_threads
    roof = roofline.measure(plan.matmul_sizes, plan.repeats, intra)
    progress(
        f"roofline: numpy {roof.gflops:.1f} GFLOP/s, onnxruntime MatMul {roof.onnxruntime_gflops or 0:.1f}, "
        f"{roof.threads} threads"
    )
    model = model_rate.measure(
        plan.model_path, roof.gflops, roof.threads, intra, rounds=plan.repeats, round_s=plan.round_s, progress=progress
    )
    cells, memory, region = asyncio.run(measure_pose(plan, model, progress))
    result = BenchResult(
        command=command,
        started=started,
        wall_s=time.perf_counter() - t0,
        machine=machine_now(load_start),
        options={k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(plan).items()},
        image=str(plan.image),
        region=region,
        roofline=roof,
        model=model,
        cells=cells,
        memory=memory,
    )
    return result


def write_outputs(result: BenchResult, out: Path) -> list[Path]:
    """``out.json``, ``out.md`` and ``out/bench.png``."""
    png = write_plot(result, out / PLOT_FILE)
    return [write_json(result, out.with_suffix(".json")), write_markdown(result, out.with_suffix(".md"), png), png]


def main(argv: list[str] | None = None) -> int:
    args_list = sys.argv[1:] if argv is None else argv
    plan = plan_from_args(build_parser().parse_args(args_list))
    progress = Progress()
    result = run(plan, shlex.join(["patchpose", "bench", *args_list]), progress)
    load = result.machine.load_end
    progress(f"load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}; wrote:")
    for path in write_outputs(result, plan.out):
        print(f"  {path}", flush=True)
    return 0
