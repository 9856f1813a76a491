"""f(θ): one 32x32 RGB patch -> 8 corner heatmaps relative to the patch centre (paper section 4.1, Fig. 4).

The network follows the shape of the paper's Fig. 4: convolutions on the patch, fully connected
layers, a reshape to a small spatial map, upsampling stages with residual blocks, and a linear output.
Its output is in the units :class:`service.metadata.ModelMetadata` documents, *probability per cell*:
the raw linear output divided by ``H * W``, so a network that has learnt the targets of
:mod:`training.targets` outputs maps that sum to (at most) 1 and the uniform map ``1 / (H * W)``.
Training compares ``H * W``-scaled maps (see :func:`heatmap_loss`) for conditioning; the exported ONNX
file computes exactly :meth:`PatchHeatmapNet.forward`.

Feature Mapping (paper section 5.1, optional) would map real-image features onto synthetic ones
between FC1 and FC2: :meth:`PatchHeatmapNet.features` (patch -> FC1 activations) and
:meth:`PatchHeatmapNet.decode` (FC1 activations -> heatmaps) are that seam.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from service.grid import HeatmapGrid


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture and heatmap geometry of f(θ).

    ``heatmap_size`` cells of ``heatmap_scale_px`` px cover ``heatmap_size * heatmap_scale_px`` px
    around the patch centre; ``sigma_px`` is the target Gaussian's standard deviation in image px.
    The decoder starts from a ``seed_size`` map and doubles it ``len(up_channels) + 1`` times (the
    last doubling is the linear output layer), so ``seed_size * 2 ** (len(up_channels) + 1)`` must
    equal ``heatmap_size``.
    """

    preset: str
    patch_size: int = 32
    heatmap_size: int = 64
    heatmap_scale_px: int = 4
    sigma_px: float = 8.0
    num_corners: int = 8
    conv_channels: tuple[int, ...] = (32, 64, 128)
    fc_sizes: tuple[int, int] = (256, 256)
    seed_size: int = 8
    seed_channels: int = 32
    up_channels: tuple[int, ...] = (32, 16)

    def __post_init__(self) -> None:
        if self.patch_size % (2 ** len(self.conv_channels)):
            raise ValueError(f"patch_size {self.patch_size} is not divisible by 2^{len(self.conv_channels)}")
        if self.seed_size * 2 ** (len(self.up_channels) + 1) != self.heatmap_size:
            raise ValueError(
                f"seed_size {self.seed_size} doubled {len(self.up_channels) + 1} times is not "
                f"heatmap_size {self.heatmap_size}"
            )
        if self.sigma_px <= 0:
            raise ValueError("sigma_px must be positive")

    @property
    def grid(self) -> HeatmapGrid:
        """The heatmap-to-image transform of this network's output."""
        return HeatmapGrid(height=self.heatmap_size, width=self.heatmap_size, scale_px=self.heatmap_scale_px)

    @property
    def sigma_cells(self) -> float:
        """``sigma_px`` in heatmap cells."""
        return self.sigma_px / self.heatmap_scale_px

    @property
    def extent_px(self) -> int:
        """Side of the image square (px) a heatmap covers, centred on the patch."""
        return self.heatmap_size * self.heatmap_scale_px

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetworkConfig:
        kw = dict(d)
        for key in ("conv_channels", "fc_sizes", "up_channels"):
            kw[key] = tuple(kw[key])
        return cls(**kw)


# Named presets. ``paper``: the paper's 128x128 heatmaps at 1 px per cell and σ = 4 px (a ±64 px
# reach). ``cpu``: the default, 64x64 cells of 4 px (±128 px reach, enough for every corner of a
# demo object seen from any patch on it at 600-1000 mm with fx ≈ 572) with σ = 8 px = 2 cells,
# chosen by measurement on the 2-core machine (see docs / the training note).
PRESETS: dict[str, NetworkConfig] = {
    "paper": NetworkConfig(
        preset="paper",
        heatmap_size=128,
        heatmap_scale_px=1,
        sigma_px=4.0,
        conv_channels=(32, 64, 128),
        fc_sizes=(256, 256),
        seed_size=8,
        seed_channels=32,
        up_channels=(32, 32, 16),
    ),
    "cpu": NetworkConfig(preset="cpu"),
}
DEFAULT_PRESET = "cpu"


def preset(name: str, **overrides: Any) -> NetworkConfig:
    """The named preset, with dataclass fields overridden (``preset("cpu", sigma_px=6.0)``)."""
    if name not in PRESETS:
        raise KeyError(f"unknown network preset {name!r}; known: {sorted(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with a skip connection (He et al.); ``(N, C, H, W) -> (N, C, H, W)``."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        y = self.conv2(torch.relu(self.conv1(x)))
        return torch.relu(x + y)


class UpStage(nn.Module):
    """Nearest-neighbour 2x upsampling (unpooling), a 1x1 channel change, a residual block."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, out_channels, 1)
        self.res = ResidualBlock(out_channels)

    def forward(self, x: Tensor) -> Tensor:
        x = nn.functional.interpolate(x, scale_factor=2.0, mode="nearest")
        return self.res(torch.relu(self.proj(x)))


class PatchHeatmapNet(nn.Module):
    """f(θ): normalised patches ``(N, 3, P, P)`` -> heatmaps ``(N, 8, H, W)`` in probability per cell."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        c_in = 3
        for c in config.conv_channels:
            layers += [nn.Conv2d(c_in, c, 3, padding=1), nn.ReLU(inplace=True), nn.MaxPool2d(2)]
            c_in = c
        self.encoder = nn.Sequential(*layers)
        side = config.patch_size // 2 ** len(config.conv_channels)
        fc1, fc2 = config.fc_sizes
        self.fc1 = nn.Linear(c_in * side * side, fc1)
        self.fc2 = nn.Linear(fc1, fc2)
        self.fc3 = nn.Linear(fc2, config.seed_channels * config.seed_size**2)
        stages: list[nn.Module] = []
        c_in = config.seed_channels
        for c in config.up_channels:
            stages.append(UpStage(c_in, c))
            c_in = c
        self.decoder = nn.Sequential(*stages)
        self.head = nn.ConvTranspose2d(c_in, config.num_corners, 4, stride=2, padding=1)
        self.cell_probability = 1.0 / (config.heatmap_size**2)

    def features(self, patches: Tensor) -> Tensor:
        """FC1 activations ``(N, fc_sizes[0])`` of normalised patches ``(N, 3, P, P)``."""
        x = self.encoder(patches)
        return torch.relu(self.fc1(torch.flatten(x, 1)))

    def decode_scaled(self, feats: Tensor) -> Tensor:
        """FC1 activations ``(N, F)`` -> heatmaps ``(N, 8, H, W)`` scaled by ``H * W`` (uniform map = 1)."""
        c = self.config
        x = torch.relu(self.fc3(torch.relu(self.fc2(feats))))
        x = x.view(-1, c.seed_channels, c.seed_size, c.seed_size)
        return self.head(self.decoder(x))

    def decode(self, feats: Tensor) -> Tensor:
        """FC1 activations ``(N, F)`` -> heatmaps ``(N, 8, H, W)`` in probability per cell."""
        return self.decode_scaled(feats) * self.cell_probability

    def forward_scaled(self, patches: Tensor) -> Tensor:
        """Heatmaps ``(N, 8, H, W)`` scaled by ``H * W``: the quantity training compares."""
        return self.decode_scaled(self.features(patches))

    def forward(self, patches: Tensor) -> Tensor:
        """Heatmaps ``(N, 8, H, W)``, probability per cell, of normalised patches ``(N, 3, P, P)``."""
        return self.decode(self.features(patches))


def heatmap_loss(pred_scaled: Tensor, target: Tensor) -> Tensor:
    """Least-squares loss: mean over all cells of ``(pred_scaled - H*W * target)^2``.

    ``pred_scaled`` (N, 8, H, W) from :meth:`PatchHeatmapNet.forward_scaled`, ``target`` (N, 8, H, W) in
    probability per cell.
    """
    hw = target.shape[-1] * target.shape[-2]
    return torch.mean((pred_scaled - target * hw) ** 2)


def count_parameters(net: nn.Module) -> int:
    return sum(p.numel() for p in net.parameters())


def multiply_accumulates(config: NetworkConfig) -> int:
    """Multiply-accumulates of one patch through f(θ) (convolutions and linear layers)."""
    macs = 0
    side, c_in = config.patch_size, 3
    for c in config.conv_channels:
        macs += side * side * c * c_in * 9
        side //= 2
        c_in = c
    fc1, fc2 = config.fc_sizes
    seed = config.seed_channels * config.seed_size**2
    macs += c_in * side * side * fc1 + fc1 * fc2 + fc2 * seed
    side, c_in = config.seed_size, config.seed_channels
    for c in config.up_channels:
        side *= 2
        macs += side * side * (c_in * c + 2 * c * c * 9)
        c_in = c
    macs += (2 * side) ** 2 * c_in * config.num_corners * 4
    return int(macs)


def gflops_per_batch(config: NetworkConfig, batch: int) -> float:
    return 2.0 * multiply_accumulates(config) * batch / 1e9
