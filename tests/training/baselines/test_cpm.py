"""The CPM baseline: shapes, heatmap targets round trip through the runtime's peaks, training reduces the loss."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from training.baselines.config import preset
from training.baselines.cpm import CPMNet, heatmap_targets
from training.baselines.data import RegionSamplingConfig, sample_regions
from training.baselines.runtime import (
    heatmap_peaks,
    image_from_normalised,
    normalised_from_cells,
    normalised_from_image,
)

from .conftest import fit_losses, region_pool


def test_network_shapes_and_units() -> None:
    cfg = preset("cpm")
    net = CPMNet(cfg)
    x = torch.randn(2, 3, 64, 64)
    stages = net.forward_stages(x)
    assert [s.shape for s in stages] == [(2, 8, 16, 16)] * cfg.stages
    torch.testing.assert_close(net(x), stages[-1] / (2 * np.pi * cfg.sigma_cells**2))  # probability per cell
    with pytest.raises(ValueError, match="cpm config"):
        CPMNet(preset("bb8"))


@pytest.mark.parametrize("sigma_px", [4.0, 6.0])
def test_heatmap_targets_round_trip_to_half_a_pixel(sigma_px: float) -> None:
    """corners -> normalised coordinates -> target maps -> the runtime's peaks -> corners, within 0.5 px."""
    cfg = preset("cpm", sigma_px=sigma_px)
    rng = np.random.default_rng(1)
    side, centre = 161, np.array([320.0, 240.0])
    corners = centre + rng.uniform(-0.85, 0.85, (6, 8, 2)) * side / 2
    maps = heatmap_targets(normalised_from_image(corners, centre, side), cfg)
    assert maps.shape == (6, 8, 16, 16)
    for m, want in zip(maps, corners, strict=True):
        uv = normalised_from_cells(heatmap_peaks(m).rc, 16, 16)
        assert np.abs(image_from_normalised(uv, centre, side) - want).max() < 0.5
    inner = heatmap_targets(np.zeros((1, 8, 2)), cfg)
    np.testing.assert_allclose(inner.sum(axis=(2, 3)), 1.0, atol=1e-3)  # unit mass, probability per cell


def test_a_few_steps_reduce_the_loss(fake_bop: Path) -> None:
    cfg = preset("cpm")
    sampling = RegionSamplingConfig(batch_size=8)
    batch = sample_regions(region_pool(fake_bop, "cpm", sampling), cfg, sampling, np.random.default_rng(0))
    assert batch.targets.shape == (8, 8, 16, 16)
    assert batch.targets.max() == pytest.approx(1.0, abs=0.1)  # unit peaks
    torch.manual_seed(0)
    losses = fit_losses(CPMNet(cfg), batch)
    assert losses[-1] < 0.7 * losses[0]
