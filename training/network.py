"""f(θ): one 32x32 RGB patch -> 8 corner heatmaps relative to the patch centre (paper section 4.1, Fig. 4).

The network follows the shape of the paper's Fig. 4: convolutions on the patch, fully connected
layers, a reshape to a small spatial map, upsampling, and a linear output. Two decoders:

* ``residual`` (the ``paper`` preset, Fig. 4): FC -> ``seed_channels x seed x seed`` map, then stages of
  nearest-neighbour 2x upsampling + residual blocks, and a transposed-convolution output layer;
* ``direct`` (the ``cpu`` preset): FC -> one coarse ``seed x seed`` map per corner (linear), upsampled to
  the heatmap by a learnt per-corner transposed convolution initialised to bilinear interpolation.
  On this 2-core machine it trains 1.8x faster per iteration and learns far faster per iteration:
  overfitting 20 box images, median 2D error 7 px after 600 iterations vs 21 px after 300 for the
  residual decoder, which after 2000 iterations on the full data was still at 34 px.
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
from typing import Any, Literal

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
    sigma_px: float = 16.0
    num_corners: int = 8
    conv_channels: tuple[int, ...] = (24, 48, 96)
    fc_sizes: tuple[int, int] = (256, 256)
    seed_size: int = 8
    seed_channels: int = 32
    up_channels: tuple[int, ...] = (24, 16)
    batch_norm: bool = False
    output: Literal["linear", "softmax"] = "linear"
    decoder: Literal["residual", "direct"] = "residual"

    def __post_init__(self) -> None:
        if self.patch_size % (2 ** len(self.conv_channels)):
            raise ValueError(f"patch_size {self.patch_size} is not divisible by 2^{len(self.conv_channels)}")
        if self.decoder == "direct":
            factor = self.heatmap_size // self.seed_size
            if factor * self.seed_size != self.heatmap_size or factor % 2:
                raise ValueError(
                    f"heatmap_size {self.heatmap_size} is not an even multiple of seed_size {self.seed_size}"
                )
        elif self.seed_size * 2 ** (len(self.up_channels) + 1) != self.heatmap_size:
            raise ValueError(
                f"seed_size {self.seed_size} doubled {len(self.up_channels) + 1} times is not "
                f"heatmap_size {self.heatmap_size}"
            )
        if self.output not in ("linear", "softmax"):
            raise ValueError(f"unknown output {self.output!r}")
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


# Named presets. ``paper``: the paper's 128x128 heatmaps at 1 px per cell and σ = 4 px (= 4 cells,
# a ±64 px reach). ``cpu``: the default, 64x64 cells of 4 px (a ±128 px reach: every corner of the demo
# objects, 60-160 px across at 600-1000 mm with fx ≈ 572, is reachable from every patch on them) with
# σ = 16 px, the paper's 4 cells: with σ = 8 px (2 cells) the network had learnt next to nothing after
# 1000 iterations (median 2D error 35 px on held-out renders), with 16 px it reached 20 px in 500.
# Its decoder is ``direct`` (see the module docstring) and its encoder widths (24, 48, 96) were chosen by
# timing the 2-core machine: 7.1 M multiply-accumulates per patch (:func:`multiply_accumulates`).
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
    "cpu": NetworkConfig(preset="cpu", decoder="direct", seed_size=16, up_channels=()),
}
DEFAULT_PRESET = "cpu"


def preset(name: str, **overrides: Any) -> NetworkConfig:
    """The named preset, with dataclass fields overridden (``preset("cpu", sigma_px=6.0)``)."""
    if name not in PRESETS:
        raise KeyError(f"unknown network preset {name!r}; known: {sorted(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)


def bilinear_kernel(factor: int) -> Tensor:
    """The ``(2f, 2f)`` transposed-convolution kernel of bilinear upsampling by ``factor``."""
    size = 2 * factor
    centre = factor - 0.5
    og = torch.arange(size, dtype=torch.float32)
    k1 = 1.0 - torch.abs(og - centre) / factor
    return k1[:, None] * k1[None, :]


def _norm(channels: int, batch_norm: bool) -> nn.Module:
    return nn.BatchNorm2d(channels) if batch_norm else nn.Identity()


class ResidualBlock(nn.Module):
    """Two 3x3 convolutions with a skip connection (He et al.); ``(N, C, H, W) -> (N, C, H, W)``."""

    def __init__(self, channels: int, batch_norm: bool = False) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.norm1 = _norm(channels, batch_norm)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        self.norm2 = _norm(channels, batch_norm)

    def forward(self, x: Tensor) -> Tensor:
        y = self.norm2(self.conv2(torch.relu(self.norm1(self.conv1(x)))))
        return torch.relu(x + y)


class UpStage(nn.Module):
    """Nearest-neighbour 2x upsampling (unpooling), a 1x1 channel change, a residual block."""

    def __init__(self, in_channels: int, out_channels: int, batch_norm: bool = False) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_channels, out_channels, 1)
        self.res = ResidualBlock(out_channels, batch_norm)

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
            layers += [nn.Conv2d(c_in, c, 3, padding=1), _norm(c, config.batch_norm), nn.ReLU(), nn.MaxPool2d(2)]
            c_in = c
        self.encoder = nn.Sequential(*layers)
        side = config.patch_size // 2 ** len(config.conv_channels)
        fc1, fc2 = config.fc_sizes
        self.fc1 = nn.Linear(c_in * side * side, fc1)
        self.fc2 = nn.Linear(fc1, fc2)
        self.cell_probability = 1.0 / (config.heatmap_size**2)
        if config.decoder == "direct":
            k, f = config.num_corners, config.heatmap_size // config.seed_size
            self.fc3 = nn.Linear(fc2, k * config.seed_size**2)
            self.decoder: nn.Module = nn.Identity()
            self.head = nn.ConvTranspose2d(k, k, 2 * f, stride=f, padding=f // 2, groups=k, bias=False)
            with torch.no_grad():
                self.head.weight.copy_(bilinear_kernel(f).expand(k, 1, 2 * f, 2 * f))
            return
        self.fc3 = nn.Linear(fc2, config.seed_channels * config.seed_size**2)
        stages: list[nn.Module] = []
        c_in = config.seed_channels
        for c in config.up_channels:
            stages.append(UpStage(c_in, c, config.batch_norm))
            c_in = c
        self.decoder = nn.Sequential(*stages)
        self.head = nn.ConvTranspose2d(c_in, config.num_corners, 4, stride=2, padding=1)

    def features(self, patches: Tensor) -> Tensor:
        """FC1 activations ``(N, fc_sizes[0])`` of normalised patches ``(N, 3, P, P)``."""
        x = self.encoder(patches)
        return torch.relu(self.fc1(torch.flatten(x, 1)))

    def decode_raw(self, feats: Tensor) -> Tensor:
        """FC1 activations ``(N, F)`` -> the raw output ``(N, 8, H, W)`` training compares (see :func:`heatmap_loss`).

        ``linear``: heatmaps scaled by ``H * W`` (the uniform map is 1); ``softmax``: logits over the cells.
        """
        c = self.config
        if c.decoder == "direct":
            x = self.fc3(torch.relu(self.fc2(feats))).view(-1, c.num_corners, c.seed_size, c.seed_size)
            return self.head(x)
        x = torch.relu(self.fc3(torch.relu(self.fc2(feats))))
        x = x.view(-1, c.seed_channels, c.seed_size, c.seed_size)
        return self.head(self.decoder(x))

    def to_probability(self, raw: Tensor) -> Tensor:
        """Raw output ``(N, 8, H, W)`` -> heatmaps in probability per cell."""
        if self.config.output == "softmax":
            n, k, h, w = raw.shape
            return torch.softmax(raw.reshape(n, k, h * w), dim=-1).reshape(n, k, h, w)
        return raw * self.cell_probability

    def decode(self, feats: Tensor) -> Tensor:
        """FC1 activations ``(N, F)`` -> heatmaps ``(N, 8, H, W)`` in probability per cell."""
        return self.to_probability(self.decode_raw(feats))

    def forward_raw(self, patches: Tensor) -> Tensor:
        """The raw output ``(N, 8, H, W)`` of normalised patches: what :func:`heatmap_loss` compares."""
        return self.decode_raw(self.features(patches))

    def forward(self, patches: Tensor) -> Tensor:
        """Heatmaps ``(N, 8, H, W)``, probability per cell, of normalised patches ``(N, 3, P, P)``."""
        return self.decode(self.features(patches))


def heatmap_loss(config: NetworkConfig, raw: Tensor, targets_scaled: Tensor) -> Tensor:
    """The training loss of the raw output ``(N, 8, H, W)`` against targets scaled by ``H * W`` (uniform = 1).

    ``linear`` output: the paper's least squares, mean over cells of ``(raw - targets_scaled)^2``.
    ``softmax`` output: cross-entropy ``-sum_cells p log softmax(raw)`` per map (``p = targets_scaled / (H W)``),
    averaged over maps; like least squares it is minimised, for a patch with several possible targets,
    by their average (the expected cross-entropy of a mixture is the cross-entropy of its mean).
    """
    if config.output == "softmax":
        n, k, h, w = raw.shape
        logq = torch.log_softmax(raw.reshape(n, k, h * w), dim=-1)
        p = targets_scaled.reshape(n, k, h * w) / (h * w)
        return -(p * logq).sum(dim=-1).mean()
    return torch.nn.functional.mse_loss(raw, targets_scaled)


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
    k = config.num_corners
    if config.decoder == "direct":
        macs += c_in * side * side * fc1 + fc1 * fc2 + fc2 * k * config.seed_size**2
        return int(macs + config.heatmap_size**2 * k * 4)  # each output cell: 2x2 coarse cells per corner
    seed = config.seed_channels * config.seed_size**2
    macs += c_in * side * side * fc1 + fc1 * fc2 + fc2 * seed
    side, c_in = config.seed_size, config.seed_channels
    for c in config.up_channels:
        side *= 2
        macs += side * side * (c_in * c + 2 * c * c * 9)
        c_in = c
    macs += (2 * side) ** 2 * c_in * k * 4
    return int(macs)


def gflops_per_batch(config: NetworkConfig, batch: int) -> float:
    return 2.0 * multiply_accumulates(config) * batch / 1e9


class WideningError(ValueError):
    """A state dict cannot be grown into a network (a parameter would shrink or is missing)."""


def widen_state_dict(old: dict[str, Tensor], net: nn.Module) -> dict[str, Tensor]:
    """``net``'s state dict with ``old``'s weights copied in, growing layers where ``net`` is wider.

    Function-preserving widening (Net2Net, Chen et al. 2016, with zero-initialised links): for every
    parameter the old tensor fills the leading block ``[:o_old, :i_old, ...]``; in a grown weight the new
    *input* columns of the old units are zeroed, so the old units compute exactly what they did, and the
    new units keep ``net``'s random initialisation. Since a new unit's output enters the old units with
    weight 0, the widened network computes the old function until training moves those weights.

    Args:
        old: a state dict of the narrower network (same keys, no dimension larger than in ``net``).
        net: the freshly initialised wider network (left unchanged).

    Returns:
        the new state dict, for ``net.load_state_dict``.
    """
    new = {k: v.detach().clone() for k, v in net.state_dict().items()}
    missing = sorted(set(new) ^ set(old))
    if missing:
        raise WideningError(f"state dicts differ in parameters {missing}")
    for key, w_old in old.items():
        w = new[key]
        if w.ndim != w_old.ndim or any(a < b for a, b in zip(w.shape, w_old.shape, strict=True)):
            raise WideningError(f"{key}: cannot grow {tuple(w_old.shape)} into {tuple(w.shape)}")
        if w.shape == w_old.shape:
            new[key] = w_old.detach().clone()
            continue
        if w.ndim >= 2:
            w[: w_old.shape[0], w_old.shape[1] :] = 0.0
        w[tuple(slice(0, n) for n in w_old.shape)] = w_old
    return new
