"""Where a training step's time goes: batch sampling, the network's step, and the whole loop's patches/s.

On a rendered BOP split (``patchpose synth ... --split train``) and one network configuration (default: the
``cpu`` preset at the bundled models' width, FC 1024 and σ 7 px as ``models/box/config.json``)::

    python bench/train_step.py --dataset /work/scratch/trainspeed/duck --object 2 --out runs/train_step.json

1. **sampling**: :func:`training.patches.sample_batch` per batch in this process (one torch and one OpenCV
   thread, as a DataLoader worker), split into its parts by timing the functions it calls (outermost call
   only: a background patch's own cut counts as background): centres, cut (sensor crop, affine, warp),
   overlap, background patches, HSV jitter and noise, targets, normalisation;
2. **step**: forward + backward + Adam on one fixed batch for each :class:`training.step.StepOptions`
   variant (``--threads`` torch threads), through :func:`training.train.step_loss`, the training's own loss;
3. **loop**: ``patchpose train``'s :func:`training.train.run_training` for ``--loop-iterations`` on the
   dataset for each loop variant (step options, DataLoader workers, torch threads); patches/s from its
   ``train_log.csv`` (the first log window, which holds the workers' start, left out).

Variants are measured interleaved (A, B, C, A, B, C, ...) for ``--rounds`` rounds and reported as medians
and as ratios to the first variant, with the load average before and after: on a shared machine only the
ratios of one run compare.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

import training.patches as patches_module
from training.loop import TRAIN_LOG, TrainConfig
from training.network import PatchHeatmapNet
from training.step import StepOptions, adam
from training.train import init_distributed, parse_args, prepare_run, run_training, step_loss

SAMPLING_PARTS = {
    "sample_centres": "centres",
    "sensor_crop": "cut",
    "random_affines": "cut",
    "warp_patches": "cut",
    "warp_offsets": "cut",
    "mask_overlap_fraction": "overlap",
    "background_patches": "background",
    "hsv_jitter": "hsv + noise",
    "patch_targets": "targets",
    "normalise": "normalise",
}
"""The functions :func:`training.patches.sample_batch` calls, by the part of the batch they make."""

STEP_VARIANTS: dict[str, StepOptions] = {
    "fp32": StepOptions(),
    "fp32 fused-adam": StepOptions(fused_adam=True),
    "fp32 channels-last fused-adam": StepOptions(channels_last=True, fused_adam=True),
    "bf16 fused-adam": StepOptions(precision="bf16", fused_adam=True),
    "bf16 channels-last fused-adam": StepOptions(precision="bf16", channels_last=True, fused_adam=True),
}


@dataclass(frozen=True)
class LoopVariant:
    """One ``patchpose train`` configuration of the loop measurement."""

    name: str
    step: StepOptions
    workers: int
    threads: int


FAST_FP32 = StepOptions(channels_last=True, fused_adam=True)
FAST_BF16 = StepOptions(precision="bf16", channels_last=True, fused_adam=True)
LOOP_VARIANTS = (
    LoopVariant("fp32, 1 worker, 2 threads (the old default)", StepOptions(), 1, 2),
    LoopVariant("fp32, 1 worker, 1 thread", StepOptions(), 1, 1),
    LoopVariant("fp32 channels-last fused-adam, 1 worker, 1 thread", FAST_FP32, 1, 1),
    LoopVariant("bf16 channels-last fused-adam, 1 worker, 1 thread", FAST_BF16, 1, 1),
)


class PartTimer:
    """Seconds spent in named functions, counting only the outermost timed call."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.depth = 0

    def wrap(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def timed(*args: Any, **kwargs: Any) -> Any:
            self.depth += 1
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.depth -= 1
                if self.depth == 0:
                    self.seconds[part] = self.seconds.get(part, 0.0) + time.perf_counter() - t0

        return timed


@contextmanager
def timed_sampling(timer: PartTimer) -> Iterator[None]:
    """:data:`SAMPLING_PARTS` of ``training.patches`` replaced by timed wrappers for the duration."""
    originals = {name: getattr(patches_module, name) for name in SAMPLING_PARTS}
    try:
        for name, part in SAMPLING_PARTS.items():
            setattr(patches_module, name, timer.wrap(part, originals[name]))
        yield
    finally:
        for name, fn in originals.items():
            setattr(patches_module, name, fn)


def train_argv(dataset: Path, obj: int, out: Path, extra: Sequence[str]) -> list[str]:
    return [
        "--dataset", str(dataset), "--object", str(obj), "--out", str(out), "--val-images", "0",
        "--no-progress", *extra,
    ]  # fmt: skip


def measure_sampling(inputs: Any, batches: int) -> dict[str, float]:
    """Milliseconds per batch of :func:`training.patches.sample_batch`, in total and by part."""
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)

    def one() -> None:
        patches_module.sample_batch(inputs.pool, inputs.backgrounds, inputs.net_config, inputs.sampling, rng)

    one()
    timer = PartTimer()
    t0 = time.perf_counter()
    with timed_sampling(timer):
        for _ in range(batches):
            one()
    total = time.perf_counter() - t0
    out = {"total": 1e3 * total / batches}
    out.update({part: 1e3 * s / batches for part, s in timer.seconds.items()})
    return out


def measure_steps(inputs: Any, threads: int, rounds: int, steps: int) -> dict[str, dict[str, list[float]]]:
    """Seconds per optimiser step of each :data:`STEP_VARIANTS`, ``rounds`` interleaved rounds of ``steps``.

    ``{"wall": {variant: [s, ...]}, "cpu": {...}}``: wall time, and this process's CPU time (with one thread
    the work done, whatever the other jobs' load; with more it includes the threads' waiting).
    """
    torch.set_num_threads(threads)
    device = torch.device("cpu")
    b = patches_module.sample_batch(
        inputs.pool, inputs.backgrounds, inputs.net_config, inputs.sampling, np.random.default_rng(0)
    )
    batch = {"patches": torch.from_numpy(b.patches), "targets_scaled": torch.from_numpy(b.targets_scaled)}

    def runner(options: StepOptions) -> Callable[[], None]:
        torch.manual_seed(0)
        net = PatchHeatmapNet(inputs.net_config)
        opt = adam(net.parameters(), 1e-4, options)

        def run() -> None:
            loss = step_loss(net.forward_raw, inputs.net_config, batch, options, device)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        run()
        return run

    runners = {name: runner(options) for name, options in STEP_VARIANTS.items()}
    times: dict[str, dict[str, list[float]]] = {"wall": {n: [] for n in runners}, "cpu": {n: [] for n in runners}}
    for _ in range(rounds):
        for name, run in runners.items():
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(steps):
                run()
            times["wall"][name].append((time.perf_counter() - t0) / steps)
            times["cpu"][name].append((time.process_time() - c0) / steps)
    return times


def loop_rate(run_dir: Path) -> float:
    """Mean patches/s of a run's ``train_log.csv`` rows after the first."""
    with (run_dir / TRAIN_LOG).open() as f:
        rates = [float(row["patches_per_s"]) for row in csv.DictReader(f)]
    if len(rates) < 2:
        raise ValueError(f"{run_dir / TRAIN_LOG}: {len(rates)} log rows, need 2 (raise --loop-iterations)")
    return statistics.fmean(rates[1:])


def measure_loops(
    args: argparse.Namespace, variants: Sequence[LoopVariant], rounds: int, iterations: int
) -> dict[str, list[float]]:
    """Patches/s of ``patchpose train`` for each loop variant, ``rounds`` interleaved rounds."""
    ctx = init_distributed()
    rates: dict[str, list[float]] = {v.name: [] for v in variants}
    log_every = max(iterations // 4, 1)
    with tempfile.TemporaryDirectory() as tmp:
        base, cfg = prepare_run(parse_args(train_argv(args.dataset, args.object, Path(tmp) / "x", args.train_args)))
        for r in range(rounds):
            for k, v in enumerate(variants):
                run_dir = Path(tmp) / f"r{r}_v{k}"
                c = replace(
                    cfg, iterations=iterations, log_every=log_every, val_every=0, ckpt_every_s=1e9,
                    workers=v.workers, threads=v.threads, precision=v.step.precision,
                    channels_last=v.step.channels_last, fused_adam=v.step.fused_adam,
                )  # fmt: skip
                run_training(base, c, run_dir, ctx, resume=False, progress=False)
                rates[v.name].append(loop_rate(run_dir))
    return rates


def cpu_description() -> str:
    model = "unknown CPU"
    flags: set[str] = set()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name") and model == "unknown CPU":
                model = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
    bf16 = "avx512_bf16" if "avx512_bf16" in flags else ("amx_bf16" if "amx_bf16" in flags else "no bf16 instructions")
    return f"{model}, {os.cpu_count()} cores, {bf16}"


def step_table(title: str, times: dict[str, dict[str, list[float]]], batch: int) -> list[str]:
    """Median wall ms/step, patches/s and ratio to the first variant, and the CPU ms/step."""
    wall, cpu = times["wall"], times["cpu"]
    base = statistics.median(next(iter(wall.values())))
    lines = [f"| {title} | wall ms/step | patches/s | ratio to the first | CPU ms/step |", "|---|---:|---:|---:|---:|"]
    for name, w in wall.items():
        med = statistics.median(w)
        c = statistics.median(cpu[name])
        lines.append(f"| {name} | {1e3 * med:.0f} | {batch / med:.0f} | {base / med:.2f} | {1e3 * c:.0f} |")
    return lines


def loop_table(title: str, rates: dict[str, list[float]]) -> list[str]:
    """Median patches/s and ratio to the first variant."""
    base = statistics.median(next(iter(rates.values())))
    lines = [f"| {title} | patches/s | ratio to the first |", "|---|---:|---:|"]
    for name, r in rates.items():
        med = statistics.median(r)
        lines.append(f"| {name} | {med:.0f} | {med / base:.2f} |")
    return lines


def parse(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", type=Path, required=True, help="BOP root with a train split")
    p.add_argument("--object", type=int, required=True, help="BOP object id")
    p.add_argument(
        "--train-args", nargs=argparse.REMAINDER, default=["--fc-sizes", "1024", "1024", "--sigma-px", "7",
        "--rotation-deg", "180"],
        help="further `patchpose train` arguments (default: the bundled models' network and augmentation); last",
    )  # fmt: skip
    p.add_argument("--sampling-batches", type=int, default=20)
    p.add_argument("--threads", type=int, default=TrainConfig.threads, help="torch threads of the step measurement")
    p.add_argument("--rounds", type=int, default=5, help="interleaved rounds of the step measurement")
    p.add_argument("--steps", type=int, default=3, help="steps per variant and round")
    p.add_argument("--loop-rounds", type=int, default=2, help="interleaved rounds of the loop measurement")
    p.add_argument("--loop-iterations", type=int, default=40, help="iterations of each loop run (0: no loop part)")
    p.add_argument("--out", type=Path, default=None, help="write the measurements as JSON")
    return p.parse_args(list(argv))


def main(argv: Sequence[str]) -> int:
    args = parse(argv)
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        inputs, cfg = prepare_run(parse_args(train_argv(args.dataset, args.object, Path(tmp) / "x", args.train_args)))
    sampling = measure_sampling(inputs, args.sampling_batches)
    steps = measure_steps(inputs, args.threads, args.rounds, args.steps)
    loops = measure_loops(args, LOOP_VARIANTS, args.loop_rounds, args.loop_iterations) if args.loop_iterations else {}
    load_after = os.getloadavg()
    batch = cfg.batch_size
    lines = [
        f"{cpu_description()}; load average {load_before[0]:.1f} before, {load_after[0]:.1f} after; "
        f"network {inputs.net_config.preset} FC {inputs.net_config.fc_sizes}, batch {batch}",
        "",
        "| sampling part | ms/batch | share |",
        "|---|---:|---:|",
        *(
            f"| {k} | {v:.1f} | {v / sampling['total']:.0%} |"
            for k, v in sorted(sampling.items(), key=lambda kv: -kv[1])
        ),
        "",
        *step_table(f"step ({args.threads} threads, median of {args.rounds} rounds)", steps, batch),
    ]
    if loops:
        lines += ["", *loop_table(f"loop ({args.loop_iterations} iterations, median of {args.loop_rounds})", loops)]
    print("\n".join(lines))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({
            "cpu": cpu_description(), "load_before": load_before, "load_after": load_after, "batch": batch,
            "sampling_ms": sampling, "step_s": steps, "loop_patches_s": loops,
        }, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
