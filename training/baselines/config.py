"""HolisticConfig: architecture, input and target geometry of the two holistic baselines, with named presets.

* ``bb8`` (BB8, Rad and Lepetit 2017): the region -> a VGG-like stack -> FC -> the 8 projected corners in
  normalised region coordinates (``training.baselines.runtime``), least squares on the coordinates;
* ``cpm`` (Convolutional Pose Machines, Wei et al. 2016): the region -> a fully convolutional net of
  ``stages`` stages, each predicting the 8 corner heatmaps at ``input_size / heatmap_stride`` cells and
  supervised (intermediate supervision), later stages seeing the image features and the previous maps.

Widths were chosen by timing the 2-core machine against the patch network's ``cpu`` preset (batch 64, one
thread, fwd + bwd + Adam, under load): ``bb8`` 1.4x and ``cpm`` about 1.0x its iterations per second.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from service.metadata import Family

Kind = Literal["bb8", "cpm"]


@dataclass(frozen=True)
class HolisticConfig:
    """A holistic baseline (module docstring).

    Attributes:
        kind: ``"bb8"`` (corner regression) or ``"cpm"`` (corner heatmaps).
        input_size: side (px) of the square network input the region is resized to.
        region_scale: the region's side is this times the patch model's region side
            (``training.train.region_size_from_frames``, the 75th percentile of the object's box): a holistic
            network must see the whole object and its box corners.
        num_corners: always the 8 box corners.
        conv_channels: encoder widths. ``bb8``: per width a 3x3 convolution, ReLU and 2x2 max-pooling;
            ``cpm``: per width a 3x3 convolution and ReLU, 2x2 max-pooling between them, so the heatmap
            stride is ``2 ** (len(conv_channels) - 1)``.
        fc_size: ``bb8``'s hidden fully connected width.
        stage_channels: ``cpm``'s stage width; each stage is 3x3 convolutions of dilation 1, 2, 4 and a 1x1
            convolution to the maps (receptive field over the whole map).
        stages: ``cpm``'s number of stages.
        sigma_px: ``cpm``'s target Gaussian std in input px.
    """

    kind: Kind
    input_size: int = 64
    region_scale: float = 1.5
    num_corners: int = 8
    conv_channels: tuple[int, ...] = (8, 16, 32, 64)
    fc_size: int = 256
    stage_channels: int = 24
    stages: int = 2
    sigma_px: float = 4.0

    def __post_init__(self) -> None:
        if self.kind not in ("bb8", "cpm"):
            raise ValueError(f"unknown holistic kind {self.kind!r}")
        if not self.conv_channels:
            raise ValueError("conv_channels must not be empty")
        pools = len(self.conv_channels) if self.kind == "bb8" else len(self.conv_channels) - 1
        if self.input_size % (2**pools):
            raise ValueError(f"input_size {self.input_size} is not divisible by 2^{pools}")
        if self.region_scale <= 0 or self.sigma_px <= 0:
            raise ValueError("region_scale and sigma_px must be positive")
        if self.kind == "cpm" and self.stages < 1:
            raise ValueError("cpm needs at least one stage")

    @property
    def family(self) -> Family:
        """The :class:`service.metadata.ModelMetadata` family of the exported network."""
        return "holistic-corners" if self.kind == "bb8" else "holistic-heatmap"

    @property
    def heatmap_stride(self) -> int:
        """Input px per heatmap cell (``cpm``); ``input_size`` for ``bb8`` (the single degenerate cell)."""
        return 2 ** (len(self.conv_channels) - 1) if self.kind == "cpm" else self.input_size

    @property
    def heatmap_size(self) -> int:
        """Heatmap side in cells (``cpm``); 1 for ``bb8``."""
        return self.input_size // self.heatmap_stride

    @property
    def sigma_cells(self) -> float:
        """``sigma_px`` in heatmap cells."""
        return self.sigma_px / self.heatmap_stride

    @property
    def output_name(self) -> str:
        return "corners" if self.kind == "bb8" else "heatmaps"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> HolisticConfig:
        kw = dict(d)
        kw["conv_channels"] = tuple(kw["conv_channels"])
        return cls(**kw)


PRESETS: dict[str, HolisticConfig] = {
    "bb8": HolisticConfig(kind="bb8", conv_channels=(8, 16, 32, 64), fc_size=256),
    "cpm": HolisticConfig(kind="cpm", conv_channels=(8, 16, 32), stage_channels=24, stages=2, sigma_px=4.0),
}


def preset(name: str, **overrides: Any) -> HolisticConfig:
    """The named preset (``"bb8"`` or ``"cpm"``) with dataclass fields overridden."""
    if name not in PRESETS:
        raise KeyError(f"unknown holistic preset {name!r}; known: {sorted(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)
