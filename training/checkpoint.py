"""Training checkpoints that carry their own description (nanoGPT style).

A checkpoint is one ``torch.save`` file of plain Python containers and tensors:

* ``model``: the network's ``state_dict`` (never the DDP wrapper's);
* ``optimizer``: Adam's ``state_dict`` (for resuming);
* ``iteration``: iterations done;
* ``network``: :class:`training.network.NetworkConfig` as a dict (rebuilds the architecture);
* ``train``: the training configuration as a dict;
* ``meta``: the :class:`service.metadata.ModelMetadata` the exported ONNX file will carry (JSON dict);
* ``mesh_path``: the object's mesh the export copies beside the ONNX file.

Files are written atomically (temporary file + ``os.replace``) so an interrupted run never leaves a
truncated checkpoint behind.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from service.metadata import ModelMetadata
from training.network import NetworkConfig, PatchHeatmapNet

CHECKPOINT_FILE = "ckpt.pt"


class CheckpointError(ValueError):
    """A checkpoint file lacks a field or cannot be read."""


@dataclass
class Checkpoint:
    """Everything needed to resume training or export a model."""

    model: dict[str, torch.Tensor]
    optimizer: dict[str, Any] | None
    iteration: int
    network: NetworkConfig
    train: dict[str, Any]
    meta: ModelMetadata
    mesh_path: str

    def build_network(self) -> PatchHeatmapNet:
        """The network with these weights, in eval mode."""
        net = PatchHeatmapNet(self.network)
        net.load_state_dict(self.model)
        return net.eval()


def save_checkpoint(path: Path, ckpt: Checkpoint) -> None:
    """Write ``ckpt`` to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "model": ckpt.model,
        "optimizer": ckpt.optimizer,
        "iteration": ckpt.iteration,
        "network": ckpt.network.to_dict(),
        "train": ckpt.train,
        "meta": ckpt.meta.model_dump(mode="json"),
        "mesh_path": ckpt.mesh_path,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint`; raises :class:`CheckpointError`."""
    try:
        raw = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: cannot read checkpoint: {exc}") from exc
    try:
        return Checkpoint(
            model=raw["model"],
            optimizer=raw["optimizer"],
            iteration=int(raw["iteration"]),
            network=NetworkConfig.from_dict(raw["network"]),
            train=dict(raw["train"]),
            meta=ModelMetadata.model_validate(raw["meta"]),
            mesh_path=str(raw["mesh_path"]),
        )
    except KeyError as exc:
        raise CheckpointError(f"{path}: checkpoint lacks {exc.args[0]!r}") from exc
