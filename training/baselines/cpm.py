"""CPM-style holistic heatmap network: the whole region -> 8 corner heatmaps over it (Wei et al., CVPR 2016).

A fully convolutional net: the encoder (3x3 convolutions + ReLU, 2x2 max-pooling between widths) maps the
``n x n`` input to features at ``n / stride`` cells; stage 1 predicts the 8 maps from the features, every
later stage from the features and the previous stage's maps. A stage is 3x3 convolutions of dilation 1,
2 and 4 (each cell sees the whole map) and a 1x1 convolution to the maps. Every stage is supervised
(intermediate supervision, :func:`stage_loss`); the output is the last stage's.

Targets (:func:`heatmap_targets`) are the patch network's Gaussians (:func:`training.targets.gaussian_heatmaps`,
unit mass over the plane, truncated at the map's border, *probability per cell*) of std ``sigma_px`` input
px at the corners' cells (``training.baselines.runtime.cells_from_normalised``); a corner outside the region leaves
only the mass inside (none, far outside). The output is in probability per cell, as the patch network's;
training compares maps scaled to CPM's unit peak (:func:`peak_scale`: the raw linear output is the map
times ``2 pi sigma_cells^2``) by least squares.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from service.grid import HeatmapGrid
from training.baselines.config import HolisticConfig
from training.baselines.runtime import cells_from_normalised
from training.targets import gaussian_heatmaps

DILATIONS = (1, 2, 4)


def _stage(c_in: int, width: int, num_corners: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for d in DILATIONS:
        layers += [nn.Conv2d(c_in, width, 3, padding=d, dilation=d), nn.ReLU()]
        c_in = width
    return nn.Sequential(*layers, nn.Conv2d(width, num_corners, 1))


class CPMNet(nn.Module):
    """Normalised regions ``(N, 3, n, n)`` -> heatmaps ``(N, 8, h, h)`` in probability per cell."""

    def __init__(self, config: HolisticConfig) -> None:
        super().__init__()
        if config.kind != "cpm":
            raise ValueError(f"CPMNet needs a cpm config, got {config.kind!r}")
        self.config = config
        layers: list[nn.Module] = []
        c_in = 3
        for i, c in enumerate(config.conv_channels):
            if i:
                layers.append(nn.MaxPool2d(2))
            layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.ReLU()]
            c_in = c
        self.encoder = nn.Sequential(*layers)
        k = config.num_corners
        self.stages = nn.ModuleList(
            [_stage(c_in + (k if s else 0), config.stage_channels, k) for s in range(config.stages)]
        )
        self.peak_scale = peak_scale(config)

    def forward_stages(self, regions: Tensor) -> list[Tensor]:
        """Every stage's raw output ``(N, 8, h, h)``: heatmaps times :func:`peak_scale` (a target's peak is 1)."""
        feats = self.encoder(regions)
        outs = [self.stages[0](feats)]
        for stage in self.stages[1:]:
            outs.append(stage(torch.cat([feats, outs[-1]], dim=1)))
        return outs

    def forward(self, regions: Tensor) -> Tensor:
        return self.forward_stages(regions)[-1] / self.peak_scale

    def training_loss(self, regions: Tensor, targets: Tensor) -> Tensor:
        """:func:`stage_loss` of every stage against the :func:`peak_scale`-scaled targets ``(N, 8, h, h)``."""
        return stage_loss(self.forward_stages(regions), targets)


def peak_scale(config: HolisticConfig) -> float:
    """``2 pi sigma_cells^2``: the factor that takes a unit-mass target Gaussian (per cell) to a unit peak."""
    return 2.0 * math.pi * config.sigma_cells**2


def heatmap_targets(corners_uv: NDArray[np.floating], config: HolisticConfig) -> NDArray[np.float32]:
    """Gaussian targets ``(N, 8, h, h)`` float32 in probability per cell of normalised corners ``(N, 8, 2)``."""
    h = config.heatmap_size
    rc = cells_from_normalised(corners_uv, h, h)  # (N, 8, 2) as (row, col)
    grid = HeatmapGrid(height=h, width=h, scale_px=1)  # one "px" per cell: offsets in cells
    r0, c0 = grid.centre_cell
    offsets = np.stack([rc[..., 1] - c0, rc[..., 0] - r0], axis=-1)
    return gaussian_heatmaps(offsets, grid, config.sigma_cells)


def stage_loss(stages: list[Tensor], targets_scaled: Tensor) -> Tensor:
    """Least squares summed over stages: ``sum_s mean((raw_s - targets_scaled)^2)``."""
    return torch.stack([torch.nn.functional.mse_loss(s, targets_scaled) for s in stages]).sum()
