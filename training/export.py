"""``patchpose export``: a training checkpoint -> ``models/NAME/`` for the service.

::

    patchpose export --checkpoint RUN_DIR/ckpt.pt --out models/NAME/ [--version 1] [--opset 17]

Writes into ``--out``:

* ``model.onnx``: f(θ) with a dynamic batch axis, input ``patches`` ``(N, 3, P, P)`` float32 (normalised
  as the metadata says), output ``heatmaps`` ``(N, 8, H, W)`` float32 in probability per cell, and the
  :class:`service.metadata.ModelMetadata` of the checkpoint in ``metadata_props`` (``name`` is the
  output directory's name, ``mesh_file`` the copied mesh);
* the object's mesh (copied from the checkpoint's ``mesh_path``, same file name);
* ``config.json``: the network and training configuration, the metadata, the camera and distance
  range of the training renders, and the heatmap reach;
* one ``train_log.csv`` and one ``val_log.jsonl`` for every training phase of the model (the layout of
  :mod:`training.lineage`: a leading ``phase`` column, a ``"phase"`` key in each validation record; oldest
  phase 1). The phases are the checkpoint's run and, when it started from another checkpoint (``patchpose
  train --init``), each earlier run, their logs read from beside their checkpoints and cut at the
  checkpoint's iteration (for an earlier phase, the iteration the next phase started from); when the oldest
  run started from an exported model directory (``--init models/NAME``), that directory's phases and logs
  come first, as the run's snapshot recorded them when it started. ``config.json`` lists the phases when
  there is more than one. The directory's previous logs are replaced, old-layout ``phase<k>_*`` logs too;
* with ``--eval-report LABEL:EVAL_DIR:ROOT:SPLIT`` (repeatable; ``EVAL_DIR`` written by ``patchpose eval``
  for this model on that BOP split): ``validation.json``, per label the ``patchpose eval`` summary of
  the model and its occlusion breakdown (for a symmetric object eval already measures the 2D error
  against the closest symmetric ground truth);
* with ``--samples ROOT:SPLIT:N`` (repeatable): ``samples/`` with the first ``N`` images of that BOP
  split showing the object (``<scene>_<im>.png``, RGB) and ``samples/gt.json``: per image file its
  BOP ground truth of the object (``K``, ``R_m2c``, ``t_m2c`` mm, ``obj_id``, ``visib_fract``, source).

The ONNX graph is traced with ``torch.onnx.export(..., dynamo=False)`` and checked with ``onnx.checker``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import onnx
import torch

from service.metadata import ModelMetadata
from service.model import MODEL_FILE, OnnxModel
from training.bop import BopDataset
from training.checkpoint import Checkpoint, CheckpointError, CheckpointFields, load_checkpoint
from training.lineage import (
    CONFIG_FILE,
    RUN_LOGS,
    LineageError,
    PhaseLogs,
    inherited_history,
    join_phase_logs,
    replace_logs,
    training_phases,
)
from training.loop import logs_up_to
from training.mesh import mesh_files
from training.patches import FramePool, corner_reachability
from training.symmetry import object_symmetry

SAMPLES_DIR = "samples"
SAMPLES_GT = "gt.json"
VALIDATION_FILE = "validation.json"
DEFAULT_OPSET = 17

C = TypeVar("C", bound=CheckpointFields[Any])


class ExportError(RuntimeError):
    """The checkpoint cannot be exported (missing mesh, invalid name, ...)."""


def export_onnx(ckpt: Checkpoint, meta: ModelMetadata, path: Path, opset: int = DEFAULT_OPSET) -> None:
    """Write the checkpoint's network to ``path`` as ONNX with ``meta`` in its ``metadata_props``."""
    c = ckpt.network
    write_onnx(ckpt.build_network(), torch.zeros(2, 3, c.patch_size, c.patch_size), meta, path, opset)


def write_onnx(net: torch.nn.Module, example: torch.Tensor, meta: ModelMetadata, path: Path, opset: int) -> None:
    """Trace ``net`` (eval mode) on ``example`` into ``path``: dynamic batch axis, ``meta`` in ``metadata_props``."""
    with warnings.catch_warnings():
        # the TorchScript exporter (dynamo=False) is chosen on purpose; it warns that it is the legacy one
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            net,
            (example,),
            str(path),
            input_names=[meta.input_name],
            output_names=[meta.output_name],
            dynamic_axes={meta.input_name: {0: "batch"}, meta.output_name: {0: "batch"}},
            opset_version=opset,
            dynamo=False,
        )
    write_metadata(path, meta)


def write_metadata(path: Path, meta: ModelMetadata) -> None:
    """Replace the ``metadata_props`` of the ONNX file at ``path`` by ``meta``'s (the graph is unchanged)."""
    model = onnx.load(str(path))
    del model.metadata_props[:]
    for key, value in meta.to_props().items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    model.producer_name = "patchpose"
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def training_reachability(ckpt: Checkpoint, max_frames: int = 100) -> float | None:
    """:func:`training.patches.corner_reachability` on the first training images (``None`` without the data)."""
    root, split = ckpt.train.get("dataset"), ckpt.train.get("train_split")
    if root is None or split is None or not (Path(root) / split).is_dir():
        return None
    ds = BopDataset(Path(root), split)
    info = ds.models_info[ckpt.meta.obj_id]
    pool = FramePool.from_bop(
        ds, info.obj_id, info.corners_3d(), object_symmetry(info), patch_size=ckpt.network.patch_size,
        max_frames=max_frames,
    )  # fmt: skip
    return corner_reachability(pool, ckpt.network, np.random.default_rng(0))


def phase_logs(path: Path, up_to_iteration: int) -> PhaseLogs:
    """The logs beside checkpoint ``path`` (those that exist), keeping the records of iterations ``<= up_to_iteration``.

    A phase's logs as its run wrote them (:func:`training.loop.logs_up_to`).
    """
    return logs_up_to(Path(path).parent, up_to_iteration)


def load_for_export(ckpt_path: Path, load: Callable[[Path], C]) -> C:
    """``load(ckpt_path)``, its :class:`training.checkpoint.CheckpointError` as an :class:`ExportError`."""
    try:
        return load(ckpt_path)
    except CheckpointError as exc:
        raise ExportError(str(exc)) from exc


def exported_metadata(ckpt: CheckpointFields[Any], out_dir: Path, version: str) -> tuple[ModelMetadata, Path]:
    """The checkpoint's metadata named after ``out_dir`` (``version``, ``mesh_file``) and its existing mesh."""
    mesh = Path(ckpt.mesh_path)
    if not mesh.is_file():
        raise ExportError(f"the checkpoint's mesh {mesh} does not exist")
    try:
        meta = ckpt.meta.model_copy(update={"name": out_dir.name, "version": version, "mesh_file": mesh.name})
        meta = ModelMetadata.model_validate(meta.model_dump())
    except ValueError as exc:
        raise ExportError(f"cannot name the model {out_dir.name!r}: {exc}") from exc
    return meta, mesh


def copy_mesh_files(mesh: Path, out_dir: Path) -> None:
    """Copy the mesh and its textures into ``out_dir``."""
    for f in mesh_files(mesh):
        shutil.copyfile(f, Path(out_dir) / f.name)


def copy_run_files(mesh: Path, ckpt_path: Path, out_dir: Path) -> None:
    """Copy the mesh with its textures and the run's logs (:data:`RUN_LOGS`, when present) into ``out_dir``.

    The logs as the run wrote them: for a model of one run without a history (``patchpose export-baseline``);
    :func:`export` writes the logs of every phase instead (:func:`training.lineage.join_phase_logs`).
    """
    copy_mesh_files(mesh, out_dir)
    for log in RUN_LOGS:  # the training run's logs travel with the model
        if (Path(ckpt_path).parent / log).is_file():
            shutil.copyfile(Path(ckpt_path).parent / log, out_dir / log)


def checkpoint_config(ckpt: CheckpointFields[Any], meta: ModelMetadata) -> dict[str, Any]:
    """The ``config.json`` fields of any checkpoint: what produced the model and the camera it assumes."""
    return {
        "name": meta.name,
        "iterations": ckpt.iteration,
        "network": ckpt.network.to_dict(),
        "train": ckpt.train,
        "metadata": meta.model_dump(mode="json"),
        "camera": meta.camera.model_dump(mode="json"),
        "distance_range_mm": ckpt.train.get("distance_range_mm"),
    }


def export_config(ckpt: Checkpoint, meta: ModelMetadata) -> dict[str, Any]:
    """The ``config.json`` content: :func:`checkpoint_config` and the heatmap geometry the model assumes."""
    c = ckpt.network
    return {
        **checkpoint_config(ckpt, meta),
        "heatmap_reach_px": {
            "extent_px": c.extent_px,
            "from_patch_centre_px": [
                -c.heatmap_size // 2 * c.heatmap_scale_px,
                (c.heatmap_size // 2 - 1) * c.heatmap_scale_px,
            ],
            "reachable_fraction_on_training_images": training_reachability(ckpt),
            "unreachable_corners": (
                "a corner outside a patch's heatmap keeps only the Gaussian mass inside it (none, far outside): "
                "that patch says nothing about the corner, the other patches of the region do"
            ),
        },
        "heatmap_units": meta.heatmap_units,
    }


def write_samples(out_dir: Path, obj_id: int, sources: Sequence[tuple[Path, str, int]]) -> Path:
    """Copy test images showing ``obj_id`` and their ground truth into ``out_dir/samples/``; returns gt.json."""
    samples = Path(out_dir) / SAMPLES_DIR
    samples.mkdir(parents=True, exist_ok=True)
    gt: dict[str, Any] = {}
    for root, split, n in sources:
        ds = BopDataset(root, split)
        frames = [f for f in ds.frames() if any(i.obj_id == obj_id for i in f.instances)][:n]
        if len(frames) < n:
            raise ExportError(f"{root}/{split} has only {len(frames)} images of object {obj_id}, asked {n}")
        for f in frames:
            inst = next(i for i in f.instances if i.obj_id == obj_id)
            name = f"{Path(root).name}_{split}_{f.scene_id:06d}_{f.im_id:06d}.png"
            src = ds.rgb_path(f)
            if src.suffix != ".png":
                raise ExportError(f"{src}: samples are PNG files")
            shutil.copyfile(src, samples / name)
            gt[name] = {
                "K": f.K.tolist(),
                "R_m2c": inst.R_m2c.tolist(),
                "t_m2c": inst.t_m2c.tolist(),
                "obj_id": inst.obj_id,
                "visib_fract": inst.visib_fract,
                "bbox_obj": list(inst.bbox_obj),
                "source": {"dataset": Path(root).name, "split": split, "scene_id": f.scene_id, "im_id": f.im_id},
            }
    path = samples / SAMPLES_GT
    path.write_text(json.dumps(gt, indent=2) + "\n")
    return path


def write_validation(out_dir: Path, reports: Sequence[tuple[str, Path, Path, str]]) -> Path:
    """``out_dir/validation.json`` from ``patchpose eval`` outputs ``(label, eval_dir, bop_root, split)``."""
    meta = OnnxModel.load(Path(out_dir) / MODEL_FILE).meta
    out: dict[str, Any] = {
        "model": meta.name,
        "note": (
            "summary: patchpose eval (detection in the loop, the service's pipeline on the exported ONNX, "
            "with the pipeline settings given; rescale, weighted_pnp: the model's metadata.rescale and "
            "metadata.corner_noise calibrations; refine: the silhouette refinement with the model's mesh); "
            "rates are fractions; for symmetric objects the 2D error is against the closest symmetric ground truth"
        ),
    }
    for label, eval_dir, root, split in reports:
        report = json.loads((Path(eval_dir) / "metrics.json").read_text())
        if meta.name not in report["objects"]:
            raise ExportError(f"{eval_dir}/metrics.json has no results for {meta.name!r}")
        obj = report["objects"][meta.name]
        out[label] = {
            "dataset": f"{Path(root).name}/{split}",
            "pipeline": report["config"]["pipeline"],
            "summary": obj["summary"],
            "by_occlusion": obj["by_occlusion"],
        }
    path = Path(out_dir) / VALIDATION_FILE
    path.write_text(json.dumps(out, indent=2, allow_nan=False) + "\n")
    return path


def parse_report_source(text: str) -> tuple[str, Path, Path, str]:
    """``LABEL:EVAL_DIR:ROOT:SPLIT`` -> ``(LABEL, Path(EVAL_DIR), Path(ROOT), SPLIT)``."""
    parts = text.split(":")
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(f"expected LABEL:EVAL_DIR:ROOT:SPLIT, got {text!r}")
    return parts[0], Path(parts[1]), Path(parts[2]), parts[3]


def parse_sample_source(text: str) -> tuple[Path, str, int]:
    """``ROOT:SPLIT:N`` -> ``(Path(ROOT), SPLIT, N)``."""
    try:
        root, split, n = text.rsplit(":", 2)
        return Path(root), split, int(n)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected ROOT:SPLIT:N, got {text!r}") from exc


def export(ckpt_path: Path, out_dir: Path, version: str = "1", opset: int = DEFAULT_OPSET) -> Path:
    """Export ``ckpt_path`` into ``out_dir`` (see the module docstring); returns the ONNX path."""
    ckpt = load_for_export(ckpt_path, load_checkpoint)
    out_dir = Path(out_dir)
    meta, mesh = exported_metadata(ckpt, out_dir, version)
    out_dir.mkdir(parents=True, exist_ok=True)
    onnx_path = out_dir / MODEL_FILE
    try:
        phases = training_phases(ckpt_path, ckpt)
        inherited, inherited_logs = inherited_history(*phases[0])
        logs: dict[int, PhaseLogs] = dict(inherited_logs)
        for k, (path, phase) in enumerate(phases, start=len(inherited) + 1):
            if own := phase_logs(path, phase.iteration):
                logs[k] = own
        joined = join_phase_logs(logs)  # before anything is written: a history that cannot be joined stops here
    except LineageError as exc:
        raise ExportError(str(exc)) from exc
    export_onnx(ckpt, meta, onnx_path, opset)
    copy_mesh_files(mesh, out_dir)
    replace_logs(out_dir, joined)
    config = export_config(ckpt, meta)
    if len(inherited) + len(phases) > 1:
        config["phases"] = inherited + [
            {"phase": k, "iterations": p.iteration, "network": p.network.to_dict(), "train": p.train}
            for k, (_, p) in enumerate(phases, start=len(inherited) + 1)
        ]
    (out_dir / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n")
    return onnx_path


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="patchpose export", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="RUN_DIR/ckpt.pt")
    p.add_argument("--out", type=Path, required=True, help="models/NAME/ (NAME becomes the model's name)")
    p.add_argument("--version", default="1")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET)
    p.add_argument(
        "--samples", type=parse_sample_source, action="append", default=[], metavar="ROOT:SPLIT:N",
        help="copy the first N images of a BOP split (and their ground truth) into samples/",
    )  # fmt: skip
    p.add_argument(
        "--eval-report", type=parse_report_source, action="append", default=[], metavar="LABEL:EVAL_DIR:ROOT:SPLIT",
        help="write validation.json from a patchpose eval output of this model",
    )  # fmt: skip
    p.add_argument("--skip-onnx", action="store_true", help="keep the existing model.onnx (samples/report only)")
    return p.parse_args(list(argv))


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    try:
        path = args.out / MODEL_FILE if args.skip_onnx else export(args.checkpoint, args.out, args.version, args.opset)
        if args.samples:
            write_samples(args.out, load_checkpoint(args.checkpoint).meta.obj_id, args.samples)
        if args.eval_report:
            write_validation(args.out, args.eval_report)
    except ExportError as exc:
        print(f"patchpose export: {exc}", file=sys.stderr)
        return 2
    if not args.skip_onnx:
        print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    if args.eval_report:
        print(f"wrote {args.out / VALIDATION_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
