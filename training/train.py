"""``patchpose train``: train one object's patch-heatmap network f(θ) (paper sections 4.1 and 5.1).

::

    patchpose train --dataset BOP_DIR --object ID --out RUN_DIR [--preset cpu|paper]
                    [--iterations N] [--batch-size 64] [--lr 1e-3] [--resume]
    torchrun --nproc_per_node=N -m training.train ...     # DistributedDataParallel, same arguments

* Data: the ``train`` split of ``BOP_DIR`` (:class:`training.patches.FramePool`), batches drawn in
  DataLoader worker processes (:class:`training.patches.PatchBatches`).
* Optimisation: Adam, least-squares loss on ``H * W``-scaled heatmaps, linear warm-up then cosine
  decay of the learning rate to ``min_lr_fraction * lr``.
* Validation every ``--val-every`` iterations and at the end, on held-out renders (``--val-dataset``,
  split ``--val-split``) through the service's pipeline with a torch ``predict`` (:mod:`training.validation`).
* Outputs in ``RUN_DIR``: ``ckpt.pt`` (:mod:`training.checkpoint`, written every ``--ckpt-every-s``
  seconds, at each validation and at the end; ``--resume`` continues from it), ``train_log.csv``
  (iteration, loss, lr, patches/s, elapsed), ``val_log.jsonl`` (one JSON line per validation).
* Step: ``--precision bf16`` runs the forward pass under bfloat16 autocast (CPU or CUDA),
  ``--channels-last`` hands the patches over in channels-last order, ``--fused-adam`` fuses Adam's
  update (:mod:`training.step`); all three are recorded in the checkpoint's train config.
* Distributed: under ``torchrun`` each rank draws its own batches (seeded by rank), DDP averages the
  gradients (gloo on the CPU, NCCL on GPUs); rank 0 logs, validates and checkpoints.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from numpy.typing import NDArray
from torch.nn.parallel import DistributedDataParallel

from service.metadata import CameraIntrinsics, ModelMetadata
from training.augment import NO_AUGMENTATION, AugmentConfig
from training.bop import BopDataset, ObjectInfo
from training.checkpoint import CHECKPOINT_FILE, Checkpoint, load_checkpoint, load_init, save_checkpoint
from training.eval.scoring import model_points
from training.lineage import snapshot_history
from training.loop import LOG_FIELDS as LOG_FIELDS  # the run files' names and the schedule, re-exported
from training.loop import TRAIN_LOG as TRAIN_LOG
from training.loop import VAL_LOG as VAL_LOG
from training.loop import (
    Batch,
    TrainConfig,
    TrainingError,
    add_run_arguments,
    add_step_arguments,
    batch_loader,
    interrupt_on_sigterm,
    log_validation,
    resume_checkpoint,
    run_loop,
    train_config_from_args,
)
from training.loop import lr_at as lr_at
from training.network import (
    DEFAULT_PRESET,
    PRESETS,
    NetworkConfig,
    PatchHeatmapNet,
    WideningError,
    heatmap_loss,
    preset,
    widen_state_dict,
)
from training.patches import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    TRAIN_BACKGROUND_PHOTOS,
    FramePool,
    PatchBatches,
    SamplingConfig,
    load_background_photos,
)
from training.step import StepOptionError, StepOptions, adam, autocast, check_device, network_input
from training.symmetry import ObjectSymmetry, object_symmetry
from training.validation import ValFrame, load_val_frames, torch_predict, validate

# --------------------------------------------------------------------------------------------------
# distributed context


@dataclass(frozen=True)
class DistContext:
    """This process's place in a (possibly single-process) run."""

    rank: int
    world_size: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed() -> DistContext:
    """Join the process group when started by ``torchrun`` (``WORLD_SIZE > 1``), else a single process."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext(0, 1, torch.device("cuda" if torch.cuda.is_available() else "cpu"))
    rank = int(os.environ["RANK"])
    local = int(os.environ.get("LOCAL_RANK", rank))
    if torch.cuda.is_available():
        torch.cuda.set_device(local)
        dist.init_process_group("nccl")
        device = torch.device("cuda", local)
    else:
        dist.init_process_group("gloo")
        device = torch.device("cpu")
    return DistContext(rank, world, device)


# --------------------------------------------------------------------------------------------------
# the model's self-description


def model_metadata(
    name: str,
    info: ObjectInfo,
    net: NetworkConfig,
    camera: CameraIntrinsics,
    region_size_px: int,
    mesh_file: str | None,
    version: str = "1",
) -> ModelMetadata:
    """What the exported ONNX file will say about itself."""
    sym = object_symmetry(info)
    return ModelMetadata(
        name=name,
        version=version,
        obj_id=info.obj_id,
        architecture=f"patchpose-heatmap/{net.preset}",
        patch_size=net.patch_size,
        mean=IMAGENET_MEAN,
        std=IMAGENET_STD,
        heatmap_height=net.heatmap_size,
        heatmap_width=net.heatmap_size,
        heatmap_scale_px=net.heatmap_scale_px,
        sigma_px=net.sigma_px,
        corners_3d_mm=tuple((float(c[0]), float(c[1]), float(c[2])) for c in info.corners_3d()),
        diameter_mm=info.diameter_mm,
        symmetry=sym.kind,
        symmetries_continuous=tuple(
            {"axis": tuple(float(a) for a in s["axis"]), "offset": tuple(float(o) for o in s["offset"])}
            for s in info.symmetries_continuous
        ),
        symmetries_discrete=tuple(tuple(float(v) for v in np.asarray(S).reshape(16)) for S in info.symmetries_discrete),
        camera=camera,
        region_size_px=region_size_px,
        mesh_file=mesh_file,
    )


def region_size_from_frames(dataset: BopDataset, obj_id: int, scale_px: int, quantile: float = 0.75) -> int:
    """Side (px, a multiple of ``scale_px``) of the pose region: a quantile of the object's box size."""
    sizes = [max(i.bbox_obj[2], i.bbox_obj[3]) for f in dataset.frames() for i in f.instances if i.obj_id == obj_id]
    if not sizes:
        raise TrainingError(f"no instance of object {obj_id} in {dataset.split_dir}")
    side = float(np.quantile(sizes, quantile))
    return int(math.ceil(side / scale_px) * scale_px)


def camera_of(dataset: BopDataset) -> CameraIntrinsics:
    """Intrinsics and image size of the first frame of the split (the training renders' camera)."""
    frame = dataset.frames()[0]
    h, w = dataset.rgb(frame).shape[:2]
    K = frame.K
    return CameraIntrinsics(fx=K[0, 0], fy=K[1, 1], cx=K[0, 2], cy=K[1, 2], width=w, height=h)


def distance_range_mm(dataset: BopDataset, obj_id: int) -> tuple[float, float]:
    z = [float(i.t_m2c[2]) for f in dataset.frames() for i in f.instances if i.obj_id == obj_id]
    return min(z), max(z)


# --------------------------------------------------------------------------------------------------
# the training loop


@dataclass
class RunInputs:
    """Everything the loop needs, built by :func:`prepare_run` (or by a test)."""

    net_config: NetworkConfig
    sampling: SamplingConfig
    pool: FramePool
    backgrounds: list[NDArray[np.uint8]]
    meta: ModelMetadata
    mesh_path: str
    symmetry: ObjectSymmetry
    val_frames: list[ValFrame]
    val_points: NDArray[np.float64] | None
    extra: dict[str, Any]


class ScaledHeatmaps(torch.nn.Module):
    """``net.forward_raw`` as a module's forward, so DDP's gradient hooks see the training pass."""

    def __init__(self, net: PatchHeatmapNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.net.forward_raw(patches)


def step_loss(
    model: Callable[[torch.Tensor], torch.Tensor],
    config: NetworkConfig,
    batch: Batch,
    step: StepOptions,
    device: torch.device,
) -> torch.Tensor:
    """The loss of one batch (:func:`training.network.heatmap_loss`, fp32) with ``model`` (patches -> raw output)
    run as ``step`` says: the patches in its memory order, the forward pass under its autocast."""
    x = network_input(batch["patches"], step, device)
    y = batch["targets_scaled"].to(device, non_blocking=True)
    with autocast(step, device):
        raw = model(x)
    return heatmap_loss(config, raw.float(), y)


def run_training(
    inputs: RunInputs,
    cfg: TrainConfig,
    run_dir: Path,
    ctx: DistContext,
    resume: bool,
    progress: bool = True,
    init: Path | None = None,
    on_step: Callable[[int], None] | None = None,
) -> Checkpoint:
    """Train (or resume) and return the final checkpoint; rank 0 writes ``run_dir``.

    ``on_step``: called with the iteration after each step (:func:`training.loop.run_loop`).

    ``init``: a checkpoint (or an exported model directory) whose weights a new run starts from, its
    optimiser state and iteration unused (a fresh schedule). The network must be the same up to the
    target σ and the layer widths; wider layers are grown function-preservingly
    (:func:`training.network.widen_state_dict`).
    Ignored when ``resume`` finds ``run_dir``'s checkpoint.
    """
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    run_dir = Path(run_dir)
    ckpt_path = run_dir / CHECKPOINT_FILE
    step = cfg.step_options
    try:
        check_device(step, ctx.device)
    except StepOptionError as exc:
        raise TrainingError(str(exc)) from exc
    net = PatchHeatmapNet(inputs.net_config).to(ctx.device)
    opt = adam(net.parameters(), cfg.lr, step)
    resumed = resume_checkpoint(ckpt_path, resume, load_checkpoint, inputs.net_config, net, opt, ctx.is_main)
    start = 0 if resumed is None else resumed
    if resumed is None and init is not None:
        base = load_init(init)
        comparable = ("sigma_px", "fc_sizes", "conv_channels")
        same = {k: getattr(inputs.net_config, k) for k in comparable}
        if dataclasses.replace(base.network, **same) != inputs.net_config:
            raise TrainingError(f"--init {init} has the network {base.network}, not {inputs.net_config}")
        try:
            net.load_state_dict(widen_state_dict(base.model, net))
        except WideningError as exc:
            raise TrainingError(f"--init {init}: {exc}") from exc
        if ctx.is_main:
            print(f"starting from the weights of {init} (iteration {base.iteration})", file=sys.stderr)
            if Path(init).is_dir():  # its history as it is now: a later export may replace the directory
                snapshot_history(Path(init), run_dir)
    elif resumed is None and resume and ctx.is_main:
        print(f"--resume: no checkpoint in {run_dir} yet, starting from iteration 0", file=sys.stderr)
    scaled = ScaledHeatmaps(net)
    model: torch.nn.Module = DistributedDataParallel(scaled) if ctx.world_size > 1 else scaled

    data = PatchBatches(inputs.pool, inputs.backgrounds, inputs.net_config, inputs.sampling, cfg.seed, ctx.rank, start)
    train_dict = {
        **dataclasses.asdict(cfg),
        "sampling": dataclasses.asdict(inputs.sampling),
        "world_size": ctx.world_size,
        **inputs.extra,
    }

    def loss_of(batch: Batch) -> tuple[torch.Tensor, int]:
        return step_loss(model, inputs.net_config, batch, step, ctx.device), len(batch["patches"])

    def run_validation(iteration: int) -> None:
        pts = inputs.val_points
        if not inputs.val_frames or pts is None:
            return
        log_validation(run_dir, iteration, net, lambda: validate(
            torch_predict(net, ctx.device), inputs.meta, inputs.val_frames, pts,
            inputs.symmetry, cfg.val_detect, cfg.val_num_patches, seed=cfg.seed,
        ))  # fmt: skip

    return run_loop(
        net=net, opt=opt, batches=batch_loader(data, cfg), loss_of=loss_of, cfg=cfg, start=start,
        run_dir=run_dir, ckpt_path=ckpt_path,
        checkpoint=functools.partial(
            Checkpoint, network=inputs.net_config, train=train_dict, meta=inputs.meta, mesh_path=inputs.mesh_path
        ),
        save=save_checkpoint, validate=run_validation, is_main=ctx.is_main, world_size=ctx.world_size,
        progress=progress, on_step=on_step,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------------
# command line


def prepare_run(args: argparse.Namespace) -> tuple[RunInputs, TrainConfig]:
    """Load the dataset, build the pool, the metadata and the validation set from the arguments."""
    dataset = BopDataset(args.dataset, args.train_split)
    if args.object not in dataset.models_info:
        raise TrainingError(f"object {args.object} is not in {dataset.root}/models/models_info.json")
    info = dataset.models_info[args.object]
    overrides: dict[str, Any] = {} if args.sigma_px is None else {"sigma_px": args.sigma_px}
    if args.batch_norm:
        overrides["batch_norm"] = True
    if args.output is not None:
        overrides["output"] = args.output
    if args.decoder is not None:
        overrides["decoder"] = args.decoder
        if args.decoder == "direct":
            overrides["seed_size"] = args.seed_size
    if args.fc_sizes is not None:
        overrides["fc_sizes"] = tuple(args.fc_sizes)
    if args.conv_channels is not None:
        overrides["conv_channels"] = tuple(args.conv_channels)
    if args.patch_size is not None:
        overrides["patch_size"] = args.patch_size
    net_cfg = preset(args.preset, **overrides)
    symmetry = object_symmetry(info)
    sampling = SamplingConfig(
        batch_size=args.batch_size,
        frames_per_batch=args.frames_per_batch,
        background_photo_fraction=args.background_fraction,
        augment=NO_AUGMENTATION
        if args.no_augment
        else AugmentConfig(rotation_deg=args.rotation_deg, sensor_probability=args.sensor_probability),
    )
    pool = FramePool.from_bop(
        dataset, args.object, info.corners_3d(), symmetry, sampling.near_margin_px, net_cfg.patch_size,
        max_frames=args.max_frames,
    )  # fmt: skip
    backgrounds = load_background_photos(TRAIN_BACKGROUND_PHOTOS) if args.background_fraction > 0 else []
    mesh_path = dataset.model_path(args.object)
    region = region_size_from_frames(dataset, args.object, net_cfg.heatmap_scale_px)
    name = args.name or f"obj_{args.object:06d}"
    meta = model_metadata(name, info, net_cfg, camera_of(dataset), region, mesh_path.name)
    cfg = train_config_from_args(
        args, val_detect=args.val_detect, precision=args.precision, channels_last=args.channels_last,
        fused_adam=args.fused_adam,
    )  # fmt: skip
    val_frames: list[ValFrame] = []
    val_points = None
    if args.val_images > 0:
        val_ds = BopDataset(args.val_dataset or args.dataset, args.val_split)
        val_frames = load_val_frames(val_ds, args.object, args.val_images, region)
        if not val_frames:
            raise TrainingError(f"no validation frame of object {args.object} in {val_ds.split_dir}")
        val_points = model_points(mesh_path, 2000)
    extra = {
        "dataset": str(Path(args.dataset).resolve()),
        "train_split": args.train_split,
        "object": args.object,
        "train_frames": len(pool),
        "val_dataset": str(Path(args.val_dataset or args.dataset).resolve()),
        "val_split": args.val_split,
        "distance_range_mm": distance_range_mm(dataset, args.object),
        "init": None if args.init is None else str(Path(args.init).resolve()),
    }
    return (
        RunInputs(
            net_cfg,
            sampling,
            pool,
            backgrounds,
            meta,
            str(mesh_path.resolve()),
            symmetry,
            val_frames,
            val_points,
            extra,
        ),
        cfg,
    )


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="patchpose train", description=__doc__.splitlines()[0])
    add_run_arguments(p, val_split_default="test")
    add_step_arguments(p)
    p.add_argument("--preset", choices=sorted(PRESETS), default=DEFAULT_PRESET, help="network preset")
    p.add_argument("--name", default=None, help="model name (default obj_XXXXXX)")
    p.add_argument("--sigma-px", type=float, default=None, help="override the preset's target sigma (px)")
    p.add_argument("--batch-norm", action="store_true", help="batch normalisation after each convolution")
    p.add_argument("--decoder", choices=("residual", "direct"), default=None, help="override the preset's decoder")
    p.add_argument("--seed-size", type=int, default=16, help="coarse map side of the direct decoder")
    p.add_argument(
        "--fc-sizes", type=int, nargs=2, default=None, metavar=("FC1", "FC2"), help="override the preset's FC widths"
    )
    p.add_argument(
        "--conv-channels", type=int, nargs="+", default=None, metavar="C", help="override the preset's encoder widths"
    )
    p.add_argument(
        "--patch-size", type=int, default=None, metavar="PX",
        help="override the preset's patch side (px, a multiple of 2^len(conv channels))",
    )  # fmt: skip
    p.add_argument(
        "--output", choices=("linear", "softmax"), default=None,
        help="override the preset's output: linear + least squares (paper) or softmax + cross-entropy",
    )  # fmt: skip
    p.add_argument(
        "--init", type=Path, default=None, metavar="CKPT",
        help="start from this checkpoint's (or exported model directory's) weights (same network) with a fresh "
        "optimiser and schedule",
    )  # fmt: skip
    p.add_argument(
        "--rotation-deg", type=float, default=AugmentConfig.rotation_deg,
        help=f"patch in-plane rotation augmentation, ± degrees (default {AugmentConfig.rotation_deg:g})",
    )  # fmt: skip
    p.add_argument(
        "--sensor-probability", type=float, default=AugmentConfig.sensor_probability, metavar="P",
        help="chance that a training frame goes through the camera effects of training.sensor (white balance, "
        f"exposure, gamma, vignetting, noise, blur, JPEG) before its patches are cut "
        f"(default {AugmentConfig.sensor_probability:g}: off)",
    )  # fmt: skip
    p.add_argument("--frames-per-batch", type=int, default=SamplingConfig.frames_per_batch)
    p.add_argument("--background-fraction", type=float, default=SamplingConfig.background_photo_fraction)
    p.add_argument("--val-detect", action="store_true", help="validate with detection in the loop")
    p.add_argument("--no-augment", action="store_true", help="no patch-level augmentation")
    return p.parse_args(list(argv))


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    interrupt_on_sigterm()  # a killed run saves its checkpoint like Ctrl-C
    ctx = init_distributed()
    try:
        inputs, cfg = prepare_run(args)
        run_training(inputs, cfg, args.out, ctx, args.resume, progress=not args.no_progress, init=args.init)
    except TrainingError as exc:
        print(f"patchpose train: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        if ctx.world_size > 1 and dist.is_initialized():
            dist.destroy_process_group()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
