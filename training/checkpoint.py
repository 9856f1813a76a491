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
truncated checkpoint behind (:func:`write_payload`, :func:`read_payload`). The fields and their
layout are :class:`CheckpointFields`'; the holistic baselines' checkpoints (``training.baselines.checkpoint``)
use it too and add ``family``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Protocol, Self, TypeVar

import onnx
import torch
from google.protobuf.message import DecodeError
from onnx import numpy_helper

from service.metadata import ModelMetadata
from service.model import MODEL_FILE
from training.network import NetworkConfig, PatchHeatmapNet

CHECKPOINT_FILE = "ckpt.pt"


class CheckpointError(ValueError):
    """A checkpoint file lacks a field or cannot be read."""


class NetworkDescription(Protocol):
    """A network configuration that serialises to a plain dict (``NetworkConfig``, ``HolisticConfig``)."""

    def to_dict(self) -> dict[str, Any]: ...


N = TypeVar("N", bound=NetworkDescription)


@dataclass
class CheckpointFields(Generic[N]):
    """The fields every checkpoint carries (module docstring), ``network`` of the kind's configuration."""

    model: dict[str, torch.Tensor]
    optimizer: dict[str, Any] | None
    iteration: int
    network: N
    train: dict[str, Any]
    meta: ModelMetadata
    mesh_path: str

    def payload(self) -> dict[str, Any]:
        """The plain ``torch.save`` dict of these fields (``network`` and ``meta`` as JSON-able dicts)."""
        return {
            "model": self.model,
            "optimizer": self.optimizer,
            "iteration": self.iteration,
            "network": self.network.to_dict(),
            "train": self.train,
            "meta": self.meta.model_dump(mode="json"),
            "mesh_path": self.mesh_path,
        }

    @classmethod
    def from_payload(cls, path: Path, raw: dict[str, Any], network: Callable[[dict[str, Any]], N]) -> Self:
        """The inverse of :meth:`payload` (``network`` rebuilds the configuration); :class:`CheckpointError`."""
        try:
            return cls(
                model=raw["model"],
                optimizer=raw["optimizer"],
                iteration=int(raw["iteration"]),
                network=network(raw["network"]),
                train=dict(raw["train"]),
                meta=ModelMetadata.model_validate(raw["meta"]),
                mesh_path=str(raw["mesh_path"]),
            )
        except KeyError as exc:
            raise CheckpointError(f"{path}: checkpoint lacks {exc.args[0]!r}") from exc


@dataclass
class Checkpoint(CheckpointFields[NetworkConfig]):
    """Everything needed to resume training or export a model."""

    def build_network(self) -> PatchHeatmapNet:
        """The network with these weights, in eval mode."""
        net = PatchHeatmapNet(self.network)
        net.load_state_dict(self.model)
        return net.eval()


def write_payload(path: Path, payload: dict[str, Any]) -> None:
    """``torch.save`` ``payload`` to ``path`` atomically (temporary file + ``os.replace``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def read_payload(path: Path) -> dict[str, Any]:
    """The dict :func:`write_payload` wrote; raises :class:`CheckpointError` when unreadable."""
    try:
        raw = torch.load(Path(path), map_location="cpu", weights_only=True)
    except (OSError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: cannot read checkpoint: {exc}") from exc
    if not isinstance(raw, dict):
        raise CheckpointError(f"{path}: not a checkpoint (a {type(raw).__name__})")
    return raw


def checkpoint_from_export(model_dir: Path) -> Checkpoint:
    """An exported patch model (``model_dir`` with ``config.json`` and ``model.onnx``) as a checkpoint without
    optimiser state: the network configuration and training record of ``config.json``, the weights of the ONNX
    file's initialisers (their names are the ``state_dict``'s), its metadata. What ``--init`` needs to fine-tune a
    shipped model whose training checkpoint is gone. Raises :class:`CheckpointError`.
    """
    model_dir = Path(model_dir)
    try:
        config = json.loads((model_dir / "config.json").read_text())
        graph = onnx.load(str(model_dir / MODEL_FILE))
        network = NetworkConfig.from_dict(config["network"])
        meta = ModelMetadata.from_props({p.key: p.value for p in graph.metadata_props})
        iteration, train = int(config["iterations"]), dict(config["train"])
    except (OSError, KeyError, ValueError, DecodeError) as exc:
        raise CheckpointError(f"{model_dir}: not an exported patch model: {exc}") from exc
    state = {i.name: torch.from_numpy(numpy_helper.to_array(i).copy()) for i in graph.graph.initializer}
    expected = set(PatchHeatmapNet(network).state_dict())
    if set(state) != expected:
        raise CheckpointError(
            f"{model_dir}: the ONNX initialisers {sorted(set(state) ^ expected)} do not match the network's parameters"
        )
    mesh = "" if meta.mesh_file is None else str(model_dir / meta.mesh_file)
    return Checkpoint(
        model=state, optimizer=None, iteration=iteration, network=network, train=train, meta=meta, mesh_path=mesh
    )


def load_init(path: Path) -> Checkpoint:
    """The weights ``--init`` starts from: a checkpoint file, or an exported model directory."""
    return checkpoint_from_export(path) if Path(path).is_dir() else load_checkpoint(path)


def save_checkpoint(path: Path, ckpt: Checkpoint) -> None:
    """Write ``ckpt`` to ``path`` atomically."""
    write_payload(path, ckpt.payload())


def load_checkpoint(path: Path) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint`; raises :class:`CheckpointError`."""
    raw = read_payload(path)
    if raw.get("family", "patch-heatmap") != "patch-heatmap":
        raise CheckpointError(
            f"{path}: a {raw['family']} baseline checkpoint (training.baselines), not a patch network's"
        )
    return Checkpoint.from_payload(path, raw, NetworkConfig.from_dict)
