"""The BB8 baseline: config, network shapes, corner targets round trip, training reduces the loss."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from training.baselines.bb8 import BB8Net, corner_targets
from training.baselines.config import PRESETS, HolisticConfig, preset
from training.baselines.data import RegionSamplingConfig, sample_regions
from training.baselines.runtime import image_from_normalised, normalised_from_image

from .conftest import fit_losses, region_pool


def test_config_round_trip_presets_and_validation() -> None:
    for cfg in PRESETS.values():
        assert HolisticConfig.from_dict(cfg.to_dict()) == cfg
    assert preset("bb8").family == "holistic-corners"
    assert preset("cpm").family == "holistic-heatmap"
    assert (preset("cpm").heatmap_size, preset("cpm").heatmap_stride) == (16, 4)  # input / 4
    assert preset("bb8", input_size=128).input_size == 128
    with pytest.raises(ValueError, match="divisible"):
        preset("bb8", input_size=40)
    with pytest.raises(KeyError, match="unknown holistic preset"):
        preset("vgg")


def test_network_shapes_and_untrained_output() -> None:
    net = BB8Net(preset("bb8"))
    out = net(torch.randn(3, 3, 64, 64))
    assert out.shape == (3, 16)
    assert torch.count_nonzero(out) == 0  # every corner at the region centre before training
    with pytest.raises(ValueError, match="bb8 config"):
        BB8Net(preset("cpm"))


def test_corner_targets_round_trip() -> None:
    rng = np.random.default_rng(0)
    corners = rng.uniform(100, 300, (5, 8, 2))
    centres = rng.uniform(150, 250, (5, 1, 2))
    targets = corner_targets(normalised_from_image(corners, centres, 161))
    assert targets.shape == (5, 16)
    assert targets.dtype == np.float32
    back = image_from_normalised(targets.reshape(5, 8, 2), centres, 161)
    assert np.abs(back - corners).max() < 0.5


def test_a_few_steps_reduce_the_loss(fake_bop: Path) -> None:
    cfg = preset("bb8")
    sampling = RegionSamplingConfig(batch_size=8)
    batch = sample_regions(region_pool(fake_bop, "bb8", sampling), cfg, sampling, np.random.default_rng(0))
    torch.manual_seed(0)
    losses = fit_losses(BB8Net(cfg), batch)
    assert losses[-1] < 0.5 * losses[0]
