"""Training regions of the holistic baselines, cut from the same BOP crops the patch network trains on.

:class:`RegionPool` builds a :class:`training.patches.FramePool` (same frames, same visibility filter, same
canonical projected corners of :mod:`training.symmetry`) with a crop margin wide enough for every
sampled region. :func:`sample_regions` draws a batch:

* one region per sample, from a random training image: the square of side ``side_px`` (the model's
  ``region_size_px``) centred on the visible box's centre (``x + w / 2``, as ``training.eval.scoring.gt_region``),
  shifted by up to ``shift_fraction * side_px`` along each axis (the detector is imperfect);
* a random rotation-scale about that centre (:func:`training.augment.random_affines`), applied to the
  image by :func:`training.baselines.runtime.cut_region` (the runtime's cut) and to the corners by
  :func:`training.augment.warp_offsets`, so targets stay exact;
* HSV jitter and noise (:func:`training.augment.hsv_jitter`), normalised with ``service.patches.normalise``.

Targets depend on the kind: ``bb8`` the 16 normalised coordinates (:func:`training.baselines.bb8.corner_targets`),
``cpm`` the Gaussian heatmaps scaled to a unit peak (:func:`training.baselines.cpm.heatmap_targets`, ``peak_scale``).
:class:`RegionBatches` streams batches from DataLoader workers like :class:`training.patches.PatchBatches`.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from numpy.typing import NDArray
from torch.utils.data import IterableDataset

from service.patches import normalise
from training.augment import AugmentConfig, hsv_jitter, random_affines, warp_offsets
from training.baselines.bb8 import corner_targets
from training.baselines.config import HolisticConfig
from training.baselines.cpm import heatmap_targets, peak_scale
from training.baselines.runtime import cut_region, normalised_from_image
from training.bop import BopDataset
from training.patches import IMAGENET_MEAN, IMAGENET_STD, FramePool, worker_rng
from training.symmetry import ObjectSymmetry


@dataclass(frozen=True)
class RegionSamplingConfig:
    """How a batch of regions is drawn.

    Attributes:
        batch_size: regions per batch.
        shift_fraction: the region centre moves by up to ± this times the side along each axis.
        augment: rotation-scale (about the region centre), HSV and noise ranges.
    """

    batch_size: int = 64
    shift_fraction: float = 0.1
    augment: AugmentConfig = field(default_factory=AugmentConfig)


def crop_margin_px(side_px: int, sampling: RegionSamplingConfig) -> int:
    """Margin (px) around the visible box that holds every region :func:`sample_regions` can draw.

    The region, seen in the image, is a square of side ``S / s`` rotated by up to ``a`` about a centre at
    most ``shift_fraction * S`` from the visible box's centre: it reaches ``S / (2 s) (cos a + sin a)``
    further along each axis (``s`` the smallest scale, ``a <= 45``°).
    """
    aug = sampling.augment
    a = math.radians(min(abs(aug.rotation_deg), 45.0))
    reach = side_px / (2.0 * min(aug.scale_range)) * (math.cos(a) + math.sin(a))
    return math.ceil(reach + sampling.shift_fraction * side_px)


@dataclass
class RegionPool:
    """The training crops of one object and the centre of each visible box, in crop px ``(N, 2)``."""

    frames: FramePool
    centres: NDArray[np.float64]
    side_px: int

    def __len__(self) -> int:
        return len(self.frames)

    @classmethod
    def from_bop(
        cls,
        dataset: BopDataset,
        obj_id: int,
        corners_3d: NDArray[np.float64],
        symmetry: ObjectSymmetry,
        side_px: int,
        sampling: RegionSamplingConfig,
        max_frames: int | None = None,
    ) -> RegionPool:
        """The :meth:`FramePool.from_bop` crops, with the margin of :func:`crop_margin_px`."""
        # near margin 0: each crop's box_xyxy is then the visible box itself; the crop margin is
        # near_margin_px + patch_size, here the region's reach
        frames = FramePool.from_bop(
            dataset, obj_id, corners_3d, symmetry, near_margin_px=0, patch_size=crop_margin_px(side_px, sampling),
            max_frames=max_frames,
        )  # fmt: skip
        boxes = np.stack([c.box_xyxy for c in frames.crops]).astype(np.float64)
        centres = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2.0, (boxes[:, 1] + boxes[:, 3]) / 2.0], axis=1)
        return cls(frames, centres, side_px)


@dataclass(frozen=True)
class RegionBatch:
    """Normalised regions ``(B, 3, n, n)``, normalised corners ``(B, 8, 2)`` and the kind's targets, float32."""

    inputs: NDArray[np.float32]
    corners_uv: NDArray[np.float32]
    targets: NDArray[np.float32]


def region_targets(corners_uv: NDArray[np.floating], config: HolisticConfig) -> NDArray[np.float32]:
    """What the kind's training loss compares: ``(B, 16)`` coordinates (bb8) or unit-peak maps (cpm)."""
    if config.kind == "bb8":
        return corner_targets(corners_uv)
    maps = heatmap_targets(corners_uv, config)
    maps *= np.float32(peak_scale(config))
    return maps


def sample_regions(
    pool: RegionPool,
    config: HolisticConfig,
    sampling: RegionSamplingConfig,
    rng: np.random.Generator,
    mean: Sequence[float] = IMAGENET_MEAN,
    std: Sequence[float] = IMAGENET_STD,
) -> RegionBatch:
    """One training batch (module docstring)."""
    B, n, S = sampling.batch_size, config.input_size, pool.side_px
    idx = rng.integers(0, len(pool), B)
    centres = pool.centres[idx] + rng.uniform(-sampling.shift_fraction, sampling.shift_fraction, (B, 2)) * S
    M = random_affines(B, rng, sampling.augment)
    regions = np.stack(
        [cut_region(pool.frames.crops[int(i)].rgb, c, S, n, m) for i, c, m in zip(idx, centres, M, strict=True)]
    )
    corners = np.stack([pool.frames.crops[int(i)].corners_2d for i in idx])  # (B, 8, 2) crop px
    seen = centres[:, None, :] + warp_offsets(corners - centres[:, None, :], M)
    uv = normalised_from_image(seen, centres[:, None, :], S).astype(np.float32)
    inputs = normalise(hsv_jitter(regions, rng, sampling.augment), mean, std)
    return RegionBatch(inputs, uv, region_targets(uv, config))


class RegionBatches(IterableDataset[dict[str, torch.Tensor]]):
    """An endless stream of batches; each DataLoader worker draws its own.

    The stream of worker ``w`` is seeded by ``(seed, start_iteration, w)``, so a resumed run does not
    replay the batches it has already seen.
    """

    def __init__(
        self,
        pool: RegionPool,
        config: HolisticConfig,
        sampling: RegionSamplingConfig,
        seed: int,
        start_iteration: int = 0,
    ) -> None:
        super().__init__()
        self.pool = pool
        self.config = config
        self.sampling = sampling
        self.seed = seed
        self.start_iteration = start_iteration

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        rng = worker_rng(self.seed, self.start_iteration)
        while True:
            b = sample_regions(self.pool, self.config, self.sampling, rng)
            yield {
                "inputs": torch.from_numpy(b.inputs),
                "targets": torch.from_numpy(b.targets),
                "corners_uv": torch.from_numpy(b.corners_uv),
            }
