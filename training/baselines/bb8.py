"""BB8-style holistic regressor: the whole region -> the 8 projected box corners (Rad and Lepetit, ICCV 2017).

A VGG-like stack (3x3 convolution + ReLU + 2x2 max-pooling per width of ``conv_channels``), one hidden
fully connected layer and a linear output of 16 numbers: the corners ``(u0, v0, u1, v1, ...)`` in
normalised region coordinates (``training.baselines.runtime``: ``[-1, 1]`` at the region's borders, corners may
lie outside). Trained by least squares on those coordinates (:func:`corner_loss`). The last layer
starts at zero so an untrained network predicts every corner at the region centre.
"""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from training.baselines.config import HolisticConfig


class BB8Net(nn.Module):
    """Normalised regions ``(N, 3, n, n)`` -> corners ``(N, 16)`` in normalised region coordinates."""

    def __init__(self, config: HolisticConfig) -> None:
        super().__init__()
        if config.kind != "bb8":
            raise ValueError(f"BB8Net needs a bb8 config, got {config.kind!r}")
        self.config = config
        layers: list[nn.Module] = []
        c_in = 3
        for c in config.conv_channels:
            layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2)]
            c_in = c
        self.encoder = nn.Sequential(*layers)
        side = config.input_size // 2 ** len(config.conv_channels)
        self.fc = nn.Linear(c_in * side * side, config.fc_size)
        self.out = nn.Linear(config.fc_size, 2 * config.num_corners)
        with torch.no_grad():
            self.out.weight.zero_()
            self.out.bias.zero_()

    def forward(self, regions: Tensor) -> Tensor:
        x = torch.flatten(self.encoder(regions), 1)
        return self.out(torch.relu(self.fc(x)))

    def training_loss(self, regions: Tensor, targets: Tensor) -> Tensor:
        """:func:`corner_loss` of the prediction for ``regions`` against :func:`corner_targets` ``(N, 16)``."""
        return corner_loss(self(regions), targets)


def corner_targets(corners_uv: NDArray[np.floating]) -> NDArray[np.float32]:
    """Normalised corners ``(N, 8, 2)`` -> the regression targets ``(N, 16)`` float32 (the output's layout)."""
    uv = np.asarray(corners_uv, dtype=np.float32)
    return np.ascontiguousarray(uv.reshape(len(uv), -1))


def corner_loss(pred: Tensor, targets: Tensor) -> Tensor:
    """Least squares: the mean over corners and axes of the squared normalised-coordinate error."""
    return torch.nn.functional.mse_loss(pred, targets)
