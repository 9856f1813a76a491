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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import onnx
import torch

from service.metadata import ModelMetadata
from service.model import MODEL_FILE
from training.bop import BopDataset
from training.checkpoint import Checkpoint, CheckpointError, load_checkpoint

CONFIG_FILE = "config.json"
SAMPLES_DIR = "samples"
SAMPLES_GT = "gt.json"
DEFAULT_OPSET = 17


class ExportError(RuntimeError):
    """The checkpoint cannot be exported (missing mesh, invalid name, ...)."""


def export_onnx(ckpt: Checkpoint, meta: ModelMetadata, path: Path, opset: int = DEFAULT_OPSET) -> None:
    """Write the checkpoint's network to ``path`` as ONNX with ``meta`` in its ``metadata_props``."""
    net = ckpt.build_network()
    c = ckpt.network
    example = torch.zeros(2, 3, c.patch_size, c.patch_size)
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
    model = onnx.load(str(path))
    del model.metadata_props[:]
    for key, value in meta.to_props().items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    model.producer_name = "patchpose"
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def export_config(ckpt: Checkpoint, meta: ModelMetadata) -> dict[str, Any]:
    """The ``config.json`` content: what produced the model and the geometry it assumes."""
    c = ckpt.network
    return {
        "name": meta.name,
        "iterations": ckpt.iteration,
        "network": c.to_dict(),
        "train": ckpt.train,
        "metadata": meta.model_dump(mode="json"),
        "camera": meta.camera.model_dump(mode="json"),
        "distance_range_mm": ckpt.train.get("distance_range_mm"),
        "heatmap_reach_px": {
            "extent_px": c.extent_px,
            "from_patch_centre_px": [
                -c.heatmap_size // 2 * c.heatmap_scale_px,
                (c.heatmap_size // 2 - 1) * c.heatmap_scale_px,
            ],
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


def parse_sample_source(text: str) -> tuple[Path, str, int]:
    """``ROOT:SPLIT:N`` -> ``(Path(ROOT), SPLIT, N)``."""
    try:
        root, split, n = text.rsplit(":", 2)
        return Path(root), split, int(n)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected ROOT:SPLIT:N, got {text!r}") from exc


def export(ckpt_path: Path, out_dir: Path, version: str = "1", opset: int = DEFAULT_OPSET) -> Path:
    """Export ``ckpt_path`` into ``out_dir`` (see the module docstring); returns the ONNX path."""
    try:
        ckpt = load_checkpoint(ckpt_path)
    except CheckpointError as exc:
        raise ExportError(str(exc)) from exc
    out_dir = Path(out_dir)
    mesh = Path(ckpt.mesh_path)
    if not mesh.is_file():
        raise ExportError(f"the checkpoint's mesh {mesh} does not exist")
    try:
        meta = ckpt.meta.model_copy(update={"name": out_dir.name, "version": version, "mesh_file": mesh.name})
        meta = ModelMetadata.model_validate(meta.model_dump())
    except ValueError as exc:
        raise ExportError(f"cannot name the model {out_dir.name!r}: {exc}") from exc
    out_dir.mkdir(parents=True, exist_ok=True)
    onnx_path = out_dir / MODEL_FILE
    export_onnx(ckpt, meta, onnx_path, opset)
    shutil.copyfile(mesh, out_dir / mesh.name)
    (out_dir / CONFIG_FILE).write_text(json.dumps(export_config(ckpt, meta), indent=2) + "\n")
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
    return p.parse_args(list(argv))


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    try:
        path = export(args.checkpoint, args.out, args.version, args.opset)
        if args.samples:
            write_samples(args.out, load_checkpoint(args.checkpoint).meta.obj_id, args.samples)
    except ExportError as exc:
        print(f"patchpose export: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
