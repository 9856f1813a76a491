"""The training loop shared by ``patchpose train`` and ``patchpose train-baseline``.

:class:`TrainConfig` and :func:`lr_at` are the optimisation schedule (Adam, linear warm-up then cosine
decay); :func:`run_loop` the iterations: the learning rate, one optimiser step on the kind's loss, the
progress bar, ``train_log.csv`` (:data:`LOG_FIELDS`, a row every ``log_every`` iterations and at the end),
the checkpoint cadence (at each validation, every ``ckpt_every_s`` seconds, on ``KeyboardInterrupt`` and
at the end) and validation (every ``val_every`` iterations and at the end, one ``val_log.jsonl`` line each,
:func:`log_validation`). The caller brings the network, the optimiser, the batches and the checkpoint
type; only the main process (``is_main``, rank 0) writes files.

A ``SIGTERM`` ends a run like Ctrl-C (:func:`interrupt_on_sigterm`), so a killed run saves its checkpoint.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import signal
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import torch
from torch.utils.data import DataLoader, IterableDataset
from tqdm import tqdm

from training.checkpoint import CheckpointFields
from training.step import PRECISIONS, StepOptions

TRAIN_LOG = "train_log.csv"
VAL_LOG = "val_log.jsonl"
LOG_FIELDS = ("iteration", "loss", "lr", "patches_per_s", "elapsed_s")

Batch = dict[str, torch.Tensor]
C = TypeVar("C", bound=CheckpointFields[Any])


class TrainingError(RuntimeError):
    """The training run cannot start (existing run without ``--resume``, bad arguments, ...)."""


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation, logging and validation settings of one run (saved in the checkpoint).

    ``threads``: torch threads of the training process; one by default, as the DataLoader workers and any
    other job share the cores and OpenMP threads that wait for each other on a shared core lose more than
    the second thread gains (``docs/fit.md``, "Training speed").
    ``precision``, ``channels_last`` and ``fused_adam``: how a step runs (:class:`training.step.StepOptions`).
    """

    iterations: int = 6000
    batch_size: int = 64
    lr: float = 1e-3
    min_lr_fraction: float = 0.05
    warmup_iterations: int = 200
    seed: int = 0
    workers: int = 1
    threads: int = 1
    log_every: int = 25
    ckpt_every_s: float = 180.0
    val_every: int = 1000
    val_images: int = 40
    val_detect: bool = False
    val_num_patches: int = 64
    precision: str = "fp32"
    channels_last: bool = False
    fused_adam: bool = False

    def __post_init__(self) -> None:
        """An unknown ``precision`` is a :class:`training.step.StepOptionError`."""
        _ = self.step_options

    @property
    def step_options(self) -> StepOptions:
        return StepOptions(precision=self.precision, channels_last=self.channels_last, fused_adam=self.fused_adam)


def add_step_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of how a step runs (:mod:`training.step`): ``--precision``, ``--[no-]channels-last``,
    ``--[no-]fused-adam``."""
    p.add_argument(
        "--precision", choices=PRECISIONS, default=TrainConfig.precision,
        help="fp32, or bf16: the forward pass under bfloat16 autocast on the CPU or the CUDA device "
        "(loss, gradients and optimiser in fp32)",
    )  # fmt: skip
    p.add_argument(
        "--channels-last", action=argparse.BooleanOptionalAction, default=TrainConfig.channels_last,
        help="hand the patches to the network in channels-last memory order",
    )  # fmt: skip
    p.add_argument(
        "--fused-adam", action=argparse.BooleanOptionalAction, default=TrainConfig.fused_adam,
        help="Adam's update as one fused kernel (the same update up to rounding)",
    )  # fmt: skip


def add_run_arguments(p: argparse.ArgumentParser, val_split_default: str) -> None:
    """The command-line arguments every trainer shares: data, run directory, schedule, validation, workers."""
    p.add_argument("--dataset", type=Path, required=True, help="BOP dataset root (training split inside)")
    p.add_argument("--object", type=int, required=True, help="BOP object id")
    p.add_argument("--out", type=Path, required=True, help="run directory (checkpoint, logs)")
    p.add_argument("--iterations", type=int, default=TrainConfig.iterations)
    p.add_argument("--batch-size", type=int, default=TrainConfig.batch_size)
    p.add_argument("--lr", type=float, default=TrainConfig.lr)
    p.add_argument("--warmup", type=int, default=TrainConfig.warmup_iterations)
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR/ckpt.pt when it exists")
    p.add_argument("--train-split", default="train")
    p.add_argument("--max-frames", type=int, default=None, help="use at most N training images")
    p.add_argument(
        "--val-dataset", type=Path, default=None, help="BOP root of the held-out renders (default --dataset)"
    )
    p.add_argument("--val-split", default=val_split_default)
    p.add_argument("--val-images", type=int, default=TrainConfig.val_images, help="0 disables validation")
    p.add_argument("--val-every", type=int, default=TrainConfig.val_every)
    p.add_argument("--ckpt-every-s", type=float, default=TrainConfig.ckpt_every_s)
    p.add_argument("--workers", type=int, default=TrainConfig.workers, help="DataLoader worker processes")
    p.add_argument("--threads", type=int, default=TrainConfig.threads, help="torch threads of the training process")
    p.add_argument("--seed", type=int, default=TrainConfig.seed)
    p.add_argument("--no-progress", action="store_true")


def train_config_from_args(args: argparse.Namespace, **fields: Any) -> TrainConfig:
    """The :class:`TrainConfig` of :func:`add_run_arguments`' arguments (warm-up at most a tenth of the run)."""
    return TrainConfig(
        iterations=args.iterations,
        batch_size=args.batch_size,
        lr=args.lr,
        warmup_iterations=min(args.warmup, max(args.iterations // 10, 1)),
        seed=args.seed,
        workers=args.workers,
        threads=args.threads,
        val_every=args.val_every,
        val_images=args.val_images,
        ckpt_every_s=args.ckpt_every_s,
        **fields,
    )


def lr_at(iteration: int, cfg: TrainConfig) -> float:
    """Learning rate at ``iteration``: linear warm-up, then cosine decay to ``min_lr_fraction * lr``."""
    if iteration < cfg.warmup_iterations:
        return cfg.lr * (iteration + 1) / cfg.warmup_iterations
    span = max(cfg.iterations - cfg.warmup_iterations, 1)
    progress = min((iteration - cfg.warmup_iterations) / span, 1.0)
    lo = cfg.lr * cfg.min_lr_fraction
    return lo + 0.5 * (cfg.lr - lo) * (1.0 + math.cos(math.pi * progress))


def interrupt(signum: int, frame: object) -> None:
    """A signal handler raising ``KeyboardInterrupt`` (the loop then saves its checkpoint)."""
    raise KeyboardInterrupt(f"signal {signum}")


def interrupt_on_sigterm() -> None:
    """Make ``SIGTERM`` end the run like Ctrl-C: a killed run saves its checkpoint."""
    signal.signal(signal.SIGTERM, interrupt)


def worker_init(_: int) -> None:
    """DataLoader ``worker_init_fn``: one torch and one OpenCV thread per worker process.

    Workers ignore ``SIGTERM``: a ``kill`` of the whole process group then reaches the main process,
    which saves its checkpoint and shuts the workers down, instead of a worker dying first and the
    main process failing without a checkpoint.
    """
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    torch.set_num_threads(1)
    import cv2

    cv2.setNumThreads(1)


def batch_loader(data: IterableDataset[Batch], cfg: TrainConfig) -> DataLoader[Batch]:
    """Whole batches (``batch_size=None``) of ``data`` drawn in ``cfg.workers`` worker processes."""
    return DataLoader(
        data,
        batch_size=None,
        num_workers=cfg.workers,
        worker_init_fn=worker_init if cfg.workers else None,
        prefetch_factor=4 if cfg.workers else None,
        persistent_workers=False,
    )


def resume_checkpoint(
    ckpt_path: Path,
    resume: bool,
    load: Callable[[Path], CheckpointFields[Any]],
    network: object,
    net: torch.nn.Module,
    opt: torch.optim.Optimizer,
    is_main: bool = True,
) -> int | None:
    """Load ``ckpt_path``'s weights and optimiser state into ``net`` and ``opt``; the iteration to go on from.

    ``None`` when there is no checkpoint yet. :class:`TrainingError` when one exists and ``resume`` is off,
    or when it was trained with another ``network`` configuration.
    """
    if not ckpt_path.is_file():
        return None
    if not resume:
        raise TrainingError(f"{ckpt_path} exists: pass --resume to continue it or choose another --out")
    old = load(ckpt_path)
    if old.network != network:
        raise TrainingError(f"{ckpt_path} was trained with {old.network}, not {network}")
    net.load_state_dict(old.model)
    if old.optimizer is not None:
        opt.load_state_dict(old.optimizer)
    if is_main:
        print(f"resuming {ckpt_path} at iteration {old.iteration}", file=sys.stderr)
    return old.iteration


def logs_up_to(run_dir: Path, iteration: int) -> dict[str, str]:
    """The text of ``run_dir``'s logs (those that exist) keeping only the records of iterations ``<= iteration``."""
    out: dict[str, str] = {}
    train_log = Path(run_dir) / TRAIN_LOG
    if train_log.is_file():
        lines = train_log.read_text().splitlines()
        kept = lines[:1] + [ln for ln in lines[1:] if ln and int(ln.split(",", 1)[0]) <= iteration]
        out[TRAIN_LOG] = "".join(ln + "\n" for ln in kept)
    val_log = Path(run_dir) / VAL_LOG
    if val_log.is_file():
        records = [ln for ln in val_log.read_text().splitlines() if ln.strip()]
        out[VAL_LOG] = "".join(ln + "\n" for ln in records if json.loads(ln)["iteration"] <= iteration)
    return out


def truncate_logs(run_dir: Path, iteration: int) -> None:
    """Drop the records of iterations after ``iteration`` from ``run_dir``'s logs (:func:`logs_up_to`).

    A run killed between two checkpoints has logged iterations its checkpoint does not hold; resumed
    from that checkpoint they are trained again, so the logs keep one record per iteration.
    """
    for name, text in logs_up_to(run_dir, iteration).items():
        if (Path(run_dir) / name).read_text() != text:
            (Path(run_dir) / name).write_text(text)


def log_validation(
    run_dir: Path, iteration: int, net: torch.nn.Module, evaluate: Callable[[], Mapping[str, Any]]
) -> None:
    """Run ``evaluate`` with ``net`` in eval mode; append its result, timed, to ``run_dir/val_log.jsonl``."""
    net.eval()
    t0 = time.perf_counter()
    res = evaluate()
    net.train()
    res = {"iteration": iteration, **res, "seconds": round(time.perf_counter() - t0, 2)}
    with (run_dir / VAL_LOG).open("a") as f:
        f.write(json.dumps(res) + "\n")
    print(f"validation @ {iteration}: {json.dumps(res)}", file=sys.stderr)


def run_loop(
    *,
    net: torch.nn.Module,
    opt: torch.optim.Optimizer,
    batches: Iterable[Batch],
    loss_of: Callable[[Batch], tuple[torch.Tensor, int]],
    cfg: TrainConfig,
    start: int,
    run_dir: Path,
    ckpt_path: Path,
    checkpoint: Callable[..., C],
    save: Callable[[Path, C], None],
    validate: Callable[[int], None],
    is_main: bool = True,
    world_size: int = 1,
    progress: bool = True,
    desc: str = "train",
    rate_key: str = "patches_s",
    on_step: Callable[[int], None] | None = None,
) -> C:
    """Iterations ``start .. cfg.iterations`` (module docstring); returns the final checkpoint.

    Args:
        net: the network whose ``state_dict`` is checkpointed (never a DDP wrapper).
        loss_of: a batch -> its loss (what ``backward`` runs on) and its number of samples.
        checkpoint: builds the checkpoint from ``model``, ``optimizer`` and ``iteration`` keywords (the
            checkpoint class with its other fields bound, e.g. by ``functools.partial``).
        save: writes a checkpoint to a path.
        validate: validation at an iteration (called on the main process only; may do nothing).
        world_size: processes drawing batches, for the samples per second of the log.
        rate_key: the progress bar's name of the samples per second.
        on_step: called with the iteration after each optimiser step (another progress display).
    """
    run_dir = Path(run_dir)

    def snapshot(iteration: int) -> C:
        model = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
        return checkpoint(model=model, optimizer=opt.state_dict(), iteration=iteration)

    if is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        truncate_logs(run_dir, start)
        new_log = not (run_dir / TRAIN_LOG).is_file()
        log_file = (run_dir / TRAIN_LOG).open("a", newline="")
        log = csv.writer(log_file, lineterminator="\n")  # as logs_up_to rewrites it on a resume
        if new_log:
            log.writerow(LOG_FIELDS)
    bar = tqdm(
        total=cfg.iterations, initial=start, disable=not (progress and is_main), mininterval=5.0,
        desc=desc, unit="it", dynamic_ncols=True,
    )  # fmt: skip
    net.train()
    iteration = start
    t_start = time.perf_counter()
    t_window, n_window, steps, loss_window = time.perf_counter(), 0, 0, 0.0
    last_ckpt = time.perf_counter()
    stream = iter(batches)
    try:
        while iteration < cfg.iterations:
            batch = next(stream)
            lr = lr_at(iteration, cfg)
            for group in opt.param_groups:
                group["lr"] = lr
            loss, n = loss_of(batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            iteration += 1
            n_window += n
            steps += 1
            loss_window += float(loss.detach())
            bar.update(1)
            if on_step is not None:
                on_step(iteration)
            if iteration % cfg.log_every == 0 or iteration == cfg.iterations:
                dt = time.perf_counter() - t_window
                rate = n_window * world_size / max(dt, 1e-9)
                mean_loss = loss_window / steps
                bar.set_postfix({"loss": f"{mean_loss:.4f}", rate_key: f"{rate:.0f}"})
                if is_main:
                    elapsed = time.perf_counter() - t_start
                    log.writerow([iteration, f"{mean_loss:.6f}", f"{lr:.6g}", f"{rate:.1f}", f"{elapsed:.1f}"])
                    log_file.flush()
                t_window, n_window, steps, loss_window = time.perf_counter(), 0, 0, 0.0
            if is_main and cfg.val_every and iteration % cfg.val_every == 0 and iteration < cfg.iterations:
                save(ckpt_path, snapshot(iteration))
                last_ckpt = time.perf_counter()
                validate(iteration)
            elif is_main and time.perf_counter() - last_ckpt > cfg.ckpt_every_s:
                save(ckpt_path, snapshot(iteration))
                last_ckpt = time.perf_counter()
    except KeyboardInterrupt:
        if is_main:
            save(ckpt_path, snapshot(iteration))
            print(f"interrupted: saved {ckpt_path} at iteration {iteration}", file=sys.stderr)
        raise
    finally:
        bar.close()
        if is_main:
            log_file.close()
    final = snapshot(iteration)
    if is_main:
        save(ckpt_path, final)
        validate(iteration)
    return final
