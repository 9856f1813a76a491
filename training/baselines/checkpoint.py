"""Checkpoints of the holistic baselines: the layout of :mod:`training.checkpoint` plus ``family``.

One ``torch.save`` dict (:class:`training.checkpoint.CheckpointFields`, written atomically): ``model``,
``optimizer``, ``iteration``, ``network`` (:class:`HolisticConfig` as a dict), ``train``, ``meta`` (the
:class:`service.metadata.ModelMetadata` the export will carry), ``mesh_path``, and ``family`` (the
metadata's ``holistic-corners`` / ``holistic-heatmap``), which ``training.checkpoint.load_checkpoint``
refuses, so a baseline checkpoint is never mistaken for a patch network's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from torch import nn

from service.metadata import HOLISTIC_FAMILIES
from training.baselines.bb8 import BB8Net
from training.baselines.config import HolisticConfig
from training.baselines.cpm import CPMNet
from training.checkpoint import CheckpointError, CheckpointFields, read_payload, write_payload


def build_network(config: HolisticConfig) -> BB8Net | CPMNet:
    """The untrained network of ``config`` (:class:`BB8Net` or :class:`CPMNet`)."""
    return BB8Net(config) if config.kind == "bb8" else CPMNet(config)


@dataclass
class HolisticCheckpoint(CheckpointFields[HolisticConfig]):
    """Everything needed to resume training or export a holistic baseline."""

    def build_network(self) -> nn.Module:
        """The network with these weights, in eval mode."""
        net = build_network(self.network)
        net.load_state_dict(self.model)
        return net.eval()


def save_holistic_checkpoint(path: Path, ckpt: HolisticCheckpoint) -> None:
    """Write ``ckpt`` to ``path`` atomically."""
    write_payload(path, {"family": ckpt.network.family, **ckpt.payload()})


def load_holistic_checkpoint(path: Path) -> HolisticCheckpoint:
    """Read a checkpoint of :func:`save_holistic_checkpoint`; raises :class:`training.checkpoint.CheckpointError`."""
    raw = read_payload(path)
    family = raw.get("family", "patch-heatmap")
    if family not in HOLISTIC_FAMILIES:
        raise CheckpointError(f"{path}: a {family} checkpoint, not a holistic baseline's (patchpose export)")
    return HolisticCheckpoint.from_payload(path, raw, HolisticConfig.from_dict)
