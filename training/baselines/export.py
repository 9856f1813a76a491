"""``patchpose export-baseline``: a holistic baseline's checkpoint -> ``models_baselines/NAME/``.

::

    patchpose export-baseline --checkpoint RUN_DIR/ckpt.pt --out models_baselines/NAME/ [--version 1] [--opset 17]

Writes into ``--out``, as ``patchpose export`` does for a patch network (:mod:`training.export`):

* ``model.onnx``: the network with a dynamic batch axis, input ``regions`` ``(N, 3, n, n)`` float32
  (normalised as the metadata says), output ``corners`` ``(N, 16)`` (bb8) or ``heatmaps`` ``(N, 8, h, h)``
  (cpm, probability per cell), and the checkpoint's :class:`service.metadata.ModelMetadata` (``family``
  ``holistic-corners`` / ``holistic-heatmap``) in ``metadata_props``, named after the output directory;
* the object's mesh and its textures, the run's ``train_log.csv`` and ``val_log.jsonl``;
* ``config.json``: the baseline's configuration, the training configuration and the metadata
  (:func:`training.export.checkpoint_config`).

Keep baselines out of the service's ``models/``: the service serves patch networks.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import torch

from service.model import MODEL_FILE
from training.baselines.checkpoint import load_holistic_checkpoint
from training.export import (
    CONFIG_FILE,
    DEFAULT_OPSET,
    ExportError,
    checkpoint_config,
    copy_run_files,
    exported_metadata,
    load_for_export,
    write_onnx,
)


def export_baseline(ckpt_path: Path, out_dir: Path, version: str = "1", opset: int = DEFAULT_OPSET) -> Path:
    """Export ``ckpt_path`` into ``out_dir`` (module docstring); returns the ONNX path."""
    ckpt = load_for_export(ckpt_path, load_holistic_checkpoint)
    out_dir = Path(out_dir)
    meta, mesh = exported_metadata(ckpt, out_dir, version)
    out_dir.mkdir(parents=True, exist_ok=True)
    onnx_path = out_dir / MODEL_FILE
    n = ckpt.network.input_size
    write_onnx(ckpt.build_network(), torch.zeros(2, 3, n, n), meta, onnx_path, opset)
    copy_run_files(mesh, ckpt_path, out_dir)
    (out_dir / CONFIG_FILE).write_text(json.dumps(checkpoint_config(ckpt, meta), indent=2) + "\n")
    return onnx_path


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="patchpose export-baseline", description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="RUN_DIR/ckpt.pt of patchpose train-baseline")
    p.add_argument("--out", type=Path, required=True, help="models_baselines/NAME/ (NAME becomes the model's name)")
    p.add_argument("--version", default="1")
    p.add_argument("--opset", type=int, default=DEFAULT_OPSET)
    return p.parse_args(list(argv))


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    try:
        path = export_baseline(args.checkpoint, args.out, args.version, args.opset)
    except ExportError as exc:
        print(f"patchpose export-baseline: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
