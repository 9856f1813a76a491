"""``patchpose train-baseline``: train a holistic baseline (BB8 or CPM) on one object's BOP data.

::

    patchpose train-baseline --kind bb8|cpm --dataset BOP_DIR --object ID --out RUN_DIR
                             [--iterations N] [--batch-size 64] [--lr 1e-3] [--resume] [--workers 1] [--threads 2]

* Data: the same ``train`` split and crops as ``patchpose train`` (:class:`training.baselines.data.RegionPool`),
  one jittered region per sample, batches drawn in DataLoader worker processes.
* Region: the square of side ``ceil(region_scale * region_size_from_frames(...))`` px (the patch model's
  region logic, :func:`training.train.region_size_from_frames`, scaled so the whole box fits), resized to
  ``input_size`` px; it is the exported model's ``region_size_px``.
* Optimisation: Adam, the kind's least-squares loss, the patch network's schedule
  (:class:`training.loop.TrainConfig`, :func:`training.loop.lr_at`: warm-up then cosine decay) and loop
  (:func:`training.loop.run_loop`: logging, checkpoint cadence, validation).
* Validation every ``--val-every`` iterations and at the end: :func:`training.eval.run.evaluate_models` (the
  ``patchpose eval`` code) with a :class:`training.baselines.runtime.HolisticEstimator` on a torch ``predict`` and the
  ground-truth region, on the first ``--val-images`` images of ``--val-split``.
* Outputs in ``RUN_DIR``: ``ckpt.pt`` (:mod:`training.baselines.checkpoint`, written every ``--ckpt-every-s``
  seconds, at each validation and at the end; ``--resume`` continues it), ``train_log.csv`` (the patch
  network's columns; ``patches_per_s`` counts regions), ``val_log.jsonl``.

Single process (no DDP): the baselines are small.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from service.metadata import CameraIntrinsics, ModelMetadata
from training.augment import NO_AUGMENTATION, AugmentConfig
from training.baselines.checkpoint import (
    HolisticCheckpoint,
    build_network,
    load_holistic_checkpoint,
    save_holistic_checkpoint,
)
from training.baselines.config import PRESETS, HolisticConfig, preset
from training.baselines.data import RegionBatches, RegionPool, RegionSamplingConfig
from training.baselines.runtime import HolisticEstimator
from training.bop import BopDataset, ObjectInfo
from training.checkpoint import CHECKPOINT_FILE
from training.eval.config import EvalConfig
from training.eval.estimators import EvalModel
from training.eval.run import evaluate_models
from training.loop import (
    Batch,
    TrainConfig,
    TrainingError,
    add_run_arguments,
    batch_loader,
    interrupt_on_sigterm,
    log_validation,
    resume_checkpoint,
    run_loop,
    train_config_from_args,
)
from training.network import PRESETS as PATCH_PRESETS
from training.symmetry import object_symmetry
from training.train import (
    DEFAULT_PRESET,
    camera_of,
    distance_range_mm,
    model_metadata,
    region_size_from_frames,
    torch_predict,
)


def baseline_metadata(
    name: str,
    info: ObjectInfo,
    config: HolisticConfig,
    camera: CameraIntrinsics,
    region_size_px: int,
    mesh_file: str | None,
    version: str = "1",
) -> ModelMetadata:
    """What the exported ONNX file will say about itself.

    The object's description (corners, diameter, symmetries) and the camera are
    :func:`training.train.model_metadata`'s; the network's fields are the baseline's.
    """
    base = model_metadata(name, info, PATCH_PRESETS[DEFAULT_PRESET], camera, region_size_px, mesh_file, version)
    fields = base.model_dump()
    fields.update(
        architecture=f"patchpose-holistic/{config.kind}",
        family=config.family,
        input_size=config.input_size,
        patch_size=config.input_size,
        input_name="regions",
        output_name=config.output_name,
        heatmap_height=config.heatmap_size,
        heatmap_width=config.heatmap_size,
        heatmap_scale_px=config.heatmap_stride,
        sigma_px=config.sigma_px,
    )
    return ModelMetadata.model_validate(fields)


def baseline_region_size(dataset: BopDataset, obj_id: int, config: HolisticConfig) -> int:
    """Side (px) of the holistic region: ``region_scale`` times :func:`training.train.region_size_from_frames`."""
    return math.ceil(config.region_scale * region_size_from_frames(dataset, obj_id, 1))


def validate(
    net: torch.nn.Module, meta: ModelMetadata, dataset: BopDataset, images: int, device: torch.device, seed: int = 0
) -> dict[str, Any]:
    """``patchpose eval --gt-region`` of ``net`` on the first ``images`` frames of ``dataset``: rates and medians."""
    model = EvalModel(meta=meta, estimator=HolisticEstimator(meta, torch_predict(net, device)))
    config = EvalConfig(split=dataset.split, limit=images, gt_region=True, seed=seed, progress=False)
    summary = evaluate_models(dataset, [model], config).metrics["objects"][meta.name]["summary"]
    errors = summary["errors"] or {}
    return {
        "n_images": summary["n_images"],
        "detection": "ground-truth region",
        "proj_2d_5px": summary["proj_2d_5px"],
        "add_adi_10pct": summary["add_adi_10pct"],
        "median_proj_2d_px": (errors.get("proj_2d_px") or {}).get("median"),
        "pose_rate": summary["pose_rate"],
    }


@dataclass
class BaselineInputs:
    """Everything the loop needs, built by :func:`prepare_run` (or by a test)."""

    config: HolisticConfig
    sampling: RegionSamplingConfig
    pool: RegionPool
    meta: ModelMetadata
    mesh_path: str
    val_dataset: BopDataset | None  # None: no validation (``--val-images 0``)
    extra: dict[str, Any]


def run_training(
    inputs: BaselineInputs, cfg: TrainConfig, run_dir: Path, resume: bool, progress: bool = True
) -> HolisticCheckpoint:
    """Train (or resume) and return the final checkpoint; writes ``run_dir``."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    run_dir = Path(run_dir)
    ckpt_path = run_dir / CHECKPOINT_FILE
    net = build_network(inputs.config).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    start = resume_checkpoint(ckpt_path, resume, load_holistic_checkpoint, inputs.config, net, opt) or 0
    data = RegionBatches(inputs.pool, inputs.config, inputs.sampling, cfg.seed, start)
    train_dict = {**dataclasses.asdict(cfg), "sampling": dataclasses.asdict(inputs.sampling), **inputs.extra}

    def loss_of(batch: Batch) -> tuple[torch.Tensor, int]:
        x = batch["inputs"].to(device, non_blocking=True)
        return net.training_loss(x, batch["targets"].to(device, non_blocking=True)), len(x)

    def run_validation(iteration: int) -> None:
        val_dataset = inputs.val_dataset
        if val_dataset is None or cfg.val_images <= 0:
            return
        log_validation(
            run_dir, iteration, net, lambda: validate(net, inputs.meta, val_dataset, cfg.val_images, device, cfg.seed)
        )

    return run_loop(
        net=net, opt=opt, batches=batch_loader(data, cfg), loss_of=loss_of, cfg=cfg, start=start,
        run_dir=run_dir, ckpt_path=ckpt_path,
        checkpoint=functools.partial(
            HolisticCheckpoint, network=inputs.config, train=train_dict, meta=inputs.meta, mesh_path=inputs.mesh_path
        ),
        save=save_holistic_checkpoint, validate=run_validation, progress=progress,
        desc=f"train {inputs.config.kind}", rate_key="regions_s",
    )  # fmt: skip


def prepare_run(args: argparse.Namespace) -> tuple[BaselineInputs, TrainConfig]:
    """Load the dataset, build the region pool, the metadata and the validation set from the arguments."""
    dataset = BopDataset(args.dataset, args.train_split)
    if args.object not in dataset.models_info:
        raise TrainingError(f"object {args.object} is not in {dataset.root}/models/models_info.json")
    info = dataset.models_info[args.object]
    overrides: dict[str, Any] = {}
    if args.input_size is not None:
        overrides["input_size"] = args.input_size
    if args.region_scale is not None:
        overrides["region_scale"] = args.region_scale
    config = preset(args.kind, **overrides)
    augment = NO_AUGMENTATION if args.no_augment else AugmentConfig(rotation_deg=args.rotation_deg)
    sampling = RegionSamplingConfig(batch_size=args.batch_size, shift_fraction=args.shift_fraction, augment=augment)
    side = baseline_region_size(dataset, args.object, config)
    pool = RegionPool.from_bop(
        dataset, args.object, info.corners_3d(), object_symmetry(info), side, sampling, max_frames=args.max_frames
    )
    mesh_path = dataset.model_path(args.object)
    name = args.name or f"obj_{args.object:06d}_{args.kind}"
    meta = baseline_metadata(name, info, config, camera_of(dataset), side, mesh_path.name)
    cfg = train_config_from_args(args)
    val_dataset = BopDataset(args.val_dataset or args.dataset, args.val_split) if args.val_images > 0 else None
    extra = {
        "kind": args.kind,
        "dataset": str(Path(args.dataset).resolve()),
        "train_split": args.train_split,
        "object": args.object,
        "train_frames": len(pool),
        "region_size_px": side,
        "val_dataset": str(Path(args.val_dataset or args.dataset).resolve()),
        "val_split": args.val_split,
        "distance_range_mm": distance_range_mm(dataset, args.object),
    }
    return BaselineInputs(config, sampling, pool, meta, str(mesh_path.resolve()), val_dataset, extra), cfg


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="patchpose train-baseline", description=__doc__.splitlines()[0])
    add_run_arguments(p, val_split_default="val")
    p.add_argument("--kind", choices=sorted(PRESETS), required=True, help="bb8 (corner regression) or cpm (heatmaps)")
    p.add_argument("--name", default=None, help="model name (default obj_XXXXXX_KIND)")
    p.add_argument("--input-size", type=int, default=None, help="override the preset's network input side (px)")
    p.add_argument("--region-scale", type=float, default=None, help="override the preset's region side factor")
    p.add_argument(
        "--shift-fraction", type=float, default=RegionSamplingConfig.shift_fraction,
        help="region centre jitter, ± this times the side per axis",
    )  # fmt: skip
    p.add_argument("--rotation-deg", type=float, default=AugmentConfig.rotation_deg, help="in-plane rotation, ± deg")
    p.add_argument("--no-augment", action="store_true", help="no rotation-scale, HSV or noise augmentation")
    return p.parse_args(list(argv))


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    interrupt_on_sigterm()  # a killed run saves its checkpoint like Ctrl-C
    try:
        inputs, cfg = prepare_run(args)
        run_training(inputs, cfg, args.out, args.resume, progress=not args.no_progress)
    except TrainingError as exc:
        print(f"patchpose train-baseline: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
