"""Shared fixtures of the baseline tests: the fake BOP set, region pools on it, a few optimiser steps."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from training.baselines.config import preset
from training.baselines.data import RegionBatch, RegionPool, RegionSamplingConfig
from training.baselines.train import baseline_region_size
from training.bop import BopDataset
from training.symmetry import object_symmetry

from ..fake_bop import OBJ_ID, write_fake_bop


@pytest.fixture(autouse=True)
def one_torch_thread() -> Iterator[None]:
    """One torch thread: the 2-core machine is shared, more threads only contend."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def fake_bop(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_fake_bop(tmp_path_factory.mktemp("bop"), n_train=4, n_test=3)


def region_pool(root: Path, kind: str, sampling: RegionSamplingConfig | None = None) -> RegionPool:
    """The fake set's training regions, sized for ``kind``'s preset as ``patchpose train-baseline`` sizes them."""
    sampling = RegionSamplingConfig() if sampling is None else sampling
    ds = BopDataset(root, "train")
    info = ds.models_info[OBJ_ID]
    side = baseline_region_size(ds, OBJ_ID, preset(kind))
    return RegionPool.from_bop(ds, OBJ_ID, info.corners_3d(), object_symmetry(info), side, sampling)


def fit_losses(net: torch.nn.Module, batch: RegionBatch, steps: int = 20) -> list[float]:
    """``net.training_loss`` on ``batch`` over ``steps`` Adam steps (lr 1e-3) fitting that one batch."""
    x, y = torch.from_numpy(batch.inputs), torch.from_numpy(batch.targets)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(steps):
        loss = net.training_loss(x, y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses
